"""Perception-driven closed-loop grasping (the seed paper's Algorithm 1) for ``dyngrasp bench``.

Uses only the observation (RGB-D images and the robot state), the camera's intrinsics, pose and stamp
(``env.unwrapped.frame(obs)``) and the scene's public description (``env.unwrapped.scene_description(margin,
max_height)``: the support height and workspace box, grown by the ``workspace_margin`` and ``max_height``
options, the control period, the action's speed limits, the control and observation modes, K). No other env
attribute is read (``tests/test_public_interface.py`` checks it), and never ``info`` (no object poses, no contacts).

Each detection (every ``detect_every`` control steps, when the camera delivered a new frame):

1. world points of the depth image; the *workspace mask* keeps the pixels inside the scene's workspace
   box (clutter: the table square, conveyor: the belt) and drops the robot's own pixels (spheres around
   the Panda's links placed by forward kinematics of the observed joint angles,
   :func:`dyngrasp.panda.robot_spheres`). ``mask="foreground"`` (rngnet's default: its patch centres are
   sampled uniformly inside the mask) also drops the pixels less than ``fg_height`` above the support
   (table or belt top); ``"workspace"`` (the other detectors' default: they fit the support plane and
   test collisions on the masked cloud) keeps them (:func:`dyngrasp.perception.workspace_mask`);
2. ``detector.detect(frame, mask)``; the grasps go to the world frame (steps 1 and 2 are a
   :class:`dyngrasp.perception.Perceiver` given the :class:`~dyngrasp.perception.SceneLayout` of
   the scene description) and are kept when the Panda can execute them: approach within ``max_tilt_deg``
   of straight down, width at most ``max_width``, the EE target within the arm's reach and the workspace;
   the EE target is raised to the floor over the support where needed; sorted by score (grasps within
   3 cm of an earlier failed grasp lose 1 per failure, so that a retry takes something else);
3. while a grasp is tracked, the detection runs on the mask within ``track_radius`` of the grasp's
   predicted position, and the detected grasp nearest the prediction (position, plus closing-axis angle)
   within ``assoc_dist`` updates it. A least-squares line through the last 1.5 s of the centroids of the
   object's visible points there (or of the associated grasp positions) gives its horizontal velocity,
   which is fed forward (the conveyor) and predicts the grasp
   between detections and across the frame's latency (its ``stamp``). A target is confirmed (3
   detections over 0.4 s) before the descent.

Control (the default ``ee_twist`` action): servo to a pre-grasp :data:`~policies.expert.PREGRASP_HEIGHT`
back along the approach (leading a moving target), descend along the approach through a funnel while
re-detecting until ``lock_dist`` from the grasp, close, lift :data:`~policies.expert.LIFT_HEIGHT`
(0.16 m) and hold. Closed on nothing (opening below ``empty_width``) or dropped: open, back off and
detect afresh. The EE orientation, the gripper twin that suits the wrist joint and the floor above the
support come from :mod:`policies.servo`, whose math is the privileged expert's.

Detectors: any of :data:`dyngrasp.detection.registry.DETECTORS` except ``oracle`` (it needs the privileged
object poses through ``set_scene``; the privileged baseline is ``expert`` with ``grasp_source=oracle``).
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from dyngrasp.detection.registry import DETECTORS, detector_config, make_detector
from dyngrasp.panda import RobotState
from dyngrasp.perception import MaskOptions, Perceiver, workspace_mask
from dyngrasp.registry import OptionError

from .options import ClosedLoopOptions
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

__all__ = ["ClosedLoopPolicy"]

# ``mask`` (ClosedLoopOptions): ``foreground`` = workspace pixels ``fg_height`` above the support; ``workspace`` =
# the whole workspace box, support included; ``auto`` = foreground for rngnet, workspace for the others.
HOME = np.array([0.42, 0.0, 0.42])  # m: where the arm waits while it looks (out of the camera's view of the scene)
REACH = (0.22, 0.80)  # m: horizontal distance of an EE target from the base the arm reaches from above
FAIL_RADIUS = 0.03  # m: grasps this close to a failed one are penalised
VELOCITY_WINDOW = 1.5  # s of associated detections the target's velocity is fitted to
MAX_TARGET_SPEED = 0.4  # m/s: faster estimates are capped
CONFIRM = (3, 0.4)  # detections and seconds a target must be tracked for before the descent
HOLD_TIME = 1.6  # s held up (success needs 1.0 s held 0.10 m up)


class ClosedLoopPolicy:
    """Detector -> association/velocity -> servo -> close -> lift. ``act(obs, info)`` ignores ``info``."""

    def __init__(self, env, options: ClosedLoopOptions | None = None) -> None:
        u = env.unwrapped  # only scene_description() and frame(obs) are used (tests/test_public_interface.py)
        options = options or ClosedLoopOptions()
        opts = asdict(options)
        desc = u.scene_description(margin=opts["workspace_margin"], max_height=opts["max_height"])
        if desc.control_mode != "ee_twist":
            raise ValueError(f"the closed_loop policy drives robot.control_mode='ee_twist', got {desc.control_mode!r}")
        if desc.obs_mode != "rgbd":
            raise ValueError("the closed_loop policy sees through the camera: make the env with obs_mode='rgbd' "
                             f"(got obs_mode={desc.obs_mode!r})")
        name = opts["detector"]
        valid = ", ".join(DETECTORS.names(privileged=False))
        if name not in DETECTORS:
            raise OptionError(f"unknown detector {name!r}; valid detectors: {valid}")
        if DETECTORS.entry(name).meta.get("privileged"):
            raise OptionError(f"detector {name!r} needs privileged object poses (set_scene); closed_loop uses "
                              "observations only; use --policy expert --policy-arg grasp_source=oracle for "
                              f"the privileged baseline; valid detectors: {valid}")
        self.opts = opts
        det_opts = dict(opts["detector_options"] or {})
        if opts["num_centers"] is not None:
            det_opts.setdefault("num_centers", int(opts["num_centers"]))
        self.detector_options = DETECTORS.options(name, det_opts)
        self.detector = make_detector(name, self.detector_options, seed=0)
        self.detector_name = name
        # rngnet samples its patch centres uniformly inside the mask: only the objects' pixels; the other
        # detectors fit the support plane and test collisions on the masked cloud: the support stays in
        self.mask_mode = opts["mask"] if opts["mask"] != "auto" else ("foreground" if name == "rngnet" else "workspace")
        self.env = u
        self.description = desc
        self.scene = desc.scene
        self.vmax, self.wmax = desc.max_linear_speed, desc.max_angular_speed
        self.dt = desc.control_dt
        self.K = np.asarray(desc.camera_K, float)
        self.layout = desc.layout
        self.support_z, self.box = self.layout.support_height, self.layout.workspace
        self.mask_options = MaskOptions(mode=self.mask_mode, fg_height=opts["fg_height"],
                                        track_radius=opts["track_radius"])
        self.perceiver = Perceiver(self.detector, self.layout, self.mask_options)
        if opts["feedforward"] == "auto":  # clutter objects rest: a velocity estimate there would be noise
            opts["feedforward"] = self.scene != "clutter"
        self.reset(None, {})

    # ------------------------------------------------------------------ API
    def resolved(self) -> dict[str, Any]:
        """For result files: the detector's resolved configuration and the mask mode ``auto`` chose."""
        return {"detector": detector_config(self.detector_name, self.detector, self.detector_options),
                "mask": self.mask_mode, "feedforward": self.opts["feedforward"]}

    def reset(self, obs, info) -> None:
        self.t = 0.0
        self.steps = 0
        self.phase = "search"
        self.timer = 0.0
        self.track: dict | None = None  # p (EE target, world), v, M (EE rotation), stamp, misses
        self.twin_lock: bool | None = None
        self.failed: list[np.ndarray] = []
        self.last_stamp = -np.inf
        self.pick_z = 0.0
        self.lift_xy = np.zeros(2)
        self.lift_v = 0.0
        self.width_hist: list[float] = []
        self.togo_hist: list[float] = []
        self.held_time = 0.0
        self._togo = np.inf
        self.blob: tuple[np.ndarray, int] | None = None
        self.stats: dict[str, int] = {}
        self.last_detection: Any = None
        self.detections = 0

    def act(self, obs: dict, info: dict | None = None) -> np.ndarray:
        robot = RobotState.from_obs(obs["robot"])
        ee, R_ee, width = robot.ee_position, Rotation.from_quat(robot.ee_quaternion), robot.width
        self.q7 = robot.wrist
        self.t = self.steps * self.dt
        self.steps += 1
        self.timer += self.dt
        if self.phase in ("search", "approach", "descend") and (self.steps - 1) % self.opts["detect_every"] == 0:
            self._perceive(obs, robot)
        handler = getattr(self, f"_{self.phase}")
        return handler(ee, R_ee, width)

    # ------------------------------------------------------------------ perception
    def workspace_mask(self, frame, q: np.ndarray, width: float, centre: np.ndarray | None = None) -> np.ndarray:
        """The mask :meth:`_perceive` detects in (:func:`dyngrasp.perception.workspace_mask` with this policy's
        layout and mask options); sets :attr:`blob`."""
        mask, self.blob = workspace_mask(frame, self.layout, q, width, self.mask_options, centre,
                                         pixel_rays=self.perceiver.pixel_rays(frame))
        return mask

    def _perceive(self, obs: dict, robot: RobotState) -> None:
        frame = self.env.frame(obs)
        if frame.stamp <= self.last_stamp:  # the camera has not delivered a new frame
            return
        self.last_stamp = frame.stamp
        tracking = self.track is not None and self.phase in ("approach", "descend")
        if tracking and self.phase == "descend" and self._togo < self.opts["lock_dist"]:
            return  # locked: the fingers are about to reach the grasp
        centre = self._predict(frame.stamp)[0] if tracking else None
        seen = self.perceiver.perceive(frame, robot, centre, min_pixels=30)
        self.blob = seen.blob
        self.detections += 1
        p, M, s = self._executable(seen.grasps)
        self.last_detection = (p, M, s)
        if tracking:
            self._associate(p, M, frame.stamp)
        elif len(p):
            self._count("targets")
            self.track = {"p": p[0], "v": np.zeros(3), "M": M[0], "stamp": frame.stamp, "misses": 0, "score": s[0],
                          "hist": [(frame.stamp, p[0], None)], "seen": 1}

    def _executable(self, g) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """EE targets (N, 3), EE rotations (N, 3, 3) and ranking scores (N,) of the grasps the Panda can
        execute, best first."""
        if g is None or len(g) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0)
        o = self.opts
        p, M = grasp_to_ee(g.translations, g.rotations, g.depths, o["extra_depth"])
        a = M[:, :, 2]
        ok = (-a[:, 2] >= np.cos(np.deg2rad(o["max_tilt_deg"]))) & (g.widths <= o["max_width"])
        r = np.linalg.norm(p[:, :2], axis=1)
        ok &= (r >= REACH[0]) & (r <= REACH[1]) & (p[:, 2] < 0.6)
        lo, hi = self.box
        ok &= (p[:, :2] >= lo[:2] - 0.02).all(1) & (p[:, :2] <= hi[:2] + 0.02).all(1)
        p, M, s = p[ok], M[ok], g.scores[ok].astype(float)
        if self.support_z is not None and len(p):  # never below the floor over the support
            floor = np.array([max(self.support_z + TIP_CLEARANCE + 0.006, corner_floor(m, self.support_z))
                              for m in M])
            p[:, 2] = np.maximum(p[:, 2], floor)
        for f in self.failed:
            s = s - 1.0 * (np.linalg.norm(p - f, axis=1) < FAIL_RADIUS)
        order = np.argsort(-s, kind="stable")
        return p[order], M[order], s[order]

    def _predict(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        tr = self.track
        v = tr["v"] if self.opts["feedforward"] else np.zeros(3)
        return tr["p"] + v * (t - tr["stamp"]), v

    def _associate(self, p: np.ndarray, M: np.ndarray, stamp: float) -> None:
        tr = self.track
        pred, _ = self._predict(stamp)
        if len(p):
            d = np.linalg.norm(p - pred, axis=1)
            cos = np.abs(np.einsum("nj,j->n", M[:, :, 1], tr["M"][:, 1]))  # closing axes, either twin
            k = int(np.argmin(d + 0.02 * (1.0 - cos)))
            if d[k] < self.opts["assoc_dist"]:
                hist = tr["hist"]
                hist.append((stamp, p[k], self.blob))
                while hist[0][0] < stamp - VELOCITY_WINDOW:
                    hist.pop(0)
                if self.opts["feedforward"]:
                    tr["v"] = self._velocity(hist, tr["v"])
                tr["p"] = pred + 0.6 * (p[k] - pred)
                if self.phase == "approach" or np.abs(M[k][:, 2] @ tr["M"][:, 2]) > np.cos(np.deg2rad(20.0)):
                    tr["M"] = M[k]
                tr["stamp"], tr["misses"] = stamp, 0
                tr["seen"] += 1
                return
        tr["p"], tr["stamp"] = pred, stamp
        tr["misses"] += 1
        self._count("missed_associations")

    @staticmethod
    def _velocity(hist: list, v_old: np.ndarray) -> np.ndarray:
        """Horizontal velocity of the target: a least-squares line through the centroids of its visible
        points over the window (only frames that see at least 60 % of the most points seen, so that the
        arm's occlusion does not move the centroid), else through the associated grasp positions."""
        rows = [(t, b[0]) for t, _, b in hist if b is not None]
        if rows:
            nmax = max(b[1] for _, _, b in hist if b is not None)
            rows = [(t, b[0]) for t, _, b in hist if b is not None and b[1] >= 0.6 * nmax]
        if len(rows) < 3:
            rows = [(t, p) for t, p, _ in hist]
        ts = np.array([r[0] for r in rows])
        if len(rows) < 3 or ts[-1] - ts[0] < 0.3:
            return v_old
        ps = np.array([r[1] for r in rows])
        tc = ts - ts.mean()
        v = (tc[:, None] * (ps - ps.mean(0))).sum(0) / (tc ** 2).sum()
        v[2] = 0.0
        n = np.linalg.norm(v)
        if n * (ts[-1] - ts[0]) < 0.01:  # moved less than 1 cm over the window: at rest
            return np.zeros(3)
        return v * (MAX_TARGET_SPEED / n) if n > MAX_TARGET_SPEED else v

    # ------------------------------------------------------------------ control
    def _target_M(self, R_ee: Rotation) -> np.ndarray:
        M = self.track["M"]
        flip = self.twin_lock if self.twin_lock is not None else choose_twin(M, R_ee, self.q7)
        return twin(M) if flip else M

    def _search(self, ee, R_ee, width) -> np.ndarray:
        if self.track is not None:
            self.phase, self.timer, self.twin_lock = "approach", 0.0, None
            return self._approach(ee, R_ee, width)
        return twist_action(4.0 * (HOME - ee), rotation_error(R_ee, None), self.vmax, self.wmax, close=False)

    def _approach(self, ee, R_ee, width) -> np.ndarray:
        tr = self.track
        if tr["misses"] > 6 or self.timer > 6.0:  # lost it, or the arm cannot get there: detect afresh
            self._count("lost" if tr["misses"] > 6 else "approach_timeout")
            self.failed.append(tr["p"].copy())
            return self._give_up(ee, R_ee)
        g, v = self._predict(self.t)
        M = self._target_M(R_ee)
        a = M[:, 2]
        lead = min(1.5, np.linalg.norm(g[:2] - ee[:2]) / (0.6 * self.vmax) + 0.3)
        tgt = g + v * lead - PREGRASP_HEIGHT * a
        err = rotation_error(R_ee, M)
        near = np.linalg.norm(tgt[:2] - ee[:2]) < 0.02 and abs(tgt[2] - ee[2]) < 0.04
        confirmed = tr["seen"] >= CONFIRM[0] and tr["stamp"] - tr["hist"][0][0] >= CONFIRM[1] - 1e-6
        if near and np.linalg.norm(err) < 0.15 and (confirmed or not self.opts["feedforward"]):
            self.phase, self.timer = "descend", 0.0
            self.twin_lock = choose_twin(tr["M"], R_ee, self.q7)
            self.togo_hist = []
        return twist_action(5.0 * (tgt - ee) + v, err, self.vmax, self.wmax, close=False)

    def _descend(self, ee, R_ee, width) -> np.ndarray:
        g, v = self._predict(self.t)
        M = self._target_M(R_ee)
        a = M[:, 2]
        if self.support_z is not None:
            g[2] = max(g[2], corner_floor(M, self.support_z))
        tgt = g + v * 0.1
        d = ee - g
        lat = d - np.dot(d, a) * a
        lat_err = float(np.linalg.norm(lat))
        togo = -float(np.dot(d, a))
        self._togo = togo
        back_goal = float(np.clip(6.0 * (lat_err - 0.006), 0.0, PREGRASP_HEIGHT))
        back = -float(np.dot(ee - tgt, a)) - back_goal
        self.togo_hist.append(togo)
        n_s = int(round(1.0 / self.dt))
        if len(self.togo_hist) > n_s and togo > 0.015 and self.togo_hist[-n_s - 1] - togo < 0.005:
            self._count("stalled")  # something blocks the fingers: open hand, no attempt
            self.failed.append(g.copy())
            return self._give_up(ee, R_ee)
        va = float(np.clip(3.0 * back, 0.03, DESCEND_SPEED)) if back > 0.002 else 5.0 * back
        v_cmd = 6.0 * (tgt - ee) + v
        v_cmd = v_cmd - np.dot(v_cmd, a) * a + (va + float(np.dot(v, a))) * a
        if (lat_err < 0.006 and abs(togo) < 0.003) or self.timer > 4.0:
            self.phase, self.timer = "close", 0.0
            self.close_M = M
            self.close_v = v * np.array([1.0, 1.0, 0.0])
            self.close_origin = ee + togo * a
            self.width_hist = [width]
        return twist_action(v_cmd, rotation_error(R_ee, M), self.vmax, self.wmax, close=False)

    def _close(self, ee, R_ee, width) -> np.ndarray:
        self.width_hist.append(width)
        self.close_origin = self.close_origin + self.close_v * self.dt
        v = 5.0 * (self.close_origin - ee) + self.close_v
        settled = len(self.width_hist) > 6 and abs(self.width_hist[-1] - self.width_hist[-6]) < 0.0005
        if settled or self.timer > 1.2:
            if width < self.opts["empty_width"]:
                self._count("closed_empty")
                self.failed.append(self.track["p"].copy() if self.track else ee.copy())
                return self._give_up(ee, R_ee)
            self.phase, self.timer = "lift", 0.0
            self.pick_z, self.lift_xy, self.lift_v = float(ee[2]), ee[:2].copy(), 0.0
            self._count("lifts")
        return twist_action(v, rotation_error(R_ee, self.close_M), self.vmax, self.wmax, close=True)

    def _lift(self, ee, R_ee, width) -> np.ndarray:
        if width < self.opts["empty_width"]:  # nothing between the fingers any more
            if self.held_time > 0.9:
                self._count("held")  # held up there long enough: taken (clutter removes the object)
            else:
                self._count("dropped")
                self.failed.append(np.array([*self.lift_xy, self.pick_z]))
            return self._give_up(ee, R_ee)
        top = self.pick_z + LIFT_HEIGHT
        self.lift_v = min(LIFT_SPEED, self.lift_v + LIFT_ACCEL * self.dt)
        vz = float(np.clip(4.0 * (top - ee[2]), -LIFT_SPEED, self.lift_v))
        v = np.array([3.0 * (self.lift_xy[0] - ee[0]), 3.0 * (self.lift_xy[1] - ee[1]), vz])
        if ee[2] > self.pick_z + LIFT_HEIGHT - 0.05:  # the object is 0.11 m up: the success rule's clock runs
            self.held_time += self.dt
        if self.held_time > HOLD_TIME:  # held, yet the scene did not take it: let it go and go on
            self._count("held_timeout")
            return self._give_up(ee, R_ee)
        return twist_action(v, rotation_error(R_ee, self.close_M), self.vmax, self.wmax, close=True)

    def _give_up(self, ee, R_ee) -> np.ndarray:
        """Open, back off upward, then detect afresh."""
        self.failed = self.failed[-6:]
        self.track, self.twin_lock, self._togo = None, None, np.inf
        self.phase, self.timer, self.held_time = "retreat", 0.0, 0.0
        return self._retreat(ee, R_ee, 0.0)

    def _retreat(self, ee, R_ee, width) -> np.ndarray:
        up = np.array([ee[0], ee[1], max(HOME[2], ee[2])])
        if self.timer > 0.5 and (ee[2] > HOME[2] - 0.08 or self.timer > 2.0):
            self.phase, self.timer = "search", 0.0
        v = 4.0 * (up - ee)
        v[2] = max(v[2], 0.15) if ee[2] < HOME[2] - 0.08 else v[2]
        return twist_action(v, rotation_error(R_ee, None), self.vmax, self.wmax, close=False)

    def _count(self, key: str) -> None:
        self.stats[key] = self.stats.get(key, 0) + 1
