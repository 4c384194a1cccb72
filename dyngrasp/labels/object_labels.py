"""Dense object-level grasp labels in the style of GraspNet-1Billion (``reference/grasp-eval.md`` §2.1).

Per object (object frame, metres):

* grasp points: surface points at least ``spacing`` apart (Poisson-disk dart throwing over seeded
  uniform samples, :func:`poisson_disk_surface`; about one point per 1.4 spacing^2 of surface, the
  density of GraspNet's object 000), with their face normals;
* ``n_views`` approach views on GraspNet's Fibonacci sphere; the approach vector is ``-view``
  (pointing into the object). Views that approach from behind the surface are culled: a view is
  kept for a point only when ``approach . normal < -cos(cull_deg)`` (default 60 degrees, i.e. the
  approach lies within 60 degrees of the inward normal; about a quarter of the sphere). Culled
  candidates are simply absent (equivalent to a -1 label);
* ``n_angles`` in-plane angles in [0, pi) (the gripper is symmetric under pi) and the depths
  0.01 .. 0.04 m. The rotation follows graspnetAPI's ``batch_viewpoint_params_to_matrix``.

Each candidate is scored with :func:`dyngrasp.labels.antipodal.antipodal_arrays` at the full
opening ``gripper.max_width``; its label width is the contact width + ``width_margin``, clipped
to ``max_width``. mu = -1 when there is no force closure at 1.2, the gripper collides with the
object itself (finger pads or palm, see ``antipodal.py``), or the contact width exceeds the
gripper. Only candidates with mu > 0 are stored (indices as small ints, mu as a uint8 code into
``MU_LIST``, width float16), cached with ``np.savez_compressed`` under
``<cache root>/labels/<sha1>.npz``: the cache root is ``$DYNGRASP_CACHE`` if set, else
``platformdirs.user_cache_dir("dyngrasp")``; ``cache_dir`` overrides the labels folder itself. The
key hashes the mesh vertex and face bytes, ``GripperSpec.key()`` and the generation parameters.

Cost: 0.2-1.6 M candidates per catalogue object, about 1-8 s of one core each (mean ~3 s CPU on
the first 10 seen objects); ``dyngrasp labels build`` runs 2 worker processes.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from ..grasps import GraspSet
from ..grippers import PANDA, GripperSpec
from .antipodal import MU_LIST, MeshCaster, antipodal_arrays

log = logging.getLogger(__name__)

__all__ = ["ObjectLabels", "object_labels", "labels_cache_dir", "generate_views", "view_rotations",
           "DEPTHS", "LABEL_VERSION", "poisson_disk_surface", "compute_object_labels", "cache_key", "cached_path"]

DEPTHS = (0.01, 0.02, 0.03, 0.04)
LABEL_VERSION = 1  # bump when the generator changes: invalidates every cache entry
_CHUNK = 400_000  # candidates scored per batch (bounds the memory to a few hundred MB)


def labels_cache_dir(cache_dir: str | os.PathLike | None = None) -> Path:
    """The labels cache folder: ``cache_dir`` if given, else ``$DYNGRASP_CACHE/labels``, else
    ``platformdirs.user_cache_dir("dyngrasp")/labels``."""
    if cache_dir is not None:
        return Path(cache_dir).expanduser()
    root = os.environ.get("DYNGRASP_CACHE")
    if not root:
        import platformdirs

        root = platformdirs.user_cache_dir("dyngrasp")
    return Path(root).expanduser() / "labels"


def generate_views(n: int = 300) -> np.ndarray:
    """GraspNet's Fibonacci-sphere view points (n, 3), unit vectors (``utils.generate_views``)."""
    phi = (np.sqrt(5.0) - 1.0) / 2.0
    i = np.arange(n)
    zs = (2.0 * i + 1.0) / n - 1.0
    r = np.sqrt(np.clip(1.0 - zs ** 2, 0.0, 1.0))
    return np.stack([r * np.cos(2.0 * np.pi * i * phi), r * np.sin(2.0 * np.pi * i * phi), zs], axis=1)


def view_rotations(views: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Gripper rotations (V, A, 3, 3) with approach ``-view`` and in-plane angle ``angle`` (rad),
    as graspnetAPI's ``batch_viewpoint_params_to_matrix``: columns (approach, closing, height)."""
    x = -np.asarray(views, dtype=float)
    x = x / np.linalg.norm(x, axis=1, keepdims=True)
    y = np.stack([-x[:, 1], x[:, 0], np.zeros(len(x))], axis=1)
    small = np.linalg.norm(y, axis=1) < 1e-9
    y[small] = (0.0, 1.0, 0.0)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    z = np.cross(x, y)
    ca, sa = np.cos(angles)[None, :, None], np.sin(angles)[None, :, None]
    y2 = ca * y[:, None] + sa * z[:, None]
    z2 = -sa * y[:, None] + ca * z[:, None]
    x2 = np.broadcast_to(x[:, None], y2.shape)
    return np.stack([x2, y2, z2], axis=-1)


@dataclass
class ObjectLabels:
    """Force-closure labels of one object (object frame, metres). Candidates with mu > 0 only.

    points (P, 3) float32 grasp points on the surface; normals (P, 3) float32 outward;
    views (V, 3), angles (A,) rad, depths (D,) m: the candidate grid; point_idx, view_idx,
    angle_idx, depth_idx (K,) its indices; mu (K,) float32 in ``MU_LIST``; widths (K,) float16 m;
    counts: candidates scored / valid / colliding / kept and the generation time."""

    points: np.ndarray
    normals: np.ndarray
    views: np.ndarray
    angles: np.ndarray
    depths: np.ndarray
    point_idx: np.ndarray
    view_idx: np.ndarray
    angle_idx: np.ndarray
    depth_idx: np.ndarray
    mu: np.ndarray
    widths: np.ndarray
    counts: dict = field(default_factory=dict)
    key: str = ""
    source: str = "mesh"
    gripper_key: str = ""

    def __len__(self) -> int:
        return len(self.mu)

    def rotations(self) -> np.ndarray:
        """Rotation matrices (K, 3, 3) of the kept candidates (object frame)."""
        if len(self) == 0:
            return np.zeros((0, 3, 3))
        Rva = view_rotations(self.views, self.angles)
        return Rva[self.view_idx.astype(np.int64), self.angle_idx.astype(np.int64)]

    def grasps(self, max_mu: float | None = None, object_id: int = -1) -> GraspSet:
        """Kept candidates as a :class:`GraspSet` in the object frame (score = 1.1 - mu),
        optionally only those with mu <= ``max_mu``."""
        sel = np.arange(len(self)) if max_mu is None else np.nonzero(self.mu <= max_mu + 1e-6)[0]
        if len(sel) == 0:
            return GraspSet.empty("object")
        R = view_rotations(self.views, self.angles)[self.view_idx[sel].astype(np.int64),
                                                    self.angle_idx[sel].astype(np.int64)]
        return GraspSet(self.points[self.point_idx[sel].astype(np.int64)].astype(float), R,
                        self.widths[sel].astype(float), self.depths[self.depth_idx[sel].astype(np.int64)],
                        1.1 - self.mu[sel].astype(float), object_id, "object")

    # ------------------------------------------------------------------ storage
    def _arrays(self) -> dict[str, np.ndarray]:
        code = np.searchsorted(np.asarray(MU_LIST), self.mu - 1e-6).astype(np.uint8)
        meta = json.dumps({"counts": self.counts, "key": self.key, "source": self.source,
                           "gripper_key": self.gripper_key, "version": LABEL_VERSION})
        return dict(points=self.points.astype(np.float32), normals=self.normals.astype(np.float32),
                    views=self.views.astype(np.float32), angles=self.angles.astype(np.float32),
                    depths=self.depths.astype(np.float32), point_idx=self.point_idx, view_idx=self.view_idx,
                    angle_idx=self.angle_idx, depth_idx=self.depth_idx, mu_code=code,
                    widths=self.widths.astype(np.float16), meta=np.array(meta))

    def save(self, path: str | os.PathLike) -> None:
        """Write compressed, atomically (temporary file in the same folder, then rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp.npz", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez_compressed(f, **self._arrays())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    @classmethod
    def load(cls, path: str | os.PathLike) -> ObjectLabels:
        with np.load(path, allow_pickle=False) as z:
            return cls._from_arrays(z)

    @classmethod
    def _from_arrays(cls, z: Any) -> ObjectLabels:
        meta = json.loads(str(z["meta"]))
        mu = np.asarray(MU_LIST, dtype=np.float32)[z["mu_code"].astype(np.int64)]
        return cls(z["points"], z["normals"], z["views"].astype(float), z["angles"].astype(float),
                   z["depths"].astype(float), z["point_idx"], z["view_idx"], z["angle_idx"], z["depth_idx"],
                   mu, z["widths"], meta["counts"], meta["key"], meta["source"], meta["gripper_key"])

    def stored(self) -> ObjectLabels:
        """These labels at the precision the cache stores them (float32 points, float16 widths, coded mu), so
        that freshly computed labels and labels loaded from the cache are the same numbers: a run's results must
        not depend on whether the cache was warm."""
        return self._from_arrays(self._arrays())


def _as_mesh(obj) -> tuple[trimesh.Trimesh, str]:
    if isinstance(obj, trimesh.Trimesh):
        return obj, "mesh"
    if isinstance(obj, str):
        from ..objects import get_object

        obj = get_object(obj)
    if hasattr(obj, "mesh"):
        return obj.mesh(), getattr(obj, "name", "object")
    raise TypeError(f"expected a trimesh.Trimesh, a CatalogueObject or an object name, got {type(obj).__name__}")


def _params(n_views: int, n_angles: int, depths, spacing: float, cull_deg: float, width_margin: float,
            rng_seed: int) -> dict:
    return dict(n_views=int(n_views), n_angles=int(n_angles), depths=[float(d) for d in depths],
                spacing=float(spacing), cull_deg=float(cull_deg), width_margin=float(width_margin),
                rng_seed=int(rng_seed), version=LABEL_VERSION)


def cache_key(mesh: trimesh.Trimesh, gripper: GripperSpec, params: dict) -> str:
    """sha1 of the mesh vertex + face bytes, the gripper geometry and the generation parameters."""
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(gripper.key().encode())
    h.update(json.dumps(params, sort_keys=True).encode())
    return h.hexdigest()


def poisson_disk_surface(mesh: trimesh.Trimesh, spacing: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Surface points at least ``spacing`` apart (m): greedy dart throwing over 8x oversampled uniform
    samples (seeded). About one point per 1.4 spacing^2 of area. Returns points (P, 3), face indices (P,)."""
    from scipy.spatial import cKDTree

    n = max(int(np.ceil(8.0 * mesh.area / spacing ** 2)), 64)
    pts, fidx = trimesh.sample.sample_surface(mesh, n, seed=seed)
    nbrs = cKDTree(pts).query_ball_point(pts, spacing, return_sorted=False)
    alive = np.ones(n, dtype=bool)
    keep = []
    for i in range(n):
        if alive[i]:
            keep.append(i)
            alive[nbrs[i]] = False
    keep = np.asarray(keep, dtype=np.int64)
    return np.asarray(pts)[keep], np.asarray(fidx)[keep]


def _small_int(a: np.ndarray, n: int) -> np.ndarray:
    return a.astype(np.uint8 if n <= 255 else np.uint16 if n <= 65535 else np.uint32)


def compute_object_labels(mesh: trimesh.Trimesh, gripper: GripperSpec = PANDA, n_views: int = 300,
                          n_angles: int = 12, depths=DEPTHS, spacing: float = 0.005, cull_deg: float = 60.0,
                          width_margin: float = 0.01, rng_seed: int = 0, name: str = "mesh") -> ObjectLabels:
    """Generate the labels of one mesh (no cache); see the module docstring."""
    t0 = time.perf_counter()
    caster = MeshCaster(mesh, name=name)
    m = caster.mesh
    pts, fidx = poisson_disk_surface(m, spacing, rng_seed)
    if len(pts) == 0:
        raise ValueError("could not sample any surface point on the mesh")
    normals = caster.face_normals[fidx]
    views = generate_views(n_views)
    angles = np.arange(n_angles) * np.pi / n_angles
    depths = np.asarray(depths, dtype=float)
    Rva = view_rotations(views, angles).reshape(-1, 3, 3)  # (V*A, 3, 3)
    # culling: approach (= -view) within cull_deg of the inward normal
    keep_pv = (normals @ (-views).T) < -np.cos(np.deg2rad(cull_deg))  # (P, V)
    pi, vi = np.nonzero(keep_pv)
    A, D = n_angles, len(depths)
    # candidate enumeration: (pair, angle, depth) in C order
    n_cand = len(pi) * A * D
    out_p, out_v, out_a, out_d, out_mu, out_w = [], [], [], [], [], []
    n_valid = n_col = 0
    per_pair = A * D
    pairs_per_chunk = max(1, _CHUNK // per_pair)
    for s in range(0, len(pi), pairs_per_chunk):
        p_c, v_c = pi[s:s + pairs_per_chunk], vi[s:s + pairs_per_chunk]
        k = len(p_c)
        a_c = np.tile(np.repeat(np.arange(A), D), k)
        d_c = np.tile(np.arange(D), k * A)
        p_all = np.repeat(p_c, per_pair)
        v_all = np.repeat(v_c, per_pair)
        R = Rva[v_all * A + a_c]
        x, y, z = R[:, :, 0], R[:, :, 1], R[:, :, 2]
        c = pts[p_all] + depths[d_c][:, None] * x
        res = antipodal_arrays(caster, c, x, y, gripper.max_width, gripper, height_axis=z)
        n_valid += int(res.valid.sum())
        n_col += int(res.collision.sum())
        width = res.contact_width + width_margin
        ok = (res.mu > 0) & (res.contact_width <= gripper.max_width)
        out_p.append(p_all[ok])
        out_v.append(v_all[ok])
        out_a.append(a_c[ok])
        out_d.append(d_c[ok])
        out_mu.append(res.mu[ok].astype(np.float32))
        w16 = np.minimum(width[ok], gripper.max_width).astype(np.float16)
        over = w16.astype(float) > gripper.max_width  # float16 rounding must not exceed the gripper
        w16[over] = np.nextafter(w16[over], np.float16(0.0))
        out_w.append(w16)
    def cat(lst: list, dt) -> np.ndarray:
        return np.concatenate(lst).astype(dt) if lst else np.zeros(0, dt)

    P = len(pts)
    lab = ObjectLabels(
        points=pts.astype(np.float32), normals=normals.astype(np.float32), views=views, angles=angles,
        depths=depths, point_idx=_small_int(cat(out_p, np.int64), P),
        view_idx=_small_int(cat(out_v, np.int64), n_views),
        angle_idx=cat(out_a, np.uint8), depth_idx=cat(out_d, np.uint8), mu=cat(out_mu, np.float32),
        widths=cat(out_w, np.float16), source=caster.source, gripper_key=gripper.key(),
    )
    mus = lab.mu
    by_mu = {f"mu<={mu:g}": int((mus <= mu + 1e-6).sum()) for mu in MU_LIST}
    lab.counts = dict(points=P, candidates=int(n_cand), candidates_full=int(P * n_views * A * D), valid=n_valid,
                      collision=n_col, kept=len(lab), **by_mu, seconds=round(time.perf_counter() - t0, 3))
    return lab


def object_labels(obj_or_mesh, gripper: GripperSpec = PANDA, cache_dir: str | os.PathLike | None = None,
                  rng_seed: int = 0, *, n_views: int = 300, n_angles: int = 12, depths=DEPTHS,
                  spacing: float = 0.005, cull_deg: float = 60.0, width_margin: float = 0.01,
                  use_cache: bool = True) -> ObjectLabels:
    """Labels of a catalogue object (or its name, or a trimesh in the object frame), cached on disk.

    The cache entry is rebuilt only when the mesh bytes, the gripper or a parameter change; a
    corrupt entry is regenerated. ``use_cache=False`` neither reads nor writes the cache."""
    mesh, name = _as_mesh(obj_or_mesh)
    params = _params(n_views, n_angles, depths, spacing, cull_deg, width_margin, rng_seed)
    key = cache_key(mesh, gripper, params)
    path = labels_cache_dir(cache_dir) / f"{key}.npz"
    if use_cache and path.exists():
        try:
            return ObjectLabels.load(path)
        except Exception as e:  # truncated or from an incompatible version: rebuild
            log.warning("%s: cached labels unreadable (%s); rebuilding", path, e)
    lab = compute_object_labels(mesh, gripper, n_views, n_angles, depths, spacing, cull_deg, width_margin, rng_seed,
                                name)
    lab.key = key
    if use_cache:
        lab.save(path)
    return lab.stored()


def cached_path(obj_or_mesh, gripper: GripperSpec = PANDA, cache_dir: str | os.PathLike | None = None,
                rng_seed: int = 0, **kw) -> Path:
    """Where :func:`object_labels` with the same arguments stores its result (may not exist yet)."""
    mesh, _ = _as_mesh(obj_or_mesh)
    d = dict(n_views=300, n_angles=12, depths=DEPTHS, spacing=0.005, cull_deg=60.0, width_margin=0.01)
    d.update(kw)
    params = _params(d["n_views"], d["n_angles"], d["depths"], d["spacing"], d["cull_deg"], d["width_margin"],
                     rng_seed)
    return labels_cache_dir(cache_dir) / f"{cache_key(mesh, gripper, params)}.npz"
