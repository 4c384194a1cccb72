"""Decoding RNGNet outputs into camera-frame grasps, and the model-free collision check."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..detection.heuristic import _box_test, _voxel_down
from ..grasps import GraspSet
from ..grippers import GripperSpec
from .anchors import anchor_grid, decode_theta, rotation_matrices

__all__ = ["decode", "collision_free"]

MAX_GAMMA = np.pi / 3  # anchors with |gamma| >= 60 degrees are dropped, as in the reference decoder


def decode(out: dict[str, torch.Tensor], centres: torch.Tensor, w_ref: torch.Tensor | float, gamma: torch.Tensor,
           beta: torch.Tensor, gripper: GripperSpec, top_k: int = 10) -> GraspSet:
    """Top ``top_k`` anchor cells of each patch as grasps (camera frame).

    Per patch: theta from the arg-max bin and its offset, width = w * exp(log-width of that bin) clipped to
    the gripper, rotation R0(theta) Rz(gamma_j) Ry(beta_j), translation = centre + alpha * clip(offset, -1, 1)
    with alpha = w / 3, depth alpha; score = the anchor cell's probability."""
    n = len(centres)
    if n == 0:
        return GraspSet.empty("camera")
    w_ref = torch.as_tensor(w_ref, dtype=torch.float32).expand(n)
    t_logits = out["theta_logits"].float()
    k = t_logits.argmax(dim=1)
    theta = decode_theta(k, out["theta_offsets"].float().gather(1, k[:, None])[:, 0])
    width = w_ref * torch.exp(out["log_widths"].float().gather(1, k[:, None])[:, 0])
    prob = torch.sigmoid(out["anchor_logits"].float())
    kk = min(top_k, prob.shape[1])
    score, cell = prob.topk(kk, dim=1)
    g, b = anchor_grid(gamma.float(), beta.float())
    gam, bet = g[cell], b[cell]
    R = rotation_matrices(theta[:, None].expand(-1, kk), gam, bet)
    alpha = (w_ref / 3.0)[:, None, None]
    off = torch.gather(out["anchor_offsets"].float(), 1, cell[..., None].expand(-1, -1, 3))
    t = centres.float()[:, None, :] + alpha * off.clamp(-1.0, 1.0)
    keep = (gam.abs() < MAX_GAMMA).reshape(-1).numpy()
    widths = torch.clamp(width[:, None].expand(-1, kk), max=gripper.max_width).reshape(-1).numpy()
    depths = (w_ref[:, None].expand(-1, kk) / 3.0).reshape(-1).numpy()
    gs = GraspSet(t.reshape(-1, 3).numpy().astype(float), R.reshape(-1, 3, 3).numpy().astype(float),
                  widths.astype(float), depths.astype(float), score.reshape(-1).numpy().astype(float),
                  frame="camera", heights=gripper.height)
    return gs[np.nonzero(keep)[0]]


def collision_free(grasps: GraspSet, points: np.ndarray, gripper: GripperSpec, voxel: float = 0.005,
                   min_inner: int = 2) -> np.ndarray:
    """(N,) True for grasps whose fingers and palm hold no observed point and whose closing region holds more
    than ``min_inner`` points (points: the observed cloud, camera frame, m)."""
    if len(grasps) == 0:
        return np.zeros(0, dtype=bool)
    cloud = _voxel_down(np.asarray(points, dtype=float), voxel)
    if len(cloud) == 0:
        return np.zeros(len(grasps), dtype=bool)
    tree = cKDTree(cloud)
    col, inner = _box_test(tree, cloud, grasps.translations, grasps.rotations, grasps.widths,
                           float(np.mean(grasps.depths)), gripper)
    return ~col & (inner > min_inner)
