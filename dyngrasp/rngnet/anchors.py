"""Rotation anchors of RNGNet: in-plane angle bins and the (gamma, beta) anchor grid.

Angles are in radians, in the RNGNet decomposition R = R0(theta) Rz(gamma) Ry(beta) of
:func:`dyngrasp.grasps.rngnet_rotation` (camera frame, OpenCV-style). theta lies in
[-pi/2, pi/2) and is split into ``THETA_BINS`` equal bins; gamma and beta anchors are stored
normalised to (-1, 1) (angle = value * pi/2). Joint anchor cell k = i_gamma + A * i_beta.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["THETA_BINS", "ANCHORS", "encode_theta", "decode_theta", "initial_anchors", "shift_anchors",
           "anchor_grid", "rotation_matrices"]

THETA_BINS = 6
ANCHORS = 7
_STEP = np.pi / THETA_BINS


def encode_theta(theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Bin index (long) and offset in [-0.5, 0.5) of angles theta in [-pi/2, pi/2)."""
    t = torch.clamp(theta, -np.pi / 2, np.pi / 2 - 1e-6)
    frac = (t + np.pi / 2) / _STEP
    k = torch.clamp(torch.floor(frac), 0, THETA_BINS - 1)
    return k.long(), frac - k - 0.5


def decode_theta(k: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
    """Angle (rad) of bin ``k`` with ``offset`` (clipped to [-0.5, 0.5])."""
    return _STEP * (k.to(offset.dtype) + torch.clamp(offset, -0.5, 0.5) + 0.5) - np.pi / 2


def initial_anchors(n: int = ANCHORS) -> np.ndarray:
    """Centres of ``n`` equal bins on [-1, 1] (normalised angles)."""
    return (np.arange(n) + 0.5) * 2.0 / n - 1.0


def shift_anchors(values: np.ndarray, anchors: np.ndarray) -> tuple[np.ndarray, float]:
    """One damped Lloyd step of the anchors (normalised, sorted) toward label angles ``values`` (rad).

    Each anchor moves halfway toward the mean of the labels in its Voronoi interval, the mean taken
    with one extra zero (a slight pull toward 0). Returns the new anchors and the total shift."""
    a = np.asarray(anchors, dtype=float)
    g = np.clip(np.asarray(values, dtype=float) / (np.pi / 2), -1 + 1e-6, 1 - 1e-6)
    edges = np.concatenate([[-1.0], (a[1:] + a[:-1]) / 2.0, [1.0]])
    idx = np.clip(np.searchsorted(edges, g, side="right") - 1, 0, len(a) - 1)
    sums = np.bincount(idx, weights=g, minlength=len(a))
    counts = np.bincount(idx, minlength=len(a))
    new = np.where(counts > 0, sums / (counts + 1.0), a)
    out = (new + a) / 2.0
    return out, float(np.abs(out - a).sum())


def anchor_grid(gamma: torch.Tensor, beta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(A*A,) gamma and beta angles (rad) of the joint cells, cell k = i_gamma + A * i_beta."""
    a = len(gamma)
    g = gamma.repeat(a) * (np.pi / 2)
    b = beta.repeat_interleave(a) * (np.pi / 2)
    return g, b


def rotation_matrices(theta: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """R0(theta) Rz(gamma) Ry(beta) for broadcastable angle tensors: (..., 3, 3).

    R0(theta) has columns approach (0, 0, 1), closing (-cos t, sin t, 0), height (-sin t, -cos t, 0)."""
    theta, gamma, beta = torch.broadcast_tensors(theta, gamma, beta)
    ct, st = torch.cos(theta), torch.sin(theta)
    cg, sg = torch.cos(gamma), torch.sin(gamma)
    cb, sb = torch.cos(beta), torch.sin(beta)
    z, o = torch.zeros_like(ct), torch.ones_like(ct)
    r0 = torch.stack([torch.stack([z, -ct, -st], -1), torch.stack([z, st, -ct], -1),
                      torch.stack([o, z, z], -1)], -2)
    rz = torch.stack([torch.stack([cg, -sg, z], -1), torch.stack([sg, cg, z], -1), torch.stack([z, z, o], -1)], -2)
    ry = torch.stack([torch.stack([cb, z, sb], -1), torch.stack([z, o, z], -1), torch.stack([-sb, z, cb], -1)], -2)
    return r0 @ rz @ ry
