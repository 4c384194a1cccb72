"""The Franka Panda hand as PyBullet simulates it, and how deep a grasp's open hand sinks into a scene.

PyBullet collides the hand through the convex hulls of ``pybullet_data``'s ``hand.obj`` and ``finger.obj``
collision meshes (``envs/gripper_trial.py`` loads exactly those). This module builds the same three hulls
(hand body, left and right finger) in the *tip frame* of a grasp: graspnetAPI's axes (x = approach,
y = closing, z = finger height) with the origin at the fingertip centre ``t + depth * x``; metres.

:func:`hull_penetration` estimates, per grasp, how far the open hand overlaps the objects: the largest of
(a) the depth of an object's surface sample inside a hand hull (its distance to the hull's boundary) and
(b) the depth of a hand-hull surface sample inside an object (its distance to the object's surface samples);
and, separately, how deep its lowest hull vertex sinks below the table top. Each is a lower bound of the true
penetration depth; with 1.5-3 mm samples it is within 1.5 mm of it for the shallow overlaps (up to 5 mm)
that decide a near miss. :func:`hull_collision` turns them into PyBullet's verdict: PyBullet pads every
mesh shape with a 1 mm margin, and the physics trial fails an open hand that it measures more than 2 mm deep
(``benchmarks/hull_vs_pybullet.py`` and ``tests/test_panda_hulls.py`` compare with PyBullet itself).

It reads the meshes from ``pybullet_data`` without importing pybullet.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, cKDTree

from .panda import MAX_OPENING

if TYPE_CHECKING:
    from .labels.pad_contacts import PadGeometry

__all__ = ["Hull", "SceneSolid", "panda_hulls", "hull_penetration", "hull_collision", "hull_pad",
           "PANDA_FINGER_JOINT_Z", "PANDA_SPAWN_TOLERANCE", "PYBULLET_MARGIN"]

#: The finger joints' origin along the hand's z axis (m), from the Panda URDF.
PANDA_FINGER_JOINT_Z = 0.0584
#: Overlap (m) of the open hand, as PyBullet measures it (margins included), that the physics trial tolerates:
#: its ``TrialConfig.spawn_penetration_limit`` (``envs/gripper_trial.py``).
PANDA_SPAWN_TOLERANCE = 0.002
#: PyBullet inflates every mesh collision shape by this much (m; boxes keep their size): its closest-point
#: distance between the hand and an object is the true gap minus 2 margins, to the table minus 1.
PYBULLET_MARGIN = 0.001
HULL_SAMPLE = 0.003  # m, spacing of the surface samples on the hand hulls
PAD_FACE_RECESS = 0.003  # m: the finger hull's inner face recedes 2.5 mm from tip to base; beyond are its sides


@dataclass(frozen=True)
class Hull:
    """A convex hull in the tip frame: ``vertices`` (V, 3), ``planes`` (F, 4) with outward unit normals
    (inside: n . p + c <= 0) and ``samples`` (S, 3): the vertices and surface points about
    :data:`HULL_SAMPLE` apart."""

    vertices: np.ndarray
    planes: np.ndarray
    samples: np.ndarray

    def shifted(self, dy: float) -> Hull:
        """The hull moved by ``dy`` along the closing axis y."""
        s = np.array([0.0, dy, 0.0])
        planes = self.planes.copy()
        planes[:, 3] -= planes[:, :3] @ s
        return Hull(self.vertices + s, planes, self.samples + s)

    def depth(self, points: np.ndarray) -> np.ndarray:
        """(P,) distance of each point inside the hull to its boundary (<= 0 outside; points outside the
        hull's box get -inf)."""
        out = np.full(len(points), -np.inf)
        box = ((points >= self.vertices.min(axis=0)) & (points <= self.vertices.max(axis=0))).all(axis=1)
        if box.any():
            out[box] = -(points[box] @ self.planes[:, :3].T + self.planes[:, 3]).max(axis=1)
        return out


def _hull(points: np.ndarray, seed: int) -> Hull:
    h = ConvexHull(points)
    eq = h.equations / np.linalg.norm(h.equations[:, :3], axis=1, keepdims=True)
    eq = eq[np.unique(np.round(eq, 6), axis=0, return_index=True)[1]]  # coplanar triangles share a plane
    v = points[h.vertices]
    m = trimesh.Trimesh(points, h.simplices, process=True)
    n = max(int(m.area / HULL_SAMPLE ** 2), 1)
    s, _ = trimesh.sample.sample_surface_even(m, n, seed=seed)
    return Hull(v, eq, np.concatenate([v, np.asarray(s, dtype=float)]))


@functools.lru_cache(maxsize=1)
def panda_hulls() -> tuple[Hull, Hull, Hull]:
    """(hand body, left finger, right finger) at opening 0, tip frame (see the module doc). Open the
    fingers to width w with ``left.shifted(w / 2)`` and ``right.shifted(-w / 2)``."""
    from .objects import pybullet_data_path

    root = pybullet_data_path() / "franka_panda" / "meshes" / "collision"
    hand = np.asarray(trimesh.load(root / "hand.obj", force="mesh").vertices, dtype=float)
    finger = np.asarray(trimesh.load(root / "finger.obj", force="mesh").vertices, dtype=float)
    tip = PANDA_FINGER_JOINT_Z + float(finger[:, 2].max())  # the fingertip centre along the hand's z

    def to_tip(p_hand: np.ndarray) -> np.ndarray:  # hand frame (x = -height, y = closing, z = approach)
        return np.stack([p_hand[:, 2] - tip, p_hand[:, 1], -p_hand[:, 0]], axis=1)

    left = finger + [0.0, 0.0, PANDA_FINGER_JOINT_Z]
    right = finger * [-1.0, -1.0, 1.0] + [0.0, 0.0, PANDA_FINGER_JOINT_Z]  # the URDF turns it 180 deg about z
    return _hull(to_tip(hand), 0), _hull(to_tip(left), 1), _hull(to_tip(right), 2)


@dataclass
class SceneSolid:
    """One object of a scene for :func:`hull_penetration`: dense surface samples ``points`` (P, 3) in the
    grasps' frame, ``inside(points) -> bool`` in that frame (a watertight mesh's ray test), and the box
    ``lo``, ``hi`` around it."""

    points: np.ndarray
    inside: Callable[[np.ndarray], np.ndarray]
    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self) -> None:
        self.tree = cKDTree(self.points)


def hull_penetration(translations: np.ndarray, rotations: np.ndarray, widths: np.ndarray, depths: np.ndarray,
                     solids: Sequence[SceneSolid], table: tuple[np.ndarray, np.ndarray] | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """How far each grasp's open Panda hand (opening ``min(w, 0.08)``) overlaps the scene, all in the grasps'
    frame: ``objects`` (N,) the estimated overlap (m, >= 0; 0 = none found) with any of ``solids``, and
    ``table`` (N,) the depth (m) of the lowest hull vertex below the ``table`` top (a point on it and the
    upward unit normal; negative: the clearance; -inf without a table). See the module doc."""
    hand, left0, right0 = panda_hulls()
    n = len(translations)
    obj_pen, table_pen = np.zeros(n), np.full(n, -np.inf)
    for i in range(n):
        R, t = np.asarray(rotations[i], dtype=float), np.asarray(translations[i], dtype=float)
        q = min(float(widths[i]), MAX_OPENING) / 2.0
        hulls = (hand, left0.shifted(q), right0.shifted(-q))
        origin = t + float(depths[i]) * R[:, 0]  # the tip frame in the grasps' frame
        verts = np.concatenate([h.vertices for h in hulls]) @ R.T + origin
        if table is not None:
            up = np.asarray(table[1], dtype=float)
            table_pen[i] = float(-((verts - np.asarray(table[0], dtype=float)) @ up).min())
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        pen, samples = 0.0, None
        for s in solids:
            if (hi < s.lo).any() or (lo > s.hi).any():
                continue
            near = s.points[((s.points > lo) & (s.points < hi)).all(axis=1)]
            if len(near):  # (a) object samples inside a hull
                local = (near - origin) @ R
                pen = max(pen, max(float(h.depth(local).max(initial=0.0)) for h in hulls))
            if samples is None:
                samples = np.concatenate([h.samples for h in hulls]) @ R.T + origin
            cand = samples[((samples > s.lo) & (samples < s.hi)).all(axis=1)]
            if len(cand):  # (b) hull samples inside the object
                ins = cand[np.asarray(s.inside(cand), dtype=bool)]
                if len(ins):
                    pen = max(pen, float(s.tree.query(ins)[0].max()))
        obj_pen[i] = pen
    return obj_pen, table_pen


def hull_collision(objects: np.ndarray, table: np.ndarray, tolerance: float = PANDA_SPAWN_TOLERANCE) -> np.ndarray:
    """(N,) bool: the overlaps of :func:`hull_penetration` exceed ``tolerance`` as PyBullet measures them
    (with its :data:`PYBULLET_MARGIN` on the hand and the object meshes; the physics trial's collision rule)."""
    return (np.asarray(objects) > 0) & (np.asarray(objects) + 2 * PYBULLET_MARGIN > tolerance) | \
        (np.asarray(table) + PYBULLET_MARGIN > tolerance)


@functools.lru_cache(maxsize=4)
def hull_pad(rows: int = 6, cols: int = 5) -> PadGeometry:
    """The flat-pad contact model's :class:`~dyngrasp.labels.pad_contacts.PadGeometry` with its rays on the
    inner face of PyBullet's finger hull: the face is flat for the first 1.8 cm behind the fingertip, then
    recedes by about 2 mm toward the hand; ``recess`` holds that offset per ray (NaN where the hull has no
    inner face at the ray's place: outside it, or on its rounded sides, more than :data:`PAD_FACE_RECESS`
    out)."""
    from .labels.pad_contacts import PANDA_PAD, PadGeometry

    base = PadGeometry(PANDA_PAD.length, PANDA_PAD.height, PANDA_PAD.max_opening, rows, cols, PANDA_PAD.inset)
    dx, dz = base.offsets()
    left = panda_hulls()[1]  # opening 0: the flat pad plane is y = 0, the finger lies at y >= 0
    n, c = left.planes[:, :3], left.planes[:, 3]
    low = n[:, 1] < -1e-9  # the faces that bound y from below
    # inside: n . p + c <= 0, so on a face with n_y < 0: y >= -(c + n_x x + n_z z) / n_y
    bound = -(c[None, low] + n[None, low, 0] * dx[:, None] + n[None, low, 2] * dz[:, None]) / n[None, low, 1]
    y_min = bound.max(axis=1)
    p = np.stack([dx, y_min, dz], axis=1)
    on_hull = (p @ n.T + c).max(axis=1) <= 1e-6
    recess = np.where(on_hull & (y_min <= PAD_FACE_RECESS), y_min, np.nan)
    return PadGeometry(base.length, base.height, base.max_opening, rows, cols, base.inset,
                       tuple(float(v) for v in recess))
