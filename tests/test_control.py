"""Controller stage: the ruckig intercept controller's limits, intercept, yaw unwrapping, workspace and speed
clipping, fallback; the P controller; the registry; Command.to_action. The EE follows each command exactly
(position += v dt, rotation turned by w dt), at the envs' 20 Hz."""

import math

import numpy as np
import pytest
from ruckig import Result, RuckigError

from dyngrasp.control import (
    CONTROLLERS,
    REFERENCE_ROTATION,
    Command,
    Controller,
    ControllerOptions,
    ProportionalController,
    RuckigInterceptController,
    Target,
    resolve_limits,
    wrap_angle,
    yaw_of,
)
from dyngrasp.panda import CARTESIAN_LIMITS
from dyngrasp.registry import OptionError, resolved_config

DT, VMAX, WMAX = 0.05, 0.6, 2.0
WS = (np.array([0.2, -0.5, 0.05]), np.array([0.9, 0.5, 0.7]))
R0 = REFERENCE_ROTATION


def rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def expm(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``w`` (Rodrigues)."""
    th = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(th) / th * K + (1.0 - math.cos(th)) / th ** 2 * K @ K


def tilt(rx: float, ry: float) -> np.ndarray:
    return expm(np.array([rx, ry, 0.0]))


def make(name: str = "ruckig", **opts) -> Controller:
    return CONTROLLERS.make(name, opts, dt=DT, vmax=VMAX, wmax=WMAX, workspace=WS)


def run(ctrl, p, R, target_at, steps):
    """Closed loop with an EE that follows the command exactly: (positions, rotations, commands) per step;
    ``target_at(k)`` is the Target at step k."""
    P, Rs, C = [], [], []
    for k in range(steps):
        cmd = ctrl.step(p, R, target_at(k))
        cmd.to_action(VMAX, WMAX)  # never over the action's limits
        p = p + cmd.linear * DT
        R = expm(cmd.angular * DT) @ R
        P.append(p)
        Rs.append(R)
        C.append(cmd)
    return np.array(P), np.array(Rs), C


# ---------------------------------------------------------------------- limits
def test_limits_come_from_the_panda_derated_and_the_env():
    lim = resolve_limits(ControllerOptions(), VMAX, WMAX)
    d = CARTESIAN_LIMITS.derated(0.5)
    assert lim.velocity == VMAX < d.velocity  # the env's 0.6 m/s is below the derated 0.85
    assert lim.acceleration == pytest.approx(d.acceleration) and lim.jerk == pytest.approx(0.005 * 6500.0)
    assert lim.angular_velocity == pytest.approx(d.angular_velocity) and d.angular_velocity < WMAX  # 1.25
    assert lim.axis_velocity == pytest.approx(lim.velocity / math.sqrt(3.0))
    assert lim.yaw_velocity + lim.rotation_velocity == pytest.approx(lim.angular_velocity)
    assert lim.yaw_acceleration + lim.rotation_acceleration == pytest.approx(lim.angular_acceleration)
    fast = resolve_limits(ControllerOptions(velocity_factor=1.0), 5.0, 5.0)
    assert fast.velocity == CARTESIAN_LIMITS.velocity and fast.angular_velocity == CARTESIAN_LIMITS.angular_velocity
    with pytest.raises(ValueError, match="leave nothing of the angular limits"):
        resolve_limits(ControllerOptions(rotation_max_velocity=2.0), VMAX, WMAX)
    assert resolve_limits(ControllerOptions(rotation_max_velocity=2.0, yaw=False), VMAX, WMAX).yaw_velocity == 0.0
    rec = resolved_config("ruckig", ControllerOptions(), make())
    assert rec["resolved"]["limits"]["velocity"] == VMAX


@pytest.mark.parametrize("sample", ["mean", "end"])
def test_never_exceeds_velocity_acceleration_and_jerk_limits(sample):
    for seed in range(3):
        rng = np.random.default_rng(seed)
        ctrl = make(velocity_sample=sample)
        L = ctrl.limits
        v0 = rng.uniform(-0.8, 0.8, 3) * L.axis_velocity
        ctrl.reset(v0, rng.uniform(-0.8, 0.8, 3) * L.axis_acceleration, yaw_rate=0.3)
        p = rng.uniform(*WS)
        R = rz(rng.uniform(-math.pi, math.pi)) @ tilt(*rng.normal(0.0, 0.3, 2)) @ R0
        centre, amp = rng.uniform(*WS), rng.uniform(0.0, 0.2, 3)
        om, ph = rng.uniform(0.5, 3.0, 3), rng.uniform(0.0, 6.0, 3)
        jump = rng.uniform(*WS)

        def target(k, centre=centre, amp=amp, om=om, ph=ph, jump=jump):
            t = k * DT
            c = centre if k < 80 else jump  # the selection switches to another grasp
            yaw = 3.0 + 2.0 * math.sin(0.7 * t)
            return Target(c + amp * np.sin(om * t + ph), amp * om * np.cos(om * t + ph),
                          rz(yaw) @ tilt(0.2, -0.1) @ R0, yaw_rate=1.4 * math.cos(0.7 * t))

        _, _, C = run(ctrl, p, R, target, 160)
        assert all(c.status.mode == "ruckig" for c in C)
        V = np.array([v0] + [c.linear for c in C])
        W = np.array([c.angular for c in C])
        tol = 1.0 + 1e-6
        assert np.abs(V).max() <= L.axis_velocity * tol
        assert np.linalg.norm(V, axis=1).max() <= L.velocity * tol
        assert np.abs(np.diff(V, axis=0)).max() / DT <= L.axis_acceleration * tol
        assert np.linalg.norm(np.diff(V, axis=0), axis=1).max() / DT <= L.acceleration * tol
        assert np.abs(np.diff(V[1:], 2, axis=0)).max() / DT ** 2 <= L.axis_jerk * tol
        assert np.linalg.norm(np.diff(V[1:], 2, axis=0), axis=1).max() / DT ** 2 <= L.jerk * tol
        assert np.linalg.norm(W, axis=1).max() <= L.angular_velocity * tol
        assert np.linalg.norm(np.diff(W, axis=0), axis=1).max() / DT <= L.angular_acceleration * tol


def test_yaw_dof_is_jerk_limited():
    ctrl = make()
    L = ctrl.limits
    _, _, C = run(ctrl, np.array([0.5, 0.0, 0.3]), rz(0.4) @ R0,
                  lambda k: Target([0.5, 0.0, 0.3], np.zeros(3), rz(2.5 * math.sin(0.5 * k * DT) - 2.0) @ R0), 200)
    wz = np.array([c.angular[2] for c in C])
    assert np.abs([c.angular[:2] for c in C]).max() < 1e-9  # top-down: no swing correction
    assert np.abs(wz).max() <= L.yaw_velocity * (1 + 1e-6)
    assert np.abs(np.diff(wz)).max() / DT <= L.yaw_acceleration * (1 + 1e-6)
    assert np.abs(np.diff(wz, 2)).max() / DT ** 2 <= L.yaw_jerk * (1 + 1e-6)


# ---------------------------------------------------------------------- intercept
@pytest.mark.parametrize("opts", [{}, {"velocity_sample": "end", "resync_distance": 0.0}])
def test_converges_on_a_constant_velocity_target_without_lag(opts):
    """The default (the step's mean velocity) lands on the plan; ``end`` leads it by ~dt/2 * dv, which
    re-syncing every step removes."""
    vt = np.array([0.1, -0.05, 0.02])
    start = np.array([0.3, 0.2, 0.2])
    ctrl = make(**opts)

    def target(k):
        return Target(start + vt * k * DT, vt, rz(0.3 + 0.2 * k * DT) @ R0, yaw_rate=0.2)

    P, Rs, C = run(ctrl, np.array([0.5, -0.1, 0.45]), rz(-0.5) @ tilt(0.2, 0.1) @ R0, target, 100)
    settled = slice(60, 100)  # after 3 s (the intercept takes ~1.2 s)
    truth = start + vt * (np.arange(100)[:, None] + 1) * DT  # the target when the step ends
    assert np.linalg.norm(P[settled] - truth[settled], axis=1).max() < 0.002
    assert np.linalg.norm(np.array([c.linear for c in C])[settled] - vt, axis=1).max() < 0.005
    yaw_err = [abs(wrap_angle(yaw_of(R) - (0.3 + 0.2 * (k + 1) * DT))) for k, R in enumerate(Rs)]
    assert max(yaw_err[60:]) < 0.005
    swing = [np.linalg.norm(R[:, 2] - np.array([0.0, 0.0, -1.0])) for R in Rs[60:]]
    assert max(swing) < 0.01
    assert C[0].status.duration > 0.5 and C[-1].status.duration < 0.05


def test_stationary_target_arrives_and_stops():
    goal = np.array([0.6, 0.1, 0.15])
    p0 = np.array([0.3, -0.2, 0.5])
    P, _, C = run(make(), p0, R0, lambda k: Target(goal, np.zeros(3), R0), 80)
    u = (goal - p0) / np.linalg.norm(goal - p0)
    assert ((P - goal) @ u).max() < 0.003  # no overshoot past the goal along the approach
    assert (np.abs(P - goal) <= np.abs(p0 - goal) + 1e-9).all()  # nor on any axis
    assert np.linalg.norm(P[-1] - goal) < 1e-4 and np.linalg.norm(C[-1].linear) < 1e-4


def test_yaw_unwraps_across_pi():
    """A target yaw going 3.1 -> -3.1 rad is a 0.083 rad turn through pi, not a 6.2 rad spin back."""
    ctrl = make()
    n = 20
    yaws = np.concatenate([np.linspace(3.1, 3.1 + (2 * math.pi - 6.2), n), np.full(40, 2 * math.pi - 3.1)])
    yaws = (yaws + math.pi) % (2 * math.pi) - math.pi  # as the tracker reports them: wrapped
    assert yaws[0] == pytest.approx(3.1) and yaws[-1] == pytest.approx(-3.1)
    p = np.array([0.5, 0.0, 0.3])
    _, Rs, C = run(ctrl, p, rz(3.1) @ R0, lambda k: Target(p, np.zeros(3), rz(yaws[k]) @ R0), len(yaws))
    wz = np.array([c.angular[2] for c in C])
    assert wz.min() > -1e-9  # only ever turns the short way (positive)
    assert wz.sum() * DT == pytest.approx(2 * math.pi - 6.2, abs=1e-3)
    assert yaw_of(Rs[-1]) == pytest.approx(-3.1, abs=1e-3)


def test_yaw_tracks_a_spinning_target_through_pi_repeatedly():
    ctrl = make()
    rate = 0.5
    p = np.array([0.5, 0.0, 0.3])
    _, Rs, C = run(ctrl, p, rz(2.0) @ R0,
                   lambda k: Target(p, np.zeros(3), rz(wrap_angle(2.5 + rate * k * DT)) @ R0, yaw_rate=rate), 300)
    wz = np.array([c.angular[2] for c in C])
    assert wz.min() > 0.0 and wz.sum() * DT > 2 * math.pi  # more than a full turn, always forward
    err = [abs(wrap_angle(yaw_of(R) - (2.5 + rate * (k + 1) * DT))) for k, R in enumerate(Rs)]
    assert max(err[100:]) < 1e-3 and abs(wz[-1] - rate) < 1e-3
    # no orientation goal any more: the turn is brought to rest, jerk-limited
    _, _, C2 = run(ctrl, p, Rs[-1], lambda k: Target(p, np.zeros(3)), 40)
    wz = np.concatenate([wz, [c.angular[2] for c in C2]])
    L = ctrl.limits
    assert abs(wz[-1]) < 1e-9 and np.abs(np.diff(wz)).max() / DT <= L.yaw_acceleration * (1 + 1e-6)
    assert np.abs(np.diff(wz, 2)).max() / DT ** 2 <= L.yaw_jerk * (1 + 1e-6)


def test_without_the_yaw_dof_the_p_controller_turns_the_whole_rotation():
    ctrl = make(yaw=False)
    M = rz(1.0) @ tilt(0.3, 0.0) @ R0
    p = np.array([0.5, 0.0, 0.3])
    _, Rs, C = run(ctrl, p, R0, lambda k: Target(p, np.zeros(3), M), 120)
    assert np.abs(Rs[-1] - M).max() < 1e-3
    assert max(np.linalg.norm(c.angular) for c in C) <= ctrl.limits.rotation_velocity * (1 + 1e-9)


# ---------------------------------------------------------------------- clipping, resync, fallback
def test_a_target_outside_the_workspace_is_clipped():
    lo, hi = WS
    P, _, C = run(make(), np.array([0.5, 0.0, 0.3]), R0, lambda k: Target([1.4, 0.2, -0.3], np.zeros(3)), 80)
    assert all(c.status.target_clipped for c in C)
    assert np.allclose(P[-1], [hi[0], 0.2, lo[2]], atol=1e-4)
    # a target leaving the box through +x: the hand stops at the face
    vt = np.array([0.15, 0.0, 0.0])
    P, _, C = run(make(), np.array([0.5, 0.0, 0.3]), R0, lambda k: Target([0.6 + 0.15 * k * DT, 0.0, 0.3], vt), 120)
    assert P[:, 0].max() <= hi[0] + 1e-3 and P[-1, 0] == pytest.approx(hi[0], abs=1e-4)
    assert not C[0].status.target_clipped and C[-1].status.target_clipped
    assert np.linalg.norm(C[-1].linear) < 1e-4


def test_a_target_faster_than_the_limit_is_clipped_and_flagged():
    for name in ("ruckig", "p"):
        ctrl = make(name)
        L = ctrl.limits
        cmd = ctrl.step([0.5, 0.0, 0.3], R0, Target([0.5, 0.0, 0.3], [2.0, 0.0, 0.0]))
        assert cmd.status.target_velocity_clipped
        assert np.linalg.norm(cmd.linear) <= L.velocity * (1 + 1e-9)
        assert not ctrl.step([0.5, 0.0, 0.3], R0, Target([0.5, 0.0, 0.3], [0.05, 0.0, 0.0])) \
            .status.target_velocity_clipped
    ctrl = make()
    cmd = ctrl.step([0.5, 0.0, 0.3], R0, Target([0.5, 0.0, 0.3], np.zeros(3), R0, yaw_rate=10.0))
    assert cmd.status.target_velocity_clipped and abs(cmd.angular[2]) <= ctrl.limits.yaw_velocity


def test_the_tracked_state_resyncs_to_the_measured_ee():
    ctrl = make()
    tgt = Target([0.6, 0.0, 0.3], np.zeros(3), R0)
    p = np.array([0.5, 0.0, 0.3])
    cmd = ctrl.step(p, R0, tgt)
    p = p + cmd.linear * DT
    assert not ctrl.step(p, R0, tgt).status.resynced  # followed exactly
    cmd = ctrl.step(p + [0.0, 0.02, 0.0], R0, tgt)  # the EE was pushed 2 cm
    assert cmd.status.resynced and cmd.linear[1] < 0.0  # replanned from where the EE is
    assert ctrl.step(p, rz(0.2) @ R0, tgt).status.resynced  # and a yaw that slipped 0.2 rad


def _sluggish_chase(feedback_gain: float) -> np.ndarray:
    """Chase a constant-velocity target with an EE that realises 90 % of each command: the tracking errors (m)."""
    ctrl = make(feedback_gain=feedback_gain)
    vt, start = np.array([0.0, -0.1, 0.0]), np.array([0.55, 0.2, 0.3])
    p, err = np.array([0.5, 0.1, 0.35]), []
    for k in range(120):
        goal = start + vt * k * DT
        err.append(np.linalg.norm(p - goal))
        p = p + 0.9 * ctrl.step(p, R0, Target(goal, vt, R0)).linear * DT
    return np.array(err)


def test_feedback_holds_an_arm_that_undershoots_the_command_close_to_the_target():
    """An arm that realises less than the command falls behind the plan by less than the re-sync threshold; the
    feedback term holds it at the proportional loop's small steady lag instead."""
    without, with_fb = _sluggish_chase(0.0)[80:], _sluggish_chase(5.0)[80:]
    assert without.mean() > 0.003  # a few mm behind, re-synced only at 5 mm
    assert with_fb.max() < without.mean()
    # a proportional loop: the steady lag is v (1 - r) / (r k) = 0.1 * 0.1 / (0.9 * 5) = 2.2 mm, and it stays there
    assert with_fb.max() == pytest.approx(0.1 * 0.1 / (0.9 * 5.0), rel=0.1)
    assert with_fb.max() - with_fb.min() < 1e-4
    assert ControllerOptions().feedback_gain == 5.0


class _FailingRuckig:
    def __init__(self, how):
        self.how = how

    def calculate(self, inp, traj):
        if self.how == "raise":
            raise RuckigError("[ruckig] forced failure")
        return Result.ErrorInvalidInput


@pytest.mark.parametrize("how", ["raise", "result"])
def test_ruckig_failure_falls_back_to_a_saturated_velocity(how):
    ctrl = make()
    ctrl._lin.otg = _FailingRuckig(how)
    L = ctrl.limits
    p, goal = np.array([0.3, 0.0, 0.3]), np.array([0.8, 0.2, 0.3])
    P, _, C = run(ctrl, p, R0, lambda k: Target(goal, np.zeros(3)), 60)
    assert all(c.status.mode == "fallback" for c in C)
    assert "ruckig failed" in C[0].status.message and ("forced failure" in C[0].status.message or
                                                       "ErrorInvalidInput" in C[0].status.message)
    assert C[0].linear @ (goal - p) > 0.0  # toward the target
    V = np.array([np.zeros(3)] + [c.linear for c in C])
    assert np.abs(V).max() <= L.axis_velocity * (1 + 1e-9)
    assert np.abs(np.diff(V, axis=0)).max() / DT <= L.axis_acceleration * (1 + 1e-9)
    assert np.linalg.norm(P[-1] - goal) < 0.01


# ---------------------------------------------------------------------- P controller and registry
def test_p_controller_is_todays_servo():
    ctrl = make("p")
    assert isinstance(ctrl, ProportionalController) and isinstance(ctrl, Controller)
    cmd = ctrl.step([0.5, 0.0, 0.3], R0, Target([0.52, 0.0, 0.3], [0.05, 0.0, 0.0]))
    assert np.allclose(cmd.linear, [5.0 * 0.02 + 0.05, 0.0, 0.0]) and cmd.status.mode == "p"
    far = ctrl.step([0.3, 0.0, 0.3], R0, Target([0.9, 0.4, 0.3], np.zeros(3)))
    assert np.linalg.norm(far.linear) == pytest.approx(ctrl.limits.velocity)
    turn = ctrl.step([0.5, 0.0, 0.3], R0, Target([0.5, 0.0, 0.3], np.zeros(3), rz(0.1) @ R0))
    assert np.allclose(turn.angular, [0.0, 0.0, 4.0 * 0.1])


def test_registry_names_and_errors():
    assert set(CONTROLLERS.names()) == {"ruckig", "p"}
    assert isinstance(make(), RuckigInterceptController) and isinstance(make(), Controller)
    with pytest.raises(OptionError, match="unknown controller 'pid'; valid controllers: ruckig, p"):
        make("pid")
    with pytest.raises(OptionError, match=r"jerk_factor of controller 'ruckig' must be in \[1e-05, 1.0\], got 2.0"):
        make(jerk_factor=2.0)
    with pytest.raises(OptionError, match="unknown option 'jerk' for controller 'ruckig'"):
        make(jerk=0.1)
    with pytest.raises(OptionError, match="velocity_sample of controller 'p' must be one of 'mean', 'end'"):
        make("p", velocity_sample="start")
    with pytest.raises(OptionError, match="yaw of controller 'ruckig' must be bool"):
        make(yaw="yes")
    with pytest.raises(TypeError, match="workspace"):
        CONTROLLERS.make("ruckig", {}, dt=DT, vmax=VMAX, wmax=WMAX)


# ---------------------------------------------------------------------- Command and bad input
def test_command_to_action_normalises_and_rejects_over_limit():
    a = Command([0.3, -0.6, 0.0], [0.0, 1.0, -2.0], close=True).to_action(VMAX, WMAX)
    assert a.dtype == np.float32 and a.shape == (7,)
    assert np.allclose(a, [0.5, -1.0, 0.0, 0.0, 0.5, -1.0, 1.0])
    assert Command(np.zeros(3), np.zeros(3)).to_action(VMAX, WMAX)[6] == -1.0
    assert Command([VMAX * (1 + 1e-9), 0, 0], np.zeros(3)).to_action(VMAX, WMAX)[0] == 1.0  # numeric noise
    with pytest.raises(ValueError, match="exceeds the action's limits"):
        Command([0.61, 0.0, 0.0], np.zeros(3)).to_action(VMAX, WMAX)
    with pytest.raises(ValueError, match="exceeds the action's limits"):
        Command(np.zeros(3), [0.0, 0.0, -2.1]).to_action(VMAX, WMAX)
    with pytest.raises(ValueError, match="vmax must be a finite number > 0"):
        Command(np.zeros(3), np.zeros(3)).to_action(0.0, WMAX)
    with pytest.raises(ValueError, match="command linear velocity must have shape"):
        Command(np.zeros(2), np.zeros(3))


def test_bad_input_gives_clear_errors():
    ctrl = make()
    tgt = Target([0.5, 0.0, 0.3], np.zeros(3))
    with pytest.raises(ValueError, match="ee_position must be finite"):
        ctrl.step([np.nan, 0.0, 0.3], R0, tgt)
    with pytest.raises(ValueError, match=r"ee_position must have shape \(3,\)"):
        ctrl.step([0.5, 0.0], R0, tgt)
    with pytest.raises(ValueError, match="ee_rotation is not a proper rotation"):
        ctrl.step([0.5, 0.0, 0.3], 2 * np.eye(3), tgt)
    with pytest.raises(ValueError, match="ee_rotation must be a 3x3"):
        ctrl.step([0.5, 0.0, 0.3], np.eye(2), tgt)
    with pytest.raises(TypeError, match="target must be a Target"):
        ctrl.step([0.5, 0.0, 0.3], R0, ([0.5, 0.0, 0.3], np.zeros(3)))
    with pytest.raises(ValueError, match="target velocity must be finite"):
        Target([0.5, 0.0, 0.3], [0.0, np.inf, 0.0])
    with pytest.raises(ValueError, match="target rotation is not a proper rotation"):
        Target([0.5, 0.0, 0.3], np.zeros(3), -np.eye(3))
    with pytest.raises(ValueError, match="yaw_rate must be finite"):
        Target([0.5, 0.0, 0.3], np.zeros(3), yaw_rate=float("nan"))
    for dt in (0.0, -0.05, float("nan")):
        with pytest.raises(ValueError, match="dt must be a finite number > 0"):
            CONTROLLERS.make("ruckig", {}, dt=dt, vmax=VMAX, wmax=WMAX, workspace=WS)
    with pytest.raises(ValueError, match="vmax must be a finite number > 0"):
        CONTROLLERS.make("p", {}, dt=DT, vmax=-1.0, wmax=WMAX, workspace=WS)
    with pytest.raises(ValueError, match="workspace lo .* must be <= hi"):
        CONTROLLERS.make("ruckig", {}, dt=DT, vmax=VMAX, wmax=WMAX, workspace=(WS[1], WS[0]))
    with pytest.raises(ValueError, match="initial velocity must have shape"):
        ctrl.reset(velocity=[0.0, 0.0])
    # an (x, y, z, w) quaternion as in RobotState works as the EE rotation
    q = np.array([1.0, 0.0, 0.0, 0.0])  # pi about x: REFERENCE_ROTATION
    a = make().step([0.5, 0.0, 0.3], q, Target([0.6, 0.0, 0.3], np.zeros(3), R0))
    b = make().step([0.5, 0.0, 0.3], R0, Target([0.6, 0.0, 0.3], np.zeros(3), R0))
    assert np.allclose(a.linear, b.linear) and np.allclose(a.angular, b.angular)


# ---------------------------------------------------------------------- relative speed cap
@pytest.mark.parametrize("value", [0.0, -0.05, float("nan"), float("inf"), -float("inf")])
def test_a_bad_relative_speed_raises(value):
    with pytest.raises(ValueError, match="relative_speed must be a finite speed > 0 m/s"):
        Target([0.5, 0.0, 0.3], np.zeros(3), relative_speed=value)


def test_relative_speed_is_stored_as_a_float():
    assert Target([0.5, 0.0, 0.3], np.zeros(3), relative_speed=np.float32(0.05)).relative_speed == \
        pytest.approx(0.05)
    assert type(Target([0.5, 0.0, 0.3], np.zeros(3), relative_speed=1).relative_speed) is float
    assert Target([0.5, 0.0, 0.3], np.zeros(3)).relative_speed is None


# a target 0.3 m ahead of the EE (0.24 m along x, 0.18 m along y) moving at 0.1 m/s along x; the box is large
# enough for the 10 s the slow approach takes
CHASE_WS = (np.array([-0.5, -0.5, 0.05]), np.array([2.0, 0.5, 0.7]))
CHASE_V = np.array([0.1, 0.0, 0.0])
CHASE_P0 = np.array([0.0, -0.09, 0.3])
CHASE_T0 = CHASE_P0 + np.array([0.24, 0.18, 0.0])
REL = 0.05


def _chase(name: str, relative_speed: float | None, steps: int = 240, start_moving: bool = True):
    ctrl = CONTROLLERS.make(name, {}, dt=DT, vmax=VMAX, wmax=WMAX, workspace=CHASE_WS)
    if start_moving:
        ctrl.reset(velocity=CHASE_V)  # the EE already moves with the target: a slow final approach

    def target(k):
        return Target(CHASE_T0 + CHASE_V * k * DT, CHASE_V, R0, relative_speed=relative_speed)

    P, _, C = run(ctrl, CHASE_P0, R0, target, steps)
    rel = np.array([c.linear for c in C]) - CHASE_V
    truth = CHASE_T0 + CHASE_V * (np.arange(steps)[:, None] + 1) * DT  # the target when each step ends
    err = np.linalg.norm(P - truth, axis=1)
    return rel, err, C


def test_ruckig_caps_the_speed_relative_to_the_target_per_axis():
    rel, err, C = _chase("ruckig", REL)
    assert all(c.status.mode == "ruckig" for c in C)
    assert np.abs(rel).max() <= REL + 1e-6  # per axis, every step
    assert np.linalg.norm(rel, axis=1).max() > REL * 1.05  # per axis, not on the norm: x and y together exceed it
    assert np.abs(rel[:, 0]).max() == pytest.approx(REL, abs=1e-4)  # x (the longer leg) cruises at the cap
    assert err[0] > 0.25 and err[-40:].max() < 0.005  # and still lands on the moving target
    # closing the 0.24 m along x at <= 0.05 m/s to within 5 mm takes at least 4.7 s: nothing arrives earlier
    assert err[: round((0.24 - 0.005) / REL / DT) - 1].min() > 0.005
    # without the cap the intercept is much faster
    free, ferr, _ = _chase("ruckig", None)
    assert np.abs(free).max() > 2 * REL
    assert np.argmax(ferr < 0.005) < np.argmax(err < 0.005) / 2


def test_ruckig_from_rest_brings_the_relative_speed_under_the_cap():
    """Starting at rest the EE is 0.1 m/s slower than the target (over the cap): it comes under the cap, jerk
    limited, and then stays there."""
    rel, err, C = _chase("ruckig", REL, start_moving=False)
    assert all(c.status.mode == "ruckig" for c in C)
    assert np.abs(rel[0]).max() > REL
    under = np.abs(rel).max(axis=1) <= REL + 1e-6
    k = int(np.argmax(under))
    assert 0 < k < 20 and under[k:].all()
    assert err[-40:].max() < 0.005


def test_p_caps_the_norm_of_the_speed_relative_to_the_target():
    for start_moving in (True, False):  # stateless: the cap holds from the first step
        rel, err, C = _chase("p", REL, start_moving=start_moving)
        assert all(c.status.mode == "p" for c in C)
        assert np.linalg.norm(rel, axis=1).max() <= REL + 1e-9
        assert np.linalg.norm(rel[0]) == pytest.approx(REL)  # far from the target it closes at the cap
        assert err[-40:].max() < 0.005
    free, ferr, _ = _chase("p", None)
    assert np.linalg.norm(free, axis=1).max() > 2 * REL
    assert np.argmax(ferr < 0.005) < np.argmax(err < 0.005) / 2
