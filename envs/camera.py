"""RGB-D sensor: intrinsics, pose (fixed eye-to-hand or on the wrist), renderer,
sensor model, depth noise, pixel dropout and latency.

``K`` is the 3x3 pinhole matrix, ``T_world_cam`` the 4x4 pose of the OpenCV camera
frame (x right, y down, z forward). Depth is metres along z, 0 where there is no
reading. Frames are captured every ``frame_every`` control steps and delivered
``latency_steps`` control steps after capture.

Depth goes through, in this order: the renderer (exact depth); the sensor model
(``camera.sensor``: ``ideal`` leaves it unchanged, ``stereo`` applies
:func:`dyngrasp.sensor_model.stereo_depth` with the RGB image: occlusion shadows, invalid
edges, range-dependent noise, dark-surface dropout; it must see the exact depth to find
shadows and edges); Gaussian ``depth_noise``; then pixel ``dropout``. Every random draw
comes from the env's seeded RNG, so a seed reproduces the frames exactly. Frames keep
(H, W) depth whatever ``camera.depth_layout`` is: the layout only shapes the observation.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from scipy.spatial.transform import Rotation

from dyngrasp.geometry import RGBDFrame, intrinsics_from_fov, look_at
from dyngrasp.sensor_model import stereo_depth

from .config import CameraConfig
from .render import RaycastRenderer
from .robot import HAND_LINK
from .sim import Sim

__all__ = ["RGBDCamera", "opengl_matrices", "RENDERERS"]

RENDERERS = ("raycast", "tiny")


def opengl_matrices(K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int, near: float, far: float):
    """PyBullet (OpenGL, column-major) view and projection matrices for an OpenCV camera."""
    flip = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera -> OpenGL camera
    view = flip @ np.linalg.inv(T_world_cam)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    proj = np.array([
        [2 * fx / width, 0.0, 1.0 - 2 * cx / width, 0.0],
        [0.0, 2 * fy / height, 2 * cy / height - 1.0, 0.0],
        [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
        [0.0, 0.0, -1.0, 0.0],
    ])
    return view.T.ravel().tolist(), proj.T.ravel().tolist()


class RGBDCamera:
    """The env's sensor. ``capture()`` renders now; ``step()`` handles rate and latency."""

    def __init__(self, sim: Sim, renderer: RaycastRenderer, cfg: CameraConfig) -> None:
        self.sim = sim
        self.cfg = cfg
        self.raycaster = renderer
        self.renderer = "raycast" if cfg.renderer in ("auto", "raycast") else "tiny"
        self.K = intrinsics_from_fov(cfg.width, cfg.height, cfg.fov_y_deg)
        self._fixed_pose = look_at(cfg.eye, cfg.target)
        self._queue: deque[RGBDFrame] = deque()
        self._steps = 0
        self.last: RGBDFrame | None = None
        self.last_segmentation: np.ndarray | None = None

    @property
    def T_world_cam(self) -> np.ndarray:
        """Current camera pose (4x4, OpenCV frame in world)."""
        if self.cfg.mount == "fixed":
            return self._fixed_pose.copy()
        p, q = self.sim.link_pose("panda", HAND_LINK)
        T_world_hand = np.eye(4)
        T_world_hand[:3, :3] = Rotation.from_quat(q).as_matrix()
        T_world_hand[:3, 3] = p
        # hand frame: z toward the fingers; the camera looks along the fingers, pitched by wrist_pitch_deg
        T_hand_cam = np.eye(4)
        T_hand_cam[:3, :3] = Rotation.from_euler("x", -self.cfg.wrist_pitch_deg, degrees=True).as_matrix()
        T_hand_cam[:3, 3] = self.cfg.wrist_offset
        return T_world_hand @ T_hand_cam

    def capture(self, rng: np.random.Generator) -> RGBDFrame:
        """Render a frame now (with the sensor noise model)."""
        cfg = self.cfg
        T = self.T_world_cam
        if self.renderer == "raycast":
            res = self.raycaster.render(self.K, T, cfg.width, cfg.height, cfg.near, cfg.far)
            rgb, depth, seg = res.rgb, res.depth, res.seg
        else:
            view, proj = opengl_matrices(self.K, T, cfg.width, cfg.height, cfg.near, cfg.far)
            rgb, buf, seg = self.sim.render_tiny(cfg.width, cfg.height, view, proj)
            depth = cfg.far * cfg.near / (cfg.far - (cfg.far - cfg.near) * buf)
            depth = np.where(buf >= 1.0 - 1e-7, 0.0, depth).astype(np.float32)
        depth = self._corrupt(depth, rgb, rng)
        self.last_segmentation = seg
        return RGBDFrame(rgb=rgb, depth=depth, K=self.K.copy(), T_world_cam=T, stamp=self.sim.time)

    def _corrupt(self, depth: np.ndarray, rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Sensor model, then depth noise, then dropout (see the module docstring)."""
        cfg = self.cfg
        if cfg.sensor == "stereo":
            depth = stereo_depth(depth, self.K, rng, rgb=rgb)
        valid = depth > 0
        if cfg.depth_noise > 0:
            depth = depth + rng.normal(0.0, cfg.depth_noise, depth.shape).astype(np.float32) * valid
            depth = np.where(valid, np.clip(depth, cfg.near, cfg.far), 0.0).astype(np.float32)
        if cfg.dropout > 0:
            depth = np.where(rng.random(depth.shape) < cfg.dropout, 0.0, depth).astype(np.float32)
        return depth

    def reset(self, rng: np.random.Generator) -> RGBDFrame:
        """Start of an episode: one capture fills the latency pipeline."""
        self._steps = 0
        frame = self.capture(rng)
        self._queue = deque([frame] * (self.cfg.latency_steps + 1), maxlen=self.cfg.latency_steps + 1)
        self.last = frame
        return frame

    def step(self, rng: np.random.Generator) -> RGBDFrame:
        """After one control step: capture if it is time, and return the frame delivered now."""
        self._steps += 1
        if self._steps % self.cfg.frame_every == 0:
            self._queue.append(self.capture(rng))
        else:
            self._queue.append(self._queue[-1])
        self.last = self._queue[0]
        return self.last
