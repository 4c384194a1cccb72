"""GraspNet-1Billion AP, reimplemented for the offline test scenes (built by ``envs.datasets``).

The protocol of graspnetAPI's ``eval_scene`` / ``eval_grasp`` (``reference/grasp-eval.md`` §1.2),
per image, on camera-frame grasps:

1. clip widths to [0, 0.10] m; 2. grasp NMS (3 cm and 30 degrees, no symmetry);
3. assign each grasp to the object owning the nearest model point (mesh surface samples,
   voxel-downsampled at 8 mm, posed into the camera frame);
4. keep the top 10 per object, then every kept grasp scoring at least the 50th best score;
5-6. judge each grasp by the *protocol* (:class:`~dyngrasp.evaluation.protocols.Protocol`,
   :func:`~dyngrasp.evaluation.protocols.judge`), -1 for any failure:

   ``"panda-hull"`` (the default since 2026-12-16): the Franka hand as PyBullet collides it. Collision:
   the open hand's convex hulls (those of ``pybullet_data``'s ``hand.obj`` and ``finger.obj``,
   :mod:`dyngrasp.panda_hulls`) overlap any object (1.5 mm surface samples and inside tests) or sink into
   the table deeper than the physics trial tolerates, with PyBullet's 1 mm contact margins. Contacts: the
   flat-pad model of :mod:`dyngrasp.labels.pad_contacts`, its rays on the finger hull's inner face (first
   touch anywhere on each pad, the pad normal as the contact normal; a jaw that touches nothing is empty).
   It meets the physics targets on a fresh sample of PyBullet trials (``benchmarks/physics_agreement.py``,
   BENCHMARKS.md).

   ``"panda"`` (the default until 2026-12-16): the hand as boxes. Collision: a model point (8 mm) of any
   object inside the finger or hand-body boxes (:func:`~dyngrasp.panda_hand.panda_box_test`, opening capped
   at 0.08 m), or a box corner more than 3 mm below the table top. Contacts: the same flat pads on a flat 4.62 cm face.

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

The evaluation is split along its seams: this module is the metric (per image: :func:`eval_image`,
:func:`grasp_scores`; :func:`precision_at_k`, :func:`summarize_accuracy`); :mod:`.protocols` judges one grasp;
:mod:`.scene_models` holds the ground-truth geometry (model points, table, solids); :mod:`.runner` runs a
detector over scenes and splits (:func:`~dyngrasp.evaluation.runner.eval_split`), with the scenes from a source
the caller passes in (the composition root's :mod:`dyngrasp.app.scene_sources`). Simulator-free.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import invert_transform
from ..grasps import GraspSet
from .protocols import DEFAULT_PROTOCOL, Protocol, get_protocol, judge
from .scene_models import object_models, scene_geometry

__all__ = ["MU_LIST", "TOP_K", "TOP_K_PER_OBJECT", "MAX_WIDTH", "NMS_TRANSLATION", "NMS_ROTATION",
           "MIN_VISIBLE_PIXELS", "eval_image", "visible_objects", "grasp_scores", "precision_at_k",
           "summarize_accuracy", "summarize_object_accuracy"]

MU_LIST = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)  # friction coefficients, columns of the accuracy array
TOP_K = 50  # P@k for k = 1..TOP_K; at most ~TOP_K grasps per image are evaluated
TOP_K_PER_OBJECT = 10
MAX_WIDTH = 0.10  # m, widths are clipped to [0, MAX_WIDTH]
NMS_TRANSLATION = 0.03  # m
NMS_ROTATION = np.deg2rad(30.0)  # rad
#: an object appears in an image (and its per-object AP counts that image) when it covers this many pixels
MIN_VISIBLE_PIXELS = 50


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
    on image ``view`` of ``scene`` (a dict of the layout of :func:`envs.datasets.build_test_scene`).

    ``protocol`` (:class:`~dyngrasp.evaluation.protocols.Protocol` or a name of
    :data:`~dyngrasp.evaluation.protocols.PROTOCOLS`) says how steps 5-6 judge a grasp: ``"panda-hull"`` (default;
    the Panda hand's PyBullet collision hulls and its flat pads, ``benchmarks/physics_agreement.py``), ``"panda"``
    (the hand as boxes) or ``"graspnet"`` (graspnetAPI's as published). With
    ``return_details`` also returns
    a dict with the evaluated grasps (``grasps``, camera frame, by descending confidence), their
    ``object`` index, ``collision``, ``empty`` and ``mu`` (-1 = failure), and ``per_object``: for each object
    that appears in the image (:func:`visible_objects`), the (10, 6) P@k of its own top 10 grasps (k = 1..10,
    missing grasps count as failures; all zeros for an object with no grasp), the per-object AP's input.
    """
    protocol = get_protocol(protocol)
    acc = np.zeros((TOP_K, len(MU_LIST)))
    visible = visible_objects(scene, view)
    details: dict[str, Any] = {"grasps": GraspSet.empty("camera"), "object": np.zeros(0, int),
                               "collision": np.zeros(0, bool), "empty": np.zeros(0, bool), "mu": np.zeros(0),
                               "per_object": {i: np.zeros((TOP_K_PER_OBJECT, len(MU_LIST))) for i in visible}}
    models = object_models(scene) if len(grasps) else []
    if len(grasps) == 0 or not models:
        return (acc, details) if return_details else acc
    if grasps.frame != "camera":
        raise ValueError(f"eval_image needs camera-frame grasps, got frame={grasps.frame!r}")
    # 1-2. width clip and NMS
    g = GraspSet(grasps.translations, grasps.rotations, np.clip(grasps.widths, 0.0, MAX_WIDTH), grasps.depths,
                 grasps.scores, grasps.object_ids, "camera", grasps.heights)
    g = g.nms(NMS_TRANSLATION, NMS_ROTATION)
    # 3. nearest model point
    geo = scene_geometry(scene, view, models)
    pts = geo["points"]
    owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(pts)])
    _, nearest = cKDTree(np.concatenate(pts)).query(g.translations)
    obj_of = owner[nearest]
    # 4. top 10 per object, then the 50th best score
    per_obj = []
    for i in range(len(models)):
        idx = np.nonzero(obj_of == i)[0]
        per_obj.append(idx[np.argsort(-g.scores[idx], kind="stable")][:TOP_K_PER_OBJECT])
    top_obj = per_obj
    cand = np.concatenate(top_obj)
    ranked = np.sort(g.scores[cand])[::-1]
    min_score = ranked[min(TOP_K, len(ranked)) - 1]
    # 5-6. collision/empty on the scene points, force closure on the object mesh: every object's top 10 is
    # judged (the per-object AP ranks them all), the scene AP takes those above the cut
    sel, mu, col_all, emp_all = [], [], [], []
    for i, idx in enumerate(top_obj):
        if len(idx) == 0:
            continue
        col, empty, score = judge(g[idx], i, geo, models[i].caster, invert_transform(geo["T_cam_obj"][i]),
                                  protocol, MU_LIST, models)
        if i in details["per_object"]:
            details["per_object"][i] = precision_at_k(score, top_k=TOP_K_PER_OBJECT)
        keep = g.scores[idx] >= min_score
        if not keep.any():
            continue
        sel.append(idx[keep])
        mu.append(score[keep])
        col_all.append(col[keep])
        emp_all.append(empty[keep])
    sel_a, mu_a = np.concatenate(sel), np.concatenate(mu)
    # 7. scene-level ranking and P@k
    order = np.argsort(-g.scores[sel_a], kind="stable")
    acc = precision_at_k(mu_a[order])
    if return_details:
        details.update(grasps=g[sel_a[order]], object=obj_of[sel_a[order]],
                       collision=np.concatenate(col_all)[order], empty=np.concatenate(emp_all)[order],
                       mu=mu_a[order])
        return acc, details
    return acc


def visible_objects(scene: dict[str, Any], view: int) -> list[int]:
    """Indices of the objects that appear in image ``view``: at least :data:`MIN_VISIBLE_PIXELS` pixels of the
    scene's ``seg`` (every object when the scene has no ``seg``)."""
    n = len(scene["T_world_obj"])
    seg = scene.get("seg")
    if seg is None:
        return list(range(n))
    counts = np.bincount(np.asarray(seg[view]).ravel() + 1, minlength=n + 1)[1:n + 1]
    return [int(i) for i in np.nonzero(counts >= MIN_VISIBLE_PIXELS)[0]]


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
    models = object_models(scene) if n else []
    if n == 0 or not models:
        return out
    if grasps.frame != "camera":
        raise ValueError(f"grasp_scores needs camera-frame grasps, got frame={grasps.frame!r}")
    g = GraspSet(grasps.translations, grasps.rotations, np.clip(grasps.widths, 0.0, MAX_WIDTH), grasps.depths,
                 grasps.scores, grasps.object_ids, "camera", grasps.heights)
    geo = scene_geometry(scene, view, models)
    pts = geo["points"]
    owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(pts)])
    _, nearest = cKDTree(np.concatenate(pts)).query(g.translations)
    out["object"] = owner[nearest]
    for i in np.unique(out["object"]):
        idx = np.nonzero(out["object"] == i)[0]
        out["collision"][idx], out["empty"][idx], out["mu"][idx] = judge(
            g[idx], i, geo, models[i].caster, invert_transform(geo["T_cam_obj"][i]), protocol, MU_LIST, models)
    return out


def summarize_accuracy(acc: np.ndarray, top_k: int = TOP_K) -> dict[str, Any]:
    """AP, AP0.8, AP0.4 (percent) and AP per mu of accuracy arrays (..., top_k, 6): the scene AP's (top_k = 50)
    or the per-object AP's (top_k = 10, :func:`summarize_object_accuracy`)."""
    acc = np.asarray(acc, dtype=float).reshape(-1, top_k, len(MU_LIST))
    if len(acc) == 0:
        return {"AP": 0.0, "AP0.8": 0.0, "AP0.4": 0.0, "AP_mu": {str(m): 0.0 for m in MU_LIST}}
    col = 100.0 * acc.mean(axis=(0, 1))
    return {"AP": float(100.0 * acc.mean()), "AP0.8": float(col[MU_LIST.index(0.8)]),
            "AP0.4": float(col[MU_LIST.index(0.4)]), "AP_mu": {str(m): float(c) for m, c in zip(MU_LIST, col)}}


def summarize_object_accuracy(acc: np.ndarray) -> dict[str, Any]:
    """AP, AP0.8, AP0.4 and AP per mu (percent) of per-object accuracy arrays (..., 10, 6) (:func:`eval_image`'s
    ``per_object``): the mean over images, k = 1..10 and mu."""
    return summarize_accuracy(acc, TOP_K_PER_OBJECT)
