"""Controller: the end-effector command that intercepts the selected grasp (simulator-free).

    from dyngrasp.control import CONTROLLERS, Target
    ctrl = CONTROLLERS.make("ruckig", {"jerk_factor": 0.005}, dt=env.control_dt, vmax=cfg.robot.max_linear_speed,
                            wmax=cfg.robot.max_angular_speed, workspace=(lo, hi))
    cmd = ctrl.step(state.ee_position, state.ee_quaternion, Target(position, velocity, rotation))
    action = cmd.to_action(vmax, wmax)                   # the env's 7-D ``ee_twist`` action

Units: metres, seconds, radians; every vector in the world frame (z up). The EE is the Panda's
``panda_grasptarget`` (z = approach, y = closing); a :class:`Target` is that EE's goal: position, velocity (and an
optional rotation and yaw rate) of the selected track's grasp converted to the EE (``policies.servo.grasp_to_ee``).

``RuckigInterceptController`` (``"ruckig"``) plans, every control step and from its own last state, a
jerk-limited, time-optimal trajectory (ruckig's position interface) that ends *on* the moving target with the
target's velocity, and commands that trajectory's velocity over the next step:

* **Intercept in the target's frame.** The plan is made in the frame that moves with the target's velocity
  ``v_t`` (constant over the plan): there the target is still, so ruckig's goal is (0, 0, 0) and the world
  trajectory is the relative one plus ``v_t t``; it ends where the target *will be* at the arrival time, moving
  at ``v_t``. Aiming at the target's current position with target velocity ``v_t`` in the world frame instead
  leaves a steady-state lag: once the velocities match, cruising at ``v_t`` "reaches" the stale goal and nothing
  closes the gap. The velocity limits become ``[-V - v_t, V - v_t]`` in that frame (ruckig takes asymmetric
  ones); acceleration and jerk do not change. ``v_t`` is clipped to ``target_speed_fraction`` of the limit (and
  flagged) so that the hand can still catch up.
* **State.** The controller continues from its own last planned state (position, velocity, acceleration): the
  commanded velocity is what the env executes, and the obs has no EE velocity or acceleration. The position is
  re-synced to the measured EE position when they differ by more than ``resync_distance`` (velocity and
  acceleration are kept, so the command stays jerk-limited); the yaw likewise with ``resync_angle``.
* **Command = the step's mean velocity** (``velocity_sample="mean"``): (p(t + dt) - p(t)) / dt of the planned
  trajectory, so an EE that holds the command over the step (the env's zero-order hold) lands on the plan.
  ``"end"`` commands ruckig's velocity at t + dt instead: under a zero-order hold the EE then leads the plan by
  ``dt/2`` times the velocity change (4 mm after reaching a 0.15 m/s target), an offset below the re-sync
  threshold that stays; use it with ``resync_distance=0``. Both are samples (box-filtered ones for "mean") of
  one jerk-limited curve, so their finite differences respect the limits.
* **Feedback.** A real arm does not realise the command exactly: the env's damped least-squares IK and
  velocity motors realised 0.89 of the commanded EE velocity (mean over the approach and descent of one handover
  episode), so the EE falls behind the plan by a few millimetres, under the re-sync threshold, and stays there
  (5-6 mm lateral error through that descent; 3-4 mm with the feedback). The command therefore adds
  ``feedback_gain`` x (planned - measured position), a proportional correction of at most
  ``feedback_gain * resync_distance`` (25 mm/s at the defaults); beyond the threshold the plan re-syncs instead.
  The correction is not jerk-limited (the plan is); with an EE that follows the command exactly it is zero. The
  command stays clipped to the velocity limit. Only with ``velocity_sample="mean"``: under ``"end"`` the EE leads
  the plan by design (above).
* **Workspace.** Open-source ruckig ignores position limits, so the target is clipped into the workspace box
  (its velocity zeroed on the clipped axes: the derivative of the clip). A target heading for a face is
  followed until the hand could no longer stop before that face (ruckig's braking point one step ahead), or
  until the planned arrival point ``target + v_t T`` lies beyond it; from then on that axis aims at the face
  with zero velocity, so the hand brakes and waits there instead of riding the target out of the box. Every
  clip sets ``Command.status.target_clipped``.
* **Failure.** A ruckig error (an exception or an error result) falls back to a velocity toward the target,
  ``v_t + gain (target - p)``, saturated by the velocity limit and acceleration-limited (not jerk-limited);
  ``Command.status.mode == "fallback"`` with ruckig's message.
* **Rotation.** The EE orientation ``R`` is split as ``R R0^T = Rz(yaw) S`` (``R0``: EE z pointing straight
  down, x along world x; ``S`` a swing about a horizontal axis). With ``yaw=True`` the yaw about world z is a
  second, 1-DoF ruckig plan (unwrapped: its goal is kept continuous across +-pi, and intercepted in the frame
  turning at the target's ``yaw_rate``), so a top-down grasp turns jerk-limited with the object. It has its own
  ruckig instance: ruckig time-synchronises every DoF of one instance to the slowest (0.19.4 does so even for
  a DoF set to ``Synchronization.No``), and a long turn must not slow the intercept. The rest, the swing
  (roll/pitch) error to the target rotation, goes through a rate-limited proportional controller
  (``rotation_gain``, ``rotation_max_velocity``, ``rotation_max_acceleration``); the yaw DoF gets the rest of
  the angular limits, so the sum stays inside them. ``yaw=False``: the whole rotation error goes through that
  P controller. Jerk is limited on the translation and the yaw, not on the swing correction.

Limits (:class:`Limits`, ``controller.limits``) come from the Panda's published Cartesian limits
(:data:`dyngrasp.panda.CARTESIAN_LIMITS`: 1.7 m/s, 13 m/s^2, 6500 m/s^3; 2.5 rad/s, 25 rad/s^2, 12500 rad/s^3),
derated by ``velocity_factor`` and ``acceleration_factor`` (0.5: the published values are the arm's hard limits
at the flange, not a comfortable operating point) and by a much smaller ``jerk_factor`` (0.005 -> 32.5 m/s^3):
with the published jerk the acceleration could go from zero to its 6.5 m/s^2 limit in 1 ms, a velocity step
inside one 50 ms control period, which PyBullet's joint velocity motors (20 Hz commands over 12 physics
sub-steps) cannot follow; at 32.5 m/s^3 the acceleration ramps over 0.2 s, four control steps. The velocities
are also capped by what the env's action allows (``vmax``, ``wmax``: ``robot.max_linear_speed`` /
``max_angular_speed``): V = min(derated, env). The Panda's limits bound the Euclidean norm, ruckig bounds each
axis, so each of x, y, z gets limit / sqrt(3) (a box inside the ball: the norm holds in every direction).

``ProportionalController`` (``"p"``) is today's servo for the ablation: ``v = gain (target - p) + v_t`` and
``w = rotation_gain * rotation error``, each saturated at the same resolved norm limits, with no acceleration
or jerk limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, RuckigError, Synchronization, Trajectory
from scipy.spatial.transform import Rotation

from .panda import CARTESIAN_LIMITS
from .registry import Registry
from .validation import finite_vector, workspace_box

__all__ = ["Controller", "Command", "ControlStatus", "Target", "Limits", "ControllerOptions",
           "RuckigInterceptController", "ProportionalController", "CONTROLLERS", "resolve_limits", "yaw_of",
           "wrap_angle", "REFERENCE_ROTATION"]

#: The EE rotation of yaw 0 (z = approach pointing straight down, x along world x, y along -world y).
REFERENCE_ROTATION = np.diag([1.0, -1.0, -1.0])
_SQRT3 = math.sqrt(3.0)
_TOL = 1e-6  # relative tolerance of Command.to_action
_OK = (Result.Working, Result.Finished)


# ---------------------------------------------------------------------- small helpers
def wrap_angle(a: float) -> float:
    """``a`` (rad) wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def yaw_of(rotation: np.ndarray) -> float:
    """Yaw (rad, [-pi, pi)) of an EE rotation (3x3, world) about world z, relative to
    :data:`REFERENCE_ROTATION`: the twist of ``R R0^T = Rz(yaw) S`` (``S`` a swing about a horizontal axis).
    Undefined (returns ~0) only for an EE pointing straight up."""
    R = np.asarray(rotation, float) @ REFERENCE_ROTATION.T
    # quaternion of R: 4 w z = R10 - R01, 4 w^2 = 1 + trace, so yaw / 2 = atan2(z, w) = atan2(4 w z, 4 w^2)
    return wrap_angle(2.0 * math.atan2(R[1, 0] - R[0, 1], 1.0 + R[0, 0] + R[1, 1] + R[2, 2]))


def _rotvec(R: np.ndarray) -> np.ndarray:
    """The rotation vector (rad) of a rotation matrix (scipy's, which is slow per call, only near pi)."""
    c = min(1.0, max(-1.0, (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) / 2.0))
    theta = math.acos(c)
    vee = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-6:
        return 0.5 * vee
    if theta < math.pi - 1e-3:
        return theta / (2.0 * math.sin(theta)) * vee
    return Rotation.from_matrix(R).as_rotvec()


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rotation(r: Any, what: str) -> np.ndarray:
    """A proper rotation matrix from a 3x3 matrix or an (x, y, z, w) quaternion (as in ``RobotState``)."""
    a = np.asarray(r, dtype=float)
    if a.shape == (4,):
        if not np.isfinite(a).all() or np.linalg.norm(a) < 1e-9:
            raise ValueError(f"{what} quaternion must be finite and non-zero, got {a.tolist()}")
        return _quat_matrix(a)
    if a.shape != (3, 3):
        raise ValueError(f"{what} must be a 3x3 rotation matrix or an (x, y, z, w) quaternion, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{what} must be finite")
    err = float(np.abs(a.T @ a - np.eye(3)).max())
    if err > 1e-4 or np.linalg.det(a) < 0.0:
        raise ValueError(f"{what} is not a proper rotation matrix (orthonormality error {err:.2g})")
    return a.copy()


def _positive(value: Any, what: str) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{what} must be a finite number > 0, got {value!r}")
    return v


def _saturate_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v


def _saturate_box(v: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """``v`` scaled (direction kept) so that every ``|v_i| <= limits_i``."""
    s = float(np.max(np.abs(v) / limits))
    return v / s if s > 1.0 else v


def _rate_limit(desired: np.ndarray, previous: np.ndarray, vmax: float, amax: float, dt: float) -> np.ndarray:
    """``desired`` saturated at norm ``vmax``, reached from ``previous`` changing by at most ``amax * dt``."""
    d = _saturate_norm(desired, vmax) - previous
    return previous + _saturate_norm(d, amax * dt)


# ---------------------------------------------------------------------- data
@dataclass(frozen=True)
class Target:
    """The EE's goal (world): ``position`` (3,) m and ``velocity`` (3,) m/s of the selected grasp at the command
    time (its acceleration is taken as zero), an optional EE ``rotation`` (3x3, z = approach; None: no
    orientation goal, the rotation is brought to rest), ``yaw_rate`` (rad/s about world z, the target's
    turning rate; 0 unless the tracker estimates it) and ``relative_speed`` (m/s: a cap on the EE's speed
    relative to the target, per axis for ruckig and on the norm for p, e.g. a slow final approach; None: only
    the limits)."""

    position: np.ndarray
    velocity: np.ndarray
    rotation: np.ndarray | None = None
    yaw_rate: float = 0.0
    relative_speed: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", finite_vector(self.position, 3, "target position"))
        object.__setattr__(self, "velocity", finite_vector(self.velocity, 3, "target velocity"))
        if self.rotation is not None:
            object.__setattr__(self, "rotation", _rotation(self.rotation, "target rotation"))
        yr = float(self.yaw_rate)
        if not math.isfinite(yr):
            raise ValueError(f"target yaw_rate must be finite, got {self.yaw_rate!r}")
        object.__setattr__(self, "yaw_rate", yr)
        if self.relative_speed is not None:
            rs = float(self.relative_speed)
            if not (math.isfinite(rs) and rs > 0):
                raise ValueError(f"target relative_speed must be a finite speed > 0 m/s, got {self.relative_speed!r}")
            object.__setattr__(self, "relative_speed", rs)


@dataclass(frozen=True)
class ControlStatus:
    """How a command was made. ``mode``: "ruckig" (jerk-limited plan), "fallback" (ruckig failed: saturated
    velocity toward the target; ``message`` says why) or "p" (the proportional controller); ``duration``: s,
    planned time to the intercept (translation; 0 for "p"); ``target_clipped``: the target (or the planned
    arrival point) was outside the workspace; ``target_velocity_clipped``: the target moved faster than the hand
    may (or turned faster than the yaw may); ``resynced``: the tracked state was reset to the measured EE pose."""

    mode: Literal["ruckig", "fallback", "p"] = "ruckig"
    message: str = ""
    duration: float = 0.0
    target_clipped: bool = False
    target_velocity_clipped: bool = False
    resynced: bool = False


@dataclass(frozen=True)
class Command:
    """An EE twist (world): ``linear`` (3,) m/s, ``angular`` (3,) rad/s, and the gripper (``close``: True closes;
    controllers leave it False, the policy sets it with ``dataclasses.replace``)."""

    linear: np.ndarray
    angular: np.ndarray
    close: bool = False
    status: ControlStatus = field(default_factory=ControlStatus)

    def __post_init__(self) -> None:
        object.__setattr__(self, "linear", finite_vector(self.linear, 3, "command linear velocity"))
        object.__setattr__(self, "angular", finite_vector(self.angular, 3, "command angular velocity"))

    def to_action(self, vmax: float, wmax: float) -> np.ndarray:
        """The env's 7-D ``ee_twist`` action (float32): [linear / vmax (3), angular / wmax (3), +1 close / -1
        open]. ``vmax`` (m/s) and ``wmax`` (rad/s) are the env's ``robot.max_linear_speed`` /
        ``max_angular_speed``: the action's per-component bound. A component beyond it by more than a relative
        1e-6 raises ``ValueError`` (the controller's limits should have prevented it; nothing is scaled)."""
        vmax, wmax = _positive(vmax, "vmax"), _positive(wmax, "wmax")
        a = np.concatenate([self.linear / vmax, self.angular / wmax])
        worst = float(np.max(np.abs(a)))
        if worst > 1.0 + _TOL:
            raise ValueError(f"command exceeds the action's limits (vmax {vmax} m/s, wmax {wmax} rad/s): "
                             f"linear {self.linear.tolist()}, angular {self.angular.tolist()} "
                             f"({worst:.6g} x the limit)")
        return np.concatenate([np.clip(a, -1.0, 1.0), [1.0 if self.close else -1.0]]).astype(np.float32)


@runtime_checkable
class Controller(Protocol):
    """Every control step: the EE's measured pose and the target -> a :class:`Command`."""

    dt: float

    def reset(self, velocity: np.ndarray | None = None, acceleration: np.ndarray | None = None,
              yaw_rate: float = 0.0) -> None:
        """Forget the tracked state; the next step starts from the measured EE pose with this velocity (m/s),
        acceleration (m/s^2) and yaw rate (rad/s) (default zero)."""
        ...

    def step(self, ee_position: np.ndarray, ee_rotation: np.ndarray, target: Target) -> Command:
        """The command for the next ``dt`` s: ``ee_position`` (3,) m and ``ee_rotation`` (3x3 or an (x, y, z,
        w) quaternion) of the EE now, world frame."""
        ...

    def resolved(self) -> dict[str, Any]:
        """What the controller resolved (its limits), for :func:`dyngrasp.registry.resolved_config`."""
        ...


# ---------------------------------------------------------------------- options and limits
def _f(default: float, lo: float, hi: float, help: str) -> Any:
    return field(default=default, metadata={"range": (lo, hi), "help": help})


@dataclass(frozen=True)
class ControllerOptions:
    """Options of the ``"ruckig"`` and ``"p"`` controllers (see the module docstring)."""

    velocity_factor: float = _f(0.5, 0.01, 1.0, "fraction of the Panda's Cartesian velocity limits (1.7 m/s, "
                                "2.5 rad/s), further capped by the env's vmax / wmax")
    acceleration_factor: float = _f(0.5, 0.001, 1.0, "fraction of the Panda's acceleration limits (13 m/s^2, "
                                    "25 rad/s^2)")
    jerk_factor: float = _f(0.005, 1e-5, 1.0, "fraction of the Panda's jerk limits (6500 m/s^3, 12500 rad/s^3); "
                            "small so that PyBullet's velocity control can follow (ruckig only)")
    yaw: bool = field(default=True, metadata={"help": "plan the yaw about world z as a jerk-limited ruckig DoF "
                                              "(ruckig only)"})
    target_speed_fraction: float = _f(0.8, 0.1, 0.95, "target velocities are clipped to this fraction of the "
                                      "velocity limit (per axis for ruckig, norm for p), so the hand can catch up")
    resync_distance: float = _f(0.005, 0.0, 1.0, "m: re-sync the tracked position to the measured EE when they "
                                "differ by more (0: every step) (ruckig only)")
    resync_angle: float = _f(0.05, 0.0, math.pi, "rad: the same for the yaw (ruckig only)")
    feedback_gain: float = _f(5.0, 0.0, 20.0, "1/s: the command adds this times the planned minus the measured EE "
                              "position while they differ by at most resync_distance (0: off; ruckig with "
                              "velocity_sample mean only)")
    velocity_sample: Literal["mean", "end"] = field(default="mean", metadata={
        "help": "command the plan's mean velocity over the next step (mean) or its velocity at the step's end "
                "(end) (ruckig only)"})
    gain: float = _f(5.0, 0.0, 100.0, "1/s: position gain of p, and of ruckig's fallback")
    rotation_gain: float = _f(4.0, 0.0, 100.0, "1/s: proportional gain on the rotation error (ruckig: the "
                              "roll/pitch part, or all of it with yaw off; p: all of it)")
    rotation_max_velocity: float = _f(0.5, 0.01, 10.0, "rad/s: speed limit of ruckig's rotation P controller "
                                      "(the yaw DoF gets the rest of the angular velocity limit)")
    rotation_max_acceleration: float = _f(4.0, 0.01, 100.0, "rad/s^2: its acceleration limit (the yaw DoF gets "
                                          "the rest of the angular acceleration limit)")


@dataclass(frozen=True)
class Limits:
    """Resolved limits. ``velocity``, ``acceleration``, ``jerk``: norm bounds of the translation (m/s, m/s^2,
    m/s^3); ``axis_*``: ruckig's per-axis limits (norm / sqrt(3)); ``angular_*``: norm bounds of the rotation
    (rad/s, ...); ``yaw_*``: the yaw DoF's; ``rotation_*``: the rotation P controller's."""

    velocity: float
    acceleration: float
    jerk: float
    axis_velocity: float
    axis_acceleration: float
    axis_jerk: float
    angular_velocity: float
    angular_acceleration: float
    angular_jerk: float
    yaw_velocity: float
    yaw_acceleration: float
    yaw_jerk: float
    rotation_velocity: float
    rotation_acceleration: float


def resolve_limits(options: ControllerOptions, vmax: float, wmax: float) -> Limits:
    """:data:`~dyngrasp.panda.CARTESIAN_LIMITS` derated by the options' factors, velocities capped by the env's
    ``vmax`` (m/s) and ``wmax`` (rad/s); the yaw DoF gets what the rotation P controller leaves (with
    ``options.yaw``). Raises ``ValueError`` when nothing is left."""
    vmax, wmax = _positive(vmax, "vmax"), _positive(wmax, "wmax")
    lv = CARTESIAN_LIMITS.derated(options.velocity_factor)
    la = CARTESIAN_LIMITS.derated(options.acceleration_factor)
    lj = CARTESIAN_LIMITS.derated(options.jerk_factor)
    V, A, J = min(lv.velocity, vmax), la.acceleration, lj.jerk
    W, AW, JW = min(lv.angular_velocity, wmax), la.angular_acceleration, lj.angular_jerk
    rv, ra = min(options.rotation_max_velocity, W), min(options.rotation_max_acceleration, AW)
    yv, ya = W - rv, AW - ra
    if options.yaw and (yv <= 0.01 * W or ya <= 0.01 * AW):
        raise ValueError(f"rotation_max_velocity {options.rotation_max_velocity} rad/s / rotation_max_acceleration "
                         f"{options.rotation_max_acceleration} rad/s^2 leave nothing of the angular limits "
                         f"({W:.4g} rad/s, {AW:.4g} rad/s^2) for the yaw DoF")
    if not options.yaw:
        yv = ya = 0.0
    return Limits(V, A, J, V / _SQRT3, A / _SQRT3, J / _SQRT3, W, AW, JW, yv, ya, JW if options.yaw else 0.0,
                  rv, ra)


def _clip_to_box(position: np.ndarray, velocity: np.ndarray, lo: np.ndarray, hi: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, bool]:
    """The target clipped into [lo, hi] and its velocity zeroed on the clipped axes (the clip's derivative)."""
    p = np.clip(position, lo, hi)
    out = p != position
    return p, np.where(out, 0.0, velocity), bool(out.any())


# ---------------------------------------------------------------------- controllers
class _Plan:
    """One ruckig instance of ``n`` DoFs, planned in the frame moving with the goal's velocity."""

    def __init__(self, n: int, vel: np.ndarray, acc: np.ndarray, jerk: np.ndarray) -> None:
        self.n, self.vel, self.acc, self.jerk = n, vel, acc, jerk
        self.otg, self.inp, self.traj = Ruckig(n), InputParameter(n), Trajectory(n)
        self.inp.synchronization = Synchronization.Time
        self.brake = InputParameter(n)  # each DoF brought to rest as fast as it can
        self.brake.control_interface = ControlInterface.Velocity
        self.brake.synchronization = Synchronization.No

    def _calculate(self, inp: InputParameter) -> None:
        try:
            result = self.otg.calculate(inp, self.traj)
        except RuckigError as e:
            raise RuntimeError(" ".join(str(e).split())[:300] or "ruckig error") from None
        if result not in _OK:
            raise RuntimeError(f"ruckig returned {result.name}")

    def stop_point(self, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Where each DoF comes to rest from state (p, v, a) braking at the limits."""
        inp = self.brake
        inp.current_position, inp.current_velocity, inp.current_acceleration = p.tolist(), v.tolist(), a.tolist()
        inp.target_velocity = [0.0] * self.n
        inp.target_acceleration = [0.0] * self.n
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = self.vel.tolist(), self.acc.tolist(), self.jerk.tolist()
        self._calculate(inp)
        return np.asarray(self.traj.at_time(self.traj.duration)[0], float)

    def plan(self, p: np.ndarray, v: np.ndarray, a: np.ndarray, goal: np.ndarray, goal_vel: np.ndarray,
             dt: float, velocity_mode: bool = False, relative_speed: float | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
        """From state (p, v, a) to ``goal`` moving at ``goal_vel`` (velocity_mode: to velocity ``goal_vel``,
        position free): (p, v, a) after ``dt``, the mean and the end velocity over the step, and the duration.
        ``relative_speed`` caps each DoF's speed relative to the goal. Raises ``RuntimeError`` with ruckig's
        message when it fails."""
        inp = self.inp
        inp.control_interface = ControlInterface.Velocity if velocity_mode else ControlInterface.Position
        inp.current_position = (p - goal).tolist()
        inp.current_velocity = (v - goal_vel).tolist()
        inp.current_acceleration = a.tolist()
        inp.target_position = [0.0] * self.n
        inp.target_velocity = [0.0] * self.n
        inp.target_acceleration = [0.0] * self.n
        hi, lo = self.vel - goal_vel, -self.vel - goal_vel
        if relative_speed is not None:
            hi, lo = np.minimum(hi, relative_speed), np.maximum(lo, -relative_speed)
        inp.max_velocity = hi.tolist()
        inp.min_velocity = lo.tolist()
        inp.max_acceleration = self.acc.tolist()
        inp.max_jerk = self.jerk.tolist()
        self._calculate(inp)
        rp, rv, ra = (np.asarray(x, float) for x in self.traj.at_time(dt))
        p1 = goal + goal_vel * dt + rp
        v1 = goal_vel + rv
        return p1, v1, ra, (p1 - p) / dt, v1, float(self.traj.duration)


class RuckigInterceptController:
    """Jerk-limited intercept of a moving target with ruckig (see the module docstring).

    ``dt``: control period (s); ``vmax``, ``wmax``: the env's action limits (m/s, rad/s); ``workspace``: the box
    (lo, hi) (m, world) the target is clipped into."""

    def __init__(self, options: ControllerOptions | None = None, *, dt: float, vmax: float, wmax: float,
                 workspace: Any) -> None:
        self.options = options = options if options is not None else ControllerOptions()
        self.dt = _positive(dt, "dt")
        self.vmax, self.wmax = _positive(vmax, "vmax"), _positive(wmax, "wmax")
        self.lo, self.hi = workspace_box(workspace)
        self.limits = lim = resolve_limits(options, vmax, wmax)
        ones = np.ones(3)
        self._lin = _Plan(3, lim.axis_velocity * ones, lim.axis_acceleration * ones, lim.axis_jerk * ones)
        self._yaw_plan = _Plan(1, np.array([lim.yaw_velocity]), np.array([lim.yaw_acceleration]),
                               np.array([lim.yaw_jerk])) if options.yaw else None
        self.reset()

    def reset(self, velocity: np.ndarray | None = None, acceleration: np.ndarray | None = None,
              yaw_rate: float = 0.0) -> None:
        """Forget the tracked state; the next :meth:`step` starts from the measured EE pose with ``velocity``
        (3,) m/s, ``acceleration`` (3,) m/s^2 and ``yaw_rate`` rad/s (default zero)."""
        self._p: np.ndarray | None = None
        self._v = np.zeros(3) if velocity is None else finite_vector(velocity, 3, "initial velocity")
        self._a = np.zeros(3) if acceleration is None else finite_vector(acceleration, 3, "initial acceleration")
        self._yaw, self._yaw_rate, self._yaw_acc = 0.0, float(yaw_rate), 0.0  # rad, rad/s, rad/s^2
        if not math.isfinite(self._yaw_rate):
            raise ValueError(f"initial yaw_rate must be finite, got {yaw_rate!r}")
        self._yaw_goal: float | None = None
        self._w_rot = np.zeros(3)  # last output of the rotation P controller (world, rad/s)

    def resolved(self) -> dict[str, Any]:
        """The resolved limits (see :class:`Limits`)."""
        return {"limits": self.limits, "source": "dyngrasp.panda.CARTESIAN_LIMITS"}

    # -- translation
    def _translation(self, target: Target) -> tuple[np.ndarray, ControlStatus]:
        o, lim, dt = self.options, self.limits, self.dt
        goal, gv, clipped = _clip_to_box(target.position, target.velocity, self.lo, self.hi)
        cap = o.target_speed_fraction * lim.axis_velocity
        gv_c = _saturate_box(gv, np.full(3, cap))
        vclipped = bool(np.any(gv_c != gv))
        gv = gv_c
        p, v, a = self._p, self._v, self._a
        try:
            if np.any(gv != 0.0):
                # the target heads for a face: once the hand, one step from now, could no longer stop before it,
                # that axis aims at the face with zero velocity (the hand brakes and waits there)
                face = np.where(gv > 0.0, self.hi, self.lo)
                beyond = (np.sign(gv) * (self._lin.stop_point(p, v, a) + v * dt - face) >= 0.0) & (gv != 0.0)
                if beyond.any():
                    clipped = True
                    goal, gv = np.where(beyond, face, goal), np.where(beyond, 0.0, gv)
            for _ in range(4):  # each pass freezes at least one more axis at the box face
                p1, v1, a1, mean, end, T = self._lin.plan(p, v, a, goal, gv, dt,
                                                          relative_speed=target.relative_speed)
                arrival = goal + gv * T
                out = ((arrival < self.lo) | (arrival > self.hi)) & (gv != 0.0)
                if not out.any():
                    break
                clipped = True
                goal = np.where(out, np.clip(arrival, self.lo, self.hi), goal)
                gv = np.where(out, 0.0, gv)
            self._p, self._v, self._a = p1, v1, a1
            cmd = mean if o.velocity_sample == "mean" else end
            # at the numerical edge of the limits; never beyond them
            cmd = np.clip(cmd, -lim.axis_velocity, lim.axis_velocity)
            return cmd, ControlStatus("ruckig", "", T, clipped, vclipped)
        except RuntimeError as e:
            want = _saturate_box(gv + o.gain * (goal - p), np.full(3, lim.axis_velocity))
            cmd = v + _saturate_box(want - v, np.full(3, lim.axis_acceleration * dt))
            self._p, self._v, self._a = p + cmd * dt, cmd, (cmd - v) / dt
            return cmd, ControlStatus("fallback", f"ruckig failed ({e}); saturated velocity toward the target",
                                      float("nan"), clipped, vclipped)

    # -- yaw
    def _yaw_step(self, target: Target) -> tuple[float, bool, str]:
        """The yaw rate command (rad/s), whether the target's yaw rate was clipped, and a fallback message."""
        o, lim, dt = self.options, self.limits, self.dt
        y, yr, ya = self._yaw, self._yaw_rate, self._yaw_acc
        vclipped = False
        if target.rotation is None:
            self._yaw_goal = None
            goal, rate, velocity_mode = y, 0.0, True
        else:
            ref = self._yaw_goal if self._yaw_goal is not None else y
            goal = ref + wrap_angle(yaw_of(target.rotation) - ref)  # continuous across +-pi
            self._yaw_goal = goal
            cap = o.target_speed_fraction * lim.yaw_velocity
            rate = float(np.clip(target.yaw_rate, -cap, cap))
            vclipped = rate != target.yaw_rate
            velocity_mode = False
        assert self._yaw_plan is not None
        try:
            p1, v1, a1, mean, end, _ = self._yaw_plan.plan(np.array([y]), np.array([yr]), np.array([ya]),
                                                            np.array([goal]), np.array([rate]), dt, velocity_mode)
            self._yaw, self._yaw_rate, self._yaw_acc = float(p1[0]), float(v1[0]), float(a1[0])
            cmd = float(mean[0] if o.velocity_sample == "mean" else end[0])
            return float(np.clip(cmd, -lim.yaw_velocity, lim.yaw_velocity)), vclipped, ""
        except RuntimeError as e:
            want = rate if velocity_mode else rate + o.gain * (goal - y)
            want = float(np.clip(want, -lim.yaw_velocity, lim.yaw_velocity))
            cmd = yr + float(np.clip(want - yr, -lim.yaw_acceleration * dt, lim.yaw_acceleration * dt))
            self._yaw, self._yaw_rate, self._yaw_acc = y + cmd * dt, cmd, (cmd - yr) / dt
            return cmd, vclipped, f"yaw: ruckig failed ({e}); saturated yaw rate toward the target"

    def step(self, ee_position: np.ndarray, ee_rotation: np.ndarray, target: Target) -> Command:
        """The command for the next ``dt`` s from the EE's measured ``ee_position`` (3,) m and ``ee_rotation``
        (3x3 or an (x, y, z, w) quaternion), world frame, toward ``target``."""
        p_m = finite_vector(ee_position, 3, "ee_position")
        R_m = _rotation(ee_rotation, "ee_rotation")
        if not isinstance(target, Target):
            raise TypeError(f"target must be a Target, got {type(target).__name__}")
        o, lim = self.options, self.limits
        yaw_m = yaw_of(R_m)
        lag = np.zeros(3)
        resynced = False
        if self._p is None:
            self._p, self._yaw = p_m, yaw_m
        else:
            if np.linalg.norm(p_m - self._p) > o.resync_distance:
                self._p, resynced = p_m, True
            else:
                lag = self._p - p_m
            dy = wrap_angle(yaw_m - self._yaw)
            if self._yaw_plan is not None and abs(dy) > o.resync_angle:
                self._yaw += dy  # the measured yaw, on the tracked yaw's branch
                resynced = True
        linear, st = self._translation(target)
        if o.feedback_gain > 0.0 and o.velocity_sample == "mean" and lag.any():
            linear = np.clip(linear + o.feedback_gain * lag, -lim.axis_velocity, lim.axis_velocity)

        # rotation: yaw DoF (ruckig) + the swing / whole error through the rate-limited P controller
        messages = [st.message] if st.message else []
        if self._yaw_plan is not None:
            yaw_rate, yclip, msg = self._yaw_step(target)
            if msg:
                messages.append(msg)
            if target.rotation is None:
                err = np.zeros(3)
            else:
                S = _rz(-yaw_m) @ R_m @ REFERENCE_ROTATION.T
                S_t = _rz(-yaw_of(target.rotation)) @ target.rotation @ REFERENCE_ROTATION.T
                err = _rz(yaw_m) @ _rotvec(S_t @ S.T)
        else:
            yaw_rate, yclip = 0.0, False
            err = (np.zeros(3) if target.rotation is None
                   else _rotvec(target.rotation @ R_m.T))
        self._w_rot = _rate_limit(o.rotation_gain * err, self._w_rot, lim.rotation_velocity,
                                  lim.rotation_acceleration, self.dt)
        angular = self._w_rot + np.array([0.0, 0.0, yaw_rate])
        mode = "fallback" if messages else "ruckig"
        status = ControlStatus(mode, "; ".join(messages), st.duration, st.target_clipped,
                               st.target_velocity_clipped or yclip, resynced)
        return Command(linear, angular, False, status)


class ProportionalController:
    """Today's servo (the ablation): ``v = gain (target - p) + v_t`` and ``w = rotation_gain * rotation error``,
    each saturated at the resolved norm limits (:class:`Limits` ``velocity`` / ``angular_velocity``); no
    acceleration or jerk limit. The target is clipped into the workspace and its velocity to
    ``target_speed_fraction`` of the velocity limit (flagged)."""

    def __init__(self, options: ControllerOptions | None = None, *, dt: float, vmax: float, wmax: float,
                 workspace: Any) -> None:
        self.options = options if options is not None else ControllerOptions()
        self.dt = _positive(dt, "dt")
        self.lo, self.hi = workspace_box(workspace)
        self.limits = resolve_limits(self.options, vmax, wmax)

    def reset(self, velocity: np.ndarray | None = None, acceleration: np.ndarray | None = None,
              yaw_rate: float = 0.0) -> None:
        """Stateless: nothing to forget."""

    def resolved(self) -> dict[str, Any]:
        """The resolved limits (see :class:`Limits`)."""
        return {"limits": self.limits, "source": "dyngrasp.panda.CARTESIAN_LIMITS"}

    def step(self, ee_position: np.ndarray, ee_rotation: np.ndarray, target: Target) -> Command:
        """``v`` and ``w`` as in the class docstring, from the EE's measured pose (world)."""
        p = finite_vector(ee_position, 3, "ee_position")
        R = _rotation(ee_rotation, "ee_rotation")
        if not isinstance(target, Target):
            raise TypeError(f"target must be a Target, got {type(target).__name__}")
        o, lim = self.options, self.limits
        goal, gv, clipped = _clip_to_box(target.position, target.velocity, self.lo, self.hi)
        gv_c = _saturate_norm(gv, o.target_speed_fraction * lim.velocity)
        rel = o.gain * (goal - p)
        if target.relative_speed is not None:
            rel = _saturate_norm(rel, target.relative_speed)
        v = _saturate_norm(rel + gv_c, lim.velocity)
        err = np.zeros(3) if target.rotation is None else _rotvec(target.rotation @ R.T)
        w = _saturate_norm(o.rotation_gain * err, lim.angular_velocity)
        return Command(v, w, False, ControlStatus("p", "", 0.0, clipped, bool(np.any(gv_c != gv))))


# ---------------------------------------------------------------------- registry
#: Controllers by name; ``CONTROLLERS.make(name, options, dt=..., vmax=..., wmax=..., workspace=(lo, hi))``.
CONTROLLERS: Registry[Controller] = Registry("controller")
CONTROLLERS.register("ruckig", ControllerOptions, RuckigInterceptController,
                     doc="jerk-limited intercept of the target's predicted position and velocity (ruckig)")
CONTROLLERS.register("p", ControllerOptions, ProportionalController,
                     doc="proportional servo with velocity feed-forward, saturated (the ablation)")
