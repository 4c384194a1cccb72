"""The RNGNet sub-commands of ``dyngrasp``: ``data build``, ``train`` and ``detect``.

    dyngrasp data build --out out/rngnet_data --scenes 160 --views 5
    dyngrasp train --data out/rngnet_data --out out/rngnet_run --steps 6000 [--resume]
    dyngrasp detect --rgb rgb.png --depth depth.png --fx 386 --fy 386 --cx 320 --cy 180 --out grasps.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from ..panda import MAX_OPENING

__all__ = ["add_parsers", "COMMANDS"]


class UserError(ValueError):
    """A bad argument: printed as one line by the main CLI."""


def add_parsers(sub: Any, positive_int: Any) -> None:
    """Register ``data``, ``train``, ``train-heatmap`` and ``detect`` on the main parser's sub-parsers."""
    d = sub.add_parser("data", help="RNGNet training data (rendered scenes of seen objects with grasp labels)")
    dsub = d.add_subparsers(dest="data_command", required=True)
    db = dsub.add_parser("build", help="render and label training scenes into shards (resumes)")
    db.add_argument("--out", required=True, help="dataset folder")
    db.add_argument("--scenes", type=positive_int, default=160, help="clutter scenes (default 160)")
    db.add_argument("--views", type=positive_int, default=5, help="cameras per scene (default 5)")
    db.add_argument("--scenes-per-shard", type=positive_int, default=4)
    db.add_argument("--seed", type=int, default=10_000, help="scene i uses env seed SEED + i")
    db.add_argument("--worker", default="0/1", help="K/N: build only shards s with s %% N == K (parallel runs)")
    # the choices of dyngrasp.rngnet.data.LABEL_PROTOCOLS, written out: importing it here would load torch
    db.add_argument("--label-protocol", default="graspnet", choices=["graspnet", "panda", "panda-hull"],
                    help="what a good label is: graspnet (central-line mu, finger and palm boxes; default), "
                         "panda (flat-pad mu and no Franka-hand collision, as the AP evaluator's panda protocol) or "
                         "panda-hull (as panda, with the pads on the finger hull's face, as the AP's default)")
    db.add_argument("--max-mu", type=float, default=0.4, help="keep labels with mu <= this (default 0.4)")
    db.add_argument("--no-progress", action="store_true")
    t = sub.add_parser("train", help="train RNGNet on a dataset folder (checkpoints, --resume, CSV log, loss PNG)")
    t.add_argument("--data", required=True, help="dataset folder of `dyngrasp data build`")
    t.add_argument("--out", required=True, help="run folder (model.pt, last.pt, log.csv, loss.png)")
    t.add_argument("--steps", type=positive_int, default=6000)
    t.add_argument("--images", type=positive_int, default=4, help="images per step")
    t.add_argument("--per-image", type=positive_int, default=16, help="patches per image per step")
    t.add_argument("--patch-size", type=positive_int, default=32, help="S (default 32)")
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--max-minutes", type=float, default=None, help="stop (and checkpoint) after this wall time")
    t.add_argument("--bf16", action="store_true", help="bfloat16 autocast forward")
    t.add_argument("--ablation", default="none",
                   help="none, or ablations joined by '+': no-norm, no-scale-norm, fixed-size, no-scale-aug, "
                        "no-gate, depth-only, z-only")
    t.add_argument("--width", type=positive_int, default=32,
                   help="channels of the first stage (32: half-width ResNet-18, the paper's; 16: quarter width, "
                        "about 2-3x faster)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=positive_int, default=2,
                   help="torch threads (default 2; use 1 when other jobs share the CPU: waiting threads spin)")
    t.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    t.add_argument("--init", default=None, metavar="MODEL_PT",
                   help="fine-tune: start from this model.pt's weights and learned anchors (no anchor shifting)")
    t.add_argument("--stereo", type=float, default=0.0, metavar="P",
                   help="chance that a training image passes through the active-stereo camera model (default 0)")
    t.add_argument("--teacher", default=None, metavar="MODEL_PT",
                   help="distil this model.pt (or shipped name, e.g. panda) into the network being trained: the loss "
                        "mixes the labels with the teacher's outputs, and the teacher's anchors are kept")
    t.add_argument("--distill-weight", type=float, default=0.5,
                   help="with --teacher: the share of the distillation loss in [0, 1] (default 0.5)")
    t.add_argument("--quality-targets", action="store_true",
                   help="anchor cells learn their label's quality 0.2/mu (quality focal loss) instead of 0/1")
    t.add_argument("--no-progress", action="store_true")
    h = sub.add_parser("train-heatmap", help="train the grasp-heatmap network of center_mode=heatmap on a dataset "
                                             "folder (checkpoints, --resume, CSV log, loss PNG)")
    h.add_argument("--data", required=True, help="dataset folder of `dyngrasp data build`")
    h.add_argument("--out", required=True, help="run folder (heatmap.pt, log.csv, loss.png, summary.json)")
    h.add_argument("--steps", type=positive_int, default=4000)
    h.add_argument("--batch", type=positive_int, default=8, help="images per step")
    h.add_argument("--lr", type=float, default=2e-3)
    h.add_argument("--width", type=positive_int, default=8, help="channels of the first stage (default 8)")
    h.add_argument("--stride", type=positive_int, default=8,
                   help="the network works on cells of stride x stride pixels (default 8: 80 x 45 for 640 x 360)")
    h.add_argument("--val-images", type=positive_int, default=50, help="the last images, held out (default 50)")
    h.add_argument("--max-minutes", type=float, default=None, help="stop (and checkpoint) after this wall time")
    h.add_argument("--seed", type=int, default=0)
    h.add_argument("--threads", type=positive_int, default=2, help="torch threads (default 2)")
    h.add_argument("--resume", action="store_true", help="continue from OUT/heatmap.pt")
    h.add_argument("--no-progress", action="store_true")
    x = sub.add_parser("detect", help="run RNGNet on your own RGB-D images; writes grasps JSON and an overlay PNG")
    x.add_argument("--rgb", required=True, help="RGB image (PNG/JPG)")
    x.add_argument("--depth", required=True, help="depth image: 16-bit PNG (units set by --depth-scale) or .npy (m); "
                        "0, NaN or inf: no reading")
    for k in ("fx", "fy", "cx", "cy"):
        x.add_argument(f"--{k}", type=float, required=True, help="intrinsics (pixels)")
    x.add_argument("--depth-scale", type=float, default=0.001, help="metres per depth unit (default 0.001: mm)")
    x.add_argument("--gripper-width", type=float, default=MAX_OPENING,
                   help="max opening (m); sets w_ref = 0.75 x width")
    x.add_argument("--checkpoint", default=None,
                   help="model.pt or a shipped name: panda-kd (default), panda, panda-fast-64")
    x.add_argument("--num-centers", type=positive_int, default=48)
    x.add_argument("--top", type=positive_int, default=10, help="grasps drawn on the overlay")
    x.add_argument("--out", required=True, help="grasps JSON path; the overlay goes beside it as .png")


ABLATIONS = {
    "none": ({}, {}),
    "no-norm": ({"normalise": False, "centre": False}, {}),
    "no-scale-norm": ({"normalise": False}, {}),
    "fixed-size": ({"adaptive": False}, {}),
    "no-scale-aug": ({"scale_aug": False}, {}),
    "no-gate": ({}, {"gate": False}),
    "depth-only": ({}, {"inputs": "xyz"}),
    "z-only": ({}, {"inputs": "z"}),
}
"""Each ablation's SamplerConfig / ModelConfig overrides. no-norm: camera-frame XYZ in metres (the paper's "without
Patch Normalization"); no-scale-norm: XYZ re-centred but divided by the fixed w_ref, not the patch's w."""


def _sampler_for(ablation: str, patch_size: int) -> tuple[Any, Any]:
    """SamplerConfig and ModelConfig of an ablation: one name of ``ABLATIONS`` or several joined by '+'
    (``fixed-size+no-scale-aug``: both switched off)."""
    from ..rngnet.model import ModelConfig
    from ..rngnet.sampler import SamplerConfig

    s: dict[str, Any] = {"patch_size": patch_size}
    m: dict[str, Any] = {}
    for name in ablation.split("+"):
        if name not in ABLATIONS:
            raise UserError(f"unknown ablation {name!r}; choose from {', '.join(ABLATIONS)} (join several with '+')")
        s.update(ABLATIONS[name][0])
        m.update(ABLATIONS[name][1])
    return SamplerConfig(**s), ModelConfig(**m)


def data_build(args: argparse.Namespace) -> int:
    from envs.datasets import render_clutter_scene

    from ..rngnet.data import build_dataset

    try:
        k, n = (int(v) for v in args.worker.split("/"))
        if not 0 <= k < n:
            raise ValueError
    except ValueError:
        raise UserError(f"--worker must be K/N with 0 <= K < N, got {args.worker!r}") from None
    res = build_dataset(args.out, render_clutter_scene, args.scenes, args.views, args.scenes_per_shard, args.seed,
                        max_mu=args.max_mu, progress=not args.no_progress, worker=(k, n),
                        label_protocol=args.label_protocol)
    print(f"data  {res['built_scenes']} scenes built ({res['images']} images, {res['labels']} labels) in "
          f"{res['wall_s']:.1f} s: {res['images_per_s']:.3f} images/s; objects in pool {res['objects']}")
    return 0


def train_cmd(args: argparse.Namespace) -> int:
    from ..rngnet.train import TrainConfig, train

    if not Path(args.data).is_dir():
        raise UserError(f"--data {args.data}: no such folder")
    sampler, model = _sampler_for(args.ablation, args.patch_size)
    model = dataclasses.replace(model, width=args.width)
    if not 0.0 <= args.stereo <= 1.0:
        raise UserError(f"--stereo is a probability in [0, 1], got {args.stereo}")
    sampler = dataclasses.replace(sampler, stereo=args.stereo)
    cfg = TrainConfig(args.data, args.out, steps=args.steps, images=args.images, per_image=args.per_image,
                      lr=args.lr, seed=args.seed, bf16=args.bf16, max_minutes=args.max_minutes, model=model,
                      sampler=sampler, threads=args.threads, init=args.init,
                      quality_targets=args.quality_targets, teacher=args.teacher,
                      distill_weight=args.distill_weight)
    if not 0.0 <= args.distill_weight <= 1.0:
        raise UserError(f"--distill-weight is a share in [0, 1], got {args.distill_weight}")
    if args.init and not Path(args.init).is_file():
        raise UserError(f"--init {args.init}: no such checkpoint")
    res = train(cfg, resume=args.resume, progress=not args.no_progress)
    print(f"train  {res['steps']} steps, {res['patches']} patches in {res['wall_s'] / 60:.1f} min "
          f"({res['patches_per_s']:.1f} patches/s); wrote {res['out_dir']}/model.pt")
    return 0


def train_heatmap_cmd(args: argparse.Namespace) -> int:
    from ..rngnet.heatmap import HeatmapConfig
    from ..rngnet.heatmap_train import HeatmapTrainConfig, train_heatmap

    if not Path(args.data).is_dir():
        raise UserError(f"--data {args.data}: no such folder")
    cfg = HeatmapTrainConfig(args.data, args.out, steps=args.steps, batch=args.batch, lr=args.lr,
                             val_images=args.val_images, max_minutes=args.max_minutes, seed=args.seed,
                             threads=args.threads, model=HeatmapConfig(stride=args.stride, width=args.width))
    res = train_heatmap(cfg, resume=args.resume, progress=not args.no_progress)
    print(f"train-heatmap  {res['steps']} steps in {res['minutes']:.1f} min; held-out loss {res['val_loss']:.4f}, "
          f"label recall of {res['recall_centres']} centres at {100 * res['recall_radius_m']:.0f} cm "
          f"{100 * res['val_recall']:.1f} %; wrote {args.out}/heatmap.pt")
    return 0


def _read_depth(path: str, scale: float) -> np.ndarray:
    """The depth image at ``path`` in metres (float32, 0 = no reading): a ``.npy`` in metres or an image read
    unchanged and multiplied by ``scale`` (m per unit). NaN and +-inf pixels (ROS float depth) become 0 with one
    warning line on stderr that counts them; negative depth is a :class:`UserError`."""
    from ..geometry import depth_no_reading

    if path.endswith(".npy"):
        d = np.load(path).astype(np.float32)
    else:
        import cv2

        raw = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise UserError(f"cannot read depth image {path}")
        if raw.ndim != 2:
            raise UserError(f"depth image {path} has {raw.shape[2]} channels; expected one (16-bit PNG)")
        d = raw.astype(np.float32) * np.float32(scale)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        d = depth_no_reading(d, f"depth image {path}")
    for w in caught:
        print(f"dyngrasp: warning: {w.message}", file=sys.stderr)
    if (d < 0).any():
        raise UserError(f"depth image {path} holds negative values; use 0 (or NaN) for pixels without a reading")
    return d


def detect_cmd(args: argparse.Namespace) -> int:
    import cv2

    from ..geometry import RGBDFrame
    from ..grippers import PANDA
    from ..rngnet.detector import RNGNetDetector

    bgr = cv2.imread(args.rgb, cv2.IMREAD_COLOR)
    if bgr is None:
        raise UserError(f"cannot read RGB image {args.rgb}")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    depth = _read_depth(args.depth, args.depth_scale)
    if depth.shape != rgb.shape[:2]:
        raise UserError(f"RGB {rgb.shape[:2]} and depth {depth.shape} sizes differ")
    if not (depth > 0).any():
        raise UserError("depth image has no valid (positive) pixel")
    if not 0.0 < args.gripper_width <= 0.5:
        raise UserError(f"--gripper-width must be in (0, 0.5] m, got {args.gripper_width}")
    K = np.array([[args.fx, 0.0, args.cx], [0.0, args.fy, args.cy], [0.0, 0.0, 1.0]])
    gripper = PANDA.scaled(args.gripper_width / PANDA.max_width, name=f"gripper_{args.gripper_width:g}")
    det = RNGNetDetector(args.checkpoint, gripper=gripper, num_centers=args.num_centers)
    g = det.detect(RGBDFrame(rgb, depth, K, np.eye(4)))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rows = [{"score": float(g.scores[i]), "width": float(g.widths[i]), "depth": float(g.depths[i]),
             "translation": g.translations[i].tolist(), "rotation": g.rotations[i].tolist()} for i in range(len(g))]
    out.write_text(json.dumps({"frame": "camera (OpenCV: x right, y down, z forward), metres",
                               "gripper_frame": "x approach, y closing, z height; fingertips at t + depth * x",
                               "timing_s": det.last_timing, "grasps": rows}, indent=1) + "\n")
    png = out.with_suffix(".png")
    cv2.imwrite(str(png), cv2.cvtColor(draw_grasps(rgb, g, K, args.top), cv2.COLOR_RGB2BGR))
    print(f"detect  {len(g)} grasps in {sum(det.last_timing.values()) * 1000:.0f} ms; wrote {out} and {png}")
    return 0


def draw_grasps(rgb: np.ndarray, grasps: Any, K: np.ndarray, top: int = 10) -> np.ndarray:
    """RGB copy with the ``top`` best grasps drawn as jaw lines (green = best ... red = worst)."""
    import cv2

    from ..pointcloud import project

    img = rgb.copy()
    n = min(top, len(grasps))
    for i in range(n - 1, -1, -1):
        t, R, w = grasps.translations[i], grasps.rotations[i], grasps.widths[i]
        tip = t + grasps.depths[i] * R[:, 0]
        pts = np.array([tip - w / 2 * R[:, 1], tip + w / 2 * R[:, 1], t - w / 2 * R[:, 1], t + w / 2 * R[:, 1]])
        uv = np.floor(project(pts, K)).astype(int)  # the pixel holding each point
        f = i / max(n - 1, 1)
        col = (int(255 * f), int(255 * (1 - f)), 0)
        cv2.line(img, tuple(uv[0]), tuple(uv[2]), col, 2)
        cv2.line(img, tuple(uv[1]), tuple(uv[3]), col, 2)
        cv2.line(img, tuple(uv[2]), tuple(uv[3]), col, 2)
    return img


COMMANDS = {"data": data_build, "train": train_cmd, "train-heatmap": train_heatmap_cmd, "detect": detect_cmd}
