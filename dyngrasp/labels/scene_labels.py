"""Scene-level grasp labels: object labels posed into a scene, filtered by collision and visibility.

Pipeline of :func:`scene_grasps` (GraspNet-1Billion's collision and visibility labels, ``reference/
grasp-eval.md`` §2.1, with the voxel-occupancy test of §2.5):

1. For each object: its cached object labels (:func:`dyngrasp.labels.object_labels.object_labels`),
   held in memory after the first use.
2. Visibility: a grasp is kept only if its grasp point ``t`` (on the object surface) lies within
   ``visible_radius`` of an observed point of the frame (``frame.points_world()``, scipy cKDTree),
   as graspnet-baseline's ``remove_invisible_grasp_points``.
3. Cap: per object, at most ``max_per_object`` visible grasps go on to the collision check: the best
   (lowest mu) first, ties broken by a fixed seeded shuffle (so the kept ones spread over the surface).
   Each is opened wide enough that its fingers clear the object's own surface over the whole finger
   footprint (the evaluation's box model), not only at the contact line; wider than the gripper: dropped.
4. Collision with the other objects and the table: an occupancy grid (world frame, ``voxel`` m pitch)
   holds one bit per object (voxels of its surface samples and its interior), and a grasp of object i
   collides when any template point of the gripper's two finger boxes or palm box (at the grasp's
   width, ``GripperSpec`` geometry) falls in a voxel of another object, or below ``table_z`` (the
   table is the half-space z < table_z, like the 5 cm slab below the table plane of graspnetAPI). With
   ``check_closing_region`` (default) another object inside the closing region (between the fingers)
   also rejects the grasp: the jaws would close on it.

Output: a :class:`GraspSet` in the camera frame of ``frame``, score = 1.1 - mu, object_ids = the
keys of ``object_poses``, sorted by score. No objects or no valid depth gives an empty set.

Cost: about 1-2 s for 10 objects and a 640x480 frame on the 2-core dev machine (labels cached,
``max_per_object=2000``); lower ``max_per_object`` for per-frame use. At most 63 objects per scene.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from ..geometry import RGBDFrame, invert_transform
from ..grasps import GraspSet
from ..grippers import PANDA, GripperSpec
from .antipodal import MeshCaster
from .object_labels import ObjectLabels, _as_mesh, cached_path, object_labels

__all__ = ["scene_grasps", "posed_object_grasps", "OccupancyGrid", "gripper_template", "collides"]

_MAX_CELLS = 30_000_000
_MEMO_SIZE = 256


@dataclass
class _Entry:
    labels: ObjectLabels
    caster: MeshCaster
    rank: np.ndarray  # candidate indices, best (lowest mu) first, ties shuffled


_memo: OrderedDict[tuple[str, str], _Entry] = OrderedDict()


def _entry(obj: Any, gripper: GripperSpec, cache_dir: str | os.PathLike | None,
           label_kw: dict | None = None) -> _Entry:
    label_kw = label_kw or {}
    path = str(cached_path(obj, gripper, cache_dir, **label_kw))
    key = (path, gripper.key())
    e = _memo.get(key)
    if e is not None:
        _memo.move_to_end(key)
        return e
    lab = object_labels(obj, gripper, cache_dir, **label_kw)
    mesh, name = _as_mesh(obj)
    caster = MeshCaster(mesh, name=name)
    rng = np.random.default_rng(0)
    shuffle = rng.permutation(len(lab))
    rank = shuffle[np.argsort(lab.mu[shuffle], kind="stable")]
    e = _Entry(lab, caster, rank)
    _memo[key] = e
    while len(_memo) > _MEMO_SIZE:
        _memo.popitem(last=False)
    return e


def _shell(ranges: list[tuple[float, float, int]]) -> np.ndarray:
    """Points on the surface of a parameter box: each axis (lo, hi, count); (N, 3)."""
    axes = [np.linspace(lo, hi, n) for lo, hi, n in ranges]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    ii = np.stack(np.meshgrid(*[np.arange(len(a)) for a in axes], indexing="ij"), -1).reshape(-1, 3)
    on = ((ii == 0) | (ii == np.array([len(a) - 1 for a in axes]))).any(1)
    return g[on]


def gripper_template(gripper: GripperSpec, depth: float, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points on the surfaces of the gripper boxes in the gripper frame, affine in the width w:
    ``p = p0 + w * q``. Returns p0 (N, 3), q (N, 3) and a part code (N,): 0/1 left/right finger,
    2 palm, 3 closing region (its two faces at z = +-h/2 and its faces at the tips and at the palm;
    its +-y faces are the fingers' inner faces). Occupancy grids hold filled volumes, so box surfaces
    suffice for objects larger than a finger."""
    L, fw, h, pd, wmax = gripper.finger_length, gripper.finger_width, gripper.height, gripper.palm_depth, \
        gripper.max_width

    def cnt(extent: float) -> int:
        return max(int(np.ceil(extent / spacing)) + 1, 2)

    xf, xp, zr = (depth - L, depth, cnt(L)), (depth - L - pd, depth - L, cnt(pd)), (-h / 2, h / 2, cnt(h))
    parts = []
    for code, (xr, yr) in enumerate([(xf, (0.0, fw, cnt(fw))), (xf, (0.0, fw, cnt(fw))),
                                     (xp, (-1.0, 1.0, cnt(wmax + 2 * fw))), (xf, (-1.0, 1.0, cnt(wmax)))]):
        g = _shell([xr, yr, zr])
        if code == 3:  # drop the +-y faces (= finger pads) and keep the interior of the others
            g = g[np.abs(g[:, 1]) < 1.0 - 1e-9]
        p0 = g.copy()
        q = np.zeros_like(g)
        if code == 0:
            p0[:, 1], q[:, 1] = -g[:, 1], -0.5
        elif code == 1:
            p0[:, 1], q[:, 1] = g[:, 1], 0.5
        elif code == 2:
            p0[:, 1], q[:, 1] = g[:, 1] * fw, g[:, 1] / 2
        else:
            p0[:, 1], q[:, 1] = 0.0, g[:, 1] / 2
        parts.append((p0, q, np.full(len(g), code)))
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(3))  # type: ignore[return-value]


def _box_corners(gripper: GripperSpec, depth: float) -> tuple[np.ndarray, np.ndarray]:
    """Corners of the two fingers and the palm, affine in w: p0 (24, 3), q (24, 3)."""
    L, fw, h, pd = gripper.finger_length, gripper.finger_width, gripper.height, gripper.palm_depth
    p0, q = [], []
    for x in (depth - L, depth):
        for z in (-h / 2, h / 2):
            for u, sgn in ((0.0, -1), (fw, -1), (0.0, 1), (fw, 1)):
                p0.append((x, sgn * u, z))
                q.append((0.0, sgn * 0.5, 0.0))
    for x in (depth - L - pd, depth - L):
        for z in (-h / 2, h / 2):
            for sgn in (-1, 1):
                p0.append((x, sgn * fw, z))
                q.append((0.0, sgn * 0.5, 0.0))
    return np.array(p0), np.array(q)


class OccupancyGrid:
    """World-frame voxel grid with one bit per object (up to 63 objects): voxels of surface samples
    and of interior points of each posed mesh. ``pitch`` in metres."""

    def __init__(self, meshes: list[tuple[MeshCaster, np.ndarray]], pitch: float = 0.004, seed: int = 0) -> None:
        if len(meshes) > 63:
            raise ValueError(f"OccupancyGrid holds at most 63 objects, got {len(meshes)}")
        rng = np.random.default_rng(seed)
        posed = []
        for caster, T in meshes:
            v = caster.mesh.vertices @ T[:3, :3].T + T[:3, 3]
            posed.append((caster, T, v.min(0), v.max(0)))
        if not posed:
            self.lo = np.zeros(3)
            self.pitch = pitch
            self.grid = np.zeros((1, 1, 1), dtype=np.uint64)
            self._boxes = np.zeros((0, 2, 3))
            return
        self._boxes = np.array([[p[2], p[3]] for p in posed])
        lo = np.min([p[2] for p in posed], axis=0) - 2 * pitch
        hi = np.max([p[3] for p in posed], axis=0) + 2 * pitch
        vol = float(np.prod(hi - lo))
        pitch = max(pitch, (vol / _MAX_CELLS) ** (1 / 3))
        shape = np.maximum(np.ceil((hi - lo) / pitch).astype(int), 1)
        self.lo, self.pitch = lo, pitch
        self.grid = np.zeros(tuple(shape), dtype=np.uint64)
        for j, (caster, T, vlo, vhi) in enumerate(posed):
            bit = np.uint64(1) << np.uint64(j)
            m = caster.mesh
            n = max(int(np.ceil(4.0 * m.area / pitch ** 2)), 200)
            s, _ = trimesh.sample.sample_surface(m, n, seed=rng.integers(1 << 31))
            self._mark(np.asarray(s) @ T[:3, :3].T + T[:3, 3], bit)
            # interior: voxel centres in the object's box whose +d ray first meets a back face
            i0 = np.floor((vlo - lo) / pitch).astype(int)
            i1 = np.ceil((vhi - lo) / pitch).astype(int)
            axes = [np.arange(a, b) for a, b in zip(i0, i1)]
            if all(len(a) for a in axes):
                ijk = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
                centres = lo + (ijk + 0.5) * pitch
                local = (centres - T[:3, 3]) @ T[:3, :3]
                d = np.broadcast_to(np.array([0.5773, 0.5774, 0.5775]), local.shape)
                _, _, inside = caster.cast_front(local, d)
                ii = ijk[inside]
                self.grid[ii[:, 0], ii[:, 1], ii[:, 2]] |= bit

    def _mark(self, pts: np.ndarray, bit: np.uint64) -> None:
        ijk = np.floor((pts - self.lo) / self.pitch).astype(int)
        ok = ((ijk >= 0) & (ijk < np.array(self.grid.shape))).all(1)
        ijk = ijk[ok]
        self.grid[ijk[:, 0], ijk[:, 1], ijk[:, 2]] |= bit

    def _padded(self) -> np.ndarray:
        if getattr(self, "_flat", None) is None or self._flat_src is not self.grid:
            g = np.pad(self.grid, 1)  # a zero border: clipped outside points read 0
            self._flat, self._flat_shape, self._flat_src = g.ravel(), g.shape, self.grid
        return self._flat

    def lookup(self, pts: np.ndarray) -> np.ndarray:
        """Occupancy bits (...,) uint64 of world points (..., 3) (0 outside the grid)."""
        flat = self._padded()
        sh = self._flat_shape
        f = (np.asarray(pts, dtype=np.float32) - self.lo.astype(np.float32)) * np.float32(1.0 / self.pitch) + 1.0
        idx = np.clip(f, 0.0, np.array(sh, dtype=np.float32) - 1.0).astype(np.int64)
        return flat[(idx[..., 0] * sh[1] + idx[..., 1]) * sh[2] + idx[..., 2]]

    def boxes(self) -> np.ndarray:
        """Per object bit: its world AABB (n, 2, 3)."""
        return self._boxes


def collides(grasps_world: GraspSet, own_bits: np.ndarray, grid: OccupancyGrid, gripper: GripperSpec,
             table_z: float | None = 0.0, spacing: float = 0.004, check_closing_region: bool = True,
             chunk: int = 1024) -> np.ndarray:
    """(N,) bool: the grasp's fingers or palm (world frame) touch another object's voxels or go below
    ``table_z`` (exact: the box corners); with ``check_closing_region`` another object between the
    fingers counts too. ``own_bits`` (N,) uint64: the bit of each grasp's own object, ignored.
    Grasps whose bounding sphere misses every other object's box skip the voxel lookup."""
    n = len(grasps_world)
    out = np.zeros(n, dtype=bool)
    if n == 0:
        return out
    R, t, w = grasps_world.rotations, grasps_world.translations, grasps_world.widths
    boxes = grid.boxes()
    bits_of_box = (np.uint64(1) << np.arange(len(boxes), dtype=np.uint64))
    L, fw, h, pd = gripper.finger_length, gripper.finger_width, gripper.height, gripper.palm_depth
    for depth in np.unique(grasps_world.depths):
        sel = np.nonzero(grasps_world.depths == depth)[0]
        Rs, ts, ws = R[sel], t[sel], w[sel]
        if table_z is not None:
            c0, cq = _box_corners(gripper, float(depth))
            cz = ts[:, None, 2] + np.einsum("nj,kj->nk", Rs[:, 2, :], c0) + ws[:, None] * (Rs[:, 2, :] @ cq.T)
            out[sel] |= (cz < table_z).any(1)
        # bounding sphere of the gripper (fingers, palm, closing region) vs the other objects' boxes
        ctr_l = np.array([depth - (L + pd) / 2, 0.0, 0.0])
        rad = np.sqrt(((L + pd) / 2) ** 2 + (ws / 2 + fw) ** 2 + (h / 2) ** 2) + grid.pitch
        ctr = ts + Rs @ ctr_l
        gap = np.maximum(np.maximum(boxes[None, :, 0] - ctr[:, None], ctr[:, None] - boxes[None, :, 1]), 0.0)
        near = np.linalg.norm(gap, axis=2) <= rad[:, None]  # (m, n_boxes)
        near_other = (near & ((bits_of_box[None] & own_bits[sel][:, None]) == 0)).any(1)
        todo = np.nonzero(near_other & ~out[sel])[0]
        if len(todo) == 0:
            continue
        p0, q, part = gripper_template(gripper, float(depth), spacing)
        if not check_closing_region:
            p0, q = p0[part < 3], q[part < 3]
        p0t, qt = p0.T.astype(np.float32), q.T.astype(np.float32)
        for s in range(0, len(todo), chunk):
            k = todo[s:s + chunk]
            Rk = Rs[k].astype(np.float32)
            world = (Rk @ p0t + ws[k, None, None].astype(np.float32) * (Rk @ qt)
                     + ts[k, :, None].astype(np.float32))  # (c, 3, T)
            bits = grid.lookup(np.moveaxis(world, 1, 2))
            hit = ((bits & ~own_bits[sel][k][:, None]) != 0).any(1)
            out[sel[k]] |= hit
    return out


def posed_object_grasps(obj: Any, T_world_obj: np.ndarray, gripper: GripperSpec = PANDA,
                        cache_dir: str | os.PathLike | None = None, object_id: int = -1,
                        label_kw: dict | None = None) -> GraspSet:
    """All labelled grasps of one object in the world frame (no filtering)."""
    e = _entry(obj, gripper, cache_dir, label_kw)
    return e.labels.grasps(object_id=object_id).transformed(np.asarray(T_world_obj, dtype=float), "world")


def scene_grasps(object_poses: dict[int, tuple[Any, np.ndarray]], frame: RGBDFrame, gripper: GripperSpec = PANDA,
                 table_z: float | None = 0.0, visible_radius: float | None = 0.01,
                 cache_dir: str | os.PathLike | None = None, *, max_per_object: int = 2000, voxel: float = 0.004,
                 check_closing_region: bool = True, observed_points: np.ndarray | None = None,
                 label_kw: dict | None = None) -> GraspSet:
    """Ground-truth grasps visible in ``frame`` (camera frame), see the module docstring.

    object_poses: {object id: (CatalogueObject | name | trimesh, T_world_obj 4x4)}.
    table_z: table plane height in the world (m), ``None`` = no table. visible_radius (m): ``None``
    disables the visibility filter. observed_points: world points to use instead of the frame's.
    label_kw: extra keyword arguments of :func:`object_labels` (e.g. ``n_views=60`` for quick tests)."""
    if not object_poses:
        return GraspSet.empty("camera")
    obs = frame.points_world() if observed_points is None else np.asarray(observed_points, dtype=float)
    if visible_radius is not None and len(obs) == 0:
        return GraspSet.empty("camera")
    tree = cKDTree(obs) if visible_radius is not None else None
    ids = list(object_poses)
    entries = []
    for oid in ids:
        obj, T = object_poses[oid]
        entries.append((oid, _entry(obj, gripper, cache_dir, label_kw), np.asarray(T, dtype=float)))
    grid = OccupancyGrid([(e.caster, T) for _, e, T in entries], pitch=voxel)
    per_obj = []
    for j, (oid, e, T) in enumerate(entries):
        lab = e.labels
        if len(lab) == 0:
            continue
        if tree is not None:
            pts_w = lab.points.astype(float) @ T[:3, :3].T + T[:3, 3]
            d, _ = tree.query(pts_w, distance_upper_bound=visible_radius)
            vis_pt = np.isfinite(d)
            order = e.rank[vis_pt[lab.point_idx[e.rank].astype(np.int64)]]
        else:
            order = e.rank
        order = order[:max_per_object]
        if len(order) == 0:
            continue
        g = _clear_own_footprint(_subset(lab, order, oid), e.caster, gripper)
        if len(g) == 0:
            continue
        g = g.transformed(T, "world")
        own = np.full(len(g), np.uint64(1) << np.uint64(j), dtype=np.uint64)
        hit = collides(g, own, grid, gripper, table_z, voxel, check_closing_region)
        per_obj.append(g[np.nonzero(~hit)[0]])
    if not per_obj:
        return GraspSet.empty("camera")
    allg = GraspSet.concatenate(per_obj, "world")
    return allg.transformed(invert_transform(frame.T_world_cam), "camera").sorted()


def _clear_own_footprint(g: GraspSet, caster: MeshCaster, gripper: GripperSpec, margin: float = 0.003) -> GraspSet:
    """Open each grasp (object frame) wide enough that its fingers, over their whole footprint
    (approach from -palm_depth to the tips, height +-h/2, as in the evaluation's box model), clear
    the object's own surface points; drop grasps that would then exceed the gripper."""
    P = getattr(caster, "_footprint_points", None)
    if P is None:  # 4 mm-spaced surface points, kept on the caster (which is cached with the labels)
        pts, _ = trimesh.sample.sample_surface(caster.mesh, 4000, seed=0)
        vox = np.unique(np.floor(pts / 0.004).astype(np.int64), axis=0, return_index=True)[1]
        P = caster._footprint_points = np.asarray(pts[vox], dtype=float)
    local = np.einsum("npk,nkj->npj", P[None] - g.translations[:, None], g.rotations)  # (N, P, 3)
    foot = ((local[..., 0] > -gripper.palm_depth) & (local[..., 0] < g.depths[:, None])
            & (np.abs(local[..., 2]) < gripper.height / 2))
    half = np.where(foot, np.abs(local[..., 1]), 0.0).max(axis=1)
    width = np.maximum(g.widths, 2.0 * (half + margin))
    keep = width <= gripper.max_width
    g = g[np.nonzero(keep)[0]]
    g.widths = width[keep]
    return g


def _subset(lab: ObjectLabels, idx: np.ndarray, object_id: int) -> GraspSet:
    from .object_labels import view_rotations

    R = view_rotations(lab.views, lab.angles)[lab.view_idx[idx].astype(np.int64), lab.angle_idx[idx].astype(np.int64)]
    return GraspSet(lab.points[lab.point_idx[idx].astype(np.int64)].astype(float), R, lab.widths[idx].astype(float),
                    lab.depths[lab.depth_idx[idx].astype(np.int64)], 1.1 - lab.mu[idx].astype(float), object_id,
                    "object")
