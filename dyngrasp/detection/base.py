"""The grasp detector interface shared by the oracle, heuristic and learned detectors."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from ..geometry import RGBDFrame
from ..grasps import GraspSet

__all__ = ["GraspDetector"]


@runtime_checkable
class GraspDetector(Protocol):
    """Anything that turns one RGB-D frame into grasps."""

    def detect(self, frame: RGBDFrame, mask: np.ndarray | None = None) -> GraspSet:
        """Grasps in the camera frame of ``frame`` (OpenCV, metres), best first. ``mask`` (bool HxW)
        restricts them to grasps whose centre projects inside it."""
        ...
