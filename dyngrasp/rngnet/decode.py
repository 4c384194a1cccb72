"""Decoding RNGNet outputs into camera-frame grasps, and the model-free collision check.

Both run in NumPy (single-threaded): with a few hundred grasps, torch's parallel regions cost more than the
work on a busy 2-core machine.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..grasps import GraspSet
from ..grippers import GripperSpec
from .anchors import THETA_BINS
from .patches import voxel_down

__all__ = ["decode", "collision_free", "box_test"]

MAX_GAMMA = np.pi / 3  # anchors with |gamma| >= 60 degrees are dropped, as in the reference decoder
_STEP = np.pi / THETA_BINS


def _np(v) -> np.ndarray:
    return v.detach().cpu().float().numpy() if isinstance(v, torch.Tensor) else np.asarray(v, dtype=np.float32)


def _rotations(theta: np.ndarray, gamma: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """R0(theta) Rz(gamma) Ry(beta), (..., 3, 3), as :func:`dyngrasp.rngnet.anchors.rotation_matrices`."""
    theta, gamma, beta = np.broadcast_arrays(theta, gamma, beta)
    ct, st, cg, sg, cb, sb = np.cos(theta), np.sin(theta), np.cos(gamma), np.sin(gamma), np.cos(beta), np.sin(beta)
    R = np.empty(theta.shape + (3, 3))
    # R0 = [[0, -ct, -st], [0, st, -ct], [1, 0, 0]];  Rz Ry = [[cg cb, -sg, cg sb], [sg cb, cg, sg sb], [-sb, 0, cb]]
    R[..., 0, 0] = -ct * sg * cb + st * sb
    R[..., 0, 1] = -ct * cg
    R[..., 0, 2] = -ct * sg * sb - st * cb
    R[..., 1, 0] = st * sg * cb + ct * sb
    R[..., 1, 1] = st * cg
    R[..., 1, 2] = st * sg * sb - ct * cb
    R[..., 2, 0] = cg * cb
    R[..., 2, 1] = -sg
    R[..., 2, 2] = cg * sb
    return R


def decode(out: Mapping[str, torch.Tensor | np.ndarray], centres: torch.Tensor | np.ndarray,
           w_ref: torch.Tensor | float, gamma: torch.Tensor | np.ndarray, beta: torch.Tensor | np.ndarray,
           gripper: GripperSpec, top_k: int = 10) -> GraspSet:
    """Top ``top_k`` anchor cells of each patch as grasps (camera frame).

    Per patch: theta from the arg-max bin and its offset, width = w * exp(log-width of that bin) clipped to
    the gripper, rotation R0(theta) Rz(gamma_j) Ry(beta_j), translation = centre + alpha * clip(offset, -1, 1)
    with alpha = w / 3, depth alpha; score = the anchor cell's probability. ``out`` holds torch tensors or
    NumPy arrays."""
    c = _np(centres).astype(float).reshape(-1, 3)
    n = len(c)
    if n == 0:
        return GraspSet.empty("camera")
    w_ref = np.broadcast_to(_np(w_ref).astype(float), (n,))
    t_logits = _np(out["theta_logits"])
    k = t_logits.argmax(axis=1)
    rows = np.arange(n)
    off_t = np.clip(_np(out["theta_offsets"])[rows, k].astype(float), -0.5, 0.5)
    theta = _STEP * (k + off_t + 0.5) - np.pi / 2
    width = w_ref * np.exp(_np(out["log_widths"])[rows, k].astype(float))
    logits = _np(out["anchor_logits"]).astype(float)
    kk = min(top_k, logits.shape[1])
    cell = np.argsort(-logits, axis=1, kind="stable")[:, :kk]  # sigmoid is monotone: sort the logits
    score = 1.0 / (1.0 + np.exp(-np.take_along_axis(logits, cell, axis=1)))
    a = len(_np(gamma))
    g = np.tile(_np(gamma).astype(float), a) * (np.pi / 2)  # cell k = i_gamma + A * i_beta
    b = np.repeat(_np(beta).astype(float), a) * (np.pi / 2)
    gam, bet = g[cell], b[cell]
    R = _rotations(theta[:, None], gam, bet)
    off = np.take_along_axis(_np(out["anchor_offsets"]).astype(float), cell[..., None], axis=1)
    t = c[:, None, :] + (w_ref / 3.0)[:, None, None] * np.clip(off, -1.0, 1.0)
    keep = np.nonzero((np.abs(gam) < MAX_GAMMA).reshape(-1))[0]
    widths = np.minimum(np.repeat(width, kk), gripper.max_width)
    depths = np.repeat(w_ref / 3.0, kk)
    return GraspSet(t.reshape(-1, 3)[keep], R.reshape(-1, 3, 3)[keep], widths[keep], depths[keep],
                    score.reshape(-1)[keep], frame="camera", heights=gripper.height)


def box_test(tree: cKDTree, points: np.ndarray, t: np.ndarray, R: np.ndarray, w: np.ndarray, depth: float,
             gripper: GripperSpec, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Point-box test of the gripper against ``points`` (indexed by ``tree``): fingers x in (depth - L, depth),
    |y| in (w/2, w/2 + fw), |z| < h/2; palm x in (depth - L - pd, depth - L], |y| < w/2 + fw (the heuristic
    detector's test). ``margin`` (m) shrinks the finger and palm boxes on every side, so points that noise
    pushed just inside them do not count. Returns (collision (N,), points in the closing region (N,)); only
    points near each gripper are visited."""
    n = len(t)
    col = np.zeros(n, dtype=bool)
    inner = np.zeros(n, dtype=np.int64)
    if n == 0 or len(points) == 0:
        return col, inner
    L, fw, h, pd = gripper.finger_length, gripper.finger_width, gripper.height, gripper.palm_depth
    half_x = (L + pd) / 2.0
    centres = t + (depth - half_x) * R[:, :, 0]
    radius = np.sqrt(half_x ** 2 + (w / 2.0 + fw) ** 2 + (h / 2.0) ** 2)
    counts = tree.query_ball_point(centres, r=radius, return_length=True)
    if counts.sum() == 0:
        return col, inner
    nbrs = tree.query_ball_point(centres, r=radius, return_sorted=False)
    gid = np.repeat(np.arange(n), counts)
    pid = np.fromiter(itertools.chain.from_iterable(nbrs), dtype=np.int64, count=int(counts.sum()))
    # float32 for the (grasp, point) pairs: the tests are at millimetres, float32 resolves micrometres
    p32, t32, R32 = points.astype(np.float32), t.astype(np.float32), R.astype(np.float32)
    loc = np.einsum("mk,mkj->mj", p32[pid] - t32[gid], R32[gid])
    x, y, z = loc[:, 0], np.abs(loc[:, 1]), np.abs(loc[:, 2])
    hw = (w.astype(np.float32) / np.float32(2.0))[gid]
    in_x = (x > depth - L) & (x < depth)
    inner = np.bincount(gid, weights=(z < h / 2.0) & in_x & (y <= hw), minlength=n).astype(np.int64)
    m = margin
    fingers = (x > depth - L + m) & (x < depth - m) & (y > hw + m) & (y < hw + fw - m)
    palm = (x > depth - L - pd + m) & (x <= depth - L - m) & (y < hw + fw - m)
    col = np.bincount(gid, weights=(z < h / 2.0 - m) & (fingers | palm), minlength=n) > 0
    return col, inner


def collision_free(grasps: GraspSet, points: np.ndarray, gripper: GripperSpec, voxel: float = 0.005,
                   min_inner: int = 2, margin: float = 0.0) -> np.ndarray:
    """(N,) True for grasps whose fingers and palm hold no observed point and whose closing region holds more
    than ``min_inner`` points (points: the observed cloud, camera frame, m; voxel-filtered at ``voxel`` here,
    or already filtered when ``voxel`` is 0). ``margin``: see :func:`box_test` (0 for clean depth)."""
    if len(grasps) == 0:
        return np.zeros(0, dtype=bool)
    cloud = np.asarray(points, dtype=float).reshape(-1, 3)
    if voxel > 0:
        cloud = voxel_down(cloud, voxel)
    if len(cloud) == 0:
        return np.zeros(len(grasps), dtype=bool)
    tree = cKDTree(cloud, balanced_tree=False, compact_nodes=False)
    col, inner = box_test(tree, cloud, grasps.translations, grasps.rotations, grasps.widths,
                          float(np.mean(grasps.depths)), gripper, margin)
    return ~col & (inner > min_inner)
