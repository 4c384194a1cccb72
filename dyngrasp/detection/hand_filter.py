"""``HandFilter``: any grasp detector, minus the grasps whose Panda hand would hit the observed scene.

Detectors check their grasps against small finger and palm boxes (``GripperSpec``), but a Franka hand
has a 20.8 cm wide body behind the fingers, and that body met the table or a neighbour in most of the
colliding executions of ``benchmarks/physics_agreement.py``. The filter tests the hand's boxes
(:mod:`dyngrasp.panda_hand`) model-free, with nothing but the frame:

1. the observed points (camera frame, 5 mm voxels) off the dominant plane (RANSAC; the table), and
2. that plane itself, exactly: a box corner more than ``sink`` below it is a collision.

Scaled grippers get the hand scaled by ``gripper.max_width / 0.08``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..geometry import RGBDFrame
from ..grasps import GraspSet
from ..grippers import PANDA, GripperSpec
from ..panda import MAX_OPENING
from ..panda_hand import PANDA_TABLE_SINK, panda_box_test
from ..pointcloud import fit_plane, voxel_cloud

__all__ = ["HandFilter"]


class HandFilter:
    """A :class:`~dyngrasp.detection.base.GraspDetector` wrapping ``detector``: its grasps (camera frame,
    same order) without those whose hand collides with the frame's points or its dominant plane.

    voxel (m): cloud resolution; plane_thresh (m): points this close to the plane belong to it (they are
    tested as the plane, not as points); sink (m): see :data:`dyngrasp.panda_hand.PANDA_TABLE_SINK`;
    seed: the RANSAC draws."""

    def __init__(self, detector: Any, gripper: GripperSpec = PANDA, voxel: float = 0.005,
                 plane_thresh: float = 0.005, sink: float = PANDA_TABLE_SINK, seed: int = 0) -> None:
        if not hasattr(detector, "detect"):
            raise TypeError(f"HandFilter wraps a detector with detect(frame, mask); got {type(detector).__name__}")
        if not (voxel > 0 and plane_thresh >= 0 and sink >= 0):
            raise ValueError(f"voxel must be > 0, plane_thresh and sink >= 0; got {voxel}, {plane_thresh}, {sink}")
        self.detector, self.gripper = detector, gripper
        self.voxel, self.plane_thresh, self.sink, self.seed = float(voxel), float(plane_thresh), float(sink), seed
        self.name = f"{getattr(detector, 'name', type(detector).__name__)}+hand"

    def __getattr__(self, item: str) -> Any:  # set_scene, reset, ... of the wrapped detector
        if item == "detector":
            raise AttributeError(item)
        return getattr(self.detector, item)

    def collides(self, frame: RGBDFrame, grasps: GraspSet) -> np.ndarray:
        """(N,) bool: the hand of each camera-frame grasp hits the observed scene."""
        if len(grasps) == 0:
            return np.zeros(0, dtype=bool)
        cloud = voxel_cloud(frame.depth, frame.K, self.voxel)
        table = None
        plane = fit_plane(cloud, np.random.default_rng(self.seed)) if len(cloud) else None
        if plane is not None:
            n, c = plane
            cloud = cloud[np.abs(cloud @ n + c) > self.plane_thresh]
            table = (-c * n, n)
        return panda_box_test(cloud, grasps.translations, grasps.rotations, grasps.widths, grasps.depths,
                              table=table, sink=self.sink, scale=self.gripper.max_width / MAX_OPENING)

    def detect(self, frame: RGBDFrame, mask: np.ndarray | None = None) -> GraspSet:
        """The wrapped detector's grasps whose hand clears the observed scene."""
        g = self.detector.detect(frame, mask)
        if g.frame != "camera" or len(g) == 0:
            return g
        return g[np.nonzero(~self.collides(frame, g))[0]]
