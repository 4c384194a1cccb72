"""``dyngrasp eval-ap``: the GraspNet-style AP of a detector on the cached RGB-D test scenes (the runner of
:mod:`dyngrasp.evaluation`, wired to the scenes of :mod:`envs.datasets`).

    dyngrasp eval-ap --detector rngnet --split all --scenes 30 --out out/ap.json
    dyngrasp eval-ap --detector heuristic --objects my_objects/ --scenes 10 --per-object
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass
from typing import Any

from ..detection.registry import DETECTORS, detector_config, make_detector
from ..registry import OptionError
from .bench import (
    BenchError,
    add_executor_args,
    parse_policy_options,
    run_on,
    run_options_from_args,
    same_across_workers,
)
from .io import stdout_to_stderr, write_json
from .jobs import JobError, pin_threads
from .scene_sources import CachedTestScenes

__all__ = ["add_parser", "eval_ap_command", "format_ap", "format_per_object"]


def add_parser(sub: Any, _positive_int: Any) -> None:
    """Register ``eval-ap`` on the main parser's sub-parsers."""
    ap = sub.add_parser("eval-ap", help="GraspNet-style AP of a grasp detector on the cached RGB-D test scenes")
    ap.add_argument("--detector", required=True, choices=list(DETECTORS), help="detector")
    ap.add_argument("--split", default=None, choices=["seen", "similar", "novel", "all", "val"],
                    help="test split (default seen), or val: seen-object validation scenes for tuning (not test "
                         "scenes)")
    ap.add_argument("--objects", default=None, metavar="FOLDER",
                    help="score on your own objects instead of a split: a folder of .urdf/.obj files (as the envs' "
                         "objects=PATH takes); its test scenes are generated deterministically and cached under "
                         "the folder's content hash, its labels (for the oracle) built on demand and cached")
    ap.add_argument("--per-object", action="store_true",
                    help="also print the AP of every object over the images it appears in, worst first (and by "
                         "shape family where the split has families); the JSON always has them")
    ap.add_argument("--scenes", type=_positive_int, default=30, help="scenes per split (default 30, 4 views each)")
    ap.add_argument("--views", type=_positive_int, default=4,
                    help="camera views per scene (default 4, the published test set's; fewer are quicker)")
    ap.add_argument("--seed", type=int, default=0, help="detector seed (random, heuristic)")
    ap.add_argument("--out", help="write the result (JSON) here")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_executor_args(ap, _positive_int)
    ap.add_argument("--detector-arg", dest="detector_options", action="append", default=[], metavar="NAME=VALUE",
                    help="detector option with a YAML value, repeatable (the options of dyngrasp.detection.registry, "
                         "e.g. --detector-arg denoise=off); the flags below are short forms of rngnet's")
    ap.add_argument("--checkpoint", default=None,
                    help="rngnet: model.pt or a shipped name, panda-kd (default), panda or panda-fast-64")
    ap.add_argument("--patch-size", type=_positive_int, default=None, help="rngnet: S (default: the checkpoint's)")
    ap.add_argument("--num-centers", type=_positive_int, default=None, help="rngnet: patches per frame (default 48)")
    ap.add_argument("--top-k", type=_positive_int, default=None, help="rngnet: anchor cells per patch (default 10)")
    ap.add_argument("--grasp-depth", type=float, default=None,
                    help="rngnet: fingertip depth beyond the grasp point (m; default: the detector's)")
    ap.add_argument("--backend", default=None,
                    help="rngnet: auto (default) | eager | channels-last | bf16 | torchscript | "
                         "torchscript-bf16 | onnx | onnx-int8")
    ap.add_argument("--depth-noise", type=float, default=0.0, help="Gaussian depth noise sigma (m) added to the "
                    "test images (robustness)")
    ap.add_argument("--sensor", default="ideal", choices=["ideal", "stereo"],
                    help="the depth the detector sees: ideal (the render, default) or stereo (an active-stereo "
                         "camera: occlusion shadows, invalid edges, range-dependent noise, dark-surface dropout; "
                         "dyngrasp.sensor_model)")
    ap.add_argument("--hand-filter", action="store_true",
                    help="drop the detector's grasps whose Panda hand hits the observed scene (HandFilter)")
    ap.add_argument("--protocol", default="panda-hull", choices=["panda-hull", "panda", "graspnet"],
                    help="how grasps are judged: panda-hull (default; the Panda hand's PyBullet collision hulls and "
                         "its finger pads), panda (the hand as boxes, flat pads; the default before 2026-12-16) or "
                         "graspnet (graspnetAPI's evaluation gripper and central-line contacts)")


def format_ap(res: dict[str, Any]) -> str:
    """Table of an :func:`dyngrasp.evaluation.runner.eval_split` result (AP in percent), one row per split."""
    head = f"{'detector':<16} {'split':<8} {'scenes':>6} {'images':>6} {'AP':>6} {'AP0.8':>6} {'AP0.4':>6}"
    lines = [head, "-" * len(head)]
    rows = list(res.get("per_split", [])) if res["split"] == "all" else []
    for r in rows + [res]:
        lines.append(f"{res['detector']:<16} {r['split']:<8} {r['scenes']:>6} {r['images']:>6} {r['AP']:>6.2f} "
                     f"{r['AP0.8']:>6.2f} {r['AP0.4']:>6.2f}")
    lines.append(f"protocol {res.get('protocol', 'panda')}; wall time {res['wall_time_s']:.1f} s "
                 f"(detector {res['detect_time_s']:.1f} s)")
    return "\n".join(lines)


def format_per_object(res: dict[str, Any], limit: int | None = None) -> str:
    """Table of a result's per-object AP (percent, over the images each object appears in), worst first, then
    the per-family table when the split has families; ``limit``: only the worst that many objects."""
    rows = res["per_object"][:limit] if limit else res["per_object"]
    fam = any("family" in r for r in rows)
    head = f"{'object':<28} {'family' if fam else '':<12} {'images':>6} {'AP':>6} {'AP0.8':>6} {'AP0.4':>6}"
    lines = [f"per object, worst first ({len(rows)} of {len(res['per_object'])}):", head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['name']:<28} {r.get('family', ''):<12} {r['images']:>6} {r['AP']:>6.2f} "
                     f"{r['AP0.8']:>6.2f} {r['AP0.4']:>6.2f}")
    if res.get("per_family"):
        head = f"{'family':<16} {'objects':>7} {'images':>6} {'AP':>6} {'AP0.8':>6} {'AP0.4':>6}"
        lines += ["", "per family, worst first:", head, "-" * len(head)]
        for r in res["per_family"]:
            lines.append(f"{r['family']:<16} {r['objects']:>7} {r['images']:>6} {r['AP']:>6.2f} {r['AP0.8']:>6.2f} "
                         f"{r['AP0.4']:>6.2f}")
    return "\n".join(lines)


def _objects_and_split(args: argparse.Namespace) -> tuple[str | None, str, str | None]:
    """The folder of ``--objects`` (absolute; checked: every file loads), the split to score and the folder's
    content hash; without ``--objects``: ``(None, --split or seen, None)``."""
    if args.objects is None:
        return None, args.split or "seen", None
    if args.split is not None:
        raise BenchError("give --objects or --split, not both: a folder of objects is its own split ('user')")
    from pathlib import Path

    from envs.datasets import USER_SPLIT, folder_hash

    from ..objects import catalogue

    folder = str(Path(args.objects).expanduser().resolve())
    try:
        with stdout_to_stderr():
            catalogue(folder)  # every file loads, or a clear error that names the file
        digest = folder_hash(folder)
    except (OSError, ValueError) as e:
        raise BenchError(str(e)) from None
    return folder, USER_SPLIT, digest


def _build_folder_labels(folder: str, args: argparse.Namespace) -> None:
    """The oracle poses its objects' labels: build the folder's missing ones first (cached, so a second run or an
    interrupted one goes on where it stopped), with a progress bar."""
    from ..labels.build import build_labels

    summary = build_labels(folder, workers=max(1, int(args.workers or 1)), progress=not args.no_progress)
    if summary["errors"]:
        name, error = summary["errors"][0]
        raise BenchError(f"labels of {name} could not be built: {error}")


@dataclass(frozen=True)
class APJob:
    """One test scene of an AP run: the detector (name, options, seed, hand filter, torch threads), the scene
    (split, index among the first ``scenes``) and how it is judged (protocol, depth noise, sensor)."""

    detector: str
    detector_options: dict[str, Any]
    seed: int
    hand_filter: bool
    split: str
    index: int
    scenes: int
    protocol: str
    depth_noise: float
    sensor: str
    threads: int = 1
    objects: str | None = None
    views: int = 4

    def spec(self) -> str:
        """What the worker's detector depends on, as text."""
        return json.dumps([self.detector, self.detector_options, self.seed, self.hand_filter, self.threads],
                          sort_keys=True, default=str)


_DETECTOR: dict[str, Any] = {}


def _detector(job: APJob) -> tuple[Any, dict[str, Any]]:
    """The worker's detector for ``job`` (built once per specification) and its resolved configuration."""
    spec = job.spec()
    if spec not in _DETECTOR:
        _DETECTOR.clear()
        pin_threads(job.threads)
        try:
            det = make_detector(job.detector, job.detector_options, seed=job.seed)
        except OptionError as e:
            raise JobError(str(e)) from None
        pin_threads(job.threads)
        config = {**detector_config(job.detector, det, job.detector_options), "hand_filter": job.hand_filter,
                  "threads": job.threads}
        if job.hand_filter:
            from ..detection.hand_filter import HandFilter

            det = HandFilter(det)
        _DETECTOR[spec] = (det, config)
    return _DETECTOR[spec]


def run_ap_job(job: APJob) -> dict[str, Any]:
    """The :func:`~dyngrasp.evaluation.runner.scene_record` of one scene, with the detector's resolved
    configuration (``detector_config``)."""
    from ..evaluation.runner import scene_record

    det, config = _detector(job)
    with stdout_to_stderr():  # PyBullet's banner, when the scene is built on first use
        scene = CachedTestScenes(views=job.views, objects=job.objects).scene_set(job.split, job.scenes)[job.index]
    rec = scene_record(det, scene, job.split, job.index, protocol=job.protocol, depth_noise=job.depth_noise,
                       sensor=job.sensor)
    return {**rec, "detector_config": config}


def eval_ap_command(args: argparse.Namespace) -> int:
    """``dyngrasp eval-ap``: one job per scene on the chosen executor; prints the table, writes the JSON."""
    import time

    from tqdm import tqdm

    from ..evaluation.runner import split_summary

    t0 = time.perf_counter()
    opts = parse_policy_options(args.detector_options, what="detector option", example="denoise=off")
    for k, v in (("checkpoint", args.checkpoint), ("patch_size", args.patch_size), ("backend", args.backend),
                 ("num_centers", args.num_centers), ("top_k", args.top_k), ("grasp_depth", args.grasp_depth)):
        if v is not None:
            if k in opts:
                raise BenchError(f"{k} is given both as --{k.replace('_', '-')} and as --detector-arg")
            opts[k] = v
    if args.depth_noise < 0:
        raise BenchError(f"--depth-noise must be >= 0, got {args.depth_noise}")
    try:
        opts = asdict(DETECTORS.options(args.detector, opts))  # bad options fail here, before any worker starts
    except OptionError as e:
        raise BenchError(str(e)) from None
    objects, split, folder = _objects_and_split(args)
    source = CachedTestScenes(views=args.views, objects=objects)
    try:
        splits = source.splits(split)
    except ValueError as e:
        raise BenchError(str(e)) from None
    if objects is not None and args.detector == "oracle":
        _build_folder_labels(objects, args)
    jobs = [APJob(args.detector, opts, args.seed, bool(args.hand_filter), s, i, args.scenes, args.protocol,
                  float(args.depth_noise), args.sensor, args.threads, objects, args.views)
            for s in splits for i in range(args.scenes)]
    name = args.detector + ("+hand" if args.hand_filter else "")
    header = {"command": "eval-ap", **{k: v for k, v in asdict(jobs[0]).items() if k not in ("split", "index")},
              "split": split, **({"objects_hash": folder} if folder else {})}
    run = run_options_from_args(args)
    bar = tqdm(total=len(jobs), desc=f"AP {name} {split}", unit="scene", disable=args.no_progress,
               file=sys.stderr, dynamic_ncols=True)
    done: list[float] = []

    def tick(job: APJob, rec: dict[str, Any]) -> None:
        done.append(rec["AP"])
        bar.update(1)
        bar.set_postfix(AP=f"{sum(done) / len(done):.1f}")

    try:
        records, info = run_on(run, run_ap_job, jobs, lambda j: f"{j.split}/{j.index}", header, tick)
    finally:
        bar.close()
    config = same_across_workers([r.pop("detector_config") for r in records], "detector configuration")
    sets = {s: source.scene_set(s, args.scenes) for s in splits}
    res = split_summary(name, split, records, sets, protocol=args.protocol, depth_noise=float(args.depth_noise),
                        sensor=args.sensor, family=None if objects is not None else source.family)
    res["detector_config"] = config
    if objects is not None:
        res["objects"] = {"folder": objects, "hash": folder, "count": len(res["per_object"])}
    if split == "all":
        res["per_split"] = []
        for sp in splits:
            rows = [r for r in res["per_scene"] if r["split"] == sp]
            imgs = sum(r["images"] for r in rows)
            mean = {k: sum(r[k] * r["images"] for r in rows) / max(imgs, 1) for k in ("AP", "AP0.8", "AP0.4")}
            res["per_split"].append({"split": sp, "scenes": len(rows), "images": imgs, **mean})
    res["run"] = {**asdict(info), "wall_time_s": time.perf_counter() - t0}
    res["wall_time_s"] = res["run"]["wall_time_s"]
    print(format_ap(res))
    if args.per_object:
        print(format_per_object(res))
    if args.out:
        write_json(args.out, res)
        print(f"wrote {args.out}")
    return 0
