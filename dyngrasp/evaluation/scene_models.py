"""The ground-truth geometry the AP judges grasps against: object model points, graspnetAPI's table slab and the
camera-frame geometry of one image of a test scene (:mod:`dyngrasp.evaluation.ap`, steps 3 and 5-6).

Model points are mesh surface samples (~1.5 mm apart) voxel-filtered at ``VOXEL`` (8 mm) by
:func:`dyngrasp.pointcloud.voxel_filter` with Open3D's grid origin; the hull test's solids use ``HULL_VOXEL``
(1.5 mm). Everything is in metres; object points in the body frame until posed.
"""

from __future__ import annotations

import functools
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh

from ..geometry import invert_transform, transform_points
from ..panda_hulls import SceneSolid
from ..pointcloud import voxel_filter

__all__ = ["VOXEL", "HULL_VOXEL", "TABLE_SIZE", "TABLE_GRID", "ObjectModel", "mesh_model_points", "model_points",
           "table_points", "object_models", "scene_geometry", "scene_solids"]

VOXEL = 0.008  # m, model point voxel size
HULL_VOXEL = 0.0015  # m, surface samples of the objects for the hull test
TABLE_SIZE = (1.0, 1.0, 0.05)  # m, slab below the table plane
TABLE_GRID = 0.008  # m


def mesh_model_points(mesh: trimesh.Trimesh, seed: int, voxel: float = VOXEL) -> np.ndarray:
    """Model points (P, 3) of a mesh in its frame (m): dense surface samples (~1.5 mm apart, seeded), their
    centroids per ``voxel`` cell (Open3D's grid)."""
    area = float(mesh.area)
    count = int(np.clip(area / (0.0015 ** 2), 2000, 200_000))  # dense: ~1.5 mm spacing before voxelisation
    pts, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return voxel_filter(np.asarray(pts, dtype=float), voxel, origin="open3d")


def model_points(catalogue_name: str) -> np.ndarray:
    """Model points (P, 3) of a catalogue object in its body frame (m): surface samples at 8 mm voxels."""
    from ..objects import get_object

    return _object_points(get_object(catalogue_name), VOXEL)


@functools.lru_cache(maxsize=1024)
def _object_points(obj: Any, voxel: float) -> np.ndarray:
    """Surface samples of ``obj`` (a CatalogueObject: the cache key is the object, so two user folders' objects of
    one name never share an entry) at ``voxel``, seeded by its name."""
    pts = mesh_model_points(obj.mesh(), zlib.crc32(obj.name.encode()), voxel)
    pts.flags.writeable = False
    return pts


def _catalogue_caster(catalogue_name: str):
    from ..objects import get_object

    return _object_caster(get_object(catalogue_name))


@functools.lru_cache(maxsize=512)
def _object_caster(obj: Any):
    from ..labels.antipodal import MeshCaster

    return MeshCaster(obj.mesh())


def table_points() -> np.ndarray:
    """The table slab (Q, 3) in the table frame (z up, top plane at z = 0): graspnetAPI's
    ``create_table_points(1, 1, 0.05, dx=-0.5, dy=-0.5, dz=-0.05, grid=0.008)``."""
    lx, ly, lz = TABLE_SIZE
    xs = np.linspace(0.0, lx, int(lx / TABLE_GRID)) - lx / 2
    ys = np.linspace(0.0, ly, int(ly / TABLE_GRID)) - ly / 2
    zs = np.linspace(0.0, lz, int(lz / TABLE_GRID)) - lz
    g = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), axis=-1)
    return g.reshape(-1, 3)


def _dense_points(catalogue_name: str) -> np.ndarray:
    from ..objects import get_object

    return _object_points(get_object(catalogue_name), HULL_VOXEL)


@dataclass
class ObjectModel:
    """One object of a scene as the judge sees it: model ``points`` (P, 3, object frame), its mesh ``caster``
    (:class:`~dyngrasp.labels.antipodal.MeshCaster`) and ``dense`` () -> (Q, 3) object-frame surface samples at
    ``HULL_VOXEL``, for the hull test."""

    points: np.ndarray
    caster: Any
    dense: Any = None


def object_models(scene: dict[str, Any]) -> list[ObjectModel]:
    """Object models of a scene: from ``scene["meshes"]`` (list of trimesh, body frames) when given
    (tests, custom scenes), else from the catalogue names ``scene["object_catalogue"]``."""
    if scene.get("meshes") is not None:
        from ..labels.antipodal import MeshCaster

        return [ObjectModel(mesh_model_points(m, i), MeshCaster(m), functools.partial(mesh_model_points, m, i,
                                                                                      HULL_VOXEL))
                for i, m in enumerate(scene["meshes"])]
    return [ObjectModel(model_points(str(n)), _catalogue_caster(str(n)), functools.partial(_dense_points, str(n)))
            for n in scene["object_catalogue"]]


def scene_geometry(scene: dict[str, Any], view: int, models: list[ObjectModel]) -> dict[str, Any]:
    """Camera-frame geometry of one image: ``T_cam_obj`` per object, model ``points`` per object,
    ``scene_points`` (all objects and graspnetAPI's table slab), ``object_points`` (all objects) and
    ``table_plane`` (a point on the table top and its upward normal)."""
    T_cam_world = invert_transform(scene["T_world_cam"][view])
    T_cam_obj = [T_cam_world @ T for T in scene["T_world_obj"]]
    pts = [transform_points(T, m.points) for T, m in zip(T_cam_obj, models)]
    T_cam_table = T_cam_world @ np.asarray(scene.get("T_world_table", np.eye(4)))
    return {"T_cam_obj": T_cam_obj, "points": pts,
            "scene_points": np.concatenate(pts + [transform_points(T_cam_table, table_points())]),
            "object_points": np.concatenate(pts),
            "table_plane": (T_cam_table[:3, 3], T_cam_table[:3, 2])}


_RAY = np.array([0.3, 0.5, 0.81])  # any direction works for the parity of a closed mesh


def scene_solids(geo: dict[str, Any], models: list[ObjectModel]) -> list[SceneSolid]:
    """The scene's objects for :func:`dyngrasp.panda_hulls.hull_penetration`, camera frame (built once per image
    and kept in ``geo``, the dict of :func:`scene_geometry`)."""
    if "solids" not in geo:
        out = []
        for T, m in zip(geo["T_cam_obj"], models):
            pts = transform_points(T, m.dense())
            T_obj_cam = invert_transform(T)

            def inside(x: np.ndarray, caster=m.caster, T_obj_cam=T_obj_cam) -> np.ndarray:
                xo = transform_points(T_obj_cam, x)
                return caster.cast_front(xo, np.broadcast_to(_RAY, xo.shape))[2]

            out.append(SceneSolid(pts, inside, pts.min(axis=0), pts.max(axis=0)))
        geo["solids"] = out
    return geo["solids"]
