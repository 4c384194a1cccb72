"""Training data of RNGNet: rendered clutter scenes of *seen* objects with scene-level grasp labels.

``build_dataset`` writes shards ``shard_XXXX.npz`` under a folder (resumable: finished shards are
skipped). Each holds I images (V views of S scenes) with:

* ``rgb`` uint8 (I, H, W, 3), ``depth`` float16 (I, H, W) clean depth (m), ``K`` (I, 3, 3)
* ``grasp_t`` float32 (G, 3), ``grasp_R`` float32 (G, 3, 3), ``grasp_w`` float32 (G,), ``grasp_score`` (G,),
  ``grasp_image`` int32 (G,): camera-frame ground truth (score = 1.1 - mu, mu <= ``max_mu``,
  depth 0.02 m, approach away from the camera)
* ``cand_uv`` int16 (C, 2), ``cand_image`` int32 (C,), ``cand_kind`` int8 (C,): candidate patch-centre
  pixels; kind 2 = within alpha of a label, 1 = on an object, 0 = elsewhere in the workspace.

Cameras: 0.35-1.0 m from the workspace centre, elevation 30-85 degrees, any azimuth, roll +-30 degrees.
Scenes come from a :class:`SceneRenderer` the caller passes in (the composition root passes
``envs.datasets.render_clutter_scene``, PyBullet); this module never imports ``envs``.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import RGBDFrame, look_at
from ..grasps import GraspSet
from ..grippers import PANDA, GripperSpec
from ..pointcloud import deproject_pixels

__all__ = ["DataConfig", "SceneRenderer", "build_dataset", "training_object_pool", "load_shards",
           "train_camera_poses"]

DISTANCE = (0.35, 1.0)
ELEVATION_DEG = (30.0, 85.0)
ROLL_DEG = 30.0
LABEL_DEPTH = 0.02


class DataConfig(dict):
    """Plain-dict settings of a dataset build (saved as ``data.json`` beside the shards)."""


class SceneRenderer(Protocol):
    """What renders a training scene: ``render(objects, seed, camera_poses, width, height)`` settles the catalogue
    objects ``objects`` (drawn with env seed ``seed``) on the table and renders them from the cameras
    ``camera_poses(rng, workspace_centre)`` returns, as ``envs.datasets.render_clutter_scene`` does. Returns the
    scene dict of ``envs.datasets.build_test_scene`` (``rgb``, ``depth``, ``seg``, ``K``, ``T_world_cam``,
    ``T_world_obj``, ``object_catalogue``, ...)."""

    def __call__(self, objects: list[str], seed: int,
                 camera_poses: Callable[[np.random.Generator, np.ndarray], list[np.ndarray]], width: int,
                 height: int) -> dict[str, Any]: ...


def train_camera_poses(rng: np.random.Generator, centre: np.ndarray, views: int) -> list[np.ndarray]:
    """``views`` random T_world_cam looking at the workspace, see the module doc."""
    out = []
    for _ in range(views):
        az = rng.uniform(0.0, 2 * np.pi)
        el = np.deg2rad(rng.uniform(*ELEVATION_DEG))
        dist = rng.uniform(*DISTANCE)
        target = centre + np.array([*rng.uniform(-0.08, 0.08, 2), 0.0])
        eye = target + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        T = look_at(eye, target)
        roll = np.deg2rad(rng.uniform(-ROLL_DEG, ROLL_DEG))
        c, s = np.cos(roll), np.sin(roll)
        T[:3, :3] = T[:3, :3] @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        out.append(T)
    return out


def training_object_pool(gripper: GripperSpec = PANDA, cache_dir: str | None = None,
                         limit: int | None = None) -> list[str]:
    """Seen-split objects whose labels are cached (training never sees similar or novel objects)."""
    from ..labels.object_labels import cached_path
    from ..objects import get_object, object_names

    names = object_names("seen")
    out = []
    for n in names:
        if cached_path(get_object(n), gripper, cache_dir).exists():
            out.append(n)
        if limit and len(out) >= limit:
            break
    return out


LABEL_PROTOCOLS = ("graspnet", "panda", "panda-hull")


def _scene_labels(scene: dict[str, Any], gripper: GripperSpec, max_mu: float,
                  cache_dir: str | None, protocol: str = "graspnet") -> tuple[np.ndarray, ...]:
    """World-frame ground truth of a scene: collision-free grasps (other objects and the table), filtered to
    depth 0.02 m, mu <= max_mu and the gripper's width. Visibility is per view (:func:`_view_labels`).

    ``protocol`` says what mu and "collision-free" mean, as the AP evaluator's protocols do:
    ``graspnet``, the object labels' own central-line mu and the gripper's finger and palm boxes;
    ``panda``, additionally the mu of the flat-pad contact model (:func:`dyngrasp.labels.pad_contacts.pad_scores`)
    and no collision of the Franka hand (:func:`dyngrasp.panda_hand.panda_box_test`, fingers and hand body)
    with any object's model points or the table; ``panda-hull``, as ``panda`` but the mu of the pads on the
    finger hull's face (:func:`dyngrasp.panda_hulls.hull_pad`, the AP's default protocol). Its collision
    test stays the hand's boxes, which circumscribe the hulls: a label it keeps is free under both."""
    from ..labels.scene_labels import scene_grasps

    if protocol not in LABEL_PROTOCOLS:
        raise ValueError(f"label protocol must be one of {', '.join(LABEL_PROTOCOLS)}, got {protocol!r}")

    frame = RGBDFrame(scene["rgb"][0], scene["depth"][0], scene["K"][0], np.eye(4))
    poses = {i: (str(n), np.asarray(T)) for i, (n, T) in enumerate(zip(scene["object_catalogue"],
                                                                      scene["T_world_obj"]))}
    g = scene_grasps(poses, frame, gripper, table_z=0.0, visible_radius=None, cache_dir=cache_dir,
                     max_per_object=3000)
    if len(g):
        first_mu = max_mu if protocol == "graspnet" else 1.2  # the pad model may pass what the central line fails
        keep = (np.abs(g.depths - LABEL_DEPTH) < 0.004) & (g.scores >= 1.1 - first_mu - 1e-6) & \
               (g.widths <= gripper.max_width)
        g = g[np.nonzero(keep)[0]]
    if protocol in ("panda", "panda-hull") and len(g):
        from ..panda_hulls import hull_pad

        g = _panda_rescored(g, poses, gripper, max_mu, hull_pad() if protocol == "panda-hull" else None)
    return g.translations, g.rotations, g.widths, g.scores


def _panda_rescored(g: GraspSet, poses: dict[int, tuple[str, np.ndarray]], gripper: GripperSpec,
                    max_mu: float, pad: Any = None) -> GraspSet:
    """World-frame labels ``g`` (object ids set) rescored with the flat-pad mu of ``pad`` (a
    :class:`~dyngrasp.labels.pad_contacts.PadGeometry`; None: ``PANDA_PAD``) (score 1.1 - mu, kept when
    0 < mu <= max_mu) and without those whose Franka hand hits an object's model points or the table (z = 0)."""
    from ..evaluation.scene_models import model_points
    from ..geometry import invert_transform, transform_points
    from ..labels.antipodal import MeshCaster
    from ..labels.pad_contacts import PANDA_PAD, pad_scores
    from ..objects import get_object
    from ..panda import MAX_OPENING
    from ..panda_hand import panda_box_test

    pad = PANDA_PAD if pad is None else pad
    mu = np.full(len(g), -1.0)
    for oid, (name, T) in poses.items():
        idx = np.nonzero(g.object_ids == oid)[0]
        if len(idx) == 0:
            continue
        go = g[idx].transformed(invert_transform(T), "object")
        mu[idx] = pad_scores(MeshCaster(get_object(name).mesh(), name=name), go, pad).mu
    ok = np.nonzero((mu > 0) & (mu <= max_mu + 1e-6))[0]
    g, mu = g[ok], mu[ok]
    cloud = np.concatenate([transform_points(T, model_points(n)) for n, T in poses.values()])
    table = (np.zeros(3), np.array([0.0, 0.0, 1.0]))
    hit = panda_box_test(cloud, g.translations, g.rotations, g.widths, g.depths, table=table,
                         scale=gripper.max_width / MAX_OPENING)
    free = np.nonzero(~hit)[0]
    g = g[free]
    return GraspSet(g.translations, g.rotations, g.widths, g.depths, 1.1 - mu[free], g.object_ids, g.frame, g.heights)


def _view_labels(world: tuple[np.ndarray, ...], depth: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                 visible: float = 0.02) -> tuple[np.ndarray, ...]:
    """Camera-frame labels of one view: approach away from the camera, grasp point within ``visible`` m of
    an observed point."""
    t, R, w, sc = world
    T = np.linalg.inv(T_world_cam)
    tc = t @ T[:3, :3].T + T[:3, 3]
    Rc = np.einsum("ij,njk->nik", T[:3, :3], R)
    keep = (Rc[:, 2, 0] > 0.05) & (tc[:, 2] > 0)
    vs, us = np.nonzero(depth > 0)
    if len(us) and keep.any():
        sub = np.random.default_rng(0).choice(len(us), size=min(len(us), 60_000), replace=False)
        pts = deproject_pixels(us[sub], vs[sub], depth[vs[sub], us[sub]], K)
        d, _ = cKDTree(pts).query(tc[keep], distance_upper_bound=visible)
        idx = np.nonzero(keep)[0]
        keep[idx[~np.isfinite(d)]] = False
    else:
        keep[:] = False
    return (tc[keep].astype(np.float32), Rc[keep].astype(np.float32), w[keep].astype(np.float32),
            sc[keep].astype(np.float32))


def _candidates(depth: np.ndarray, seg: np.ndarray, K: np.ndarray, grasp_t: np.ndarray, alpha: float,
                rng: np.random.Generator, n: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    vs, us = np.nonzero(depth > 0)
    if len(us) == 0:
        return np.zeros((0, 2), np.int16), np.zeros(0, np.int8)
    fg = seg[vs, us] >= 0
    # half the candidates on objects, half anywhere (the table around them included)
    idx_fg = np.nonzero(fg)[0]
    pick = [rng.choice(len(us), size=min(n // 2, len(us)), replace=False)]
    if len(idx_fg):
        pick.append(idx_fg[rng.choice(len(idx_fg), size=min(n // 2, len(idx_fg)), replace=False)])
    idx = np.unique(np.concatenate(pick))
    u, v = us[idx], vs[idx]
    xyz = deproject_pixels(u, v, depth[v, u], K)
    kind = fg[idx].astype(np.int8)
    if len(grasp_t):
        d, _ = cKDTree(grasp_t).query(xyz, distance_upper_bound=alpha)
        kind[np.isfinite(d)] = 2
    return np.stack([u, v], axis=1).astype(np.int16), kind


def build_dataset(out_dir: str | os.PathLike, render_scene: SceneRenderer, scenes: int = 200, views: int = 6,
                  scenes_per_shard: int = 10, seed: int = 10_000, gripper: GripperSpec = PANDA, max_mu: float = 0.4,
                  object_limit: int | None = None, cache_dir: str | None = None, width: int = 640,
                  height: int = 360, progress: bool = True, worker: tuple[int, int] = (0, 1),
                  label_protocol: str = "graspnet") -> dict[str, Any]:
    """Render (with ``render_scene``, a :class:`SceneRenderer`) and label ``scenes`` training scenes (``views``
    cameras each) into shards; resumable.

    Scene i uses env seed ``seed + i`` (the test sets use hashed seeds, so they never coincide) and
    draws its objects from :func:`training_object_pool`. ``worker=(k, n)`` builds only the shards s with
    s % n == k (run n processes side by side). ``label_protocol``: see :func:`_scene_labels`. Returns a
    summary with images/s."""
    from tqdm import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    meta = out / "data.json"
    pool = json.loads(meta.read_text()).get("pool") if meta.exists() else None  # resume: the same objects
    if not pool:
        pool = training_object_pool(gripper, cache_dir, object_limit)
    if len(pool) < 10:
        raise RuntimeError(f"only {len(pool)} seen objects have cached labels; run `dyngrasp labels build "
                           f"--objects seen` first")
    cfg = {"scenes": scenes, "views": views, "scenes_per_shard": scenes_per_shard, "seed": seed,
           "gripper": gripper.name, "max_mu": max_mu, "objects": len(pool), "width": width, "height": height,
           "distance": DISTANCE, "elevation_deg": ELEVATION_DEG, "roll_deg": ROLL_DEG,
           "label_protocol": label_protocol}
    meta.write_text(json.dumps({**cfg, "pool": pool}, indent=1))
    alpha = gripper.w_ref / 3.0
    k_worker, n_workers = worker
    shards = [s for s in range((scenes + scenes_per_shard - 1) // scenes_per_shard) if s % n_workers == k_worker]
    t0, built, images, labels = time.perf_counter(), 0, 0, 0
    total = sum(min(scenes, (s + 1) * scenes_per_shard) - s * scenes_per_shard for s in shards)
    bar = tqdm(total=total, desc="data", unit="scene", disable=not progress, file=sys.stderr, dynamic_ncols=True)
    for s in shards:
        path = out / f"shard_{s:04d}.npz"
        lo, hi = s * scenes_per_shard, min(scenes, (s + 1) * scenes_per_shard)
        if path.exists():
            bar.update(hi - lo)
            continue
        acc: dict[str, list] = {k: [] for k in ("rgb", "depth", "K", "grasp_t", "grasp_R", "grasp_w", "grasp_score",
                                                "grasp_image", "cand_uv", "cand_image", "cand_kind")}
        n_img = 0
        for i in range(lo, hi):
            rng = np.random.default_rng(seed + i)
            scene = render_scene(pool, seed + i, lambda r, c: train_camera_poses(r, c, views), width, height)
            world = _scene_labels(scene, gripper, max_mu, cache_dir, label_protocol)
            for v in range(len(scene["K"])):
                t, R, w, sc = _view_labels(world, scene["depth"][v], scene["K"][v], scene["T_world_cam"][v])
                uv, kind = _candidates(scene["depth"][v], scene["seg"][v], scene["K"][v], t, alpha, rng)
                acc["rgb"].append(scene["rgb"][v])
                acc["depth"].append(scene["depth"][v].astype(np.float16))
                acc["K"].append(scene["K"][v].astype(np.float32))
                for k, a in (("grasp_t", t), ("grasp_R", R), ("grasp_w", w), ("grasp_score", sc)):
                    acc[k].append(a)
                acc["grasp_image"].append(np.full(len(t), n_img, np.int32))
                acc["cand_uv"].append(uv)
                acc["cand_kind"].append(kind)
                acc["cand_image"].append(np.full(len(uv), n_img, np.int32))
                n_img += 1
                labels += len(t)
            built += 1
            bar.update(1)
        arrays = {k: (np.stack(v) if k in ("rgb", "depth", "K") else np.concatenate(v)) for k, v in acc.items()}
        tmp = path.with_name(f".{path.stem}.tmp.npz")
        np.savez_compressed(tmp, **arrays)
        tmp.replace(path)
        images += n_img
    bar.close()
    wall = time.perf_counter() - t0
    return {**cfg, "built_scenes": built, "images": images, "labels": labels, "wall_s": wall,
            "images_per_s": images / wall if wall > 0 else 0.0}


def load_shards(folder: str | os.PathLike) -> dict[str, np.ndarray]:
    """All shards of a dataset folder concatenated (image indices re-based)."""
    files = sorted(Path(folder).glob("shard_*.npz"))
    if not files:
        raise FileNotFoundError(f"no shard_*.npz in {folder}; run `dyngrasp data build --out {folder}` first")
    parts: dict[str, list] = {}
    base = 0
    for f in files:
        with np.load(f) as d:
            n = len(d["K"])
            for k in d.files:
                a = d[k]
                if k in ("grasp_image", "cand_image"):
                    a = a + base
                parts.setdefault(k, []).append(a)
            base += n
    return {k: np.concatenate(v) for k, v in parts.items()}
