"""End-effector helpers for the scripted policies: grasp -> EE pose, the Panda's gripper twin and wrist
range, the twist action, and the Panda's forward kinematics (to mask the robot out of camera images).

The math follows :class:`policies.expert.ExpertPolicy` (its ``_twin``, ``_rot_error``, ``_twist`` and
``_corner_floor``), written here as pure functions so that a policy without the expert's privileged
state can use it; the expert itself is unchanged.

Conventions: a grasp (graspnetAPI frame) has columns x = approach, y = closing, z = height, fingertips
at ``t + depth * x``. The Panda's EE (``panda_grasptarget``) has z = approach, y = closing and sits
:data:`~policies.expert.FINGERTIP_DROP` behind the closing line near the fingertips.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .expert import FINGERTIP_DROP, WRIST_LIMIT

__all__ = ["grasp_to_ee", "twin", "choose_twin", "rotation_error", "twist_action", "corner_floor",
           "panda_link_frames", "robot_spheres"]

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


# ---------------------------------------------------------------------- kinematics
# pybullet_data's panda.urdf: joint origins (xyz, roll about x) of joints 1-7, then the flange (0.107),
# the hand (turned -pi/4 about z) and the grasp target 0.105 beyond the hand
_JOINTS = (((0.0, 0.0, 0.333), 0.0), ((0.0, 0.0, 0.0), -np.pi / 2), ((0.0, -0.316, 0.0), np.pi / 2),
           ((0.0825, 0.0, 0.0), np.pi / 2), ((-0.0825, 0.384, 0.0), -np.pi / 2), ((0.0, 0.0, 0.0), np.pi / 2),
           ((0.088, 0.0, 0.0), np.pi / 2))


def _tf(xyz, roll: float, yaw: float) -> np.ndarray:
    cr, sr, cy, sy = np.cos(roll), np.sin(roll), np.cos(yaw), np.sin(yaw)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = Rx @ Rz
    T[:3, 3] = xyz
    return T


def panda_link_frames(q: np.ndarray, base: np.ndarray | None = None) -> list[np.ndarray]:
    """World 4x4 frames of the Panda's links 0-7, the hand and the grasp target (10 frames) for the joint
    positions ``q`` (7,), base at ``base`` (4x4, default the world origin)."""
    T = np.eye(4) if base is None else np.asarray(base, float)
    out = [T]
    for (xyz, roll), qi in zip(_JOINTS, np.asarray(q, float)[:7], strict=True):
        T = T @ _tf(xyz, roll, qi)
        out.append(T)
    hand = T @ _tf((0.0, 0.0, 0.107), 0.0, -np.pi / 4)
    out.append(hand)
    out.append(hand @ _tf((0.0, 0.0, 0.105), 0.0, 0.0))
    return out


def robot_spheres(q: np.ndarray, width: float, link_radius: float = 0.12, hand_radius: float = 0.06,
                  finger_radius: float = 0.03, step: float = 0.04) -> tuple[np.ndarray, np.ndarray]:
    """Spheres (centres (K, 3), radii (K,)) covering the Panda at joint positions ``q`` with the gripper
    opened ``width`` (m): the arm's links along the chain of link origins, the hand across its closing
    axis, the two fingers. Points inside them are the robot's own."""
    F = panda_link_frames(q)
    pts = [F[i][:3, 3] for i in range(len(F) - 1)]  # links 0-7 and the hand
    centres, radii = [], []
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        n = max(int(np.ceil(np.linalg.norm(b - a) / step)), 1)
        s = np.linspace(0.0, 1.0, n + 1)[:, None]
        centres.append(a + s * (b - a))
        radii.append(np.full(n + 1, link_radius))
    for T in F[1:8]:  # the joint housings: cylinders along each joint's axis
        for off in (-0.07, 0.07):
            centres.append((T[:3, 3] + off * T[:3, 2])[None])
            radii.append([link_radius])
    hand = F[-2]
    y, z, o = hand[:3, 1], hand[:3, 2], hand[:3, 3]
    for off in (-0.08, -0.04, 0.0, 0.04, 0.08):  # the hand: 0.21 m across, 0.066 m deep
        centres.append((o + 0.02 * z + off * y)[None])
        radii.append([hand_radius])
    for sgn in (-1.0, 1.0):  # fingers: 5.84 cm beyond the hand, 5.4 cm long
        for dz in (0.07, 0.095):
            centres.append((o + dz * z + sgn * (width / 2 + 0.01) * y)[None])
            radii.append([finger_radius])
    return np.concatenate(centres), np.concatenate([np.asarray(r, float) for r in radii])
