"""Franka Panda on a fixed base with its parallel gripper.

Control modes (``RobotConfig.control_mode``):

* ``ee_twist`` (7-D action): a world-frame end-effector twist (vx, vy, vz, wx, wy, wz)
  scaled by ``max_linear_speed`` / ``max_angular_speed``, turned into joint
  velocities by damped least squares with a null-space pull toward the home posture,
  then limited to the joint speed and position limits; plus the gripper command.
* ``joint_velocity`` (8-D action): 7 joint velocities as fractions of their limits,
  plus the gripper command.

Gripper command (last action entry): > 0 closes, <= 0 opens. Closing is force-limited
(``gripper_force`` per finger) at ``gripper_speed``; the opening (m) is read back.
The end effector is the ``panda_grasptarget`` link: between the fingertips, its z axis
is the approach direction and its y axis the closing direction.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dyngrasp.panda import MAX_OPENING, STATE_SIZE, RobotState

from .config import RobotConfig
from .sim import Sim

__all__ = ["Panda", "ARM_JOINTS", "FINGER_JOINTS", "EE_LINK", "HAND_LINK", "STATE_SIZE"]

ARM_JOINTS = list(range(7))
FINGER_JOINTS = [9, 10]
FINGER_LINKS = [9, 10]
HAND_LINK = 8
EE_LINK = 11
# Finger pads stiffer than the URDF's soft contact (3e4 N/m, 1e3 N s/m): with the soft pads, convex
# objects sank in, pivoted and were squeezed out (handover 86 % -> 92 %, conveyor 96 % -> 94 %, 50 seeds).
_FINGER_CONTACT = {"contactStiffness": 1.0e6, "contactDamping": 1.0e4}


_LIGHT_URDF: str | None = None


def light_panda_urdf() -> str:
    """pybullet_data's Panda URDF with its collision meshes as visuals (~3.4k instead of ~100k
    triangles): 3x faster to load and to draw; the ray-cast camera draws collision meshes anyway."""
    global _LIGHT_URDF
    if _LIGHT_URDF is not None:
        return _LIGHT_URDF
    import platformdirs
    import pybullet_data

    root = Path(pybullet_data.getDataPath()) / "franka_panda"
    out = Path(platformdirs.user_cache_dir("dyngrasp")) / "panda_light.urdf"
    text = (root / "panda.urdf").read_text()
    text = text.replace("package://meshes/visual/", f"{root}/meshes/collision/")
    text = text.replace("package://meshes/collision/", f"{root}/meshes/collision/")
    if not out.exists() or out.read_text() != text:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        tmp.replace(out)
    _LIGHT_URDF = str(out)
    return _LIGHT_URDF


class Panda:
    """The arm and gripper of one env; talks to the world only through :class:`Sim`."""

    name = "panda"

    def __init__(self, sim: Sim, cfg: RobotConfig, control_dt: float) -> None:
        self.sim = sim
        self.cfg = cfg
        self.control_dt = control_dt
        self.action_size = 7 if cfg.control_mode == "ee_twist" else 8

    def load(self) -> None:
        """Spawn the robot at the origin in its home posture, gripper open."""
        self.sim.load_urdf(self.name, light_panda_urdf(), fixed=True)
        info = [self.sim.joint_info(self.name, j) for j in ARM_JOINTS]
        self.q_low = np.array([i["lower"] for i in info])
        self.q_high = np.array([i["upper"] for i in info])
        self.qd_max = np.array([i["max_velocity"] for i in info]) * self.cfg.joint_speed_fraction
        self.tau_max = np.array([i["max_force"] for i in info])
        home = np.array(self.cfg.home)
        if (home < self.q_low).any() or (home > self.q_high).any():
            raise ValueError(f"robot.home {home.tolist()} is outside the joint limits")
        self.home = home
        self.sim.reset_joints(self.name, ARM_JOINTS, home)
        self.sim.reset_joints(self.name, FINGER_JOINTS, [MAX_OPENING / 2] * 2)
        for link in FINGER_LINKS:
            self.sim.change_dynamics(self.name, link, lateralFriction=self.cfg.finger_friction,
                                     spinningFriction=0.03, frictionAnchor=True,
                                     **_FINGER_CONTACT)
        # the fingers are coupled as on the real hand: they close symmetrically about the hand's centre
        self.sim.create_gear_constraint("panda_fingers", self.name, FINGER_JOINTS[0], FINGER_JOINTS[1])
        self.sim.velocity_control(self.name, ARM_JOINTS, np.zeros(7), self.tau_max)
        self._gripper_closed = False
        self._apply_gripper()
        colors = {-1: (0.92, 0.92, 0.92, 1.0), 8: (0.25, 0.25, 0.28, 1.0), 9: (0.2, 0.2, 0.2, 1.0),
                  10: (0.2, 0.2, 0.2, 1.0)}
        for link in range(-1, 12):
            self.sim.set_color(self.name, link, colors.get(link, (0.92, 0.92, 0.92, 1.0)))

    # ------------------------------------------------------------------ state
    def joint_positions(self) -> np.ndarray:
        return self.sim.joint_states(self.name, ARM_JOINTS)[0]

    def joint_velocities(self) -> np.ndarray:
        return self.sim.joint_states(self.name, ARM_JOINTS)[1]

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose (position m, quaternion xyzw) of the grasp target between the fingertips."""
        return self.sim.link_pose(self.name, EE_LINK)

    def gripper_width(self) -> float:
        """Current opening between the fingers (m)."""
        q, _ = self.sim.joint_states(self.name, FINGER_JOINTS)
        return float(q.sum())

    @property
    def gripper_closed(self) -> bool:
        return self._gripper_closed

    def state(self) -> np.ndarray:
        """``obs["robot"]``: the layout of :class:`dyngrasp.panda.RobotState` (float32)."""
        q, qd = self.sim.joint_states(self.name, ARM_JOINTS)
        p, quat = self.ee_pose()
        return RobotState(q, qd, p, quat, self.gripper_width()).to_array()

    # ------------------------------------------------------------------ control
    def apply_action(self, action: np.ndarray) -> None:
        """Set joint velocity targets and the gripper from a normalised action in [-1, 1]."""
        action = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        if self.cfg.control_mode == "ee_twist":
            twist = np.concatenate([action[:3] * self.cfg.max_linear_speed, action[3:6] * self.cfg.max_angular_speed])
            qd = self.twist_to_joint_velocities(twist)
        else:
            qd = action[:7] * self.qd_max
        qd = self._limit(qd)
        self.sim.velocity_control(self.name, ARM_JOINTS, qd, self.tau_max)
        closed = bool(action[-1] > 0.0)
        if closed != self._gripper_closed:
            self._gripper_closed = closed
            self._apply_gripper()

    def twist_to_joint_velocities(self, twist: np.ndarray) -> np.ndarray:
        """Damped least-squares joint velocities (rad/s) realising a world-frame EE twist."""
        q, _ = self.sim.joint_states(self.name, ARM_JOINTS)
        qf, _ = self.sim.joint_states(self.name, FINGER_JOINTS)
        jl, ja = self.sim.jacobian(self.name, EE_LINK, np.concatenate([q, qf]))
        J = np.vstack([jl[:, :7], ja[:, :7]])
        lam2 = self.cfg.dls_damping**2
        JJt = J @ J.T + lam2 * np.eye(6)
        J_pinv = J.T @ np.linalg.solve(JJt, np.eye(6))
        qd = J_pinv @ twist
        # secondary task: stay near home (keeps the arm well-conditioned), in the null space
        null = np.eye(7) - J_pinv @ J
        qd += null @ (0.5 * (self.home - q))
        return qd

    def _limit(self, qd: np.ndarray) -> np.ndarray:
        q = self.joint_positions()
        margin = 0.05
        dt = self.control_dt
        # do not drive into a position limit within the next control step
        qd = np.minimum(qd, np.maximum(0.0, (self.q_high - margin - q) / dt))
        qd = np.maximum(qd, np.minimum(0.0, (self.q_low + margin - q) / dt))
        scale = np.max(np.abs(qd) / self.qd_max)
        return qd / scale if scale > 1.0 else qd

    def _apply_gripper(self) -> None:
        # force-limited position control: the fingers move at gripper_speed and squeeze with at most
        # gripper_force (measured in these scenes, a velocity-controlled squeeze at the full force
        # pushed more convex objects out of the fingers)
        target = 0.0 if self._gripper_closed else MAX_OPENING / 2
        self.sim.position_control(self.name, FINGER_JOINTS, [target] * 2, [self.cfg.gripper_force] * 2,
                                  max_velocity=self.cfg.gripper_speed)

    # ------------------------------------------------------------------ contacts
    def fingers_touching(self, body: str) -> tuple[bool, bool]:
        """Whether the left and right finger each touch ``body`` with a positive normal force."""
        out = []
        for link in FINGER_LINKS:
            out.append(any(c.force > 0.0 for c in self.sim.contacts(self.name, body, link_a=link)))
        return out[0], out[1]
