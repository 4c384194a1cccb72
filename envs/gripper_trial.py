"""Physical trial of one parallel-jaw grasp with a free-floating Franka Panda hand.

:func:`run_trial` executes a world-frame grasp (graspnetAPI convention, :mod:`dyngrasp.grasps`:
x = approach, y = closing, z = height; fingertips at ``t + depth * x``) on objects lying on the
envs' table (top plane at world z = 0, friction 0.6, as ``envs/tasks/base.py`` builds it):

1. *Scene*: the objects (catalogue objects by name, :func:`dyngrasp.objects.get_object`) at the given
   world poses, spawned by :meth:`Sim.create_object` with their catalogue mass and friction, plus the
   table. One object is the target (the one the grasp is assigned to). The objects settle alone for
   ``settle_time`` (0.5 s: a few recorded clutter poses are not quite at rest, up to ~1 cm of drift); the
   grasp moves with the target (it is defined relative to it).
2. *Hand*: the Panda hand and fingers of ``envs/robot.py``'s light URDF (the arm cut off), its
   fingers set up as on the robot (gear-coupled, finger friction and stiff pads of the config,
   force-limited position control at ``gripper_force`` N and ``gripper_speed`` m/s). It floats
   freely: a fixed world constraint (``constraint_force`` N) drives its base along the trajectory.
   Hand frame: z = approach, y = closing, x = -height; the fingertips are ``TIP_OFFSET`` m along z
   from its origin, so the hand is placed with its fingertip centre on ``c = t + depth * x``.
3. *Approach*: the fingers are set open at the grasp width (at most 0.08 m, the Panda's opening) and
   the hand starts ``approach_distance`` (0.10 m) back along the approach axis, then moves in a
   straight line to the grasp pose at ``approach_speed``. The trial does not stop on contact: what the
   hand touches on the way is simulated and recorded (``touched``, and the peak normal force on the
   target, the other objects and the table in ``approach_force``). With ``approach_distance = 0`` the
   open hand appears at the grasp pose and there is no approach: the static test the labels make.
4. *Close* the fingers (force limit), until they stop moving (at most ``close_time``).
5. *Lift* 0.10 m straight up, *shake* ``shake_cycles`` sinusoidal cycles of +-45 degrees about the
   approach axis through the fingertip centre (``shake_period`` s each), then *hold* 1 s.
6. *Success*: all of these hold.
   - No approach contact (palm or fingers, with anything: target, other object, table) above
     ``approach_force_limit`` (20 N), and no overlap of the open hand, where it appeared, with any body
     deeper than ``spawn_penetration_limit`` (2 mm; PyBullet's collision shapes). Otherwise the reason
     is ``collision``.
   - The target touches both fingers (positive normal force on each finger link, the envs' "held"
     rule).
   - The target has risen at least ``min_rise`` (0.05 m) above where it started.

   ``lifted`` is the physical outcome without the collision rule.

Why the collision rule: a constraint of ``constraint_force`` (500 N) carries the free-floating hand,
so without the rule it pushes objects aside and presses into the table. In the first runs of
``benchmarks/physics_agreement.py``, grasps that the evaluator marks as colliding "succeeded" that
way, after approach contacts of 30-530 N. A real Panda stops instead: 20 N is its default Cartesian
collision-reflex threshold (franka_ros ``franka_control_node.yaml``,
``lower/upper_force_thresholds_nominal``). GraspNet also counts a colliding grasp as a failure.
Light brushes of a finger along the target, at 1-8 N, stay allowed. ``approach_shift_limit``
(off by default) additionally fails a grasp whose target the approach pushed further than the limit.

Contacts: the fingers are set up as on the envs' robot: lateral friction ``finger_friction`` (1.2),
``spinning_friction`` 0.03, ``frictionAnchor``, and the stiff pads of ``envs/robot.py``. PyBullet
multiplies the two bodies' friction coefficients, so against a catalogue object (friction 0.8) the
effective coefficient is 0.96: a sliding-box test put the slip threshold at the product, with the
anchor or without it. ``contact_friction`` sets the effective coefficient directly: the finger friction becomes
``contact_friction / object friction``. The friction anchors stay on by default because, without
them, PyBullet lets grasps creep. With anchors off, 10 of 40 grasps that the evaluator scores
mu <= 0.8 failed (2 with anchors), dropped during the lift or shake, although Coulomb friction
(40 N squeeze, 0.96) holds their 30-400 g with a ~20x margin. The anchors did not favour the grasps
that the evaluator scores -1 (16 of 20 held with anchors, 13 of 20 without).

Physics: 480 Hz with 30 solver iterations (see :class:`TrialConfig`; the envs' 240 Hz / 10 iterations
do not converge the squeeze of the coupled fingers). Each trial resets the world (:meth:`Sim.reset`),
so results are deterministic and do not depend on earlier trials. All pybullet calls go through
:class:`envs.sim.Sim` (no additions were needed).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from dyngrasp.geometry import pose_to_matrix
from dyngrasp.objects import CatalogueObject, get_object

from .config import load_config
from .robot import _FINGER_CONTACT, MAX_OPENING, light_panda_urdf
from .sim import Sim

__all__ = ["TrialConfig", "TrialResult", "GripperTrial", "run_trial", "hand_pose", "hand_urdf", "TIP_OFFSET",
           "REASONS"]

#: Fingertip centre along the hand's z axis (m): finger joint origin 0.0584 + finger mesh length 0.0538.
TIP_OFFSET = 0.0584 + 0.0538
FINGER_JOINTS = [0, 1]  # in the hand-only URDF: panda_finger_joint1, panda_finger_joint2
FINGER_LINKS = [0, 1]
HAND = "hand"
#: Outcome names: success; collision (an approach contact above the force limit) or pushed (the target
#: moved more than the shift limit in the approach); else the first phase after which the target was not held.
REASONS = ("success", "collision", "pushed", "missed", "other_object", "dropped_lift", "dropped_shake",
           "dropped_hold", "not_lifted")

_HAND_URDF: str | None = None


def hand_urdf() -> str:
    """The Panda hand and fingers of :func:`envs.robot.light_panda_urdf` without the arm, as a URDF
    in the dyngrasp cache: base link ``panda_hand`` (inertial origin moved to the link frame so the base
    pose is the hand frame), joints 0/1 the fingers, joint 2 the fixed ``panda_grasptarget``."""
    global _HAND_URDF
    if _HAND_URDF is not None:
        return _HAND_URDF
    light = Path(light_panda_urdf())
    text = light.read_text()
    start = text.index('<link name="panda_hand">')
    end = text.rindex("</robot>")
    body = text[start:end]
    # the hand's inertial origin to its link frame: PyBullet reports and constrains a base by its inertial frame
    body = re.sub(r'(<link name="panda_hand">\s*<inertial>\s*<origin rpy="0 0 0" xyz=)"0 0 0.04"', r'\1"0 0 0"',
                  body, count=1)
    out_text = f'<?xml version="1.0" ?>\n<robot name="panda_hand">\n  {body}</robot>\n'
    out = light.with_name("panda_hand_light.urdf")
    if not out.exists() or out.read_text() != out_text:
        tmp = out.with_suffix(f".{id(out_text)}.tmp")
        tmp.write_text(out_text)
        tmp.replace(out)
    _HAND_URDF = str(out)
    return _HAND_URDF


@dataclass
class TrialConfig:
    """Parameters of a trial. ``None`` fields come from ``configs/clutter.yaml`` (robot section).

    The solver is converged (480 Hz, 30 iterations) rather than the envs' 240 Hz / 10 iterations: with
    those, a 40 N squeeze of the coupled fingers on a 3.8 cm box (free-floating hand) reached only ~6 N
    of contact force and the finger pair slid 1.6 cm off-centre; at 480 Hz / 30 iterations the force is
    40 N and the fingers stay centred within 0.3 mm (as at 480 Hz / 50 or 240 Hz / 100, at half their cost)."""

    physics_hz: float = 480.0
    solver_iterations: int = 30
    gripper_force: float | None = None  # N per finger
    gripper_speed: float | None = None  # m/s per finger
    finger_friction: float | None = None
    table_friction: float = 0.6  # as envs/tasks/base.py
    constraint_force: float = 500.0  # N, the fixed constraint that carries the hand
    approach_distance: float = 0.10  # m
    approach_speed: float = 0.10  # m/s
    close_time: float = 1.0  # s, at most
    lift_height: float = 0.10  # m
    lift_speed: float = 0.10  # m/s
    shake_angle_deg: float = 45.0
    shake_period: float = 1.0  # s per cycle
    shake_cycles: int = 2
    hold_time: float = 1.0  # s
    min_rise: float = 0.05  # m, the target must rise this much
    settle_time: float = 0.5  # s of physics for the objects alone before the hand appears
    friction_anchor: bool = True  # the finger links' frictionAnchor (envs/robot.py sets it)
    spinning_friction: float = 0.03  # the finger links' spinningFriction (envs/robot.py)
    contact_friction: float | None = None  # effective finger-target friction (None: finger_friction x object's)
    approach_force_limit: float | None = 20.0  # N: any approach contact above it fails ("collision"); None: off
    approach_shift_limit: float | None = None  # m: the target pushed further than this in the approach fails; None: off
    #: m: the open hand, where it appears (the grasp pose when ``approach_distance`` is 0), overlapping any
    #: body's collision shape deeper than this fails the grasp as ``collision``; None: off
    spawn_penetration_limit: float | None = 0.002

    def resolved(self) -> TrialConfig:
        if not self.approach_distance >= 0.0 or not self.approach_speed > 0.0:
            raise ValueError(f"approach_distance must be >= 0 and approach_speed > 0 (m, m/s), got "
                             f"{self.approach_distance}, {self.approach_speed}")
        if self.spawn_penetration_limit is not None and not self.spawn_penetration_limit >= 0.0:
            raise ValueError(f"spawn_penetration_limit must be >= 0 (m) or None, got {self.spawn_penetration_limit}")
        cfg = load_config("clutter")
        defaults = {"gripper_force": cfg.robot.gripper_force, "gripper_speed": cfg.robot.gripper_speed,
                    "finger_friction": cfg.robot.finger_friction}
        d = asdict(self)
        for k, v in defaults.items():
            if d[k] is None:
                d[k] = v
        return TrialConfig(**d)


@dataclass
class TrialResult:
    """``success`` and ``reason`` (:data:`REASONS`); ``rise`` (m) of the target at the end; ``width``
    (m) the finger opening after closing; ``approach_contact``: the hand touched something (object or
    table) before the fingers closed; ``start_contact``: already at the pre-grasp pose;
    ``held_after`` per phase (close, lift, shake, hold); ``opening`` (m) the opening used;
    ``touched``: what the hand touched during the approach (``target``, ``other``, ``table``);
    ``approach_force``: the peak total normal force (N) of the hand on each of those in the approach;
    ``approach_lag`` (m): how far the hand base was from the grasp pose at the end of the approach
    (blocked by an obstacle); ``lifted``: the target was held and risen at the end, whatever the
    collision rule says; ``contact_depth`` (m, per finger, None if no contact): the force-weighted
    position of the finger-target contacts along the approach axis relative to the fingertip
    centre after closing (negative = toward the palm);
    ``target_shift`` (m): how far the target moved during the approach; ``settle_shift`` (m): how far
    it moved while the scene settled (the grasp moves with it); ``close_shift`` (m) and ``close_turn``
    (degrees): how far the target moved and turned while the fingers closed; ``spawn_penetration`` (m):
    the deepest overlap of the open hand's collision shapes, where it appeared, with the target, the other
    objects and the table (PyBullet's closest points, before any step)."""

    success: bool
    reason: str
    rise: float
    width: float
    approach_contact: bool
    start_contact: bool
    opening: float
    held_after: dict[str, bool] = field(default_factory=dict)
    touched: list[str] = field(default_factory=list)
    target_shift: float = 0.0
    settle_shift: float = 0.0
    close_shift: float = 0.0
    close_turn: float = 0.0
    lifted: bool = False
    approach_force: dict[str, float] = field(default_factory=dict)
    approach_lag: float = 0.0
    contact_depth: list[float | None] = field(default_factory=list)
    spawn_penetration: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def hand_pose(t: np.ndarray, R: np.ndarray, depth: float) -> np.ndarray:
    """4x4 world pose of the hand frame for a grasp (t, R, depth): fingertip centre on ``t + depth x``,
    hand z = approach x, hand y = closing y, hand x = -height z."""
    R = np.asarray(R, dtype=float)
    x = R[:, 0]
    T = np.eye(4)
    T[:3, :3] = np.stack([-R[:, 2], R[:, 1], x], axis=1)
    T[:3, 3] = np.asarray(t, dtype=float) + (depth - TIP_OFFSET) * x
    return T


def _quat(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_quat()


class GripperTrial:
    """Runs trials in one :class:`Sim` (reset before each). ``close()`` frees the physics server."""

    def __init__(self, cfg: TrialConfig | None = None) -> None:
        self.cfg = (cfg or TrialConfig()).resolved()
        self.sim = Sim(physics_hz=self.cfg.physics_hz, solver_iterations=self.cfg.solver_iterations)
        self.dt = 1.0 / self.cfg.physics_hz
        self._last_R: np.ndarray | None = None
        self._last_q: np.ndarray | None = None

    def close(self) -> None:
        self.sim.close()

    def __enter__(self) -> GripperTrial:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ building
    def _build_objects(self, objects: Sequence[tuple[CatalogueObject | str, np.ndarray]]) -> list[str]:
        sim, cfg = self.sim, self.cfg
        sim.reset()
        names = []
        with sim.no_rendering():
            sim.create_box("table", [0.9, 1.4, 0.02], [0.45, 0.0, -0.02], friction=cfg.table_friction)
            for i, (obj, T) in enumerate(objects):
                o = get_object(obj) if isinstance(obj, str) else obj
                T = np.asarray(T, dtype=float)
                name = f"object_{i}"
                sim.create_object(name, o, T[:3, 3], _quat(T[:3, :3]))
                names.append(name)
        for _ in range(int(round(cfg.settle_time / self.dt))):
            sim.step()
        return names

    def finger_friction_for(self, obj: CatalogueObject) -> float:
        """The fingers' lateral friction: PyBullet multiplies the two bodies' coefficients, so with
        ``contact_friction`` set the fingers get ``contact_friction / obj.friction``."""
        cfg = self.cfg
        if cfg.contact_friction is None:
            return float(cfg.finger_friction)
        return float(cfg.contact_friction) / float(obj.friction)

    def _build_hand(self, T_hand: np.ndarray, opening: float, finger_friction: float) -> None:
        sim, cfg = self.sim, self.cfg
        with sim.no_rendering():
            sim.load_urdf(HAND, hand_urdf(), T_hand[:3, 3], _quat(T_hand[:3, :3]))
        sim.reset_joints(HAND, FINGER_JOINTS, [opening / 2.0] * 2)
        for link in FINGER_LINKS:
            sim.change_dynamics(HAND, link, lateralFriction=finger_friction, spinningFriction=cfg.spinning_friction,
                                frictionAnchor=cfg.friction_anchor, **_FINGER_CONTACT)
        sim.create_gear_constraint("fingers", HAND, FINGER_JOINTS[0], FINGER_JOINTS[1])
        sim.create_fixed_constraint("hand", HAND, T_hand[:3, 3], _quat(T_hand[:3, :3]),
                                    max_force=cfg.constraint_force)
        self._fingers(opening / 2.0)

    def _fingers(self, target: float) -> None:
        cfg = self.cfg
        self.sim.position_control(HAND, FINGER_JOINTS, [target] * 2, [cfg.gripper_force] * 2,
                                  max_velocity=cfg.gripper_speed)

    def _drive(self, T: np.ndarray) -> None:
        R = T[:3, :3]
        if self._last_R is None or not np.array_equal(R, self._last_R):  # most phases keep the orientation
            self._last_R, self._last_q = R.copy(), _quat(R)
        self.sim.move_constraint("hand", T[:3, 3], self._last_q, self.cfg.constraint_force)
        self.sim.step()

    def _held(self, target: str) -> bool:
        c = self.sim.contact_summary(HAND)
        return all(c.get((link, target), 0.0) > 0.0 for link in FINGER_LINKS)

    def _held_other(self, target: str) -> bool:
        c = self.sim.contact_summary(HAND)
        others = {b for (_, b) in c if b.startswith("object_") and b != target}
        return any(all(c.get((link, b), 0.0) > 0.0 for link in FINGER_LINKS) for b in others)

    def _touch_forces(self, target: str) -> dict[str, float]:
        """Total normal force (N) of the hand (palm and fingers) on the target, the other objects and the table."""
        out = {"target": 0.0, "other": 0.0, "table": 0.0}
        for (_, b), f in self.sim.contact_summary(HAND).items():
            out["target" if b == target else "table" if b == "table" else "other"] += f
        return out

    def _touched(self, target: str) -> set[str]:
        return {k for k, f in self._touch_forces(target).items() if f > 0.0}

    # ------------------------------------------------------------------ the trial
    def run(self, objects: Sequence[tuple[CatalogueObject | str, np.ndarray]], target: int, t: np.ndarray,
            R: np.ndarray, width: float, depth: float) -> TrialResult:
        """Execute the world-frame grasp (t, R, width, depth) on ``objects`` ([(object or catalogue name,
        T_world_obj 4x4)]), ``target`` = the index of the grasped object. See the module docstring."""
        cfg, sim = self.cfg, self.sim
        opening = float(np.clip(width, 0.0, MAX_OPENING))
        names = self._build_objects(objects)
        tgt = names[target]
        # the grasp stays fixed to the target through the settling
        T_obj = np.asarray(objects[target][1], dtype=float)
        T_now = pose_to_matrix(*sim.get_pose(tgt))
        T_delta = T_now @ np.linalg.inv(T_obj)
        settle_shift = float(np.linalg.norm(T_now[:3, 3] - T_obj[:3, 3]))
        T_grasp = T_delta @ hand_pose(t, R, depth)
        a = T_grasp[:3, 2]
        T0 = T_grasp.copy()
        T0[:3, 3] -= cfg.approach_distance * a
        tobj = objects[target][0]
        self._build_hand(T0, opening, self.finger_friction_for(get_object(tobj) if isinstance(tobj, str) else tobj))
        spawn_pen = dict.fromkeys(("target", "other", "table"), 0.0)
        for b, d in sim.penetration(HAND).items():
            k = "target" if b == tgt else "table" if b == "table" else "other"
            spawn_pen[k] = max(spawn_pen[k], d)
        p0 = sim.get_pose(tgt)[0]
        z0 = p0[2]
        touched = self._touched(tgt)
        start_contact = bool(touched)
        force = dict.fromkeys(("target", "other", "table"), 0.0)
        # approach
        n = int(round(cfg.approach_distance / cfg.approach_speed / self.dt))  # 0: the hand starts at the grasp
        for k in range(1, n + 1):
            T = T0.copy()
            T[:3, 3] += (k / n) * cfg.approach_distance * a
            self._drive(T)
            f = self._touch_forces(tgt)
            touched |= {b for b, v in f.items() if v > 0.0}
            force = {b: max(force[b], f[b]) for b in force}
        target_shift = float(np.linalg.norm(sim.get_pose(tgt)[0] - p0))
        p_hand = sim.get_pose(HAND)[0]
        lag = float(np.linalg.norm(p_hand - T_grasp[:3, 3]))
        # close until the fingers stop (or close_time)
        T_before = pose_to_matrix(*sim.get_pose(tgt))
        self._fingers(0.0)
        still = 0
        for _ in range(int(round(cfg.close_time / self.dt))):
            self._drive(T_grasp)
            _, qd = sim.joint_states(HAND, FINGER_JOINTS)
            still = still + 1 if np.abs(qd).max() < 1e-3 else 0
            if still >= int(0.05 / self.dt):
                break
        q, _ = sim.joint_states(HAND, FINGER_JOINTS)
        closed_width = float(q.sum())
        T_after = pose_to_matrix(*sim.get_pose(tgt))
        close_shift = float(np.linalg.norm(T_after[:3, 3] - T_before[:3, 3]))
        close_turn = float(np.rad2deg(Rotation.from_matrix(T_after[:3, :3] @ T_before[:3, :3].T).magnitude()))
        held = {"close": self._held(tgt)}
        tips = T_grasp[:3, 3] + TIP_OFFSET * a  # commanded fingertip centre
        contact_depth = []
        for link in FINGER_LINKS:
            cs = [cp for cp in sim.contacts(HAND, tgt, link_a=link) if cp.force > 0.0]
            fw = sum(cp.force for cp in cs)
            contact_depth.append(float(sum(cp.force * (cp.position - tips) @ a for cp in cs) / fw) if fw > 0 else None)
        # lift
        n = max(1, int(round(cfg.lift_height / cfg.lift_speed / self.dt)))
        T_lift = T_grasp.copy()
        for k in range(1, n + 1):
            T_lift = T_grasp.copy()
            T_lift[2, 3] += (k / n) * cfg.lift_height
            self._drive(T_lift)
        held["lift"] = self._held(tgt)
        # shake about the approach axis through the fingertip centre
        c = T_lift[:3, 3] + TIP_OFFSET * T_lift[:3, 2]
        amp = np.deg2rad(cfg.shake_angle_deg)
        n = int(round(cfg.shake_cycles * cfg.shake_period / self.dt))
        for k in range(1, n + 1):
            th = amp * np.sin(2.0 * np.pi * k * self.dt / cfg.shake_period)
            Rs = Rotation.from_rotvec(th * T_lift[:3, 2]).as_matrix()
            T = np.eye(4)
            T[:3, :3] = Rs @ T_lift[:3, :3]
            T[:3, 3] = c + Rs @ (T_lift[:3, 3] - c)
            self._drive(T)
        held["shake"] = self._held(tgt)
        # hold
        for _ in range(int(round(cfg.hold_time / self.dt))):
            self._drive(T_lift)
        held["hold"] = self._held(tgt)
        rise = float(sim.get_pose(tgt)[0][2] - z0)
        lifted = bool(held["hold"] and rise >= cfg.min_rise)
        lim = cfg.approach_force_limit
        blocked = lim is not None and max(force.values()) > lim
        plim = cfg.spawn_penetration_limit
        blocked |= plim is not None and max(spawn_pen.values()) > plim
        pushed = cfg.approach_shift_limit is not None and target_shift > cfg.approach_shift_limit
        if blocked:
            reason = "collision"
        elif pushed:
            reason = "pushed"
        elif lifted:
            reason = "success"
        elif not held["close"]:
            reason = "other_object" if self._held_other(tgt) else "missed"
        elif not held["lift"]:
            reason = "dropped_lift"
        elif not held["shake"]:
            reason = "dropped_shake"
        elif not held["hold"]:
            reason = "dropped_hold"
        else:
            reason = "not_lifted"
        return TrialResult(reason == "success", reason, rise, closed_width, bool(touched), start_contact, opening,
                           held, sorted(touched), target_shift, settle_shift, close_shift, close_turn, lifted,
                           force, lag, contact_depth, spawn_pen)


def run_trial(objects: Sequence[tuple[CatalogueObject | str, np.ndarray]] | CatalogueObject | str, t, R,
              width: float, depth: float, target: int = 0, pose: np.ndarray | None = None,
              cfg: TrialConfig | None = None) -> TrialResult:
    """One trial in a fresh :class:`Sim`. ``objects`` is a list of (object or name, T_world_obj), or a
    single object (or name) placed at ``pose`` (4x4 world; default: resting on the table at the origin
    of the workspace, (0.5, 0) m, with its body frame axis-aligned)."""
    if isinstance(objects, (str, CatalogueObject)):
        o = get_object(objects) if isinstance(objects, str) else objects
        if pose is None:
            lo = o.mesh().bounds[0]
            pose = pose_to_matrix(np.array([0.5, 0.0, -lo[2] + 1e-4]), np.array([0.0, 0.0, 0.0, 1.0]))
        objects = [(o, pose)]
    with GripperTrial(cfg) as trial:
        return trial.run(objects, target, t, R, width, depth)
