"""The closed loop as stages: perceive -> track -> select -> control, one pipeline for every perception tier.

    policy = make_policy("closed_loop", env, options={"detector": "rngnet"})          # RGB-D, observations only
    policy = make_policy("closed_loop", env, options={"detector": "oracle"})          # privileged: reads info
    policy = make_policy("closed_loop", env, options={"loop": "algorithm1"})          # the seed paper's loop

**Perception tiers** (``detector``):

* RGB-D (``rngnet``, the default, ``heuristic``, ``cgn``, ``random``): :class:`dyngrasp.perception.Perceiver`
  on the observation's images, the camera's K / pose / stamp (``env.unwrapped.frame(obs)``) and the scene's
  public description (``env.unwrapped.scene_description(margin, max_height)``: support height, workspace box,
  control period, the action's limits). Nothing else of the env is read (``tests/test_public_interface.py``), and
  never ``info``. While a target is tracked the mask is cut to ``track_radius`` around its predicted position.
  Depth with an estimated noise of 1 mm or more is filtered first (``denoise``, :mod:`dyngrasp.depth_filter`);
  ``exclude_skin`` leaves skin-coloured pixels (a giver's hand) out of the detector's mask (by default in the
  handover, whose description says a giver's hand is there).
* ``oracle``: :class:`dyngrasp.privileged.OraclePerceiver`, the ground-truth grasps posed at the true object
  poses of ``info["objects"]``, collision-checked against ``info["obstacles"]``, delivered at the frame rate
  (``privileged: true`` in results). ``noisy_oracle``: the same degraded (``noise_position``,
  ``noise_rotation_deg``, ``miss_rate``, ``false_positive_rate``) and delayed by ``sensor_latency`` s.

**Latency** (:class:`dyngrasp.latency.LatencyModel`, ``latency``): a frame captured at ``t`` is acted on at
``t + sensor + compute``, at control-step resolution, one detection at a time (frames arriving while it computes
are skipped). ``auto`` charges the detector's reference time (:data:`dyngrasp.latency.REFERENCE_COMPUTE_MS`; the
oracle tiers compute nothing: 0), ``measured`` this run's wall clock (not deterministic), a number that many
seconds. Detections are offered every ``detect_every`` control steps.

**Stages** (the same for every tier): the tracker (:data:`dyngrasp.tracking.TRACKERS`, default ``kalman``) is
updated with each released detection at its capture time; the selector (:data:`dyngrasp.selection.SELECTORS`,
default ``best``; ``score`` is the same; ``rl`` or ``PATH.zip`` a learnt one, :mod:`dyngrasp.selection_rl`) picks
the target among the tracks predicted to now, while the hand is not committed to a grasp (:meth:`begin_cycle`,
:meth:`selection_input`, :meth:`apply_selection` and :meth:`finish_cycle` let a caller make that decision:
``GraspSelect-v0``);
the controller (:data:`dyngrasp.control.CONTROLLERS`, default ``ruckig``) intercepts the target's predicted EE
pose *and velocity*.

**Grasp phases** (``loop="staged"``): ``search`` (wait at :data:`HOME`), ``approach`` (intercept the pre-grasp
:data:`~policies.options.PREGRASP_HEIGHT` back along the approach), ``descend`` once there with the target's
velocity estimate steady over :data:`STEADY_WINDOW` and its filter converged (:data:`DESCEND_VELOCITY_STD`) and the
hand within :data:`DESCEND_ROTATION` of the grasp's orientation (come down along the approach through a funnel, the
farther off the line the higher, at most ``DESCEND_SPEED`` relative to the target; no detections within
``lock_dist`` of the grasp, by default the whole descent: they would see the hand, so the descent follows the
prediction), ``close``, ``lift`` 0.16 m and hold; an empty close, a drop, a stall or a lost target reports a
failure to the selector (retries avoid it), backs off and searches again. ``loop="algorithm1"`` is the paper's
Algorithm 1: drive toward the best grasp until within ``min_dis``, then move to it and close, with no pre-grasp,
funnel or steadiness test (the tracker, selector and controller default to ``none``, ``greedy`` and ``p``; each can
be switched for the ablation).

Conventions: world frame (z up, the robot base at the origin), metres, seconds, radians. A grasp is in
graspnetAPI's frame (x = approach, y = closing; fingertips at ``position + depth x``); the EE target sits
:data:`~dyngrasp.panda.FINGERTIP_DROP` behind the fingertips (:func:`policies.servo.grasp_to_ee`).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from dyngrasp.control import CONTROLLERS, Target
from dyngrasp.depth_filter import DenoiseOptions
from dyngrasp.detection.registry import DETECTORS, detector_config, make_detector
from dyngrasp.latency import LATENCIES, MissingReferenceError
from dyngrasp.panda import RobotState
from dyngrasp.perception import ClearanceOptions, MaskOptions, Perceiver, workspace_mask
from dyngrasp.registry import OptionError, resolved_config
from dyngrasp.selection import SELECTORS, Selection, SelectionInput, predict_tracks
from dyngrasp.tracking import TRACKERS

from .options import PRIVILEGED_TIERS, ClosedLoopOptions
from .servo import (
    DESCEND_SPEED,
    LIFT_ACCEL,
    LIFT_HEIGHT,
    LIFT_SPEED,
    PREGRASP_HEIGHT,
    TIP_CLEARANCE,
    choose_twin,
    corner_floor,
    grasp_to_ee,
    rotation_error,
    twin,
    twist_action,
)

__all__ = ["ClosedLoopPolicy", "HOME"]

#: the RNGNet checkpoint of the loop when ``detector_options`` names none: ``panda``, not the detector's default
#: ``panda-kd``. panda-kd is within 1 AP of panda on the test splits at 0.43x its time, but in the loop on the conveyor
#: at 5 cm/s (seeds 0-49) it caught 28/50 against panda's 41/50 (McNemar p = 0.004; closed-loop.md, 2026-12-18)
LOOP_RNGNET_CHECKPOINT = "panda"

HOME = np.array([0.42, 0.0, 0.42])  # m: where the arm waits while it looks (out of the camera's view of the scene)
HOLD_TIME = 1.6  # s held up (success needs 1.0 s held 0.10 m up)
STEADY_WINDOW = 0.4  # s over which the target's velocity must be steady before the descent
LOOP_DEFAULTS = {"staged": ("kalman", "best", "ruckig"), "algorithm1": ("none", "greedy", "p")}
_PERCEIVING = ("search", "approach", "descend")
#: the loop's defaults for the kalman tracker (tuned on seeds 100-103, never on the reported 0-49): detections of
#: one grasp scatter by ~1 cm from frame to frame (RNGNet), and the targets accelerate gently
TRACKER_DEFAULTS = {"models": ("cv", "maneuver"), "measurement_noise": 0.01, "maneuver_accel_noise": 0.5,
                    "rotation_gain": 0.3}
#: m/s: the target's velocity must be known this well (its filter's sqrt(trace(P_v) / 3)) before the descent: a
#: converged filter on RNGNet's detections at 10 Hz reports ~0.045 m/s; a young track or one that missed detections more
DESCEND_VELOCITY_STD = 0.05
DESCEND_ROTATION = 0.25  # rad: the EE's orientation must be this close to the grasp's before the descent


class ClosedLoopPolicy:
    """Perceiver -> GraspTracker -> Selector -> Controller for the ``ee_twist`` action (module docstring)."""

    def __init__(self, env: Any, options: ClosedLoopOptions | None = None, seed: int | None = None) -> None:
        u = env.unwrapped  # RGB-D tiers use only scene_description() and frame(obs)
        o = options or ClosedLoopOptions()
        self.options = o
        desc = u.scene_description(margin=o.workspace_margin, max_height=o.max_height)
        if desc.control_mode != "ee_twist":
            raise ValueError(f"the closed_loop policy drives robot.control_mode='ee_twist', got {desc.control_mode!r}")
        self.tier = o.detector
        self.privileged = o.detector in PRIVILEGED_TIERS
        # m: the descent stops detecting this close to the grasp (a camera would see the hand; ground truth not)
        self.lock_dist = o.lock_dist if o.lock_dist is not None else (0.0 if self.privileged else PREGRASP_HEIGHT)
        if not self.privileged and desc.obs_mode != "rgbd":
            raise ValueError(f"detector {o.detector!r} sees through the camera: make the env with obs_mode='rgbd' "
                             f"(got obs_mode={desc.obs_mode!r}), or use detector=oracle")
        self.env = u
        self.desc = desc
        self.layout = desc.layout
        self.support_z = self.layout.support_height
        self.dt = desc.control_dt
        self.vmax, self.wmax = desc.max_linear_speed, desc.max_angular_speed
        self._seed = 0 if seed is None else int(seed)
        self._make_perception(o)
        names = LOOP_DEFAULTS[o.loop]
        self.tracker_name = o.tracker or names[0]
        self.selector_name = o.selector or names[1]
        self.controller_name = o.controller or names[2]
        tracker_opts = dict(o.tracker_options or {})
        if self.tracker_name == "kalman":
            tracker_opts = {**TRACKER_DEFAULTS, **tracker_opts}
        self.tracker_options = TRACKERS.options(self.tracker_name, tracker_opts)
        self.tracker = TRACKERS.make(self.tracker_name, self.tracker_options)
        lo, hi = self.layout.workspace
        floor = self.support_z if self.support_z is not None else float(lo[2]) - 0.2
        # where the EE may be sent: the workspace with room above it and around it for the pre-grasp and HOME
        self.ee_box = (np.array([min(lo[0], HOME[0]) - 0.15, lo[1] - 0.15, floor]),
                       np.array([hi[0] + 0.15, hi[1] + 0.15, max(hi[2], HOME[2]) + 0.15]))
        self.controller_options = CONTROLLERS.options(self.controller_name, o.controller_options)
        self.controller = CONTROLLERS.make(self.controller_name, self.controller_options, dt=self.dt, vmax=self.vmax,
                                           wmax=self.wmax, workspace=self.ee_box)
        sel = {"max_tilt_deg": o.oracle_max_tilt_deg if self.privileged else o.max_tilt_deg, "max_width": o.max_width,
               **(o.selector_options or {})}
        if self.selector_name.endswith(".zip"):  # selector=PATH.zip: the learnt selector of that file
            sel["path"], self.selector_name = self.selector_name, "rl"
        self.selector_options = SELECTORS.options(self.selector_name, sel)
        self.selector = SELECTORS.make(self.selector_name, self.selector_options, limits=self.controller.limits,
                                       workspace=self.layout.workspace)
        self.latency = self._make_latency(o)
        self.reset(None, {})

    # ------------------------------------------------------------------ construction
    def _make_perception(self, o: ClosedLoopOptions) -> None:
        self.detector = self.oracle = self.perceiver = None
        self.detector_options: Any = None
        if self.privileged:
            from dyngrasp.privileged import NoiseOptions, OraclePerceiver

            noise = (NoiseOptions(o.noise_position, o.noise_rotation_deg, o.miss_rate, o.false_positive_rate)
                     if o.detector == "noisy_oracle" else NoiseOptions())
            self.oracle = OraclePerceiver(self.support_z, max_tilt_deg=o.oracle_max_tilt_deg, noise=noise,
                                          workspace=self.layout.workspace, seed=self._seed)
            self.extra_depth = 0.0
            return
        valid = ", ".join((*DETECTORS.names(privileged=False), *PRIVILEGED_TIERS))
        if o.detector not in DETECTORS or DETECTORS.entry(o.detector).meta.get("privileged"):
            raise OptionError(f"unknown detector {o.detector!r} for closed_loop; valid detectors: {valid}")
        det_opts = dict(o.detector_options or {})
        if o.detector == "rngnet":
            det_opts.setdefault("checkpoint", LOOP_RNGNET_CHECKPOINT)
        if o.num_centers is not None:
            det_opts.setdefault("num_centers", int(o.num_centers))
        self.detector_options = DETECTORS.options(o.detector, det_opts)
        self.detector = make_detector(o.detector, self.detector_options, seed=0)
        # rngnet samples its patch centres uniformly inside the mask: only the objects' pixels; the other
        # detectors fit the support plane and test collisions on the masked cloud: the support stays in
        self.mask_mode = o.mask if o.mask != "auto" else ("foreground" if o.detector == "rngnet" else "workspace")
        self.mask_options = MaskOptions(mode=self.mask_mode, fg_height=o.fg_height, track_radius=o.track_radius)
        # the handover's description says a giver's hand is there (not where): its skin stays out of the mask
        self.exclude_skin = o.exclude_skin if o.exclude_skin is not None else self.desc.scene == "handover"
        self.perceiver = Perceiver(self.detector, self.layout, self.mask_options,
                                   ClearanceOptions() if o.clearance_check else None, DenoiseOptions(mode=o.denoise),
                                   exclude_skin=self.exclude_skin)
        self.extra_depth = o.extra_depth

    def _make_latency(self, o: ClosedLoopOptions) -> Any:
        compute: Any = o.latency
        sensor = o.sensor_latency if o.detector == "noisy_oracle" else 0.0
        detector = None
        if self.privileged:
            if compute == "auto":
                compute = 0.0  # ground truth takes no computing
        elif compute == "auto":
            resolved = getattr(self.detector, "resolved", None)
            if resolved is None:
                raise OptionError(f"latency=auto has no reference compute time for detector {o.detector!r}; pass "
                                  "latency=measured (this run's wall clock) or latency=SECONDS")
            detector = {"name": o.detector, "resolved": resolved()}
        try:
            return LATENCIES.make("sim-time", {"sensor_s": sensor, "compute": compute}, dt=self.dt, detector=detector)
        except MissingReferenceError as e:
            raise OptionError(f"latency=auto: {e}") from None

    # ------------------------------------------------------------------ API
    def resolved(self) -> dict[str, Any]:
        """For result files: the tier, the loop, each stage's resolved configuration and the latency used."""
        out: dict[str, Any] = {
            "tier": self.tier, "privileged": self.privileged, "loop": self.options.loop,
            "tracker": resolved_config(self.tracker_name, self.tracker_options, self.tracker),
            "selector": resolved_config(self.selector_name, self.selector_options, self.selector),
            "controller": resolved_config(self.controller_name, self.controller_options, self.controller),
            "latency": self.latency.resolved(), "max_linear_speed": self.vmax, "lock_dist": self.lock_dist}
        if self.detector is not None:
            out["detector"] = detector_config(self.tier, self.detector, self.detector_options)
            out["mask"] = self.mask_mode
            out["exclude_skin"] = self.exclude_skin
        return out

    def seed(self, seed: int) -> None:
        """Seed the noisy oracle's generator for the next episode (the other tiers are deterministic)."""
        self._seed = int(seed)

    def reset(self, obs: Any, info: Any) -> None:
        self.steps = 0
        self.t = 0.0
        self.phase = "search"
        self.timer = 0.0
        self.target: int | None = None
        self.hold: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = None  # last (p, v, R, t) of the target
        self.twin_lock: bool | None = None
        self.last_stamp = -math.inf
        self.back = PREGRASP_HEIGHT
        self.togo = math.inf
        self.vel_hist: list[tuple[float, np.ndarray]] = []
        self.togo_hist: list[float] = []
        self.width_hist: list[float] = []
        self.held_time = 0.0
        self.last_v = np.zeros(3)
        self.target_track: Any = None
        self.counts: dict[str, int] = {}
        self.stage_ms: dict[str, list[float]] = {k: [] for k in ("detect", "track", "select", "control", "cycle",
                                                                 "detect_cycle")}
        self.switches = 0
        self.first_confirmed: float | None = None
        self.last_candidates = np.zeros((0, 3))
        self.tracker.reset()
        self.selector.reset()
        self.controller.reset()
        self.latency.reset()
        if self.oracle is not None:
            self.oracle.reset(self._seed)
        if self.detector is not None and hasattr(self.detector, "reset"):
            try:
                self.detector.reset(0)
            except TypeError:
                self.detector.reset()

    def act(self, obs: dict, info: dict | None = None) -> np.ndarray:
        robot = self.begin_cycle(obs, info)
        if self.selecting:
            t0 = time.perf_counter()
            self._select(robot, info)
            self.stage_ms["select"].append(1000.0 * (time.perf_counter() - t0))
        return self.finish_cycle(robot)

    # one control cycle in three parts, for a caller that makes the select stage's decision itself (the
    # GraspSelect-v0 env): begin_cycle; while `selecting`, selection_input + apply_selection; finish_cycle
    def begin_cycle(self, obs: dict, info: dict | None = None) -> RobotState:
        """Start a control cycle at ``obs``: advance the clock and run perception and tracking; returns the robot
        state."""
        self._t_cycle = time.perf_counter()
        robot = RobotState.from_obs(obs["robot"])
        self.q7 = robot.wrist
        self.t = self.steps * self.dt
        self.steps += 1
        self.timer += self.dt
        self._n_detect = len(self.stage_ms["detect"])
        if self.phase in _PERCEIVING:
            self._perceive(obs, info, robot)
        return robot

    @property
    def selecting(self) -> bool:
        """Whether this cycle runs the select stage (the loop has not committed to a descent)."""
        return self.phase in ("search", "approach")

    def finish_cycle(self, robot: RobotState) -> np.ndarray:
        """End the cycle: the controller's ``ee_twist`` action for the current phase and target."""
        t0 = time.perf_counter()
        ee, R_ee, width = robot.ee_position, Rotation.from_quat(robot.ee_quaternion), robot.width
        action = getattr(self, f"_{self.phase}")(ee, R_ee, width)
        now = time.perf_counter()
        self.stage_ms["control"].append(1000.0 * (now - t0))
        self.stage_ms["cycle"].append(1000.0 * (now - self._t_cycle))
        if len(self.stage_ms["detect"]) > self._n_detect:  # a cycle that ran the detector
            self.stage_ms["detect_cycle"].append(1000.0 * (now - self._t_cycle))
        return action

    def target_estimate(self) -> dict[str, Any] | None:
        """The target track's grasp point (world, m) and velocity (m/s) predicted to the time of the last
        observation while the hand goes for it (approach, descent), else None (for evaluation:
        ``dyngrasp.app.track_eval``)."""
        if self.target is None or self.hold is None or self.phase not in ("approach", "descend"):
            return None
        p, v, _, _ = self.hold
        return {"track_id": int(self.target), "t": self.t, "position": p.copy(), "velocity": v.copy(),
                "confirmed": True}

    def diagnostics(self) -> dict[str, Any]:
        """JSON-able per-episode extras: per-cycle wall-clock ms of each stage (``detect_cycle``: the whole cycle,
        of the cycles that ran the detector), target switches, the time of the first confirmed track, event counts
        and the latency model's counters."""
        return {"stage_ms": {k: list(v) for k, v in self.stage_ms.items()}, "target_switches": self.switches,
                "first_confirmed_s": self.first_confirmed, "counts": {**self.counts, **self.latency.stats()}}

    def overlay(self) -> dict[str, Any]:
        """What to draw on the camera view (world, m): the latest released candidates, the target's grasp point
        and its predicted path over the next second, and the phase."""
        path = np.zeros((0, 3))
        tgt = None
        if self.hold is not None and self.target is not None:
            p, v, _, t = self.hold
            tgt = p.copy()
            path = np.array([self._predict_point(s) for s in self.t + np.linspace(0.0, 1.0, 11)])
        return {"candidates": self.last_candidates.copy(), "target": tgt, "path": path, "phase": self.phase}

    # ------------------------------------------------------------------ perception and tracking
    def workspace_mask(self, frame: Any, q: np.ndarray, width: float, centre: np.ndarray | None = None) -> np.ndarray:
        """The mask an RGB-D tier detects in (:func:`dyngrasp.perception.workspace_mask` with this policy's layout
        and mask options): (H, W) bool."""
        if self.perceiver is None:
            raise ValueError(f"detector={self.tier!r} reads ground truth; it has no workspace mask")
        return workspace_mask(frame, self.layout, q, width, self.mask_options, centre,
                              pixel_rays=self.perceiver.pixel_rays(frame))[0]

    def _perceive(self, obs: dict, info: dict | None, robot: RobotState) -> None:
        # locked near the grasp: the fingers are about to reach it, the detections would see the hand
        locked = self.phase == "descend" and self.togo < self.lock_dist
        if not locked and (self.steps - 1) % self.options.detect_every == 0:
            if self.privileged:
                if info is None or "objects" not in info:
                    raise ValueError(f"detector={self.tier!r} reads ground truth from info['objects']: pass the "
                                     "env's info to act(obs, info)")
                stamp = float(info.get("time", self.t))
            else:
                frame = self.env.frame(obs)
                stamp = float(frame.stamp)
            if stamp > self.last_stamp and self.latency.submit(stamp, self.t):
                self.last_stamp = stamp
                t0 = time.perf_counter()
                if self.privileged:
                    res = self.oracle.perceive(info["objects"], info.get("obstacles", []), stamp)
                else:
                    centre = self._predict_point(stamp) if self.target is not None and self.hold is not None \
                        else None
                    before = self.perceiver.denoised
                    res = self.perceiver.perceive(frame, robot, centre, min_pixels=30)
                    if self.perceiver.denoised > before:
                        self._count("denoised_frames")
                wall = time.perf_counter() - t0
                self.stage_ms["detect"].append(1000.0 * wall)
                self.latency.complete(res, wall)
            elif stamp > self.last_stamp:
                self.last_stamp = stamp
        for r in self.latency.ready(self.t):
            t0 = time.perf_counter()
            cands = sorted(r.result.candidates, key=lambda c: -c.score)[: self.options.max_candidates]
            self.tracker.update(cands, r.stamp)
            self.stage_ms["track"].append(1000.0 * (time.perf_counter() - t0))
            self.last_candidates = np.array([c.position for c in cands]).reshape(-1, 3)
            if self.first_confirmed is None and self.tracker.tracks():
                self.first_confirmed = self.t
        self._refresh_target()

    def _refresh_target(self) -> None:
        """Predict the target to now (``hold``); a target the tracker dropped keeps its last prediction."""
        if self.target is None:
            self.hold = None
            return
        try:
            p, v, R = self.tracker.predict(self.target, self.t)
            p, v, R = np.asarray(p, float), np.asarray(v, float), np.asarray(R, float)
            self.hold = (p, v, R, self.t)
            self.target_track = next((tr for tr in self.tracker.tracks(confirmed_only=False)
                                      if tr.id == self.target), self.target_track)
        except KeyError:
            if self.hold is not None:
                p, v, R, t = self.hold
                self.hold = (p + v * (self.t - t), v, R, self.t)
            if self.phase in ("search", "approach"):
                self._count("target_lost")
                self.target = None
                self.hold = None

    def _predict_point(self, t: float) -> np.ndarray:
        p, v, _, t0 = self.hold
        return p + v * (t - t0)

    def _select(self, robot: RobotState, info: dict | None) -> None:
        inp = self.selection_input(robot, info)
        self.apply_selection(self.selector.select(inp), inp)

    def selection_input(self, robot: RobotState, info: dict | None) -> SelectionInput:
        """What the select stage decides on now: the confirmed tracks predicted to now, the robot, the current
        target, the obstacles (privileged tiers: ``info["obstacles"]``), the support and the EE velocity."""
        obstacles = []
        if self.privileged and info is not None:
            obstacles = [(np.asarray(b["lo"], float), np.asarray(b["hi"], float)) for b in info.get("obstacles", [])]
        tracks = predict_tracks(self.tracker, self.t)
        cur = self.target if any(tr.id == self.target for tr in tracks) else None
        return SelectionInput(tracks, robot, cur, self.t, obstacles=obstacles, support_height=self.support_z,
                              ee_velocity=self.last_v)

    def apply_selection(self, selection: Selection, inp: SelectionInput) -> None:
        """Make ``selection`` (of ``inp``) the target: a new id restarts the approach's target state."""
        new = selection.target(inp.current)
        if new != self.target:
            if self.target is not None and new is not None:
                self.switches += 1
            self.target = new
            self.twin_lock = None
            self.vel_hist = []
            if new is not None:
                self.target_track = next(tr for tr in inp.tracks if tr.id == new)
                self._count("targets")
        self._refresh_target()

    # ------------------------------------------------------------------ target geometry
    def _ee_goal(self, R_ee: Rotation, lock: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The target's EE position (floored above the support), velocity and EE rotation (the twin that suits
        the wrist; fixed from the descent on)."""
        p, v, R, _ = self.hold
        depth = float(getattr(self.target_track, "depth", 0.0))
        g, M = grasp_to_ee(p, R, np.array([depth]), self.extra_depth)
        g, M = g[0], M[0]
        if self.twin_lock is None:
            flip = choose_twin(M, R_ee, self.q7)
            if lock:
                self.twin_lock = flip
        else:
            flip = self.twin_lock
        M = twin(M) if flip else M
        if self.support_z is not None:
            g[2] = max(g[2], self.support_z + TIP_CLEARANCE + 0.006, corner_floor(M, self.support_z))
        return g, v, M

    def _steady(self, v: np.ndarray) -> bool:
        """Whether the target's velocity estimate has been steady over the last :data:`STEADY_WINDOW` s."""
        self.vel_hist.append((self.t, v.copy()))
        self.vel_hist = [(t, x) for t, x in self.vel_hist if t >= self.t - STEADY_WINDOW - 1e-9]
        if self.vel_hist[-1][0] - self.vel_hist[0][0] < STEADY_WINDOW - self.dt - 1e-9:
            return False
        spread = max(np.linalg.norm(x - v) for _, x in self.vel_hist)
        return spread < 0.03 + 0.1 * float(np.linalg.norm(v))

    def _velocity_std(self) -> float:
        """The target track's velocity uncertainty (m/s): sqrt(trace(P_velocity) / 3) of its filter."""
        cov = getattr(self.target_track, "covariance", None)
        if cov is None or not np.any(cov):
            return 0.0  # no filter (tracker none): nothing to wait for
        return math.sqrt(max(0.0, float(np.trace(np.asarray(cov)[3:, 3:]))) / 3.0)

    def _drive(self, ee: np.ndarray, R_ee: Rotation, pos: np.ndarray, vel: np.ndarray, M: np.ndarray | None,
               relative_speed: float | None = None) -> np.ndarray:
        cmd = self.controller.step(ee, R_ee.as_matrix(), Target(pos, vel, M, relative_speed=relative_speed))
        self.last_v = cmd.linear.copy()
        return cmd.to_action(self.vmax, self.wmax)

    def _scripted(self, v: np.ndarray, rot_err: np.ndarray, close: bool) -> np.ndarray:
        """A scripted twist (close, lift, retreat); the controller restarts from it afterwards."""
        a = twist_action(v, rot_err, self.vmax, self.wmax, close=close)
        self.last_v = a[:3].astype(float) * self.vmax
        return a

    # ------------------------------------------------------------------ phases
    def _search(self, ee, R_ee, width) -> np.ndarray:
        if self.target is not None and self.hold is not None:
            self.phase, self.timer = "approach", 0.0
            return self._approach(ee, R_ee, width)
        return self._drive(ee, R_ee, HOME, np.zeros(3), None)

    def _approach(self, ee, R_ee, width) -> np.ndarray:
        if self.target is None or self.hold is None:
            self.phase, self.timer = "search", 0.0
            return self._search(ee, R_ee, width)
        if self.timer > 6.0:  # the arm cannot get there
            self._count("approach_timeout")
            return self._give_up(ee, R_ee)
        g, v, M = self._ee_goal(R_ee)
        if self.options.loop == "algorithm1":
            if np.linalg.norm(g - ee) < self.options.min_dis:
                self.phase, self.timer = "final", 0.0
                self._ee_goal(R_ee, lock=True)
                return self._final(ee, R_ee, width)
            return self._drive(ee, R_ee, g, v, M)
        a = M[:, 2]
        pre = g - PREGRASP_HEIGHT * a
        pre[2] = max(pre[2], g[2] + 0.5 * PREGRASP_HEIGHT)
        steady = self._steady(v) and self._velocity_std() < DESCEND_VELOCITY_STD
        near = np.linalg.norm(pre[:2] - ee[:2]) < 0.02 and abs(pre[2] - ee[2]) < 0.04
        if near and steady and np.linalg.norm(rotation_error(R_ee, M)) < DESCEND_ROTATION:
            self.phase, self.timer = "descend", 0.0
            self._ee_goal(R_ee, lock=True)
            self.back = float(np.clip(-np.dot(ee - g, a), 0.0, PREGRASP_HEIGHT))
            self.togo_hist = []
            return self._descend(ee, R_ee, width)
        return self._drive(ee, R_ee, pre, v, M)

    def _descend(self, ee, R_ee, width) -> np.ndarray:
        g, v, M = self._ee_goal(R_ee)
        a = M[:, 2]
        d = ee - g
        lat_err = float(np.linalg.norm(d - np.dot(d, a) * a))
        togo = -float(np.dot(d, a))
        self.togo = togo
        self.togo_hist.append(togo)
        n_s = int(round(1.0 / self.dt))
        if len(self.togo_hist) > n_s and togo > 0.015 and self.togo_hist[-n_s - 1] - togo < 0.005:
            self._count("stalled")  # something blocks the fingers: open hand, no attempt
            return self._give_up(ee, R_ee)
        # the funnel: the farther off the approach line, the farther back along it; the intercept comes down at
        # most DESCEND_SPEED relative to the grasp, slowing to a stop on it (ruckig) or in proportion (p)
        self.back = float(np.clip(6.0 * (lat_err - 0.006), 0.0, PREGRASP_HEIGHT))
        if (lat_err < 0.006 and abs(togo) < 0.004) or self.timer > 4.0:
            return self._start_close(ee, R_ee, width, M, v, togo * a)
        return self._drive(ee, R_ee, g - self.back * a, v, M, relative_speed=DESCEND_SPEED)

    def _final(self, ee, R_ee, width) -> np.ndarray:
        """Algorithm 1's grasping phase: move to the grasp (the tracker's prediction, without new detections)."""
        g, v, M = self._ee_goal(R_ee)
        if np.linalg.norm(g - ee) < 0.004 or self.timer > 2.0:
            return self._start_close(ee, R_ee, width, M, v, g - ee)
        return self._drive(ee, R_ee, g, v, M)

    def _start_close(self, ee, R_ee, width, M, v, offset) -> np.ndarray:
        self.phase, self.timer = "close", 0.0
        self.close_M = M
        self.close_v = v * np.array([1.0, 1.0, 0.0])
        self.close_origin = ee + offset
        self.width_hist = [width]
        return self._close(ee, R_ee, width)

    def _close(self, ee, R_ee, width) -> np.ndarray:
        self.width_hist.append(width)
        self.close_origin = self.close_origin + self.close_v * self.dt
        v = 5.0 * (self.close_origin - ee) + self.close_v
        settled = len(self.width_hist) > 6 and abs(self.width_hist[-1] - self.width_hist[-6]) < 0.0005
        if settled or self.timer > 1.2:
            if width < self.options.empty_width:
                self._count("closed_empty")
                return self._give_up(ee, R_ee)
            self.phase, self.timer = "lift", 0.0
            self.pick_z, self.lift_xy, self.lift_v = float(ee[2]), ee[:2].copy(), 0.0
            self._count("lifts")
        return self._scripted(v, rotation_error(R_ee, self.close_M), close=True)

    def _lift(self, ee, R_ee, width) -> np.ndarray:
        if width < self.options.empty_width:  # nothing between the fingers any more
            if self.held_time > 0.9:
                self._count("held")  # held up there long enough: taken (clutter removes the object)
                self.target = self.hold = None
                return self._retreat_start(ee, R_ee)
            self._count("dropped")
            return self._give_up(ee, R_ee, where=np.array([*self.lift_xy, self.pick_z]))
        top = self.pick_z + LIFT_HEIGHT
        self.lift_v = min(LIFT_SPEED, self.lift_v + LIFT_ACCEL * self.dt)
        carry = self.close_v * max(0.0, 1.0 - self.timer / 0.3)  # fade the carrier's motion out
        self.lift_xy = self.lift_xy + carry[:2] * self.dt
        vz = float(np.clip(4.0 * (top - ee[2]), -LIFT_SPEED, self.lift_v))
        v = np.array([3.0 * (self.lift_xy[0] - ee[0]) + carry[0], 3.0 * (self.lift_xy[1] - ee[1]) + carry[1], vz])
        if ee[2] > top - 0.05:  # the object is 0.11 m up: the success rule's clock runs
            self.held_time += self.dt
        if self.held_time > HOLD_TIME:  # held, yet the scene did not take it: let it go and go on
            self._count("held_timeout")
            return self._give_up(ee, R_ee)
        return self._scripted(v, rotation_error(R_ee, self.close_M), close=True)

    def _give_up(self, ee, R_ee, where: np.ndarray | None = None) -> np.ndarray:
        """Report the failed grasp to the selector (retries avoid it), open, back off, search afresh."""
        if self.hold is not None:
            p, v, _, _ = self.hold
            self.selector.report_failure(p if where is None else where, self.t, v)
            if self.oracle is not None:
                self.oracle.report_failure(self.oracle.name_of(getattr(self.target_track, "object_id", -1)), p)
        self.target = self.hold = None
        return self._retreat_start(ee, R_ee)

    def _retreat_start(self, ee, R_ee) -> np.ndarray:
        self.twin_lock, self.togo = None, math.inf
        self.phase, self.timer, self.held_time = "retreat", 0.0, 0.0
        return self._retreat(ee, R_ee, 0.0)

    def _retreat(self, ee, R_ee, width) -> np.ndarray:
        up = np.array([ee[0], ee[1], max(HOME[2], ee[2])])
        if self.timer > 0.5 and (ee[2] > HOME[2] - 0.08 or self.timer > 2.0):
            self.phase, self.timer = "search", 0.0
            self.target = self.hold = None
            lim = self.controller.limits.axis_velocity
            self.controller.reset(velocity=np.clip(self.last_v, -lim, lim))
        v = 4.0 * (up - ee)
        v[2] = max(v[2], 0.15) if ee[2] < HOME[2] - 0.08 else v[2]
        return self._scripted(v, rotation_error(R_ee, None), close=False)

    def _count(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1

