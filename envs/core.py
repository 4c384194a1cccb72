"""``GraspEnv``: one Gymnasium env composed of sim + robot + camera + task."""

from __future__ import annotations

import contextlib
import time
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle

from dyngrasp.geometry import RGBDFrame, intrinsics_from_fov, look_at
from dyngrasp.perception import SceneDescription, SceneLayout

from .camera import RGBDCamera
from .config import ConfigError, EnvConfig, load_config
from .render import RaycastRenderer
from .robot import STATE_SIZE, Panda
from .sim import Sim
from .tasks import TASKS

__all__ = ["GraspEnv", "obs_to_frame"]

ROBOT_BOUND = 10.0
_VIEW = {"width": 480, "height": 360, "fov": 50.0}


class GraspEnv(gym.Env, EzPickle):
    """Base of the three scenes; see their docstrings for the full description."""

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}
    scene = ""

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        EzPickle.__init__(self, render_mode=render_mode, **kwargs)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r}; expected one of {self.metadata['render_modes']} or None")
        self.cfg: EnvConfig = load_config(self.scene, _nest(kwargs))
        cfg = self.cfg
        self.render_mode = render_mode
        self.control_dt = 1.0 / cfg.sim.control_hz
        self.substeps = int(round(cfg.sim.physics_hz / cfg.sim.control_hz))
        self.metadata = {**self.metadata, "render_fps": int(round(cfg.sim.control_hz))}
        self.sim = Sim(gui=render_mode == "human", physics_hz=cfg.sim.physics_hz,
                       solver_iterations=cfg.sim.solver_iterations, gravity=cfg.sim.gravity)
        self.renderer = RaycastRenderer(self.sim)
        self.robot = Panda(self.sim, cfg.robot, self.control_dt)
        self.camera = RGBDCamera(self.sim, self.renderer, cfg.camera)
        self.task = TASKS[self.scene](cfg, self.sim, self.robot, self.renderer)
        self.action_space = spaces.Box(-1.0, 1.0, (self.robot.action_size,), np.float32)
        obs = {"robot": spaces.Box(-ROBOT_BOUND, ROBOT_BOUND, (STATE_SIZE,), np.float32)}
        if cfg.obs_mode == "rgbd":
            h, w = cfg.camera.height, cfg.camera.width
            depth_shape = (h, w, 1) if cfg.camera.depth_layout == "hw1" else (h, w)
            obs = {"rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
                   "depth": spaces.Box(0.0, cfg.camera.far, depth_shape, np.float32), **obs}
        self.observation_space = spaces.Dict(obs)
        self._view_K = intrinsics_from_fov(_VIEW["width"], _VIEW["height"], _VIEW["fov"])
        self._view_T = look_at([1.35, -0.9, 1.0], [0.45, 0.0, 0.1])
        self._t = 0.0
        self._steps = 0
        self._done = True
        self.reset_time = 0.0

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"reset options are not used by {type(self).__name__}; got {sorted(options)}")
        t0 = time.perf_counter()
        rng = self.np_random
        self.sim.reset()
        self.renderer.clear()
        with self.sim.no_rendering():
            self.robot.load()
            self.renderer.add_body(self.robot.name)
            self.task.load(rng)
        self._settle()
        self._t = 0.0
        self._steps = 0
        self._done = False
        frame = self.camera.reset(rng) if self.cfg.obs_mode == "rgbd" else None
        self.reset_time = time.perf_counter() - t0
        info = self._info()
        info["camera_K"] = self.camera.K.copy()
        info["camera_T_world_cam"] = self.camera.T_world_cam
        info["control_dt"] = self.control_dt
        return self._obs(frame), info

    def _settle(self) -> None:
        """Let dropped objects come to rest before time 0 (the movers hold still): at most
        ``task.settle_time`` seconds, stopping early once every object is slower than 1 cm/s."""
        hz = self.task.settle_hz or self.cfg.sim.physics_hz
        chunk = max(1, int(round(hz / self.cfg.sim.control_hz)))
        max_chunks = int(np.ceil(self.task.settle_time * hz / chunk))
        with contextlib.ExitStack() as stack:
            if hz != self.cfg.sim.physics_hz:
                stack.enter_context(self.sim.time_step(hz))
            for k in range(max_chunks):
                for _ in range(chunk):
                    self.sim.step()
                if k >= 3 and self.task.at_rest(0.01):
                    break
        self.sim.time = 0.0

    def step(self, action):
        if self._done:
            raise RuntimeError("step() called after the episode ended; call reset() first")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"action contains NaN or inf: {a.tolist()}")
        self.robot.apply_action(a)
        dt = 1.0 / self.cfg.sim.physics_hz
        for _ in range(self.substeps):
            self.task.before_substep(self.sim.time, dt)
            self.sim.step()
        self._steps += 1
        self._t = self._steps * self.control_dt
        self.task.after_control_step(self._t, self.control_dt)
        ev = self.task.evaluate()
        terminated = self.task.terminal()
        truncated = bool(ev["timeout"]) and not terminated
        if self.cfg.task.reward_mode == "sparse":
            reward = 1.0 if ev["success"] else 0.0
        else:
            failed = terminated and not ev["success"]
            reward = self.task.dense_reward() + (10.0 if ev["success"] else 0.0) - (5.0 if failed else 0.0)
        frame = self.camera.step(self.np_random) if self.cfg.obs_mode == "rgbd" else None
        self._done = terminated or truncated
        return self._obs(frame), float(reward), bool(terminated), truncated, self._info(ev)

    def render(self):
        if self.render_mode == "rgb_array":
            res = self.renderer.render(self._view_K, self._view_T, _VIEW["width"], _VIEW["height"], 0.05, 5.0)
            return res.rgb
        return None

    def close(self) -> None:
        if getattr(self, "sim", None) is not None:
            self.sim.close()

    # ------------------------------------------------------------------ helpers
    def _obs(self, frame: RGBDFrame | None) -> dict:
        robot = np.clip(self.robot.state(), -ROBOT_BOUND, ROBOT_BOUND).astype(np.float32)
        if frame is None:
            return {"robot": robot}
        # copies: a frame is reused while latency or frame_every hold it, and observations must not alias
        depth = frame.depth[..., None] if self.cfg.camera.depth_layout == "hw1" else frame.depth
        return {"rgb": frame.rgb.copy(), "depth": depth.copy(), "robot": robot}

    def _info(self, ev: dict | None = None) -> dict:
        ev = self.task.evaluate() if ev is None else ev
        info = dict(ev)
        info["time"] = self._t
        info["objects"] = self.task.objects_info()
        info["obstacles"] = self.task.obstacles_info()
        if self.cfg.obs_mode == "rgbd" and self.camera.last is not None:
            info["frame_stamp"] = self.camera.last.stamp
        return info

    def scene_description(self, margin: float = 0.0, max_height: float = 0.3) -> SceneDescription:
        """The public description of this scene (:class:`dyngrasp.perception.SceneDescription`): all a policy
        may know besides the observation and :meth:`frame` (no privileged state). Its ``layout`` is the support
        height (None: nothing below) and the workspace box (lo, hi) in the world (m): clutter: the table square
        grown by ``margin`` m on each side, from 1 cm below the table top to ``max_height``; conveyor: the belt's
        stretch in front of the arm (from 0.15 m past ``start_y`` to 0.12 m before ``reach_y``, the belt's width;
        ``margin`` does not apply), or, with ``motion="curved"``, the platforms' arc (x in [0, r + 0.15], y in
        [-r - margin, r + margin], r = ``curve_radius``), from 1 cm below the belt top to ``max_height`` above
        it; handover: the fixed region the giver brings objects to, x in [0.3, 0.75], y in [-0.3, 0.3], z in
        [0.12, 0.55] (neither argument applies). ``margin`` and ``max_height`` are the caller's choice (a
        policy's options); the rule that applies them is the scene's. Also: ``control_dt``, the action's
        ``max_linear_speed`` / ``max_angular_speed``, ``control_mode``, ``obs_mode`` and the camera's K."""
        cfg = self.cfg
        return SceneDescription(
            scene=self.scene, layout=_scene_layout(self.scene, cfg, margin, max_height), margin=margin,
            max_height=max_height, control_dt=self.control_dt, max_linear_speed=cfg.robot.max_linear_speed,
            max_angular_speed=cfg.robot.max_angular_speed, control_mode=cfg.robot.control_mode,
            obs_mode=cfg.obs_mode, camera_K=self.camera.K)

    def frame(self, obs: dict) -> RGBDFrame:
        """The observation's images as an :class:`RGBDFrame` (with the camera's K and current pose);
        depth is (H, W) in either ``camera.depth_layout``."""
        last = self.camera.last
        T = last.T_world_cam if last is not None else self.camera.T_world_cam
        return obs_to_frame(obs, self.camera.K, T, last.stamp if last is not None else 0.0)


def _scene_layout(scene: str, cfg: EnvConfig, margin: float, max_height: float) -> SceneLayout:
    """The layout of :meth:`GraspEnv.scene_description` for the scene ``scene`` of the config ``cfg``."""
    m, top = margin, max_height
    s = cfg.scene
    if scene == "clutter":
        half = s.workspace / 2 + m
        c = np.asarray(s.centre, float)
        return SceneLayout(0.0, np.array([[c[0] - half, c[1] - half, -0.01], [c[0] + half, c[1] + half, top]]))
    if scene == "conveyor":
        z = float(s.belt_height)
        if s.motion == "curved":  # platforms on an arc around the base
            r = s.curve_radius
            return SceneLayout(z, np.array([[0.0, -r - m, z - 0.01], [r + 0.15, r + m, z + top]]))
        half = s.belt_width / 2
        return SceneLayout(z, np.array([[s.belt_x - half, s.start_y + 0.15, z - 0.01],
                                        [s.belt_x + half, s.reach_y - 0.12, z + top]]))
    # handover (not tuned): the region the giver brings objects to
    return SceneLayout(None, np.array([[0.3, -0.3, 0.12], [0.75, 0.3, 0.55]]))


def obs_to_frame(obs: dict, K: np.ndarray, T_world_cam: np.ndarray, stamp: float = 0.0) -> RGBDFrame:
    """Turn an RGB-D observation into a :class:`dyngrasp.geometry.RGBDFrame`; depth (H, W) or (H, W, 1)
    (``camera.depth_layout="hw1"``) becomes (H, W)."""
    if "rgb" not in obs or "depth" not in obs:
        raise ValueError("this observation holds no images (obs_mode='state'); make the env with obs_mode='rgbd'")
    depth = np.asarray(obs["depth"])
    if depth.ndim == 3 and depth.shape[-1] == 1:
        depth = depth[..., 0]
    return RGBDFrame(rgb=obs["rgb"], depth=depth, K=K, T_world_cam=T_world_cam, stamp=stamp)


def _nest(kwargs: dict) -> dict:
    """Accept both nested dicts and flat 'section.key' kwargs (``**{"conveyor.speed": 0.1}``)."""
    out: dict = {}
    for k, v in kwargs.items():
        if not isinstance(k, str):
            raise ConfigError(f"kwarg names must be strings, got {k!r}")
        parts = k.split(".")
        d = out
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        if isinstance(v, dict) and isinstance(d.get(parts[-1]), dict):
            d[parts[-1]].update(v)
        else:
            d[parts[-1]] = v
    return out
