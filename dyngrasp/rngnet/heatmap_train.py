"""Training the grasp-heatmap network (:mod:`dyngrasp.rngnet.heatmap`) on RNGNet's training shards.

Each image's targets are its labels' grasp centres (camera frame, :func:`dyngrasp.rngnet.data.build_dataset`)
projected into the image. The last ``val_images`` images are held out: the log records their loss and the
*centre recall*, the fraction of their labels within 2 cm of one of the 48 centres :func:`peak_centres` picks
(what the patch stage needs from the heatmap). Augmentation: depth noise sigma ~ U(0, noise_max) and pixel
dropout on the depth, per image, and a left-right mirror of the cells and targets with chance ``flip``.
Checkpoints every ``ckpt_every`` steps (``--resume`` goes on from the last), a CSV log, a loss PNG;
``max_minutes`` stops on the wall clock.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..pointcloud import project
from .heatmap import HeatmapConfig, HeatmapNet, focal_loss, heatmap_input, heatmap_targets, peak_centres, save_heatmap

__all__ = ["HeatmapTrainConfig", "train_heatmap", "centre_recall"]

RECALL_RADIUS = 0.02  # m: a label counts as covered when a centre lies this close (the patch labels' radius)
RECALL_CENTRES = 48


@dataclass
class HeatmapTrainConfig:
    """data_dir: RNGNet training shards. steps: optimiser steps of ``batch`` images. val_images: the last images,
    held out. threads: torch threads."""

    data_dir: str
    out_dir: str
    steps: int = 4000
    batch: int = 8
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup: int = 100
    noise_max: float = 0.005
    dropout_max: float = 0.02
    flip: float = 0.5
    val_images: int = 50
    val_every: int = 250
    ckpt_every: int = 250
    log_every: int = 25
    seed: int = 0
    threads: int = 2
    max_minutes: float | None = None
    model: HeatmapConfig = field(default_factory=HeatmapConfig)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _image_uv(d: dict[str, np.ndarray], i: int) -> np.ndarray:
    t = d["grasp_t"][d["grasp_image"] == i]
    return project(t, d["K"][i]) if len(t) else np.zeros((0, 2))


def _augment(depth: np.ndarray, rng: np.random.Generator, noise_max: float, dropout_max: float) -> np.ndarray:
    d = depth.astype(np.float32)
    valid = d > 0
    sigma = rng.uniform(0.0, noise_max)
    d = np.where(valid, d + rng.normal(0.0, sigma, d.shape).astype(np.float32), 0.0)
    d[rng.random(d.shape) < rng.uniform(0.0, dropout_max)] = 0.0
    return np.maximum(d, 0.0)


def centre_recall(net: HeatmapNet, d: dict[str, np.ndarray], images: np.ndarray, n: int = RECALL_CENTRES,
                  radius: float = RECALL_RADIUS, min_sep: float = 0.015) -> float:
    """Fraction of the labels of ``images`` within ``radius`` (m) of one of the ``n`` centres that
    :func:`~dyngrasp.rngnet.heatmap.peak_centres` picks from ``net``'s heat."""
    s = net.cfg.stride
    hit = total = 0
    net.eval()
    with torch.no_grad():
        for i in images:
            t = d["grasp_t"][d["grasp_image"] == i]
            if not len(t):
                continue
            depth = d["depth"][i].astype(np.float32)
            x = torch.from_numpy(heatmap_input(d["rgb"][i], depth, s))[None]
            heat = torch.sigmoid(net(x))[0, 0].numpy()
            c = peak_centres(heat, depth, d["K"][i], n, s, min_sep)
            total += len(t)
            if len(c):
                dist, _ = cKDTree(c).query(t)
                hit += int((dist <= radius).sum())
    net.train()
    return hit / total if total else 0.0


def _lr(cfg: HeatmapTrainConfig, step: int) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    return 0.5 * cfg.lr * (1 + np.cos(np.pi * min(1.0, (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup))))


def train_heatmap(cfg: HeatmapTrainConfig, resume: bool = False, progress: bool = True,
                  data: dict[str, np.ndarray] | None = None) -> dict[str, Any]:
    """Train (or with ``resume`` go on training) the heatmap network; writes ``heatmap.pt`` (last),
    ``log.csv``, ``loss.png`` and ``summary.json`` under ``cfg.out_dir``. ``data``: the loaded shards (default:
    :func:`~dyngrasp.rngnet.data.load_shards` of ``cfg.data_dir``). Returns the summary (steps, minutes, final
    validation loss and centre recall)."""
    import sys

    from tqdm import tqdm

    from .data import load_shards

    torch.set_num_threads(int(cfg.threads))
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    d = load_shards(cfg.data_dir) if data is None else data
    n_img = len(d["K"])
    if n_img <= cfg.val_images:
        raise ValueError(f"{n_img} images: need more than val_images={cfg.val_images}")
    train_idx, val_idx = np.arange(n_img - cfg.val_images), np.arange(n_img - cfg.val_images, n_img)
    s, shape = cfg.model.stride, d["depth"].shape[1:]
    targets = np.stack([heatmap_targets(_image_uv(d, i), shape, s, cfg.model.sigma) for i in range(n_img)])
    torch.manual_seed(cfg.seed)
    net = HeatmapNet(cfg.model)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    ck_path, log_path = out / "heatmap.pt", out / "log.csv"
    step, elapsed = 0, 0.0
    if resume and ck_path.exists():
        ck = torch.load(ck_path, map_location="cpu", weights_only=False)
        if ck.get("train_config", {}).get("model") != asdict(cfg.model):
            raise ValueError(f"{ck_path} was trained with another model config; start a new --out")
        net.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        step, elapsed = int(ck["step"]), float(ck["elapsed_s"])
    elif log_path.exists():
        log_path.unlink()
    rng = np.random.default_rng([cfg.seed, step])
    new_log = not log_path.exists()
    logf = log_path.open("a", newline="")
    writer = csv.writer(logf)
    if new_log:
        writer.writerow(["step", "minutes", "lr", "loss", "val_loss", "val_recall"])
    t0 = time.perf_counter() - elapsed
    bar = tqdm(total=cfg.steps, initial=step, desc="heatmap", unit="step", disable=not progress, file=sys.stderr,
               dynamic_ncols=True)
    losses: list[float] = []
    val_loss = val_recall = float("nan")

    def checkpoint() -> None:
        save_heatmap(ck_path, net, {"step": step, "elapsed_s": time.perf_counter() - t0, "optimizer":
                                    opt.state_dict(), "train_config": cfg.to_dict(), "val_loss": val_loss,
                                    "val_recall": val_recall})

    net.train()
    try:
        while step < cfg.steps:
            if cfg.max_minutes is not None and (time.perf_counter() - t0) / 60 >= cfg.max_minutes:
                break
            for g in opt.param_groups:
                g["lr"] = _lr(cfg, step)
            idx = rng.choice(train_idx, size=cfg.batch, replace=False)
            x = np.stack([heatmap_input(d["rgb"][i], _augment(d["depth"][i], rng, cfg.noise_max, cfg.dropout_max),
                                        s) for i in idx])
            y = targets[idx].copy()
            flip = rng.random(cfg.batch) < cfg.flip
            x[flip], y[flip] = x[flip][..., ::-1], y[flip][..., ::-1]  # mirror images (cells and targets alike)
            xt, yt = torch.from_numpy(np.ascontiguousarray(x)), torch.from_numpy(np.ascontiguousarray(y))[:, None]
            loss = focal_loss(net(xt), yt)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
            step += 1
            bar.update(1)
            if step % cfg.val_every == 0 or step == cfg.steps:
                with torch.no_grad():
                    net.eval()
                    xv = torch.from_numpy(np.stack([heatmap_input(d["rgb"][i], d["depth"][i].astype(np.float32), s)
                                                    for i in val_idx]))
                    val_loss = float(focal_loss(net(xv), torch.from_numpy(targets[val_idx])[:, None]))
                    net.train()
                val_recall = centre_recall(net, d, val_idx)
            if step % cfg.log_every == 0 or step == cfg.steps:
                writer.writerow([step, f"{(time.perf_counter() - t0) / 60:.3f}", f"{_lr(cfg, step - 1):.6g}",
                                 f"{np.mean(losses):.5f}", f"{val_loss:.5f}", f"{val_recall:.4f}"])
                logf.flush()
                bar.set_postfix(loss=f"{np.mean(losses):.3f}", recall=f"{val_recall:.2f}")
                losses = []
            if step % cfg.ckpt_every == 0:
                checkpoint()
    finally:
        bar.close()
        logf.close()
    if not np.isfinite(val_recall):
        val_recall = centre_recall(net, d, val_idx)
    checkpoint()
    _plot(log_path, out / "loss.png")
    summary = {"steps": step, "minutes": (time.perf_counter() - t0) / 60, "val_loss": val_loss,
               "val_recall": val_recall, "recall_radius_m": RECALL_RADIUS, "recall_centres": RECALL_CENTRES,
               "images": {"train": int(len(train_idx)), "val": int(len(val_idx))},
               "parameters": int(sum(p.numel() for p in net.parameters())), "config": cfg.to_dict()}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def _plot(csv_path: Path, png_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(csv_path.open()))
    if not rows:
        return
    step = [int(r["step"]) for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    ax[0].plot(step, [float(r["loss"]) for r in rows], label="train")
    ax[0].plot(step, [float(r["val_loss"]) for r in rows], label="held-out")
    ax[0].set(xlabel="step", ylabel="focal loss", yscale="log")
    ax[0].legend()
    ax[1].plot(step, [float(r["val_recall"]) for r in rows])
    ax[1].set(xlabel="step", ylabel=f"label recall of {RECALL_CENTRES} centres")
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)
