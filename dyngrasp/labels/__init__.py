"""Grasp labels: antipodal force-closure physics on meshes (:mod:`.antipodal`), dense object-level
labels cached on disk (:mod:`.object_labels`), scene-level labels with collision and visibility
filters (:mod:`.scene_labels`)."""

from .antipodal import MU_LIST, AntipodalResult, MeshCaster, antipodal_arrays, antipodal_scores
from .object_labels import DEPTHS, ObjectLabels, labels_cache_dir, object_labels
from .scene_labels import scene_grasps

__all__ = ["MU_LIST", "AntipodalResult", "MeshCaster", "antipodal_arrays", "antipodal_scores", "DEPTHS",
           "ObjectLabels", "labels_cache_dir", "object_labels", "scene_grasps"]
