"""Decoding RNGNet outputs into camera-frame grasps, and the model-free collision check.

Both run in NumPy (single-threaded): with a few hundred grasps, torch's parallel regions cost more than the
work on a busy 2-core machine.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..detection.heuristic import box_test
from ..grasps import GraspSet
from ..grippers import GripperSpec
from .anchors import THETA_BINS
from .patches import voxel_down

__all__ = ["decode", "collision_free"]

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
                          float(np.mean(grasps.depths)), gripper, margin, dtype=np.float32)
    return ~col & (inner > min_inner)
