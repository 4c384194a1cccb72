"""The Franka Panda hand as boxes, for collision tests of grasps against points and a table plane.

Shared by the AP evaluator's ``panda`` protocol (:mod:`dyngrasp.evaluation.ap`) and the detectors' hand
filter (:mod:`dyngrasp.detection.hand_filter`). Grasps use graspnetAPI's frame: x = approach, y = closing,
z = finger height, ``t`` ``depth`` behind the fingertips; metres.
"""

from __future__ import annotations

import numpy as np

from .panda import MAX_OPENING

__all__ = ["PANDA_FINGER", "PANDA_HAND", "PANDA_HAND_HALF_WIDTH", "PANDA_TABLE_SINK",
           "panda_box_test"]

#: The Franka Panda hand as PyBullet simulates it (convex hulls of pybullet_data's franka_panda collision
#: meshes, envs/gripper_trial.py), in the gripper frame relative to the fingertips at x = depth:
#: fingers 5.38 cm long, 2.1 cm tall, 1.5-2.6 cm thick from the pad outward; the hand body behind them,
#: 20.8 cm wide, from 4.62 cm behind the fingertips (palm face, 4.1 cm tall) to 13.8 cm (6.3 cm tall).
PANDA_FINGER = (0.0538, 0.021, 0.02)  # length, height, thickness (m)
PANDA_HAND = ((0.0462, 0.076, 0.041), (0.076, 0.138, 0.063))  # (from, to behind the tips, height) per block
PANDA_HAND_HALF_WIDTH = 0.104  # m
PANDA_TABLE_SINK = 0.003  # m, box corners this far below the table top still pass (the hulls are rounded)


def panda_box_test(points: np.ndarray, translations: np.ndarray, rotations: np.ndarray, widths: np.ndarray,
                   depths: np.ndarray, table: tuple[np.ndarray, np.ndarray] | None = None,
                   sink: float = PANDA_TABLE_SINK, scale: float = 1.0, chunk: int = 4_000_000) -> np.ndarray:
    """Collision (N,) bool of N grasps with the Panda hand (:data:`PANDA_FINGER`, :data:`PANDA_HAND`)
    against points (P, 3), same frame: any point inside a finger box (opening ``min(w, 0.08)``) or a
    hand-body box, or, with ``table`` = (a point on the table top, its upward unit normal), any box corner
    more than ``sink`` below the table top (exact, where graspnetAPI's table points lie 8 mm apart). The
    boxes circumscribe the hand's rounded hulls: fingertips that the boxes sink 1-3 mm into the table
    touch it in PyBullet without a collision (``benchmarks/physics_agreement.py``). ``scale``: the hand of a
    gripper ``scale`` times the Panda's (``gripper.max_width / 0.08``); the test runs on the scene shrunk by it,
    so ``sink`` stays in the Panda's units."""
    if not scale > 0:
        raise ValueError(f"scale must be > 0, got {scale}")
    points = np.asarray(points, dtype=float).reshape(-1, 3) / scale
    translations, widths, depths = (np.asarray(a, dtype=float) / scale for a in (translations, widths, depths))
    if table is not None:
        table = (np.asarray(table[0], dtype=float) / scale, table[1])
    n = len(translations)
    collision = np.zeros(n, dtype=bool)
    if n == 0:
        return collision
    L, H, T = PANDA_FINGER
    w_all = np.minimum(np.asarray(widths, dtype=float), MAX_OPENING) / 2.0
    d_all = np.asarray(depths, dtype=float)
    if table is not None:  # exact: the boxes' corners against the plane
        p0, up = np.asarray(table[0], dtype=float), np.asarray(table[1], dtype=float)
        sx, sy, sz = np.meshgrid([0, 1], [0, 1], [-1, 1], indexing="ij")
        sx, sy, sz = sx.ravel(), sy.ravel(), sz.ravel()
        boxes = [(d_all - L, d_all, w_all, w_all + T, H / 2), (d_all - L, d_all, -w_all - T, -w_all, H / 2)]
        boxes += [(d_all - hi, d_all - lo, np.full(n, -PANDA_HAND_HALF_WIDTH), np.full(n, PANDA_HAND_HALF_WIDTH),
                   h / 2) for lo, hi, h in PANDA_HAND]
        for x0, x1, y0, y1, hz in boxes:
            local = np.stack([np.where(sx[None] == 0, x0[:, None], x1[:, None]),
                              np.where(sy[None] == 0, y0[:, None], y1[:, None]),
                              np.broadcast_to(sz[None] * hz, (n, len(sz)))], axis=-1)  # (N, 8, 3)
            world = np.einsum("nij,nkj->nki", rotations, local) + translations[:, None]
            collision |= ((world - p0) @ up < -sink).any(axis=1)
    if len(points) == 0:
        return collision
    step = max(1, chunk // max(len(points), 1))
    for s in range(0, n, step):
        t, R = translations[s:s + step], rotations[s:s + step]
        w, d = w_all[s:s + step, None], d_all[s:s + step, None]
        local = np.einsum("npk,nkj->npj", points[None] - t[:, None], R)
        back = d - local[..., 0]  # distance behind the fingertips
        y, z = np.abs(local[..., 1]), np.abs(local[..., 2])
        hit = (back > 0) & (back < L) & (z < H / 2) & (y > w) & (y < w + T)
        for lo, hi, h in PANDA_HAND:
            hit |= (back > lo) & (back < hi) & (z < h / 2) & (y < PANDA_HAND_HALF_WIDTH)
        collision[s:s + step] |= hit.any(axis=1)
    return collision
