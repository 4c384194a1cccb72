"""The Franka Emika Panda in one place: the hand's dimensions, the arm's limits, forward kinematics, and the
layout of the robot state that the envs publish (``obs["robot"]``), read through :class:`RobotState`.

Units: metres, radians, seconds; world frame z up with the robot base at the origin; quaternions (x, y, z, w).

Sources:
- joint ranges, joint velocity limits and the Cartesian limits: Franka Control Interface documentation,
  "Robot and interface specifications" (libfranka's limit tables), for the Panda (FR3 differs);
- link geometry: pybullet_data's ``franka_panda/panda.urdf``, which the envs simulate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "MAX_OPENING", "FINGERTIP_DROP", "JOINT_LOWER", "JOINT_UPPER", "JOINT_VELOCITY", "WRIST_LIMIT",
    "CARTESIAN_LIMITS", "CartesianLimits", "STATE_SIZE", "RobotState", "link_frames", "robot_spheres",
]

#: m: the hand's full opening (both fingers at 0.04 m)
MAX_OPENING = 0.08
#: m: the closing line (near the fingertips) lies this far behind the EE point ``panda_grasptarget`` along z
FINGERTIP_DROP = 0.006
#: rad: joint ranges of joints 1-7
JOINT_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
JOINT_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
#: rad/s: joint velocity limits of joints 1-7
JOINT_VELOCITY = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
#: rad: the scripted policies keep joint 7 (the wrist, about the EE z) this far inside its +-2.8973 range
WRIST_LIMIT = 2.75


@dataclass(frozen=True)
class CartesianLimits:
    """End-effector limits: translation (m/s, m/s^2, m/s^3) and rotation (rad/s, rad/s^2, rad/s^3)."""

    velocity: float
    acceleration: float
    jerk: float
    angular_velocity: float
    angular_acceleration: float
    angular_jerk: float

    def derated(self, factor: float) -> CartesianLimits:
        """Every limit times ``factor`` in (0, 1]."""
        if not 0.0 < factor <= 1.0:
            raise ValueError(f"derating factor must be in (0, 1], got {factor}")
        return CartesianLimits(*(factor * getattr(self, f) for f in self.__dataclass_fields__))


#: The Panda's published Cartesian limits (not derated).
CARTESIAN_LIMITS = CartesianLimits(1.7, 13.0, 6500.0, 2.5, 25.0, 12500.0)


# ---------------------------------------------------------------------- robot state
#: Length of ``obs["robot"]``: joint positions (7), joint velocities (7), EE position (3), EE quaternion (4),
#: gripper opening (1).
STATE_SIZE = 7 + 7 + 3 + 4 + 1
_Q, _DQ, _POS, _QUAT, _WIDTH = slice(0, 7), slice(7, 14), slice(14, 17), slice(17, 21), 21


@dataclass(frozen=True)
class RobotState:
    """A read-only view of one ``obs["robot"]`` vector (see :data:`STATE_SIZE` for its layout).

    q, dq: joint positions (rad) and velocities (rad/s) of joints 1-7; ee_position (m, world) and ee_quaternion
    (x, y, z, w) of ``panda_grasptarget``; width: the gripper opening (m)."""

    q: np.ndarray
    dq: np.ndarray
    ee_position: np.ndarray
    ee_quaternion: np.ndarray
    width: float

    @classmethod
    def from_obs(cls, robot: np.ndarray) -> RobotState:
        """The state in ``obs["robot"]`` (float64 copies); a vector of the wrong size raises ``ValueError``."""
        r = np.asarray(robot, dtype=float).reshape(-1)
        if r.shape != (STATE_SIZE,):
            raise ValueError(f"robot state must have {STATE_SIZE} values, got shape {np.shape(robot)}")
        return cls(r[_Q].copy(), r[_DQ].copy(), r[_POS].copy(), r[_QUAT].copy(), float(r[_WIDTH]))

    def to_array(self) -> np.ndarray:
        """The ``obs["robot"]`` vector (float32) of this state."""
        return np.concatenate([self.q, self.dq, self.ee_position, self.ee_quaternion, [self.width]]).astype(
            np.float32)

    @property
    def wrist(self) -> float:
        """Joint 7's position (rad)."""
        return float(self.q[6])


# ---------------------------------------------------------------------- kinematics
# panda.urdf: joint origins (xyz, roll about x) of joints 1-7, then the flange (0.107 m), the hand (turned -pi/4
# about z) and the grasp target 0.105 m beyond the hand
_JOINTS = (((0.0, 0.0, 0.333), 0.0), ((0.0, 0.0, 0.0), -np.pi / 2), ((0.0, -0.316, 0.0), np.pi / 2),
           ((0.0825, 0.0, 0.0), np.pi / 2), ((-0.0825, 0.384, 0.0), -np.pi / 2), ((0.0, 0.0, 0.0), np.pi / 2),
           ((0.088, 0.0, 0.0), np.pi / 2))
FLANGE_OFFSET = 0.107  # m, joint 7 to the flange
GRASP_TARGET_OFFSET = 0.105  # m, the hand's origin to panda_grasptarget


def _tf(xyz, roll: float, yaw: float) -> np.ndarray:
    cr, sr, cy, sy = np.cos(roll), np.sin(roll), np.cos(yaw), np.sin(yaw)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = Rx @ Rz
    T[:3, 3] = xyz
    return T


def link_frames(q: np.ndarray, base: np.ndarray | None = None) -> list[np.ndarray]:
    """World 4x4 frames of links 0-7, the hand and the grasp target (10 frames) at joint positions ``q`` (7,),
    the base at ``base`` (4x4, default the world origin)."""
    T = np.eye(4) if base is None else np.asarray(base, float)
    out = [T]
    for (xyz, roll), qi in zip(_JOINTS, np.asarray(q, float)[:7], strict=True):
        T = T @ _tf(xyz, roll, qi)
        out.append(T)
    hand = T @ _tf((0.0, 0.0, FLANGE_OFFSET), 0.0, -np.pi / 4)
    out.append(hand)
    out.append(hand @ _tf((0.0, 0.0, GRASP_TARGET_OFFSET), 0.0, 0.0))
    return out


def robot_spheres(q: np.ndarray, width: float, link_radius: float = 0.12, hand_radius: float = 0.06,
                  finger_radius: float = 0.03, step: float = 0.04) -> tuple[np.ndarray, np.ndarray]:
    """Spheres (centres (K, 3), radii (K,), world, m) covering the Panda at joint positions ``q`` with the
    gripper opened ``width`` (m): the arm's links along the chain of link origins, the joint housings, the hand
    across its closing axis and the two fingers. Points inside them are the robot's own."""
    F = link_frames(q)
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
