"""SE(3) helpers, camera poses and intrinsics, and the RGB-D frame.

Conventions: metres and radians; quaternions are (x, y, z, w) like PyBullet and
scipy; the camera frame is OpenCV-style (x right, y down, z forward). Pixels are lifted and
projected by :mod:`dyngrasp.pointcloud`, which states the pixel convention.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from . import pointcloud

__all__ = [
    "RGBDFrame",
    "depth_no_reading",
    "pose_to_matrix",
    "matrix_to_pose",
    "invert_transform",
    "transform_points",
    "intrinsics_from_fov",
    "look_at",
]


def pose_to_matrix(position: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform from a position (m) and a quaternion (x, y, z, w)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.asarray(quat_xyzw, dtype=float)).as_matrix()
    T[:3, 3] = np.asarray(position, dtype=float)
    return T


def matrix_to_pose(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`pose_to_matrix`: (position, quaternion xyzw)."""
    T = np.asarray(T, dtype=float)
    return T[:3, 3].copy(), Rotation.from_matrix(T[:3, :3]).as_quat()


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    T = np.asarray(T, dtype=float)
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to an (N, 3) array of points."""
    points = np.asarray(points, dtype=float)
    return points @ T[:3, :3].T + T[:3, 3]


def intrinsics_from_fov(width: int, height: int, fov_y_deg: float) -> np.ndarray:
    """Pinhole K (3x3) with square pixels from the vertical field of view (degrees)."""
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if not 1.0 <= fov_y_deg <= 170.0:
        raise ValueError(f"fov_y_deg must be in [1, 170] degrees, got {fov_y_deg}")
    f = 0.5 * height / np.tan(np.deg2rad(fov_y_deg) / 2.0)
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_cam (4x4) of an OpenCV camera at `eye` looking at `target` (world frame, m)."""
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    n = np.linalg.norm(z)
    if n < 1e-9:
        raise ValueError("camera eye and target coincide")
    z /= n
    up = np.asarray(up, dtype=float)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking along `up`: pick any perpendicular
        x = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def depth_no_reading(depth: np.ndarray, what: str = "depth", stacklevel: int = 2) -> np.ndarray:
    """``depth`` (H, W) in metres with NaN and +-inf (how ROS float images mark a missing reading) set to 0,
    the project's "no reading".

    A finite input is returned as it is (one ``np.isfinite`` pass); otherwise a copy is returned, the input is
    left unchanged, and one ``RuntimeWarning`` counts the replaced pixels:
    ``"<what>: N NaN/inf pixels of M treated as no reading (0)"``. ``stacklevel`` is passed to
    :func:`warnings.warn` (2: the line that called this function)."""
    finite = np.isfinite(depth)
    if finite.all():
        return depth
    out = np.where(finite, depth, depth.dtype.type(0))
    warnings.warn(f"{what}: {int(finite.size - np.count_nonzero(finite))} NaN/inf pixels of {finite.size} "
                  "treated as no reading (0)", RuntimeWarning, stacklevel=stacklevel)
    return out


@dataclass
class RGBDFrame:
    """One camera frame.

    rgb: uint8 (H, W, 3); depth: float32 (H, W) in metres, 0 where there is no
    reading; NaN and +-inf (how ROS float depth images mark a missing reading) are accepted
    as no reading too: they are stored as 0 (in a copy; the caller's array is not changed)
    with one ``RuntimeWarning`` per frame that counts them (:func:`depth_no_reading`);
    negative depth raises ``ValueError``. K: 3x3 intrinsics; T_world_cam: 4x4 pose of the
    OpenCV camera frame in the world; stamp: capture time in seconds (simulation time in
    the envs).
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray
    stamp: float = 0.0

    def __post_init__(self) -> None:
        self.rgb = np.asarray(self.rgb)
        self.depth = np.asarray(self.depth, dtype=np.float32)
        self.K = np.asarray(self.K, dtype=float)
        self.T_world_cam = np.asarray(self.T_world_cam, dtype=float)
        if self.depth.ndim != 2:
            raise ValueError(f"depth must be HxW, got shape {self.depth.shape}")
        if self.rgb.shape != (*self.depth.shape, 3) or self.rgb.dtype != np.uint8:
            raise ValueError(
                f"rgb must be uint8 HxWx3 matching depth {self.depth.shape}, got {self.rgb.dtype} {self.rgb.shape}"
            )
        if self.K.shape != (3, 3) or self.T_world_cam.shape != (4, 4):
            raise ValueError("K must be 3x3 and T_world_cam 4x4")
        self.depth = depth_no_reading(self.depth, stacklevel=4)  # caller -> __init__ -> __post_init__ -> here
        if (self.depth < 0).any():
            raise ValueError("depth contains negative values; use 0 for pixels with no reading")

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) in pixels."""
        return self.depth.shape  # type: ignore[return-value]

    def points_camera(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Valid pixels as camera-frame points (N, 3), metres."""
        return pointcloud.deproject(self.depth, self.K, mask)

    def points_world(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Valid pixels as world-frame points (N, 3), metres."""
        return transform_points(self.T_world_cam, self.points_camera(mask))
