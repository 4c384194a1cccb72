"""Running a detector over the test scenes: the frames it sees (:func:`scene_frame`, with the optional stereo
sensor model and depth noise), one scene (:func:`eval_scene`) and a split (:func:`eval_split`), scored by the
metric of :mod:`dyngrasp.evaluation.ap`.

The scenes come from a :class:`SceneSource` the caller passes in: this module never builds or loads scenes
itself (the composition root's :class:`dyngrasp.app.scene_sources.CachedTestScenes` wraps ``envs.datasets``).
A scene is a dict of the layout of ``envs.datasets.build_test_scene``: ``rgb`` (V, H, W, 3), ``depth`` (V, H, W),
``K`` (V, 3, 3), ``T_world_cam`` (V, 4, 4), ``T_world_obj`` (M, 4, 4), ``object_catalogue`` (M,), ``seed``.
"""

from __future__ import annotations

import sys
import time
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..geometry import RGBDFrame
from ..sensor_model import SENSORS, stereo_depth
from .ap import MU_LIST, TOP_K, eval_image, summarize_accuracy, summarize_object_accuracy
from .protocols import DEFAULT_PROTOCOL, Protocol, get_protocol

__all__ = ["SceneSet", "SceneSource", "SceneEval", "scene_frame", "noisy_frame", "sensor_frame", "evaluate_scene",
           "eval_scene", "scene_record", "per_object_ap", "split_summary", "eval_split"]


class SceneSet(typing.Protocol):
    """The first scenes of one split: ``len(s)`` of them, ``s[i]`` a scene dict (see the module doc); ``views``,
    ``width`` and ``height`` are how they were rendered and ``fingerprint`` names the code and data that built
    them (a result records it)."""

    fingerprint: str
    views: int
    width: int
    height: int

    def __len__(self) -> int: ...

    def __getitem__(self, i: int) -> dict[str, Any]: ...


class SceneSource(typing.Protocol):
    """Where :func:`eval_split` gets its scenes."""

    def splits(self, split: str) -> tuple[str, ...]:
        """The splits ``split`` names (``all``: every test split); ``ValueError`` for an unknown one."""
        ...

    def scene_set(self, split: str, scenes: int) -> SceneSet:
        """The first ``scenes`` scenes of one split."""
        ...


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


@dataclass
class SceneEval:
    """One scene's evaluation: ``acc`` (V, 50, 6) scene P@k per image, ``detect_s`` the seconds spent in
    ``detect``, and ``objects``: one entry per object and image it appears in, ``{"object": index, "name":
    catalogue name, "view": image, "acc": (10, 6) P@k of that object's own top 10}`` (the per-object AP's input)."""

    acc: np.ndarray
    detect_s: float
    objects: list[dict[str, Any]]


def evaluate_scene(detector: Any, scene: dict[str, Any], views: Sequence[int] | None = None,
                   protocol: str | Protocol = DEFAULT_PROTOCOL, depth_noise: float = 0.0,
                   sensor: str = "ideal") -> SceneEval:
    """Evaluate ``detector`` on the views of one scene (:class:`SceneEval`).

    A detector with ``set_scene`` (the oracle) is given the scene's ground-truth object poses
    ``{object index: (catalogue name, T_world_obj 4x4)}`` before each view. depth_noise: sigma (m) of
    Gaussian noise added to the depth the detector sees (seeded by scene seed and view). sensor: ``ideal`` or
    ``stereo`` (:func:`sensor_frame`, applied before the noise)."""
    views = range(len(scene["T_world_cam"])) if views is None else views
    protocol = get_protocol(protocol)
    names = [str(n) for n in scene["object_catalogue"]]
    out, objects, t_det = [], [], 0.0
    for v in views:
        if hasattr(detector, "set_scene"):
            detector.set_scene({i: (n, np.asarray(T)) for i, (n, T) in enumerate(zip(names, scene["T_world_obj"]))})
        t0 = time.perf_counter()
        seed = int(scene["seed"]) * 16 + v
        grasps = detector.detect(noisy_frame(sensor_frame(scene_frame(scene, v), sensor, seed), depth_noise, seed))
        t_det += time.perf_counter() - t0
        if grasps.frame != "camera":
            raise ValueError(f"{type(detector).__name__}.detect returned frame={grasps.frame!r}; expected 'camera'")
        acc, details = eval_image(grasps, scene, v, protocol=protocol, return_details=True)
        out.append(acc)
        objects += [{"object": int(i), "name": names[i], "view": int(v), "acc": a}
                    for i, a in sorted(details["per_object"].items())]
    acc = np.stack(out) if out else np.zeros((0, TOP_K, len(MU_LIST)))
    return SceneEval(acc, t_det, objects)


def eval_scene(detector: Any, scene: dict[str, Any], views: Sequence[int] | None = None,
               protocol: str | Protocol = DEFAULT_PROTOCOL, depth_noise: float = 0.0,
               sensor: str = "ideal") -> tuple[np.ndarray, float]:
    """Accuracy arrays (V, 50, 6) of ``detector`` on the views of one scene and the seconds spent in ``detect``
    (:func:`evaluate_scene` without the per-object arrays)."""
    r = evaluate_scene(detector, scene, views, protocol=protocol, depth_noise=depth_noise, sensor=sensor)
    return r.acc, r.detect_s


def scene_record(detector: Any, scene: dict[str, Any], split: str, index: int, *,
                 protocol: str | Protocol = DEFAULT_PROTOCOL, depth_noise: float = 0.0,
                 sensor: str = "ideal") -> dict[str, Any]:
    """One scene's result: ``split``, ``index``, ``seed``, ``images``, ``AP``, ``AP0.8``, ``AP0.4``, ``detect_s``,
    ``acc`` (the accuracy arrays (V, 50, 6) of :func:`evaluate_scene`) and ``objects`` (its per-object entries), as
    nested lists so that the record is JSON-able and can come back from a worker."""
    r = evaluate_scene(detector, scene, protocol=get_protocol(protocol), depth_noise=depth_noise, sensor=sensor)
    summ = summarize_accuracy(r.acc)
    return {"split": split, "index": int(index), "seed": int(scene["seed"]), "images": len(r.acc), "AP": summ["AP"],
            "AP0.8": summ["AP0.8"], "AP0.4": summ["AP0.4"], "detect_s": r.detect_s, "acc": r.acc.tolist(),
            "objects": [{**o, "acc": np.asarray(o["acc"]).tolist()} for o in r.objects]}


def per_object_ap(records: Sequence[dict[str, Any]], family: Callable[[str], str] | None = None
                  ) -> tuple[list[dict[str, Any]], list[dict[str, Any]] | None]:
    """The per-object AP of :func:`scene_record` s: one row per catalogue object, ``name``, ``images`` (the images
    it appears in), ``AP``, ``AP0.8``, ``AP0.4`` (percent, over those images, k = 1..10 and mu), sorted worst
    first (ties by name); with ``family`` (catalogue name -> shape family) also each row's ``family`` and one
    row per family over its objects' images (``objects``, ``images``, ``AP``, ...), worst first."""
    by_name: dict[str, list[Any]] = {}
    for r in records:
        for o in r.get("objects", []):
            by_name.setdefault(o["name"], []).append(o["acc"])
    rows = []
    for name, accs in by_name.items():
        summ = summarize_object_accuracy(np.asarray(accs, dtype=float))
        row = {"name": name, "images": len(accs), "AP": summ["AP"], "AP0.8": summ["AP0.8"], "AP0.4": summ["AP0.4"]}
        if family is not None:
            row["family"] = family(name)
        rows.append(row)
    rows.sort(key=lambda r: (r["AP"], r["name"]))
    if family is None:
        return rows, None
    fams: dict[str, list[str]] = {}
    for row in rows:
        fams.setdefault(row["family"], []).append(row["name"])
    fam_rows = []
    for fam, members in fams.items():
        accs = [a for n in members for a in by_name[n]]
        summ = summarize_object_accuracy(np.asarray(accs, dtype=float))
        fam_rows.append({"family": fam, "objects": len(members), "images": len(accs), "AP": summ["AP"],
                         "AP0.8": summ["AP0.8"], "AP0.4": summ["AP0.4"]})
    fam_rows.sort(key=lambda r: (r["AP"], r["family"]))
    return rows, fam_rows


def split_summary(name: str, split: str, records: Sequence[dict[str, Any]], sets: dict[str, SceneSet], *,
                  protocol: str | Protocol = DEFAULT_PROTOCOL, depth_noise: float = 0.0,
                  sensor: str = "ideal", family: Callable[[str], str] | None = None) -> dict[str, Any]:
    """The AP of a split from its :func:`scene_record` s (in scene order): the dict of :func:`eval_split` without
    the wall time."""
    accs = [np.asarray(r["acc"], dtype=float).reshape(-1, TOP_K, len(MU_LIST)) for r in records]
    allacc = np.concatenate(accs) if accs else np.zeros((0, TOP_K, len(MU_LIST)))
    summ = summarize_accuracy(allacc)
    first = sets[next(iter(sets))]
    per_object, per_family = per_object_ap(records, family)
    out = {"detector": name, "split": split, "scenes": len(records), "images": int(len(allacc)),
           "AP": summ["AP"], "AP0.8": summ["AP0.8"], "AP0.4": summ["AP0.4"], "AP_mu": summ["AP_mu"],
           "views": first.views, "resolution": [first.width, first.height], "protocol": get_protocol(protocol).name,
           "depth_noise": depth_noise, "sensor": sensor, "testset": {s: sets[s].fingerprint for s in sets},
           "per_scene": [{k: v for k, v in r.items() if k not in ("acc", "objects")} for r in records],
           "per_object": per_object, "detect_time_s": float(sum(r["detect_s"] for r in records))}
    if per_family is not None:
        out["per_family"] = per_family
    return out


def eval_split(detector: Any, split: str, scenes: int = 30, *, source: SceneSource,
               protocol: str | Protocol = DEFAULT_PROTOCOL, progress: bool = True, depth_noise: float = 0.0,
               sensor: str = "ideal", family: Callable[[str], str] | None = None) -> dict[str, Any]:
    """GraspNet-style AP of ``detector`` (an object with ``detect``, e.g. from
    :func:`dyngrasp.detection.registry.make_detector`) on the first ``scenes`` scenes of ``split`` from ``source``
    (a :class:`SceneSource`; the test splits ``seen``/``similar``/``novel``, ``all`` = the three together, or
    ``val``), in this process (``dyngrasp eval-ap --executor`` spreads the scenes over workers).

    Returns ``detector``, ``split``, ``scenes``, ``images``, ``AP``, ``AP0.8``, ``AP0.4`` (percent), ``AP_mu``
    (percent per mu), ``views``, ``resolution`` ([width, height]), ``protocol``, ``depth_noise``, ``sensor``,
    ``testset`` (the scene fingerprint per split), ``per_scene`` (split, index, seed, images, AP, AP0.8, AP0.4,
    ``detect_s``), ``per_object`` (:func:`per_object_ap`, worst first), with ``family`` (catalogue name -> shape
    family) ``per_family``, ``wall_time_s`` and ``detect_time_s``."""
    from tqdm import tqdm

    if isinstance(detector, str) or not hasattr(detector, "detect"):
        raise TypeError(f"eval_split takes a detector object with detect(frame), got {detector!r}; make one with "
                        "dyngrasp.detection.registry.make_detector")
    name = getattr(detector, "name", type(detector).__name__)
    protocol = get_protocol(protocol)
    splits = source.splits(split)
    jobs = [(s, i) for s in splits for i in range(scenes)]
    sets = {s: source.scene_set(s, scenes) for s in splits}
    t0 = time.perf_counter()
    records: list[dict[str, Any]] = []
    bar = tqdm(jobs, desc=f"AP {name} {split}", unit="scene", disable=not progress, file=sys.stderr,
               dynamic_ncols=True)
    for s, i in bar:
        records.append(scene_record(detector, sets[s][i], s, i, protocol=protocol, depth_noise=depth_noise,
                                    sensor=sensor))
        bar.set_postfix(AP=f"{np.mean([r['AP'] for r in records]):.1f}")
    out = split_summary(name, split, records, sets, protocol=protocol, depth_noise=depth_noise, sensor=sensor,
                        family=family)
    out["wall_time_s"] = time.perf_counter() - t0
    return out
