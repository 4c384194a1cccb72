"""Decoding RNGNet outputs into camera-frame grasps, and the model-free collision check.

Both run in NumPy (single-threaded): with a few hundred grasps, torch's parallel regions cost more than the
work on a busy 2-core machine.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from scipy.spatial import cKDTree

from .. import kernels
from ..grasps import GraspSet
from ..grippers import GripperSpec
from ..pointcloud import voxel_filter
from .anchors import THETA_BINS

__all__ = ["decode", "collision_free", "box_free"]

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
           gripper: GripperSpec, top_k: int = 10, depth: float | None = None) -> GraspSet:
    """Top ``top_k`` anchor cells of each patch as grasps (camera frame).

    Per patch: theta from the arg-max bin and its offset, width = w * exp(log-width of that bin) clipped to
    the gripper, rotation R0(theta) Rz(gamma_j) Ry(beta_j), translation = centre + alpha * clip(offset, -1, 1)
    with alpha = w / 3, depth ``depth`` (m; None: alpha, the training labels' depth); score = the anchor cell's
    probability. ``out`` holds torch tensors or NumPy arrays."""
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
    depths = np.repeat(w_ref / 3.0 if depth is None else np.full(n, float(depth)), kk)
    return GraspSet(t.reshape(-1, 3)[keep], R.reshape(-1, 3, 3)[keep], widths[keep], depths[keep],
                    score.reshape(-1)[keep], frame="camera", heights=gripper.height)


def collision_free(grasps: GraspSet, points: np.ndarray, gripper: GripperSpec, voxel: float = 0.005,
                   min_inner: int = 2, margin: float = 0.0) -> np.ndarray:
    """(N,) True for grasps whose fingers and palm hold no observed point and whose closing region holds more
    than ``min_inner`` points (points: the observed cloud, camera frame, m; voxel-filtered at ``voxel`` here,
    or already filtered when ``voxel`` is 0). ``margin``: see :func:`box_test` (0 for clean depth).

    The same answer as ``box_test(..., dtype=np.float32)`` (the same float32 pair arithmetic on every point that
    can lie in a box), but cheaper: the collision test first runs on every ``_SUBSAMPLE``-th point, which
    already finds most colliding grasps (a surface through a finger or the palm leaves many points there), and
    only the grasps still free are tested against the other points; neighbour pairs come as arrays from one
    dual-tree query per pass (no Python lists) and the boxes are tested only on the pairs inside the height slab."""
    if len(grasps) == 0:
        return np.zeros(0, dtype=bool)
    cloud = np.asarray(points, dtype=float).reshape(-1, 3)
    if voxel > 0:
        cloud = voxel_filter(cloud, voxel)
    if len(cloud) == 0:
        return np.zeros(len(grasps), dtype=bool)
    return box_free(cloud, grasps.translations, grasps.rotations, grasps.widths, float(np.mean(grasps.depths)),
                    gripper, margin, min_inner)


_SUBSAMPLE = 8  # first-pass point stride of box_free
_LEAF = 64  # cKDTree leaf size of box_free (larger leaves: faster build and pair search here)


def box_free(points: np.ndarray, t: np.ndarray, R: np.ndarray, w: np.ndarray, depth: float, gripper: GripperSpec,
             margin: float = 0.0, min_inner: int = 2) -> np.ndarray:
    """``~col & (inner > min_inner)`` of :func:`dyngrasp.detection.heuristic.box_test` with ``dtype=np.float32``
    (see :func:`collision_free`) for grasps (t (N, 3), R (N, 3, 3), w (N,)) against ``points`` (M, 3)."""
    if kernels.ENABLED:
        return kernels.box_free_kernel(points, t, R, w, depth, gripper, margin, min_inner)
    n = len(t)
    free = np.zeros(n, dtype=bool)
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if n == 0 or len(pts) == 0:
        return free
    L, fw, h, pd = gripper.finger_length, gripper.finger_width, gripper.height, gripper.palm_depth
    half_x = (L + pd) / 2.0
    t = np.asarray(t, dtype=float)
    R = np.asarray(R, dtype=float)
    w = np.asarray(w, dtype=float)
    centres = t + (depth - half_x) * R[:, :, 0]
    radius = np.sqrt(half_x ** 2 + (w / 2.0 + fw) ** 2 + (h / 2.0) ** 2)
    # any point that a box test can count lies in its grasp's bounding ball (radius); the small pad keeps the
    # pair set a superset under rounding, and points outside the ball fail the exact box test anyway
    rmax = float(radius.max()) * (1.0 + 1e-6) + 1e-6
    f32 = np.float32
    T = np.ascontiguousarray(t.T, dtype=f32)  # (3, N): row-wise gathers are fast
    Rc = np.ascontiguousarray(R.reshape(n, 9).T, dtype=f32)  # row 3 k + j: R[:, k, j]
    hw = w.astype(f32) / f32(2.0)
    hw_lo, hw_hi = hw + margin, hw + fw - margin  # the float32 thresholds box_test forms per pair
    col = np.zeros(n, dtype=bool)
    inner = np.zeros(n, dtype=np.int64)
    P64 = np.ascontiguousarray(pts.T)  # (3, M) rows: fast gathers and comparisons
    P = P64.astype(f32)

    def near(sel: np.ndarray) -> np.ndarray:
        """Points in the bounding box of the balls of grasps ``sel``: only they can be in those grasps' boxes."""
        lo = centres[sel].min(axis=0) - rmax
        hi = centres[sel].max(axis=0) + rmax
        ok = (P64[0] >= lo[0]) & (P64[0] <= hi[0])
        for k in (1, 2):
            ok &= P64[k] >= lo[k]
            ok &= P64[k] <= hi[k]
        return ok

    alive = np.arange(n)
    cand = near(alive)
    idx = np.flatnonzero(cand)
    if len(idx) > 16 * _SUBSAMPLE:  # first pass on a subsample, second on the rest
        passes = [idx[::_SUBSAMPLE]]
        cand[passes[0]] = False
        passes.append(None)
    else:
        passes = [idx]
    for k, idx in enumerate(passes):
        if k > 0:
            alive = alive[~col[alive]]
            if len(alive) == 0:
                break
            idx = np.flatnonzero(cand & near(alive))
        if len(idx) == 0:
            break
        tree = cKDTree(np.take(pts, idx, axis=0), leafsize=_LEAF, balanced_tree=False, compact_nodes=False)
        qt = cKDTree(centres[alive], balanced_tree=False, compact_nodes=False)
        pairs = qt.sparse_distance_matrix(tree, rmax, output_type="ndarray")
        if len(pairs) == 0:
            continue
        gid = alive.take(pairs["i"])
        pid = idx.take(pairs["j"])
        dx = P[0].take(pid) - T[0].take(gid)
        dy = P[1].take(pid) - T[1].take(gid)
        dz = P[2].take(pid) - T[2].take(gid)
        z = np.abs(dx * Rc[2].take(gid) + dy * Rc[5].take(gid) + dz * Rc[8].take(gid))
        s = np.nonzero(z < max(h / 2.0, h / 2.0 - margin))[0]  # both counts need |z| below these
        gid, dx, dy, dz, z = gid.take(s), dx.take(s), dy.take(s), dz.take(s), z.take(s)
        x = dx * Rc[0].take(gid) + dy * Rc[3].take(gid) + dz * Rc[6].take(gid)
        y = np.abs(dx * Rc[1].take(gid) + dy * Rc[4].take(gid) + dz * Rc[7].take(gid))
        hwp, lo, hi = hw.take(gid), hw_lo.take(gid), hw_hi.take(gid)
        in_x = (x > depth - L) & (x < depth)
        inner += np.bincount(gid, weights=(z < h / 2.0) & in_x & (y <= hwp), minlength=n).astype(np.int64)
        mg = margin
        fingers = (x > depth - L + mg) & (x < depth - mg) & (y > lo) & (y < hi)
        palm = (x > depth - L - pd + mg) & (x <= depth - L - mg) & (y < hi)
        col[gid[(z < h / 2.0 - mg) & (fingers | palm)]] = True
    free[alive] = ~col[alive] & (inner[alive] > min_inner)
    return free
