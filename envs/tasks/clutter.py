"""ClutterGrasp: clutter clearance. 6-12 objects are dropped in a 50 x 50 cm workspace;
a grasped object is removed once lifted and held; the episode ends when the
workspace is clear or after ``max_attempts`` grasp attempts."""

from __future__ import annotations

import functools

import numpy as np
from scipy.spatial.transform import Rotation

from dyngrasp.objects import CatalogueObject

from .base import Task

__all__ = ["ClutterTask", "resting_rotation"]



#: Gap (m) between a stacked object's lowest point and whatever lies below it at spawn.
STACK_GAP = 0.003
#: Physics rate (Hz) of the settling before time 0 with ``spawn="stack"``: the objects fall 3 mm and
#: tip onto a neighbouring face at most, which a coarser step resolves at a fraction of the cost.
STACK_SETTLE_HZ = 120.0


@functools.lru_cache(maxsize=2048)
def _hull_planes(obj: CatalogueObject) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Convex hull of the object's mesh (body frame, m): face normals (F, 3), face offsets from the
    body origin (F,) and the hull's vertices (V, 3). The body origin is the centre of mass."""
    hull = obj.mesh().convex_hull
    n = np.array(hull.face_normals, dtype=float)
    d = np.einsum("ij,ij->i", n, np.asarray(hull.vertices)[hull.faces[:, 0]])
    return n, d, np.array(hull.vertices, dtype=float)


def resting_rotation(obj: CatalogueObject, rot: Rotation) -> Rotation:
    """The orientation ``obj`` comes to rest in on a flat support when released at ``rot``, by quasi-static
    rolling on its convex hull: the hull face below the centre of mass is laid flat, and while the
    centre's downward line leaves through another face, the body tips onto that one. The result differs
    from ``rot`` by the smallest tilt (the yaw is kept). Falls back to ``rot`` where the origin is not
    inside the hull."""
    n, d, _ = _hull_planes(obj)
    if len(n) < 4 or (d <= 0).any():
        return rot
    down = rot.inv().apply([0.0, 0.0, -1.0])  # world -z in the body frame
    face = -1
    for _ in range(32):
        s = n @ down
        t = np.where(s > 1e-9, d / np.maximum(s, 1e-12), np.inf)
        hit = int(np.argmin(t))
        if hit == face or (face >= 0 and n[hit] @ n[face] > 1 - 1e-9):
            break
        face, down = hit, n[hit].copy()
    w = rot.apply(down)  # the resting face's normal in the world; tilt it onto -z about w x -z
    axis = np.array([-w[1], w[0], 0.0])  # w x (0, 0, -1)
    s, c = np.linalg.norm(axis), -w[2]
    if s < 1e-12:
        return rot
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)) * rot


class ClutterTask(Task):
    """``clutter.spawn="stack"`` (default) places each object, at its random orientation, just above
    the table or the highest earlier object whose footprint its own overlaps, so the drop is a few
    millimetres and the scene settles in a few hundred milliseconds of physics. ``"drop"`` is the
    original rule (object i released at 0.06 + 0.04 i m): the AP test scenes
    (:mod:`envs.datasets`) keep it so they stay the scenes every published AP number was measured on.
    Both draw the same objects, positions and orientations from the seed."""

    scene = "clutter"
    settle_time = 1.0  # s at most; objects usually rest sooner

    def load_scene(self, rng: np.random.Generator) -> None:
        c = self.cfg.scene
        self.settle_hz = STACK_SETTLE_HZ if c.spawn == "stack" else None
        n = int(rng.integers(c.min_objects, c.max_objects + 1))
        half = c.workspace / 2 - 0.06
        placed: list[tuple[np.ndarray, np.ndarray, float]] = []  # footprint lo, hi (xy) and top z
        for i, obj in enumerate(self.sample_objects(rng, n)):
            x = c.centre[0] + rng.uniform(-half, half)
            y = c.centre[1] + rng.uniform(-half, half)
            rot = Rotation.random(random_state=rng)
            z = 0.06 + 0.04 * i
            if c.spawn == "stack":
                rot = resting_rotation(obj, rot)
                v = rot.apply(_hull_planes(obj)[2])
                lo, hi = v[:, :2].min(axis=0) + (x, y), v[:, :2].max(axis=0) + (x, y)
                below = [top for plo, phi, top in placed if (lo < phi).all() and (plo < hi).all()]
                z = max(below, default=0.0) + STACK_GAP - v[:, 2].min()
                placed.append((lo, hi, z + v[:, 2].max()))
            self.spawn(f"object_{i}", obj, [x, y, z], rot.as_quat())
        self.num_objects = n
        self.attempts = 0
        self.successes = 0
        self.knocked = 0
        self._in_attempt = False
        self._was_closed = False

    def update_scene(self, t: float, dt: float) -> None:
        c = self.cfg.scene
        closed = self.robot.gripper_closed
        if closed and not self._was_closed and self.attempts < c.max_attempts:
            self.attempts += 1
            self._in_attempt = True
        if not closed and self._was_closed:
            self._in_attempt = False  # the gripper opened: the attempt is over (failed if nothing was removed)
        self._was_closed = closed
        for name in list(self.monitors):
            mon = self.monitors[name]
            p, _ = self.sim.get_pose(name)
            outside = max(abs(p[0] - c.centre[0]), abs(p[1] - c.centre[1])) > c.workspace / 2 + 0.15
            if mon.succeeded:
                self.successes += int(self._in_attempt)
                self._in_attempt = False
                self.remove_object(name)
            elif mon.dropped:
                mon.dropped = False  # a dropped object stays in play; the attempt failed
                mon.was_lifted = False
                mon.pick_z = None
            elif (p[2] < -0.05 or outside) and not mon.held:
                self.knocked += 1
                self.remove_object(name)
        self.flags["success"] = not self.objects and self.knocked == 0
        if not self.objects and self.knocked > 0:
            self.flags["knocked_off"] = True
        if self.attempts >= c.max_attempts and not self._in_attempt and self.objects:
            self.flags["missed"] = True

    def evaluate(self) -> dict:
        out = super().evaluate()
        out.update(attempts=self.attempts, successful_attempts=self.successes, num_objects=self.num_objects,
                   remaining=len(self.objects), knocked_off_count=self.knocked)
        return out
