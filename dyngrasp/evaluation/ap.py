"""GraspNet-1Billion AP, reimplemented for the offline test scenes (``envs.datasets``).

The protocol of graspnetAPI's ``eval_scene`` / ``eval_grasp`` (``reference/grasp-eval.md`` §1.2),
per image, on camera-frame grasps:

1. clip widths to [0, 0.10] m; 2. grasp NMS (3 cm and 30 degrees, no symmetry);
3. assign each grasp to the object owning the nearest model point (mesh surface samples,
   voxel-downsampled at 8 mm, posed into the camera frame);
4. keep the top 10 per object, then every kept grasp scoring at least the 50th best score;
5-6. judge each grasp by the *protocol* (:class:`Protocol`), -1 for any failure:

   ``"panda-hull"`` (the default since 2026-12-16): the Franka hand as PyBullet collides it. Collision:
   the open hand's convex hulls (those of ``pybullet_data``'s ``hand.obj`` and ``finger.obj``,
   :mod:`dyngrasp.panda_hulls`) overlap any object (1.5 mm surface samples and inside tests) or sink into
   the table deeper than the physics trial tolerates, with PyBullet's 1 mm contact margins. Contacts: the
   flat-pad model of :mod:`dyngrasp.labels.pad_contacts`, its rays on the finger hull's inner face (first
   touch anywhere on each pad, the pad normal as the contact normal; a jaw that touches nothing is empty).
   It meets the physics targets on a fresh sample of PyBullet trials (``benchmarks/physics_agreement.py``,
   BENCHMARKS.md).

   ``"panda"`` (the default until 2026-12-16): the hand as boxes. Collision: a model point (8 mm) of any
   object inside the finger or hand-body boxes (:func:`panda_box_test`, opening capped at 0.08 m), or a
   box corner more than 3 mm below the table top. Contacts: the same flat pads on a flat 4.62 cm face.

   ``"graspnet"``: graspnetAPI's as published. Point-box collision / empty test of its evaluation
   gripper (height 0.02, finger width 0.01, palm 0.02 behind ``t``) against all model points plus a
   1 x 1 x 0.05 m table slab below the table plane, cropped to the object's box +- 5 cm; fewer than 10
   points in the closing region = empty. Force closure by
   :func:`dyngrasp.labels.antipodal.antipodal_scores` in the object frame (closing line through the
   fingertips ``t + depth x``, opening = the grasp's width, face normals at the line's hits).

   Either way the score is the smallest mu of {0.2, ..., 1.2} at which the two contacts are in force
   closure (Nguyen), else -1;
7. sort by confidence; P@k(mu) = #{top-k with 0 < score <= mu} / k for k = 1..50 (missing
   grasps count as failures).

AP = mean over mu, k, images and scenes; AP0.8 / AP0.4 restrict to one mu column. Reported in
percent. Numbers are comparable between methods under this implementation only, never with
published GraspNet-1Billion results (different objects, mesh normals instead of SDF gradients).

Simulator-free: the test scenes are loaded lazily from :mod:`envs.datasets` in :func:`eval_split`.
"""

from __future__ import annotations

import functools
import sys
import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from ..geometry import RGBDFrame, invert_transform, transform_points
from ..grasps import GraspSet
from ..grippers import GRASPNET_EVAL
from ..panda_hand import panda_box_test
from ..panda_hulls import SceneSolid, hull_collision, hull_pad, hull_penetration
from ..sensor_model import SENSORS, stereo_depth

__all__ = [
    "MU_LIST", "TOP_K", "eval_image", "grasp_scores", "eval_scene", "eval_split", "precision_at_k", "gripper_box_test",
    "model_points", "table_points", "summarize_accuracy", "make_detector", "DETECTORS", "panda_box_test",
    "Protocol", "PROTOCOLS", "PANDA_PROTOCOL", "PANDA_HULL_PROTOCOL", "GRASPNET_PROTOCOL", "DEFAULT_PROTOCOL",
    "get_protocol",
]

MU_LIST = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)  # friction coefficients, columns of the accuracy array
TOP_K = 50  # P@k for k = 1..TOP_K; at most ~TOP_K grasps per image are evaluated
TOP_K_PER_OBJECT = 10
MAX_WIDTH = 0.10  # m, widths are clipped to [0, MAX_WIDTH]
NMS_TRANSLATION = 0.03  # m
NMS_ROTATION = np.deg2rad(30.0)  # rad
VOXEL = 0.008  # m, model point voxel size
EMPTY_THRESH = 10  # points in the closing region
OUTLIER = 0.05  # m, scene crop margin around each object's box
GRIPPER_HEIGHT = 0.02  # m (evaluation gripper, hard-coded in graspnetAPI)
FINGER_WIDTH = 0.01  # m
DEPTH_BASE = 0.02  # m, palm plate starts this far behind t
TABLE_SIZE = (1.0, 1.0, 0.05)  # m, slab below the table plane
TABLE_GRID = 0.008  # m
DETECTORS = ("oracle", "random", "heuristic", "rngnet", "cgn")


# ---------------------------------------------------------------------- scene geometry
def voxel_downsample(points: np.ndarray, voxel: float = VOXEL) -> np.ndarray:
    """Centroids of the points in each occupied voxel (like Open3D's ``voxel_down_sample``), in voxel order."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(points) == 0:
        return points
    origin = points.min(axis=0) - voxel / 2.0
    keys = np.floor((points - origin) / voxel).astype(np.int64)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, inv, counts = np.unique(flat, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inv, points)
    return sums / counts[:, None]


def _mesh_model_points(mesh: trimesh.Trimesh, seed: int, voxel: float = VOXEL) -> np.ndarray:
    area = float(mesh.area)
    count = int(np.clip(area / (0.0015 ** 2), 2000, 200_000))  # dense: ~1.5 mm spacing before voxelisation
    pts, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return voxel_downsample(np.asarray(pts, dtype=float), voxel)


@functools.lru_cache(maxsize=512)
def model_points(catalogue_name: str) -> np.ndarray:
    """Model points (P, 3) of a catalogue object in its body frame (m): surface samples at 8 mm voxels."""
    from ..objects import get_object

    mesh = get_object(catalogue_name).mesh()
    pts = _mesh_model_points(mesh, zlib.crc32(catalogue_name.encode()))
    pts.flags.writeable = False
    return pts


@functools.lru_cache(maxsize=512)
def _catalogue_caster(catalogue_name: str):
    from ..labels.antipodal import MeshCaster
    from ..objects import get_object

    return MeshCaster(get_object(catalogue_name).mesh())


def table_points() -> np.ndarray:
    """The table slab (Q, 3) in the table frame (z up, top plane at z = 0): graspnetAPI's
    ``create_table_points(1, 1, 0.05, dx=-0.5, dy=-0.5, dz=-0.05, grid=0.008)``."""
    lx, ly, lz = TABLE_SIZE
    xs = np.linspace(0.0, lx, int(lx / TABLE_GRID)) - lx / 2
    ys = np.linspace(0.0, ly, int(ly / TABLE_GRID)) - ly / 2
    zs = np.linspace(0.0, lz, int(lz / TABLE_GRID)) - lz
    g = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), axis=-1)
    return g.reshape(-1, 3)


@functools.lru_cache(maxsize=512)
def _dense_points(catalogue_name: str) -> np.ndarray:
    from ..objects import get_object

    pts = _mesh_model_points(get_object(catalogue_name).mesh(), zlib.crc32(catalogue_name.encode()), HULL_VOXEL)
    pts.flags.writeable = False
    return pts


@dataclass
class _Model:
    points: np.ndarray  # (P, 3) object frame
    caster: Any  # MeshCaster
    dense: Any = None  # () -> (Q, 3) object-frame surface samples at HULL_VOXEL, for the hull test


def _scene_models(scene: dict[str, Any]) -> list[_Model]:
    """Object models of a scene: from ``scene["meshes"]`` (list of trimesh, body frames) when given
    (tests, custom scenes), else from the catalogue names."""
    if scene.get("meshes") is not None:
        from ..labels.antipodal import MeshCaster

        return [_Model(_mesh_model_points(m, i), MeshCaster(m),
                       functools.partial(_mesh_model_points, m, i, HULL_VOXEL)) for i, m in enumerate(scene["meshes"])]
    return [_Model(model_points(str(n)), _catalogue_caster(str(n)), functools.partial(_dense_points, str(n)))
            for n in scene["object_catalogue"]]


_RAY = np.array([0.3, 0.5, 0.81])  # any direction works for the parity of a closed mesh


def _solids(geo: dict[str, Any], models: list[_Model]) -> list[SceneSolid]:
    """The scene's objects for :func:`hull_penetration`, camera frame (built once per image)."""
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


# ---------------------------------------------------------------------- gripper test
def gripper_box_test(points: np.ndarray, translations: np.ndarray, rotations: np.ndarray, widths: np.ndarray,
                     depths: np.ndarray, height: float = GRIPPER_HEIGHT, finger_width: float = FINGER_WIDTH,
                     depth_base: float = DEPTH_BASE, chunk: int = 4_000_000) -> tuple[np.ndarray, np.ndarray]:
    """graspnetAPI's point-box gripper test of N grasps against points (P, 3), same frame (m).

    In each gripper frame: fingers x in (-depth_base, depth), |y| in (w/2, w/2 + finger_width),
    |z| < height/2; palm x in (-depth_base - finger_width, -depth_base), |y| < w/2 + finger_width.
    Returns ``collision`` (N,) bool (a point inside a finger or the palm) and ``inner`` (N,) int,
    the number of points in the closing region (x in (-depth_base, depth), |y| <= w/2, |z| < height/2).
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    n = len(translations)
    collision = np.zeros(n, dtype=bool)
    inner = np.zeros(n, dtype=np.int64)
    if n == 0 or len(points) == 0:
        return collision, inner
    step = max(1, chunk // max(len(points), 1))
    for s in range(0, n, step):
        t, R = translations[s:s + step], rotations[s:s + step]
        w = widths[s:s + step, None] / 2.0
        d = depths[s:s + step, None]
        local = np.einsum("npk,nkj->npj", points[None] - t[:, None], R)  # (points - t) @ R: gripper frame
        x, y, z = local[..., 0], local[..., 1], local[..., 2]
        in_z = np.abs(z) < height / 2.0
        in_x = (x > -depth_base) & (x < d)
        left = (y > -(w + finger_width)) & (y < -w)
        right = (y < w + finger_width) & (y > w)
        palm = (x > -(depth_base + finger_width)) & (x < -depth_base) & (y > -(w + finger_width)) & \
            (y < w + finger_width)
        hit = in_z & ((in_x & (left | right)) | palm)
        collision[s:s + step] = hit.any(axis=1)
        inner[s:s + step] = (in_z & in_x & (y >= -w) & (y <= w)).sum(axis=1)
    return collision, inner


PANDA_OUTLIER = 0.15  # m, scene crop margin for the Panda model (the hand is 20 cm wide)
COLLISION_MODELS = ("graspnet", "panda", "panda_hull")
HULL_VOXEL = 0.0015  # m, surface samples of the objects for the hull test
CONTACT_MODELS = ("pad", "line", "line_pads")


@dataclass(frozen=True)
class Protocol:
    """How a grasp is judged (steps 5-6 of the module docstring).

    ``collision_model``: ``"panda"`` (the Panda hand's finger and hand-body boxes, :func:`panda_box_test`,
    scene crop +- 15 cm), ``"panda_hull"`` (the convex hulls PyBullet collides the hand with, against 1.5 mm
    surface samples and the inside of every object and the exact table plane, with PyBullet's contact
    margins and the physics trial's 2 mm tolerance: :func:`dyngrasp.panda_hulls.hull_collision`) or
    ``"graspnet"`` (graspnetAPI's small evaluation gripper, :func:`gripper_box_test`).
    ``contact_model``: ``"pad"`` (flat finger pads, :mod:`dyngrasp.labels.pad_contacts`: a jaw that touches
    nothing is empty), ``"line"`` (graspnetAPI's central line) or ``"line_pads"`` (central line plus pad and
    palm checks, the label generator's model). ``empty_thresh``: a grasp with fewer model points in
    graspnetAPI's closing region is empty (graspnetAPI: 10; 0 = no point-count rule)."""

    name: str
    collision_model: str
    contact_model: str
    empty_thresh: int

    def __post_init__(self) -> None:
        if self.collision_model not in COLLISION_MODELS:
            raise ValueError(f"unknown collision_model {self.collision_model!r}; expected one of {COLLISION_MODELS}")
        if self.contact_model not in CONTACT_MODELS:
            raise ValueError(f"unknown contact_model {self.contact_model!r}; expected one of {CONTACT_MODELS}")
        if self.empty_thresh < 0:
            raise ValueError(f"empty_thresh must be >= 0, got {self.empty_thresh}")


#: The default: the Panda that the environments simulate (closer to physics than graspnetAPI's, BENCHMARKS.md).
PANDA_PROTOCOL = Protocol("panda", "panda", "pad", 0)
#: The Panda hand as PyBullet collides it (its convex hulls, not boxes) and the same flat pads.
PANDA_HULL_PROTOCOL = Protocol("panda-hull", "panda_hull", "pad", 0)
#: graspnetAPI's protocol as published (its evaluation gripper and central-line contacts).
GRASPNET_PROTOCOL = Protocol("graspnet", "graspnet", "line", EMPTY_THRESH)
PROTOCOLS = {p.name: p for p in (PANDA_PROTOCOL, PANDA_HULL_PROTOCOL, GRASPNET_PROTOCOL)}
#: What eval-ap and eval_split use unless told otherwise (since 2026-12-16: it meets the physics targets).
DEFAULT_PROTOCOL = PANDA_HULL_PROTOCOL.name


def get_protocol(protocol: str | Protocol) -> Protocol:
    """A :class:`Protocol` by name (``panda``, ``graspnet``) or itself."""
    if isinstance(protocol, Protocol):
        return protocol
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; expected one of {', '.join(PROTOCOLS)}")
    return PROTOCOLS[protocol]


def _scene_geometry(scene: dict[str, Any], view: int, models: list[_Model]) -> dict[str, Any]:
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


def _judge(g: GraspSet, i: int, geo: dict[str, Any], caster: Any, T_obj_cam: np.ndarray,
           protocol: Protocol, models: list[_Model] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(collision, empty, mu) (N,) of camera-frame grasps ``g`` assigned to object ``i`` (mesh ``caster``),
    under ``protocol``, with the scene geometry ``geo`` of :func:`_scene_geometry`; mu = -1 for every
    failure."""
    from ..labels.antipodal import antipodal_scores
    from ..labels.pad_contacts import PANDA_PAD, pad_scores

    obj_pts = geo["points"][i]
    if protocol.collision_model == "panda":
        lo, hi = obj_pts.min(axis=0) - PANDA_OUTLIER, obj_pts.max(axis=0) + PANDA_OUTLIER
        objs = geo["object_points"]
        wide = objs[((objs > lo) & (objs < hi)).all(axis=1)]
        col = panda_box_test(wide, g.translations, g.rotations, g.widths, g.depths, table=geo["table_plane"])
    elif protocol.collision_model == "panda_hull":
        if models is None:
            raise ValueError("the panda_hull collision model needs the scene's object models")
        pen_obj, pen_table = hull_penetration(g.translations, g.rotations, g.widths, g.depths,
                                              _solids(geo, models), table=geo["table_plane"])
        col = hull_collision(pen_obj, pen_table)
    empty = np.zeros(len(g), dtype=bool)
    if protocol.collision_model == "graspnet" or protocol.empty_thresh > 0:
        lo, hi = obj_pts.min(axis=0) - OUTLIER, obj_pts.max(axis=0) + OUTLIER
        scene_pts = geo["scene_points"]
        crop = scene_pts[((scene_pts > lo) & (scene_pts < hi)).all(axis=1)]
        col_g, inner = gripper_box_test(crop, g.translations, g.rotations, g.widths, g.depths)
        if protocol.collision_model == "graspnet":
            col = col_g
        empty = inner < protocol.empty_thresh
    mu = np.full(len(g), -1.0)
    ok = np.nonzero(~(col | empty))[0]
    if len(ok):
        g_obj = g[ok].transformed(T_obj_cam, "object")
        if protocol.contact_model == "pad":
            res = pad_scores(caster, g_obj, hull_pad() if protocol.collision_model == "panda_hull" else PANDA_PAD,
                             MU_LIST)
            col[ok] |= res.collision
            empty[ok] |= ~res.valid & ~res.collision
        else:
            res = antipodal_scores(caster, g_obj, GRASPNET_EVAL, MU_LIST, pads=protocol.contact_model == "line_pads")
        mu[ok] = res.mu
    return col, empty, mu


# ---------------------------------------------------------------------- precision
def precision_at_k(scores: np.ndarray, mus: Sequence[float] = MU_LIST, top_k: int = TOP_K) -> np.ndarray:
    """(top_k, len(mus)) P@k: ``scores`` (sorted by confidence, descending) are the grasps' smallest
    force-closure mu (-1 = failure); the denominator is k even when fewer grasps exist."""
    scores = np.asarray(scores, dtype=float)[:top_k]
    mus = np.asarray(mus, dtype=float)
    good = (scores[:, None] > 0) & (scores[:, None] <= mus[None] + 1e-9)  # (n, M)
    cum = np.zeros((top_k, len(mus)))
    if len(scores):
        c = np.cumsum(good, axis=0)
        cum[:len(scores)] = c
        cum[len(scores):] = c[-1]
    return cum / np.arange(1, top_k + 1)[:, None]


# ---------------------------------------------------------------------- per image
def eval_image(grasps: GraspSet, scene: dict[str, Any], view: int, *, protocol: str | Protocol = DEFAULT_PROTOCOL,
               return_details: bool = False):
    """Accuracy array (50, 6) (k = 1..50 by mu in ``MU_LIST``, fractions) of camera-frame ``grasps``
    on image ``view`` of ``scene`` (a dict from :func:`envs.datasets.build_test_scene`).

    ``protocol`` (:class:`Protocol` or a name of :data:`PROTOCOLS`) says how steps 5-6 judge a grasp:
    ``"panda"`` (default; the simulated Panda hand and its flat pads, closer to physics than graspnetAPI's,
    ``benchmarks/physics_agreement.py``) or ``"graspnet"`` (graspnetAPI's as published). With
    ``return_details`` also returns
    a dict with the evaluated grasps (``grasps``, camera frame, by descending confidence), their
    ``object`` index, ``collision``, ``empty`` and ``mu`` (-1 = failure).
    """
    protocol = get_protocol(protocol)
    acc = np.zeros((TOP_K, len(MU_LIST)))
    details: dict[str, Any] = {"grasps": GraspSet.empty("camera"), "object": np.zeros(0, int),
                               "collision": np.zeros(0, bool), "empty": np.zeros(0, bool), "mu": np.zeros(0)}
    models = _scene_models(scene) if len(grasps) else []
    if len(grasps) == 0 or not models:
        return (acc, details) if return_details else acc
    if grasps.frame != "camera":
        raise ValueError(f"eval_image needs camera-frame grasps, got frame={grasps.frame!r}")
    # 1-2. width clip and NMS
    g = GraspSet(grasps.translations, grasps.rotations, np.clip(grasps.widths, 0.0, MAX_WIDTH), grasps.depths,
                 grasps.scores, grasps.object_ids, "camera", grasps.heights)
    g = g.nms(NMS_TRANSLATION, NMS_ROTATION)
    # 3. nearest model point
    geo = _scene_geometry(scene, view, models)
    pts = geo["points"]
    owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(pts)])
    _, nearest = cKDTree(np.concatenate(pts)).query(g.translations)
    obj_of = owner[nearest]
    # 4. top 10 per object, then the 50th best score
    per_obj = []
    for i in range(len(models)):
        idx = np.nonzero(obj_of == i)[0]
        per_obj.append(idx[np.argsort(-g.scores[idx], kind="stable")][:TOP_K_PER_OBJECT])
    cand = np.concatenate(per_obj)
    ranked = np.sort(g.scores[cand])[::-1]
    min_score = ranked[min(TOP_K, len(ranked)) - 1]
    per_obj = [idx[g.scores[idx] >= min_score] for idx in per_obj]
    # 5-6. collision/empty on the scene points, force closure on the object mesh
    sel, mu, col_all, emp_all = [], [], [], []
    for i, idx in enumerate(per_obj):
        if len(idx) == 0:
            continue
        col, empty, score = _judge(g[idx], i, geo, models[i].caster, invert_transform(geo["T_cam_obj"][i]),
                                   protocol, models)
        sel.append(idx)
        mu.append(score)
        col_all.append(col)
        emp_all.append(empty)
    sel_a, mu_a = np.concatenate(sel), np.concatenate(mu)
    # 7. scene-level ranking and P@k
    order = np.argsort(-g.scores[sel_a], kind="stable")
    acc = precision_at_k(mu_a[order])
    if return_details:
        details = {"grasps": g[sel_a[order]], "object": obj_of[sel_a[order]],
                   "collision": np.concatenate(col_all)[order], "empty": np.concatenate(emp_all)[order],
                   "mu": mu_a[order]}
        return acc, details
    return acc


def grasp_scores(grasps: GraspSet, scene: dict[str, Any], view: int, *,
                 protocol: str | Protocol = DEFAULT_PROTOCOL) -> dict[str, np.ndarray]:
    """Per-grasp scores of camera-frame ``grasps`` on image ``view`` of ``scene``, in input order: the
    steps of :func:`eval_image` that act on one grasp (width clip, nearest-model-point object, collision
    and empty test, force closure) without NMS or the top-k cut. Returns ``object`` (N,) int,
    ``collision`` and ``empty`` (N,) bool and ``mu`` (N,) (the smallest passing mu of ``MU_LIST``, -1 =
    failure). On the grasps ``eval_image(..., return_details=True)`` returns it gives the same values
    (with the same ``protocol``)."""
    protocol = get_protocol(protocol)
    n = len(grasps)
    out = {"object": np.full(n, -1, dtype=np.int64), "collision": np.zeros(n, bool), "empty": np.zeros(n, bool),
           "mu": np.full(n, -1.0)}
    models = _scene_models(scene) if n else []
    if n == 0 or not models:
        return out
    if grasps.frame != "camera":
        raise ValueError(f"grasp_scores needs camera-frame grasps, got frame={grasps.frame!r}")
    g = GraspSet(grasps.translations, grasps.rotations, np.clip(grasps.widths, 0.0, MAX_WIDTH), grasps.depths,
                 grasps.scores, grasps.object_ids, "camera", grasps.heights)
    geo = _scene_geometry(scene, view, models)
    pts = geo["points"]
    owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(pts)])
    _, nearest = cKDTree(np.concatenate(pts)).query(g.translations)
    out["object"] = owner[nearest]
    for i in np.unique(out["object"]):
        idx = np.nonzero(out["object"] == i)[0]
        out["collision"][idx], out["empty"][idx], out["mu"][idx] = _judge(
            g[idx], i, geo, models[i].caster, invert_transform(geo["T_cam_obj"][i]), protocol, models)
    return out


def summarize_accuracy(acc: np.ndarray) -> dict[str, float]:
    """AP, AP0.8, AP0.4 (percent) and AP per mu of accuracy arrays (..., 50, 6)."""
    acc = np.asarray(acc, dtype=float).reshape(-1, TOP_K, len(MU_LIST))
    if len(acc) == 0:
        return {"AP": 0.0, "AP0.8": 0.0, "AP0.4": 0.0, "AP_mu": {str(m): 0.0 for m in MU_LIST}}
    col = 100.0 * acc.mean(axis=(0, 1))
    return {"AP": float(100.0 * acc.mean()), "AP0.8": float(col[MU_LIST.index(0.8)]),
            "AP0.4": float(col[MU_LIST.index(0.4)]), "AP_mu": {str(m): float(c) for m, c in zip(MU_LIST, col)}}


# ---------------------------------------------------------------------- scenes and splits
def scene_frame(scene: dict[str, Any], view: int) -> RGBDFrame:
    """The RGB-D frame of image ``view`` of a test scene."""
    return RGBDFrame(scene["rgb"][view], scene["depth"][view], scene["K"][view], scene["T_world_cam"][view])


def noisy_frame(frame: RGBDFrame, sigma: float, seed: int) -> RGBDFrame:
    """``frame`` with Gaussian depth noise of ``sigma`` m on its valid pixels (seeded; 0 stays 0)."""
    if sigma <= 0:
        return frame
    rng = np.random.default_rng(seed)
    d = frame.depth.astype(np.float32)
    valid = d > 0
    d = np.where(valid, d + rng.normal(0.0, sigma, d.shape).astype(np.float32), 0.0)
    return RGBDFrame(frame.rgb, np.maximum(d, 0.0).astype(np.float32), frame.K, frame.T_world_cam, frame.stamp)


def sensor_frame(frame: RGBDFrame, sensor: str, seed: int) -> RGBDFrame:
    """``frame`` as ``sensor`` sees it: ``ideal`` (unchanged) or ``stereo`` (the active-stereo camera model of
    :mod:`dyngrasp.sensor_model`, seeded)."""
    if sensor == "ideal":
        return frame
    if sensor != "stereo":
        raise ValueError(f"sensor must be one of {', '.join(SENSORS)}, got {sensor!r}")
    d = stereo_depth(frame.depth, frame.K, np.random.default_rng([seed, 7]), rgb=frame.rgb)
    return RGBDFrame(frame.rgb, d, frame.K, frame.T_world_cam, frame.stamp)


def eval_scene(detector: Any, scene: dict[str, Any], views: Sequence[int] | None = None,
               protocol: str | Protocol = DEFAULT_PROTOCOL, depth_noise: float = 0.0,
               sensor: str = "ideal") -> tuple[np.ndarray, float]:
    """Accuracy arrays (V, 50, 6) of ``detector`` on the views of one scene and the seconds spent in ``detect``.

    A detector with ``set_scene`` (the oracle) is given the scene's ground-truth object poses
    ``{object index: (catalogue name, T_world_obj 4x4)}`` before each view. depth_noise: sigma (m) of
    Gaussian noise added to the depth the detector sees (seeded by scene seed and view). sensor: ``ideal`` or
    ``stereo`` (:func:`sensor_frame`, applied before the noise)."""
    views = range(len(scene["T_world_cam"])) if views is None else views
    out, t_det = [], 0.0
    for v in views:
        if hasattr(detector, "set_scene"):
            detector.set_scene({i: (str(n), np.asarray(T)) for i, (n, T) in
                                enumerate(zip(scene["object_catalogue"], scene["T_world_obj"]))})
        t0 = time.perf_counter()
        seed = int(scene["seed"]) * 16 + v
        grasps = detector.detect(noisy_frame(sensor_frame(scene_frame(scene, v), sensor, seed), depth_noise, seed))
        t_det += time.perf_counter() - t0
        if grasps.frame != "camera":
            raise ValueError(f"{type(detector).__name__}.detect returned frame={grasps.frame!r}; expected 'camera'")
        out.append(eval_image(grasps, scene, v, protocol=protocol))
    return np.stack(out) if out else np.zeros((0, TOP_K, len(MU_LIST))), t_det


def make_detector(name: str, seed: int = 0, options: dict[str, Any] | None = None) -> Any:
    """A detector by name: ``oracle``, ``random``, ``heuristic``, ``rngnet`` or ``cgn`` (imported lazily);
    ``options`` are keyword arguments of the RNGNet detector (checkpoint, patch_size, backend, ...) or of
    :class:`~dyngrasp.detection.cgn.CGNDetector` (which needs the optional extra ``cgn``)."""
    if name == "oracle":
        from ..detection.oracle import OracleDetector

        return OracleDetector()
    if name == "random":
        from ..detection.random_detector import RandomDetector

        return RandomDetector(seed=seed)
    if name == "heuristic":
        from ..detection.heuristic import HeuristicDetector

        return HeuristicDetector(seed=seed)
    if name == "rngnet":
        from ..rngnet.detector import RNGNetDetector

        return RNGNetDetector(seed=seed, **(options or {}))
    if name == "cgn":
        from ..detection.cgn import CGNDetector

        return CGNDetector(seed=seed, **(options or {}))
    raise ValueError(f"unknown detector {name!r}; expected one of {', '.join(DETECTORS)}")


def eval_split(detector: Any, split: str, scenes: int = 30, *, views: int = 4, root: str | None = None,
               width: int = 640, height: int = 360, protocol: str | Protocol = DEFAULT_PROTOCOL, progress: bool = True,
               depth_noise: float = 0.0, sensor: str = "ideal") -> dict[str, Any]:
    """GraspNet-style AP of ``detector`` (an object with ``detect`` or a name, see :func:`make_detector`)
    on the first ``scenes`` test scenes of ``split`` (``seen``/``similar``/``novel``, or ``all`` = the
    three together). Scenes are built and cached on demand (:class:`envs.datasets.TestSet`).

    Returns ``detector``, ``split``, ``scenes``, ``images``, ``AP``, ``AP0.8``, ``AP0.4`` (percent),
    ``AP_mu`` (percent per mu), ``per_scene`` (split, index, seed, images, AP, AP0.8, AP0.4,
    ``detect_s``), ``testset`` (the scene fingerprint per split), ``wall_time_s`` and ``detect_time_s``."""
    from tqdm import tqdm

    from envs.datasets import TEST_SPLITS, VAL_SPLIT, TestSet

    if split != "all" and split not in (*TEST_SPLITS, VAL_SPLIT):
        raise ValueError(f"unknown split {split!r}; expected one of {', '.join(TEST_SPLITS)}, all, {VAL_SPLIT}")
    name = detector if isinstance(detector, str) else getattr(detector, "name", type(detector).__name__)
    det = make_detector(detector) if isinstance(detector, str) else detector
    protocol = get_protocol(protocol)
    splits = TEST_SPLITS if split == "all" else (split,)
    jobs = [(s, i) for s in splits for i in range(scenes)]
    sets = {s: TestSet(s, root=root, scenes=scenes, views=views, width=width, height=height) for s in splits}
    t0 = time.perf_counter()
    accs, per_scene, t_det = [], [], 0.0
    bar = tqdm(jobs, desc=f"AP {name} {split}", unit="scene", disable=not progress, file=sys.stderr,
               dynamic_ncols=True)
    for s, i in bar:
        scene = sets[s][i]
        acc, td = eval_scene(det, scene, protocol=protocol, depth_noise=depth_noise, sensor=sensor)
        t_det += td
        accs.append(acc)
        summ = summarize_accuracy(acc)
        per_scene.append({"split": s, "index": i, "seed": int(scene["seed"]), "images": len(acc),
                          "AP": summ["AP"], "AP0.8": summ["AP0.8"], "AP0.4": summ["AP0.4"], "detect_s": td})
        bar.set_postfix(AP=f"{summarize_accuracy(np.concatenate(accs))['AP']:.1f}")
    allacc = np.concatenate(accs) if accs else np.zeros((0, TOP_K, len(MU_LIST)))
    summ = summarize_accuracy(allacc)
    return {"detector": name, "split": split, "scenes": len(jobs), "images": int(len(allacc)),
            "AP": summ["AP"], "AP0.8": summ["AP0.8"], "AP0.4": summ["AP0.4"], "AP_mu": summ["AP_mu"],
            "views": views, "resolution": [width, height], "protocol": protocol.name, "depth_noise": depth_noise,
            "sensor": sensor, "testset": {s: sets[s].fingerprint for s in splits}, "per_scene": per_scene,
            "wall_time_s": time.perf_counter() - t0, "detect_time_s": t_det}
