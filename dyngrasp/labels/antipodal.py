"""Physics of a parallel-jaw grasp on a triangle mesh: contacts by ray casting, Nguyen force closure.

Shared by the label generator (:mod:`dyngrasp.labels.object_labels`) and the AP benchmark.

Conventions (graspnetAPI, see ``reference/grasp-eval.md`` §1.2 step 6): gripper frame
x = approach, y = closing, z = finger height; the closing line passes through the
fingertip centre ``c = t + depth * x``; the jaws start at ``c -/+ (w/2) y`` and close
toward each other. Everything is in the mesh (object) frame, in metres.

Procedure, vectorised over grasps (no per-grasp Python loop):

1. *Central line.* A ray from each jaw toward the other. A jaw whose first hit is a back
   face (it starts inside the object), that finds nothing, or whose first hit is further
   than ``w/2 + tol`` is *invalid* (as in dex-net, each jaw marches half the width).
2. *Finger pads.* For grasps that pass step 1 (and, only with the speed option
   ``pad_gate=True``, whose central-line contacts are already in force closure at
   ``max(mus)``; that changes 1-4 % of the labels of catalogue objects), extra parallel
   lines across each pad: offsets ``-finger_length/3, -2 finger_length/3`` along the
   approach (toward the palm) x ``-h/2, 0, +h/2`` along the height. Each jaw's contact is
   its *first touch anywhere on the pad*: a pad line becomes the contact where the surface sticks
   out of the central contact's tangent plane by more than ``tie_eps`` (a protrusion, or the rim
   of a hole the central line passes through), the earliest such line winning; a pad meeting the
   same face at a small tilt keeps the central contact (the object turns to align with the flat
   pad, and the labels stay comparable with graspnetAPI's central-line model). A pad
   line that starts inside the object means the finger body intersects it: *collision*.
3. *Palm.* Lines across the closing region at the palm plate (``finger_length`` behind the
   fingertips), at heights ``-h/2, 0, +h/2``: any hit within the opening (or a line that
   starts inside) means the object reaches the palm: *collision*.
4. *Force closure* (Nguyen 1988, as graspnetAPI): with ``v`` the unit line joining the two
   contacts and ``n1, n2`` the face normals, ``alpha_i = arccos |n_i . v|``; the grasp is in
   force closure at friction ``mu`` iff ``max(tan alpha_1, tan alpha_2) <= mu``. The score is
   the smallest ``mu`` of ``mus`` that passes, else -1. Invalid or colliding grasps get -1.

``collision`` is only evaluated for grasps that reach step 2 (False otherwise).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import trimesh

from ..grasps import GraspSet
from ..grippers import GripperSpec

__all__ = ["MU_LIST", "MeshCaster", "AntipodalResult", "antipodal_scores", "antipodal_arrays"]

log = logging.getLogger(__name__)

#: Friction coefficients of the GraspNet sweep, ascending.
MU_LIST = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
_CHUNK_RAYS = 1 << 20


def _closed_pieces(v: np.ndarray, f: np.ndarray) -> trimesh.Trimesh | None:
    """The mesh without vertex merging, if each of its connected pieces is closed (watertight)."""
    raw = trimesh.Trimesh(vertices=v, faces=f, process=False)
    parts = raw.split(only_watertight=False)
    if len(parts) < 2 or not all(p.is_watertight for p in parts):
        return None
    for p in parts:
        if p.volume < 0:
            p.invert()
    return trimesh.util.concatenate(parts)


class MeshCaster:
    """Ray casting on one mesh (object frame, metres) with embree (``embreex``).

    The mesh is checked on construction: it must have triangles, finite vertices and a
    non-degenerate extent in all three axes (else ``ValueError``). A mesh that is not
    watertight is repaired (merge vertices, fill holes, fix winding/normals) and, if still
    not watertight, replaced by its convex hull with a logged warning; ``source`` tells
    which: ``"mesh"``, ``"pieces"`` (a union of closed pieces, kept as is), ``"repaired"`` or
    ``"convex_hull"``. ``mesh`` is the mesh actually used (outward-facing normals), ``face_normals``
    its unit face normals (F, 3).
    """

    def __init__(self, mesh: trimesh.Trimesh, min_extent: float = 1e-4, name: str = "mesh") -> None:
        if not isinstance(mesh, trimesh.Trimesh):
            raise ValueError(f"MeshCaster needs a trimesh.Trimesh, got {type(mesh).__name__}")
        self.name = name
        v = np.asarray(mesh.vertices, dtype=float)
        f = np.asarray(mesh.faces)
        if len(f) == 0 or len(v) == 0:
            raise ValueError(f"{name}: mesh has no triangles")
        if not np.isfinite(v).all():
            raise ValueError(f"{name}: mesh has non-finite (NaN/inf) vertices")
        ext = np.ptp(v[np.unique(f)], axis=0)
        if (ext < min_extent).any():
            raise ValueError(f"{name}: mesh is degenerate: extents {np.round(ext, 6).tolist()} m "
                             f"(need > {min_extent} m each)")
        m = trimesh.Trimesh(vertices=v, faces=f, process=True)  # merges duplicate vertices
        m.update_faces(m.nondegenerate_faces())
        m.remove_unreferenced_vertices()
        if len(m.faces) == 0 or m.area <= 0:
            raise ValueError(f"{name}: mesh is degenerate: all triangles have zero area")
        self.source = "mesh"
        pieces = _closed_pieces(v, f) if not m.is_watertight else None
        if pieces is not None:
            # a union of closed (convex) pieces, as OBJ convex decompositions are and as PyBullet simulates
            # them: first hits and inside tests work piece by piece, so keep it as it is
            m = pieces
            self.source = "pieces"
        elif not m.is_watertight:
            trimesh.repair.fill_holes(m)
            trimesh.repair.fix_winding(m)
            trimesh.repair.fix_normals(m)
            if m.is_watertight:
                self.source = "repaired"
            else:
                log.warning("%s: mesh is not watertight and could not be repaired (%d faces); using its convex hull",
                            name, len(m.faces))
                try:
                    m = trimesh.convex.convex_hull(m)
                except Exception as e:  # qhull fails on flat/degenerate input
                    raise ValueError(f"{name}: mesh is not watertight and its convex hull failed: {e}") from e
                self.source = "convex_hull"
        elif m.volume < 0:
            m.invert()
        if m.is_watertight and m.volume < 0:
            m.invert()
        self.mesh: trimesh.Trimesh = m
        self.face_normals: np.ndarray = np.asarray(m.face_normals, dtype=float)
        # embree works in float32: shift to the bbox corner and scale to ~100 units (as trimesh does)
        self._origin = m.vertices.min(axis=0)
        self._scale = 100.0 / max(float(m.scale), 1e-9)
        from embreex import rtcore_scene as rtcs
        from embreex.mesh_construction import TriangleMesh

        self._scene = rtcs.EmbreeScene()
        TriangleMesh(scene=self._scene, vertices=((m.vertices - self._origin) * self._scale).astype(np.float32),
                     indices=np.asarray(m.faces, dtype=np.int32))

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First hits of rays. origins, dirs (N, 3) in the mesh frame (dirs need not be unit).

        Returns ``dist`` (N,) metres along the unit direction (``inf`` = miss) and
        ``face_index`` (N,) int (-1 = miss)."""
        origins = np.asarray(origins, dtype=float).reshape(-1, 3)
        dirs = np.asarray(dirs, dtype=float).reshape(-1, 3)
        n = len(origins)
        dist = np.full(n, np.inf)
        face = np.full(n, -1, dtype=np.int64)
        if n == 0:
            return dist, face
        for s in range(0, n, _CHUNK_RAYS):
            o = ((origins[s:s + _CHUNK_RAYS] - self._origin) * self._scale).astype(np.float32)
            d = dirs[s:s + _CHUNK_RAYS]
            d = (d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)).astype(np.float32)
            res = self._scene.run(o, d, None, "INTERSECT", 1)
            prim = np.asarray(res["primID"], dtype=np.int64)
            hit = prim >= 0
            dist[s:s + _CHUNK_RAYS][hit] = np.asarray(res["tfar"], dtype=float)[hit] / self._scale
            face[s:s + _CHUNK_RAYS] = np.where(hit, prim, -1)
        return dist, face

    def support(self, dirs: np.ndarray) -> np.ndarray:
        """Upper bound of the mesh's support function max_v v . d for unit directions d (N, 3) (m):
        exact over the convex hull when it has <= 128 vertices, else over 128 farthest-point samples
        of them plus their covering radius (conservative, a few mm)."""
        if not hasattr(self, "_hull_v"):
            self._hull_v, self._hull_eps = _support_points(self.mesh)
        d = np.asarray(dirs, dtype=float).reshape(-1, 3)
        out = np.empty(len(d))
        step = max(1, 2_000_000 // len(self._hull_v))
        for s in range(0, len(d), step):
            out[s:s + step] = (d[s:s + step] @ self._hull_v.T).max(1)
        return out + self._hull_eps

    def cast_front(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Like :meth:`cast`, plus ``inside`` (N,) bool: the first hit is a back face (ray . normal > 0),
        i.e. the origin is inside the (watertight) mesh."""
        dist, face = self.cast(origins, dirs)
        inside = np.zeros(len(dist), dtype=bool)
        hit = face >= 0
        inside[hit] = np.einsum("ij,ij->i", np.asarray(dirs, dtype=float).reshape(-1, 3)[hit],
                                self.face_normals[face[hit]]) > 0
        return dist, face, inside


def _support_points(mesh: trimesh.Trimesh, k: int = 128) -> tuple[np.ndarray, float]:
    try:
        v = np.asarray(mesh.convex_hull.vertices, dtype=float)
    except Exception:  # qhull failure: all vertices are a valid superset
        v = np.asarray(mesh.vertices, dtype=float)
    if len(v) <= k:
        return v, 0.0
    sel = [0]
    dist = np.linalg.norm(v - v[0], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(dist))
        sel.append(i)
        dist = np.minimum(dist, np.linalg.norm(v - v[i], axis=1))
    return v[sel], float(dist.max())


@dataclass
class AntipodalResult:
    """Per grasp: ``mu`` (N,) smallest passing friction of the sweep (-1 = fail), ``contact_width`` (N,)
    the jaw gap when both pads touch (= distance between the contacts along the closing axis; 0 when
    invalid), ``contacts`` (N, 2, 3) contact points (mesh frame, NaN when invalid), ``min_friction`` (N,)
    max(tan alpha1, tan alpha2) (inf when invalid), ``valid`` (N,) both jaws found a contact from
    outside, ``collision`` (N,) finger body or palm intersects the object."""

    mu: np.ndarray
    contact_width: np.ndarray
    contacts: np.ndarray
    valid: np.ndarray
    collision: np.ndarray
    min_friction: np.ndarray

    def __len__(self) -> int:
        return len(self.mu)


def _min_friction(p1, p2, n1, n2, y) -> np.ndarray:
    v = p2 - p1
    nv = np.linalg.norm(v, axis=1, keepdims=True)
    v = np.where(nv > 1e-9, v / np.maximum(nv, 1e-12), y)
    c1 = np.clip(np.abs(np.einsum("ij,ij->i", n1, v)), 1e-12, 1.0)
    c2 = np.clip(np.abs(np.einsum("ij,ij->i", n2, v)), 1e-12, 1.0)
    t1 = np.sqrt(1.0 - c1 ** 2) / c1
    t2 = np.sqrt(1.0 - c2 ** 2) / c2
    return np.maximum(t1, t2)


def _mu_of(min_fric: np.ndarray, mus: np.ndarray) -> np.ndarray:
    idx = np.searchsorted(mus, min_fric - 1e-9, side="left")
    out = np.full(len(min_fric), -1.0)
    ok = idx < len(mus)
    out[ok] = mus[idx[ok]]
    return out


def antipodal_arrays(caster: MeshCaster, centres: np.ndarray, approach: np.ndarray, closing: np.ndarray,
                     widths: np.ndarray, gripper: GripperSpec, mus=MU_LIST, tol: float = 1e-3,
                     pad_gate: bool = False, height_axis: np.ndarray | None = None, pads: bool = True,
                     tie_eps: float = 1e-3) -> AntipodalResult:
    """:func:`antipodal_scores` on raw arrays: fingertip centres ``c`` (N, 3), unit approach ``x`` and
    closing ``y`` axes (N, 3), opening widths (N,) m, all in the mesh frame. ``height_axis`` defaults
    to x cross y; ``tie_eps`` (m) see the module docstring."""
    c = np.asarray(centres, dtype=float).reshape(-1, 3)
    x = np.asarray(approach, dtype=float).reshape(-1, 3)
    y = np.asarray(closing, dtype=float).reshape(-1, 3)
    n = len(c)
    w = np.broadcast_to(np.asarray(widths, dtype=float), (n,))
    z = np.cross(x, y) if height_axis is None else np.asarray(height_axis, dtype=float).reshape(-1, 3)
    mus = np.sort(np.asarray(mus, dtype=float))
    half = (w / 2.0)[:, None]
    fn = caster.face_normals

    mu = np.full(n, -1.0)
    cw = np.zeros(n)
    contacts = np.full((n, 2, 3), np.nan)
    valid = np.zeros(n, dtype=bool)
    collision = np.zeros(n, dtype=bool)
    min_fric = np.full(n, np.inf)
    if n == 0:
        return AntipodalResult(mu, cw, contacts, valid, collision, min_fric)

    # 1. central line: jaw A at c - w/2 y casts +y, jaw B at c + w/2 y casts -y
    oA, oB = c - half * y, c + half * y
    d, f, ins = caster.cast_front(np.concatenate([oA, oB]), np.concatenate([y, -y]))
    dA, dB, fA, fB, iA, iB = d[:n], d[n:], f[:n], f[n:], ins[:n], ins[n:]
    reach = w / 2.0 + tol
    ok = (fA >= 0) & (fB >= 0) & ~iA & ~iB & (dA <= reach) & (dB <= reach)
    valid[ok] = True
    idx = np.nonzero(ok)[0]
    pA = oA[idx] + dA[idx, None] * y[idx]
    pB = oB[idx] - dB[idx, None] * y[idx]
    mf = _min_friction(pA, pB, fn[fA[idx]], fn[fB[idx]], y[idx])
    contacts[idx, 0], contacts[idx, 1] = pA, pB
    cw[idx] = np.maximum(w[idx] - dA[idx] - dB[idx], 0.0)
    min_fric[idx] = mf
    if pad_gate:
        idx = idx[mf <= mus[-1] + 1e-9]
    m = len(idx)
    if m and pads:
        # 2. pad lines (not the central one) and 3. palm lines
        L, h = gripper.finger_length, gripper.height
        pad_off = [(dx, dz) for dx in (0.0, -L / 3.0, -2.0 * L / 3.0) for dz in (-h / 2.0, 0.0, h / 2.0)
                   if not (dx == 0.0 and dz == 0.0)]
        palm_off = [(-L, dz) for dz in (-h / 2.0, 0.0, h / 2.0)]
        ci, xi, yi, zi, wi = c[idx], x[idx], y[idx], z[idx], w[idx]
        hi = (wi / 2.0)[:, None]
        k, kp = len(pad_off), len(palm_off)
        shifts = np.stack([dx * xi + dz * zi for dx, dz in pad_off + palm_off])  # (k+kp, m, 3)
        oA2 = (ci - hi * yi)[None] + shifts[:k]
        oB2 = (ci + hi * yi)[None] + shifts[:k]
        oP = (ci - hi * yi)[None] + shifts[k:]
        orig = np.concatenate([oA2.reshape(-1, 3), oB2.reshape(-1, 3), oP.reshape(-1, 3)])
        dirs = np.concatenate([np.tile(yi, (k, 1)), np.tile(-yi, (k, 1)), np.tile(yi, (kp, 1))])
        # skip lines whose plane (normal x) lies behind the whole object: they cannot hit it
        reach = caster.support(-xi) + (ci * xi).sum(1)  # how far behind the tips the object extends
        dxs = np.array([-dx for dx, _ in pad_off + palm_off])
        needed = (dxs[:, None] <= reach[None] + 1e-6)  # (k+kp, m)
        need = np.concatenate([needed[:k].ravel(), needed[:k].ravel(), needed[k:].ravel()])
        d2 = np.full(len(orig), np.inf)
        f2 = np.full(len(orig), -1, dtype=np.int64)
        in2 = np.zeros(len(orig), dtype=bool)
        d2[need], f2[need], in2[need] = caster.cast_front(orig[need], dirs[need])
        dA2, dB2, dP = d2[:k * m].reshape(k, m), d2[k * m:2 * k * m].reshape(k, m), d2[2 * k * m:].reshape(kp, m)
        fA2, fB2 = f2[:k * m].reshape(k, m), f2[k * m:2 * k * m].reshape(k, m)
        inA2, inB2 = in2[:k * m].reshape(k, m), in2[k * m:2 * k * m].reshape(k, m)
        inP = in2[2 * k * m:].reshape(kp, m)
        col = inA2.any(0) | inB2.any(0) | inP.any(0) | (dP < wi[None]).any(0)
        collision[idx] = col
        # A pad line is a contact of its own only where the surface sticks out of the central contact's
        # tangent plane by more than tie_eps (a protrusion or a rim over a hole); a pad that meets the
        # same face tilted keeps the central contact (the object turns to align with the flat pad).
        sk = shifts[:k]  # (k, m, 3) pad-line offsets
        nA, nB = fn[fA[idx]], fn[fB[idx]]
        ar = np.arange(m)

        def pick(d_c, d_k, f_k, nrm, ray):
            ny = np.einsum("ij,ij->i", nrm, ray)
            ny = np.where(np.abs(ny) < 1e-3, -1e-3, ny)
            pred = d_c[None] - np.einsum("kij,ij->ki", sk, nrm) / ny[None]  # hit distance if locally planar
            sticks = (f_k >= 0) & (d_k < pred - tie_eps)
            dk = np.where(sticks, d_k, np.inf)
            j = np.argmin(dk, axis=0)
            use = sticks[j, ar]
            dist = np.where(use, dk[j, ar], d_c)
            off = np.where(use[:, None], sk[j, ar], 0.0)
            face = np.where(use, f_k[j, ar], -1)
            return dist, off, use, face

        dAm, offA, useA, fpA = pick(dA[idx], dA2, fA2, nA, yi)
        dBm, offB, useB, fpB = pick(dB[idx], dB2, fB2, nB, -yi)
        nA = np.where(useA[:, None], fn[np.maximum(fpA, 0)], nA)
        nB = np.where(useB[:, None], fn[np.maximum(fpB, 0)], nB)
        pA = ci - hi * yi + offA + dAm[:, None] * yi
        pB = ci + hi * yi + offB - dBm[:, None] * yi
        mf = _min_friction(pA, pB, nA, nB, yi)
        contacts[idx, 0], contacts[idx, 1] = pA, pB
        cw[idx] = np.maximum(np.einsum("ij,ij->i", pB - pA, yi), 0.0)
        min_fric[idx] = mf
    good = valid & ~collision
    mu[good] = _mu_of(min_fric[good], mus)
    return AntipodalResult(mu, cw, contacts, valid, collision, min_fric)


def antipodal_scores(caster: MeshCaster, grasps: GraspSet, gripper: GripperSpec, mus=MU_LIST,
                     tol: float = 1e-3, pad_gate: bool = False, pads: bool = True) -> AntipodalResult:
    """Force-closure scores of ``grasps`` (in the mesh frame, metres) with opening ``grasps.widths``.

    See the module docstring for the procedure. ``tol`` (m) is the slack on each jaw's
    half-width reach; ``pad_gate=True`` (faster, approximate) refines with the pad lines only the
    grasps whose central-line contacts pass at ``max(mus)`` (a grasp failing there is reported -1).
    ``pads=False`` skips steps 2-3 (central line only: graspnetAPI's exact contact model, no palm check).
    """
    R = grasps.rotations
    x, y, z = R[:, :, 0], R[:, :, 1], R[:, :, 2]
    c = grasps.translations + grasps.depths[:, None] * x
    return antipodal_arrays(caster, c, x, y, grasps.widths, gripper, mus, tol, pad_gate, z, pads)
