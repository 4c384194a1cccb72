"""How one grasp is judged by the AP (steps 5-6 of :mod:`dyngrasp.evaluation.ap`): the :class:`Protocol` (collision
and contact model), the named protocols and :func:`judge`.

``"panda-hull"`` (the default since 2026-12-16): the Franka hand as PyBullet collides it. Collision: the open
hand's convex hulls (:mod:`dyngrasp.panda_hulls`) overlap any object (1.5 mm surface samples and inside tests) or
sink into the table deeper than the physics trial tolerates. Contacts: the flat pads of
:mod:`dyngrasp.labels.pad_contacts` on the finger hull's inner face.

``"panda"`` (the default until 2026-12-16): the hand as boxes (:func:`dyngrasp.panda_hand.panda_box_test`) against
the 8 mm model points and the table plane; the same flat pads on a flat 4.62 cm face.

``"graspnet"``: graspnetAPI's as published: the point-box test of its evaluation gripper
(:func:`gripper_box_test`) against the model points and a table slab, cropped to the object's box +- 5 cm, fewer
than 10 points in the closing region = empty; force closure on the central line
(:func:`dyngrasp.labels.antipodal.antipodal_scores`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..grasps import GraspSet
from ..grippers import GRASPNET_EVAL
from ..panda_hand import panda_box_test
from ..panda_hulls import hull_collision, hull_pad, hull_penetration
from .scene_models import ObjectModel, scene_solids

__all__ = ["Protocol", "PROTOCOLS", "PANDA_PROTOCOL", "PANDA_HULL_PROTOCOL", "GRASPNET_PROTOCOL", "DEFAULT_PROTOCOL",
           "get_protocol", "gripper_box_test", "judge", "COLLISION_MODELS", "CONTACT_MODELS"]

EMPTY_THRESH = 10  # points in the closing region
OUTLIER = 0.05  # m, scene crop margin around each object's box
GRIPPER_HEIGHT = 0.02  # m (evaluation gripper, hard-coded in graspnetAPI)
FINGER_WIDTH = 0.01  # m
DEPTH_BASE = 0.02  # m, palm plate starts this far behind t
PANDA_OUTLIER = 0.15  # m, scene crop margin for the Panda model (the hand is 20 cm wide)
COLLISION_MODELS = ("graspnet", "panda", "panda_hull")
CONTACT_MODELS = ("pad", "line", "line_pads")


@dataclass(frozen=True)
class Protocol:
    """How a grasp is judged (steps 5-6 of :mod:`dyngrasp.evaluation.ap`).

    ``collision_model``: ``"panda"`` (the Panda hand's finger and hand-body boxes,
    :func:`~dyngrasp.panda_hand.panda_box_test`,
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


#: The Panda that the environments simulate, its hand as boxes (the default from 2026-12-15 to 2026-12-16).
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


def judge(g: GraspSet, i: int, geo: dict[str, Any], caster: Any, T_obj_cam: np.ndarray, protocol: Protocol,
          mus: Sequence[float], models: list[ObjectModel] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The per-grasp judge (steps 5-6 of :mod:`dyngrasp.evaluation.ap`): (collision, empty, mu) (N,) of
    camera-frame grasps ``g`` assigned to object ``i`` (mesh ``caster``, ``T_obj_cam`` its pose), under
    ``protocol``, with the scene geometry ``geo`` of :func:`~dyngrasp.evaluation.scene_models.scene_geometry`;
    mu is the smallest of ``mus`` at which the contacts are in force closure, -1 for every failure. The
    ``panda_hull`` collision model needs the scene's ``models``."""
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
                                              scene_solids(geo, models), table=geo["table_plane"])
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
                             mus)
            col[ok] |= res.collision
            empty[ok] |= ~res.valid & ~res.collision
        else:
            res = antipodal_scores(caster, g_obj, GRASPNET_EVAL, mus, pads=protocol.contact_model == "line_pads")
        mu[ok] = res.mu
    return col, empty, mu
