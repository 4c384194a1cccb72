"""``OracleDetector``: ground-truth grasps from privileged object poses, with an optional noise tier.

It returns :func:`dyngrasp.labels.scene_labels.scene_grasps` for the frame (labelled, collision-free,
visible grasps, score = 1.1 - mu), then degrades them on request:

* ``miss_object_rate``: each object is missing entirely with this probability (per call);
* ``miss_rate``: each grasp is dropped with this probability;
* ``translation_noise`` (m): i.i.d. Gaussian noise of this std on each coordinate of ``t``;
* ``rotation_noise_deg``: each rotation is left-multiplied (camera frame) by a rotation about a
  uniformly random axis by an angle ~ N(0, std) degrees.

With ``hand_check`` (default) the grasps whose Franka hand (fingers and the 20.8 cm hand body,
:mod:`dyngrasp.panda_hand`, scaled with the gripper) would hit an object's model points or sink into the
table are dropped first: the labels' own collision test only knows the small finger and palm boxes.

Randomness comes from one seeded ``numpy.random.Generator`` (``seed``, or ``reset(seed)``).
Output: camera frame, sorted by score, optionally NMS'd and cut to ``top_k``.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from ..geometry import RGBDFrame, invert_transform, transform_points
from ..grasps import GraspSet
from ..grippers import PANDA, GripperSpec
from ..pointcloud import project

__all__ = ["OracleDetector"]


class OracleDetector:
    """Privileged grasp detector (a :class:`~dyngrasp.detection.base.GraspDetector`).

    ``set_scene(object_poses)`` gives the world poses, ``{id: (CatalogueObject | name, T_world_obj)}``;
    ``detect(frame, mask)`` returns the grasps of that scene seen in ``frame``. ``nms`` = None or
    (translation m, rotation rad) thresholds, applied after the noise. Extra ``scene_kw`` go to
    :func:`~dyngrasp.labels.scene_labels.scene_grasps` (``table_z``, ``visible_radius``, ``max_per_object``,
    ``label_kw``, ...)."""

    def __init__(self, gripper: GripperSpec = PANDA, top_k: int | None = None, translation_noise: float = 0.0,
                 rotation_noise_deg: float = 0.0, miss_rate: float = 0.0, seed: int | None = 0,
                 miss_object_rate: float = 0.0, nms: tuple[float, float] | None = None,
                 cache_dir: str | os.PathLike | None = None, hand_check: bool = True, **scene_kw: Any) -> None:
        for name, v in (("translation_noise", translation_noise), ("rotation_noise_deg", rotation_noise_deg)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v}")
        for name, v in (("miss_rate", miss_rate), ("miss_object_rate", miss_object_rate)):
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v}")
        if top_k is not None and top_k < 1:
            raise ValueError(f"top_k must be >= 1 or None, got {top_k}")
        self.gripper = gripper
        self.top_k = top_k
        self.translation_noise = float(translation_noise)
        self.rotation_noise_deg = float(rotation_noise_deg)
        self.miss_rate = float(miss_rate)
        self.miss_object_rate = float(miss_object_rate)
        self.nms = nms
        self.cache_dir = cache_dir
        self.hand_check = bool(hand_check)
        self.scene_kw = scene_kw
        self.rng = np.random.default_rng(seed)
        self.object_poses: dict[int, tuple[Any, np.ndarray]] = {}

    def reset(self, seed: int | None = None) -> None:
        """Re-seed the noise generator."""
        self.rng = np.random.default_rng(seed)

    def set_scene(self, object_poses: dict[int, tuple[Any, np.ndarray]]) -> None:
        """Privileged world poses of the scene's objects: ``{id: (object or name, T_world_obj 4x4)}``."""
        self.object_poses = {int(k): (o, np.asarray(T, dtype=float)) for k, (o, T) in object_poses.items()}

    def detect(self, frame: RGBDFrame, mask: np.ndarray | None = None) -> GraspSet:
        """Grasps (camera frame, best first) of the current scene in ``frame``; ``mask`` (bool HxW)
        keeps those whose grasp point projects into it."""
        from ..labels.scene_labels import scene_grasps

        poses = self.object_poses
        if self.miss_object_rate > 0 and poses:
            keep = self.rng.random(len(poses)) >= self.miss_object_rate
            poses = {k: poses[k] for k, kp in zip(list(poses), keep) if kp}
        g = scene_grasps(poses, frame, self.gripper, cache_dir=self.cache_dir, **self.scene_kw)
        if self.hand_check and len(g):
            g = g[np.nonzero(~self._hand_collides(g, frame))[0]]
        if mask is not None and len(g):
            g = g[np.nonzero(_in_mask(g.translations, frame.K, np.asarray(mask, dtype=bool)))[0]]
        g = self._degrade(g)
        g = g.sorted()
        if self.nms is not None and len(g):
            g = g.nms(self.nms[0], self.nms[1])
        if self.top_k is not None:
            g = g[: self.top_k]
        return g

    def _hand_collides(self, g: GraspSet, frame: RGBDFrame) -> np.ndarray:
        """(N,) bool: the Panda hand of each camera-frame grasp hits a posed object's model points or the table."""
        from ..panda import MAX_OPENING
        from ..panda_hand import panda_box_test

        T_cam_world = invert_transform(frame.T_world_cam)
        pts = [transform_points(T_cam_world @ T, _object_points(o)) for o, T in self.object_poses.values()]
        table = None
        table_z = self.scene_kw.get("table_z", 0.0)
        if table_z is not None:
            table = (transform_points(T_cam_world, np.array([[0.0, 0.0, table_z]]))[0], T_cam_world[:3, 2])
        cloud = np.concatenate(pts) if pts else np.zeros((0, 3))
        return panda_box_test(cloud, g.translations, g.rotations, g.widths, g.depths, table=table,
                              scale=self.gripper.max_width / MAX_OPENING)  # the hand scales with the gripper

    def _degrade(self, g: GraspSet) -> GraspSet:
        n = len(g)
        if n == 0:
            return g
        if self.miss_rate > 0:
            g = g[np.nonzero(self.rng.random(n) >= self.miss_rate)[0]]
            n = len(g)
            if n == 0:
                return g
        t, R = g.translations, g.rotations
        if self.translation_noise > 0:
            t = t + self.rng.normal(0.0, self.translation_noise, size=(n, 3))
        if self.rotation_noise_deg > 0:
            axis = self.rng.normal(size=(n, 3))
            axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
            ang = np.deg2rad(self.rng.normal(0.0, self.rotation_noise_deg, size=n))
            R = Rotation.from_rotvec(axis * ang[:, None]).as_matrix() @ R
        return GraspSet(t, R, g.widths, g.depths, g.scores, g.object_ids, g.frame, g.heights)


def _object_points(obj: Any) -> np.ndarray:
    """Surface points (P, 3) of a catalogue name, a catalogue object or a trimesh, in its body frame (m)."""
    from ..evaluation.scene_models import mesh_model_points, model_points

    if isinstance(obj, str):
        return model_points(obj)
    if isinstance(obj, trimesh.Trimesh):
        return mesh_model_points(obj, 0)
    name = getattr(obj, "name", None)
    return model_points(name) if isinstance(name, str) else mesh_model_points(obj.mesh(), 0)


def _in_mask(points_cam: np.ndarray, K: np.ndarray, mask: np.ndarray) -> np.ndarray:
    uv = project(points_cam, K)
    h, w = mask.shape
    u, v = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
    ok = (points_cam[:, 2] > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.zeros(len(points_cam), dtype=bool)
    out[ok] = mask[v[ok], u[ok]]
    return out
