"""End-effector helpers for the scripted policies: their motion profile (pre-grasp, descent, lift), grasp -> EE
pose, the Panda's gripper twin and wrist range and the twist action. The Panda's dimensions and forward
kinematics are :mod:`dyngrasp.panda`'s.

The math follows :class:`policies.expert.ExpertPolicy` (its ``_twin``, ``_rot_error``, ``_twist`` and
``_corner_floor``), written here as pure functions so that a policy without the expert's privileged
state can use it; the expert itself is unchanged.

Conventions: a grasp (graspnetAPI frame) has columns x = approach, y = closing, z = height, fingertips
at ``t + depth * x``. The Panda's EE (``panda_grasptarget``) has z = approach, y = closing and sits
:data:`~dyngrasp.panda.FINGERTIP_DROP` behind the closing line near the fingertips.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from dyngrasp.panda import FINGERTIP_DROP, WRIST_LIMIT

from .options import PREGRASP_HEIGHT

__all__ = ["grasp_to_ee", "twin", "choose_twin", "rotation_error", "twist_action", "corner_floor",
           "PREGRASP_HEIGHT", "LIFT_HEIGHT", "LIFT_SPEED", "LIFT_ACCEL", "DESCEND_SPEED", "TIP_CLEARANCE"]

LIFT_HEIGHT = 0.16  # m above the pick point (success needs 0.10)
LIFT_SPEED = 0.2  # m/s, top lifting speed
LIFT_ACCEL = 0.8  # m/s^2, lifting speed ramp
DESCEND_SPEED = 0.25  # m/s, top descending speed (slows to 3 cm/s at the grasp height)
TIP_CLEARANCE = 0.01  # m: closing line above any support surface

_TWIN = np.array([-1.0, -1.0, 1.0])  # columns x, y flipped: the same grasp turned by pi about the approach


def grasp_to_ee(translations: np.ndarray, rotations: np.ndarray, depths: np.ndarray,
                extra_depth: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """EE targets of grasps (any frame): positions (N, 3) and EE rotations (N, 3, 3) with z = approach,
    y = closing. ``extra_depth`` (m) moves the fingertips that much further along the approach."""
    R = np.asarray(rotations, float).reshape(-1, 3, 3)
    x, y = R[:, :, 0], R[:, :, 1]
    tips = np.asarray(translations, float).reshape(-1, 3) + (np.asarray(depths, float).reshape(-1, 1)
                                                             + extra_depth) * x
    M = np.stack([np.cross(y, x), y, x], axis=2)
    return tips - FINGERTIP_DROP * x, M


def twin(M: np.ndarray) -> np.ndarray:
    """The EE rotation of the same parallel-jaw grasp turned by pi about the approach (z)."""
    return np.asarray(M, float) * _TWIN


def choose_twin(M: np.ndarray, R_ee: Rotation, q7: float, wrist_limit: float = WRIST_LIMIT) -> bool:
    """Of ``M`` (EE rotation, z = approach) and its twin, whether the twin is the nearer one that keeps
    the wrist joint (joint 7, about the EE z) inside its range (``ExpertPolicy._twin``)."""
    best = None
    for flip in (False, True):
        Rt = Rotation.from_matrix(twin(M) if flip else M)
        rv = (Rt * R_ee.inv()).as_rotvec()
        q7_after = q7 + float(np.dot(rv, M[:, 2]))
        cost = np.linalg.norm(rv) + (10.0 if abs(q7_after) > wrist_limit else 0.0)
        if best is None or cost < best[0]:
            best = (cost, flip)
    return best[1]


def rotation_error(R_ee: Rotation, M: np.ndarray | None) -> np.ndarray:
    """Rotation vector (world) from the EE's orientation to ``M``; ``M=None``: point the EE z straight down."""
    if M is None:
        z = R_ee.apply([0.0, 0.0, 1.0])
        axis = np.cross(z, [0.0, 0.0, -1.0])
        s = np.linalg.norm(axis)
        ang = np.arctan2(s, np.dot(z, [0.0, 0.0, -1.0]))
        return axis / s * ang if s > 1e-9 else np.zeros(3)
    return (Rotation.from_matrix(M) * R_ee.inv()).as_rotvec()


def twist_action(v: np.ndarray, rot_err: np.ndarray, vmax: float, wmax: float, close: bool,
                 kw: float = 4.0) -> np.ndarray:
    """The 7-D ``ee_twist`` action for linear velocity ``v`` (m/s) and angular velocity ``kw * rot_err``,
    each capped at the robot's limits, then the gripper (+1 close, -1 open)."""
    v = np.array(v, dtype=float)
    n = np.linalg.norm(v)
    if n > vmax:
        v *= vmax / n
    w = kw * np.asarray(rot_err, float)
    nw = np.linalg.norm(w)
    if nw > wmax:
        w *= wmax / nw
    a = np.concatenate([v / vmax, w / wmax, [1.0 if close else -1.0]])
    return np.clip(a, -1.0, 1.0).astype(np.float32)


def corner_floor(M: np.ndarray, support_z: float) -> float:
    """Lowest EE height (world, m) at which no corner of the open fingertips (EE rotation ``M``) comes
    within 4 mm of a support plane at ``support_z`` (``ExpertPolicy._corner_floor``)."""
    low = 0.007 * M[2, 2] - 0.0105 * abs(M[2, 0]) - 0.055 * abs(M[2, 1])
    return support_z + 0.004 - low
