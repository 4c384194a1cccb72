"""Flat-pad contact model of a parallel-jaw grasp: where two rectangular finger pads first touch a mesh.

graspnetAPI's model (:mod:`dyngrasp.labels.antipodal`) takes each jaw's contact where the line through
the fingertip centres meets the surface, with that face's normal. A Panda's pads are flat rectangles,
and they touch an object wherever it sticks out furthest toward them. This model follows that:

1. *Pad rays.* Each jaw's pad is a ``rows x cols`` grid of points over its inner face: from just
   behind the fingertip to ``pad.length`` behind it (along ``-x``, the approach), across the finger
   height (``z``). Jaw A sits at ``c - (w/2) y`` and closes along ``+y``, jaw B at ``c + (w/2) y`` along
   ``-y``, with ``c = t + depth x`` the fingertip centre and ``w = min(width, max_opening)``.
2. *Collision.* A pad ray that starts inside the object: the finger body already intersects it.
3. *Empty.* A jaw none of whose rays meets a front face within ``w/2 + tol``: it closes on air.
4. *First touch.* The jaw's contact is the centroid of its rays that hit within ``tie_eps`` of its
   nearest hit (a flat face touching the pad gives a patch; an edge or vertex a single ray).
5. *Contact normal.* Where a pad touches first it is a supporting plane of the surface, so the contact
   normal is the pad normal (``y``). Where the pad's rim (the fingertip edge, mostly) presses on a slope,
   the face normal would be the static answer, but a light object squeezed between flat pads turns and
   slides until it seats against them: in the physics trials of ``benchmarks/physics_agreement.py``
   the rim grasps that the face normal failed held 58-95 % of the time, about as often as those it
   passed (72-86 %), so the model keeps the pad normal there too.
6. *Force closure* as graspnetAPI (Nguyen): ``alpha_i`` the angle between contact normal ``i`` and
   the line joining the contacts; in force closure at ``mu`` iff ``max(tan alpha_1, tan alpha_2) <= mu``.
   With pad normals, ``tan alpha`` is the contacts' offset across the pads over their distance apart.

Everything is in the mesh (object) frame, in metres; vectorised over grasps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..grasps import GraspSet
from ..panda import MAX_OPENING
from ..panda_hand import PANDA_FINGER, PANDA_HAND
from .antipodal import MU_LIST, AntipodalResult, MeshCaster, _min_friction, _mu_of

__all__ = ["PadGeometry", "PANDA_PAD", "pad_scores", "pad_arrays"]


@dataclass(frozen=True)
class PadGeometry:
    """A finger pad: ``length`` (m) of its contact face behind the fingertip, ``height`` (m) across
    the finger, sampled by ``rows`` x ``cols`` rays; ``max_opening`` (m) of the gripper; ``inset`` (m)
    keeps the rays off the pad's physical border. ``recess`` (R,) (m, optional): how far each ray's
    point of the pad face lies outward of the flat pad plane (a finger whose inner face is not flat,
    :func:`dyngrasp.panda_hulls.hull_pad`), in the order of :meth:`offsets`; NaN: no face there (no ray)."""

    length: float
    height: float
    max_opening: float
    rows: int = 6
    cols: int = 5
    inset: float = 0.0005
    recess: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if not (self.length > 2 * self.inset and self.height > 2 * self.inset and self.max_opening > 0):
            raise ValueError(f"PadGeometry needs length, height > 2 * inset and max_opening > 0, got {self}")
        if self.rows < 2 or self.cols < 2:
            raise ValueError(f"PadGeometry needs at least 2 rows and 2 cols, got {self.rows} x {self.cols}")
        if self.recess is not None and len(self.recess) != self.rows * self.cols:
            raise ValueError(f"PadGeometry.recess needs rows x cols = {self.rows * self.cols} values, "
                             f"got {len(self.recess)}")

    def offsets(self) -> tuple[np.ndarray, np.ndarray]:
        """Ray offsets ``dx`` (R,) along the approach (<= 0, behind the tip) and ``dz`` (R,) along the height."""
        xs = -np.linspace(self.inset, self.length - self.inset, self.rows)
        zs = np.linspace(-self.height / 2 + self.inset, self.height / 2 - self.inset, self.cols)
        dx, dz = np.meshgrid(xs, zs, indexing="ij")
        return dx.ravel(), dz.ravel()


#: The Panda's finger as PyBullet simulates it (:mod:`dyngrasp.panda_hand`): the inner face reaches
#: 4.62 cm behind the fingertips (where the hand body begins) and is 2.1 cm tall.
PANDA_PAD = PadGeometry(length=PANDA_HAND[0][0], height=PANDA_FINGER[1], max_opening=MAX_OPENING)

def pad_arrays(caster: MeshCaster, centres: np.ndarray, approach: np.ndarray, closing: np.ndarray,
               widths: np.ndarray, pad: PadGeometry = PANDA_PAD, mus=MU_LIST, tol: float = 1e-3,
               tie_eps: float = 1e-3, height_axis: np.ndarray | None = None) -> AntipodalResult:
    """The flat-pad model on raw arrays: fingertip centres ``c`` (N, 3), unit approach ``x`` and
    closing ``y`` axes (N, 3), openings (N,) m, all in the mesh frame. Returns an
    :class:`~dyngrasp.labels.antipodal.AntipodalResult`; ``valid`` False means a jaw touched nothing
    (empty), ``collision`` a pad ray started inside the object."""
    c = np.asarray(centres, dtype=float).reshape(-1, 3)
    x = np.asarray(approach, dtype=float).reshape(-1, 3)
    y = np.asarray(closing, dtype=float).reshape(-1, 3)
    n = len(c)
    z = np.cross(x, y) if height_axis is None else np.asarray(height_axis, dtype=float).reshape(-1, 3)
    w = np.minimum(np.broadcast_to(np.asarray(widths, dtype=float), (n,)), pad.max_opening)
    mus = np.sort(np.asarray(mus, dtype=float))
    mu, cw = np.full(n, -1.0), np.zeros(n)
    contacts = np.full((n, 2, 3), np.nan)
    min_fric = np.full(n, np.inf)
    if n == 0:
        return AntipodalResult(mu, cw, contacts, np.zeros(0, bool), np.zeros(0, bool), min_fric)
    dx, dz = pad.offsets()
    rec = np.zeros(len(dx)) if pad.recess is None else np.asarray(pad.recess, dtype=float)
    face = np.isfinite(rec)
    dx, dz, rec = dx[face], dz[face], rec[face]
    r = len(dx)
    shift = dx[:, None, None] * x[None] + dz[:, None, None] * z[None]  # (R, N, 3)
    half = (w / 2.0)[None, :, None] + rec[:, None, None]  # each ray starts on the finger's face and travels w/2
    oA, oB = c[None] - half * y[None] + shift, c[None] + half * y[None] + shift
    dirs = np.concatenate([np.broadcast_to(y, (r, n, 3)), np.broadcast_to(-y, (r, n, 3))]).reshape(-1, 3)
    d, f, inside = caster.cast_front(np.concatenate([oA, oB]).reshape(-1, 3), dirs)
    d, f, inside = d.reshape(2, r, n), f.reshape(2, r, n), inside.reshape(2, r, n)
    collision = inside.any(axis=(0, 1))
    hit = (f >= 0) & ~inside & (d <= (w / 2.0 + tol)[None, None])
    valid = hit.any(axis=1).all(axis=0) & ~collision
    dd = np.where(hit, d, np.inf)
    nearest = dd.min(axis=1, keepdims=True)  # (2, 1, N)
    touch = hit & (dd <= nearest + tie_eps)
    pts = []
    for jaw, (o, ray) in enumerate(((oA, y), (oB, -y))):
        t = touch[jaw]  # (R, N)
        p = o + np.where(np.isfinite(dd[jaw]), dd[jaw], 0.0)[..., None] * ray[None]
        pts.append((p * t[..., None]).sum(axis=0) / np.maximum(t.sum(axis=0), 1)[:, None])
    ok = np.nonzero(valid)[0]
    pA, pB = pts[0][ok], pts[1][ok]
    min_fric[ok] = _min_friction(pA, pB, y[ok], y[ok], y[ok])  # pad normals
    contacts[ok, 0], contacts[ok, 1] = pA, pB
    cw[ok] = np.maximum(np.einsum("ij,ij->i", pB - pA, y[ok]), 0.0)
    mu[ok] = _mu_of(min_fric[ok], mus)
    return AntipodalResult(mu, cw, contacts, valid, collision, min_fric)


def pad_scores(caster: MeshCaster, grasps: GraspSet, pad: PadGeometry = PANDA_PAD, mus=MU_LIST,
               tol: float = 1e-3, tie_eps: float = 1e-3) -> AntipodalResult:
    """Flat-pad force-closure scores of ``grasps`` (mesh frame, metres; opening ``min(widths,
    pad.max_opening)``); see the module docstring."""
    R = grasps.rotations
    x, y, z = R[:, :, 0], R[:, :, 1], R[:, :, 2]
    c = grasps.translations + grasps.depths[:, None] * x
    return pad_arrays(caster, c, x, y, grasps.widths, pad, mus, tol, tie_eps, z)
