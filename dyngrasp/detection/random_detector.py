"""``RandomDetector``: the lower bound of the AP benchmark (no perception beyond "where is depth")."""

from __future__ import annotations

import numpy as np

from ..geometry import RGBDFrame
from ..grasps import GraspSet
from ..pointcloud import deproject

__all__ = ["RandomDetector"]


def _orthonormal_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (N, 3) completing the unit vectors ``a`` (N, 3) to right-handed bases."""
    helper = np.where(np.abs(a[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(a, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(a, u)


class RandomDetector:
    """Random grasps at random valid depth pixels (camera frame).

    Each grasp point ``t`` is a random observed point moved up to ``max_offset`` (m) along the
    approach; the approach is uniform in a cone of ``max_tilt_deg`` around the pixel's viewing
    ray (pointing away from the camera); the rotation about the approach is uniform; widths
    are uniform in ``width_range`` (m), depths drawn from ``depths`` (m), scores uniform in [0, 1).
    ``seed`` fixes the sequence of calls.
    """

    name = "random"

    def __init__(self, seed: int = 0, num_grasps: int = 300, width_range: tuple[float, float] = (0.01, 0.10),
                 depths: tuple[float, ...] = (0.01, 0.02, 0.03, 0.04), max_tilt_deg: float = 60.0,
                 max_offset: float = 0.02) -> None:
        if num_grasps < 0:
            raise ValueError(f"num_grasps must be >= 0, got {num_grasps}")
        if not 0.0 <= width_range[0] <= width_range[1]:
            raise ValueError(f"width_range must be 0 <= lo <= hi, got {width_range}")
        self.num_grasps, self.width_range, self.depths = int(num_grasps), tuple(width_range), tuple(depths)
        self.max_tilt, self.max_offset = np.deg2rad(max_tilt_deg), float(max_offset)
        self.seed(seed)

    def seed(self, seed: int) -> None:
        """Restart the random sequence."""
        self.rng = np.random.default_rng(seed)

    def detect(self, frame: RGBDFrame, mask: np.ndarray | None = None) -> GraspSet:
        """Random grasps in the camera frame (empty when no pixel has a depth reading)."""
        pts = deproject(frame.depth, frame.K, mask)
        if len(pts) == 0 or self.num_grasps == 0:
            return GraspSet.empty("camera")
        rng, n = self.rng, self.num_grasps
        p = pts[rng.integers(0, len(pts), n)]
        ray = p / np.linalg.norm(p, axis=1, keepdims=True)
        u, v = _orthonormal_basis(ray)
        cos_t = rng.uniform(np.cos(self.max_tilt), 1.0, n)  # uniform on the spherical cap
        sin_t = np.sqrt(1.0 - cos_t ** 2)
        phi = rng.uniform(0.0, 2.0 * np.pi, n)
        x = cos_t[:, None] * ray + sin_t[:, None] * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)
        bu, bv = _orthonormal_basis(x)
        psi = rng.uniform(0.0, 2.0 * np.pi, n)
        y = np.cos(psi)[:, None] * bu + np.sin(psi)[:, None] * bv
        z = np.cross(x, y)
        R = np.stack([x, y, z], axis=2)
        t = p + rng.uniform(-self.max_offset, self.max_offset, n)[:, None] * x
        widths = rng.uniform(*self.width_range, n)
        depths = np.asarray(self.depths)[rng.integers(0, len(self.depths), n)]
        return GraspSet(t, R, widths, depths, rng.uniform(0.0, 1.0, n), frame="camera")
