"""Training loop of RNGNet on CPU: AdamW, cosine learning rate, anchor shifting, checkpoints and resume.

``train(TrainConfig(...))`` writes to ``out_dir``: ``last.pt`` (every ``ckpt_every`` steps, with the
optimiser, for ``resume``), ``model.pt`` (weights, learned anchors and configs only: what the
detector loads), ``log.csv`` (one row per ``log_every`` steps) and ``loss.png``.
"""

from __future__ import annotations

import csv
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..grasps import rngnet_angles
from ..grippers import PANDA
from .anchors import initial_anchors, shift_anchors
from .data import load_shards
from .model import CHECKPOINT_FORMAT, ModelConfig, RNGNet
from .sampler import PatchSampler, SamplerConfig
from .targets import distill_loss, rngnet_loss

__all__ = ["TrainConfig", "train", "save_checkpoint", "CHECKPOINT_FORMAT"]

@dataclass
class TrainConfig:
    """data_dir: shards of :func:`dyngrasp.rngnet.data.build_dataset`. steps: optimiser steps; each uses
    ``images`` images x ``per_image`` patches. shift_steps: anchor shifting runs every ``shift_every``
    steps before this step. bf16: autocast the forward pass to bfloat16. init: a ``model.pt`` to fine-tune
    (its weights and learned anchors; no anchor shifting then; its own cost is recorded as ``init_elapsed_s``).
    quality_targets: anchor cells learn the quality of their label (0.2 / mu) rather than 0/1 (see
    :func:`dyngrasp.rngnet.targets.rngnet_loss`). teacher: a ``model.pt`` (or shipped name) to distil: the loss
    is ``(1 - distill_weight)`` times the label loss plus ``distill_weight`` times
    :func:`~dyngrasp.rngnet.targets.distill_loss` against the teacher's outputs on the same patches; the student
    takes the teacher's learned anchors (no anchor shifting) and is conditioned on the teacher's angle and width."""

    data_dir: str
    out_dir: str
    steps: int = 6000
    images: int = 8
    per_image: int = 8
    lr: float = 2e-3
    weight_decay: float = 1e-2
    warmup: int = 200
    shift_steps: int = 1500
    shift_every: int = 250
    ckpt_every: int = 250
    log_every: int = 25
    seed: int = 0
    threads: int = 2
    bf16: bool = False
    max_minutes: float | None = None
    reload_every: int = 250
    init: str | None = None
    quality_targets: bool = False
    teacher: str | None = None
    distill_weight: float = 0.5
    model: ModelConfig = field(default_factory=ModelConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def save_checkpoint(path: str | Path, model: RNGNet, gamma: torch.Tensor, beta: torch.Tensor, cfg: TrainConfig,
                    step: int, extra: dict | None = None) -> None:
    """Write the detector checkpoint (no optimiser state)."""
    torch.save({"format": CHECKPOINT_FORMAT, "model": model.state_dict(), "gamma": gamma.clone(),
                "beta": beta.clone(), "model_config": model.cfg.to_dict(), "sampler_config": asdict(cfg.sampler),
                "w_ref": PANDA.w_ref, "step": step, "train_config": cfg.to_dict(), **(extra or {})}, path)


def _lr(cfg: TrainConfig, step: int, minutes: float = 0.0) -> float:
    """Linear warm-up, then cosine decay to 2 % over the steps or the ``max_minutes`` budget, whichever
    runs out first."""
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    p = (step - cfg.warmup) / max(cfg.steps - cfg.warmup, 1)
    if cfg.max_minutes:
        p = max(p, minutes / cfg.max_minutes)
    return cfg.lr * (0.02 + 0.98 * 0.5 * (1 + np.cos(np.pi * min(p, 1.0))))


def plot_log(csv_path: str | Path, png_path: str | Path) -> None:
    """Loss curves of a training log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(open(csv_path)))
    if not rows:
        return
    steps = [int(r["step"]) for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4))
    for k in ("loss", "theta_cls", "theta_off", "width", "anchor_cls", "anchor_off"):
        ax.plot(steps, [float(r[k]) for r in rows], label=k)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss (mean over log window)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)


def train(cfg: TrainConfig, resume: bool = False, progress: bool = True) -> dict[str, Any]:
    """Train (or resume) RNGNet; returns a summary (steps, wall time, samples/s, final losses)."""
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    torch.set_flush_denormal(True)  # tiny optimiser moments and gradients are otherwise 10x slower on CPU
    torch.manual_seed(cfg.seed)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = load_shards(cfg.data_dir)
    n_shards = len(list(Path(cfg.data_dir).glob("shard_*.npz")))
    sampler = PatchSampler(data, cfg.sampler, PANDA, seed=cfg.seed)
    model = RNGNet(cfg.model).to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    gamma = torch.tensor(initial_anchors(cfg.model.anchors), dtype=torch.float32)
    beta = gamma.clone()
    step, elapsed = 0, 0.0
    init_extra: dict[str, Any] = {}
    if cfg.init:
        from .detector import load_checkpoint

        net0, ck0 = load_checkpoint(cfg.init)
        if net0.cfg != cfg.model:
            raise ValueError(f"--init {cfg.init}: its model {net0.cfg} differs from the configured {cfg.model}")
        model.load_state_dict(net0.state_dict())
        gamma, beta = ck0["gamma"].float().clone(), ck0["beta"].float().clone()
        cfg.shift_steps = 0
        init_extra = {"init": str(cfg.init), "init_step": int(ck0.get("step", 0)) + int(ck0.get("init_step", 0)),
                      "init_elapsed_s": float(ck0.get("elapsed_s", 0.0)) + float(ck0.get("init_elapsed_s", 0.0))}
    teacher = None
    if cfg.teacher:
        from .detector import load_checkpoint

        if not 0.0 <= cfg.distill_weight <= 1.0:
            raise ValueError(f"distill_weight must be in [0, 1], got {cfg.distill_weight}")
        teacher, ck_t = load_checkpoint(cfg.teacher)
        teacher = teacher.to(memory_format=torch.channels_last).eval()
        for prm in teacher.parameters():
            prm.requires_grad_(False)
        gamma, beta = ck_t["gamma"].float().clone(), ck_t["beta"].float().clone()
        cfg.shift_steps = 0
        init_extra["teacher"] = str(cfg.teacher)
    last = out / "last.pt"
    if resume and last.exists():
        ck = torch.load(last, map_location="cpu", weights_only=False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        gamma, beta, step, elapsed = ck["gamma"], ck["beta"], int(ck["step"]), float(ck.get("elapsed_s", 0.0))
        sampler.rng = np.random.default_rng([cfg.seed, step])
        sampler.gen.manual_seed(cfg.seed * 1_000_003 + step)
    (out / "train_config.json").write_text(json.dumps(cfg.to_dict(), indent=1))
    log_path = out / "log.csv"
    fields = ["step", "lr", "loss", "theta_cls", "theta_off", "width", "anchor_cls", "anchor_off", "anchor_pos_rate",
              "shift", "distill", "elapsed_s"]
    if not (resume and log_path.exists()):
        with open(log_path, "w", newline="") as f:
            csv.DictWriter(f, fields).writeheader()
    model.train()
    window: list[dict[str, float]] = []
    shift_buf: list[np.ndarray] = []
    shift_err = 0.0
    bar = tqdm(total=cfg.steps, initial=step, desc="train", unit="step", disable=not progress, file=sys.stderr,
               dynamic_ncols=True)
    t_start = time.perf_counter() - elapsed
    while step < cfg.steps:
        if cfg.max_minutes is not None and (time.perf_counter() - t_start) / 60.0 > cfg.max_minutes:
            break
        if cfg.reload_every and step % cfg.reload_every == 0 and \
                len(list(Path(cfg.data_dir).glob("shard_*.npz"))) > n_shards:
            n_shards = len(list(Path(cfg.data_dir).glob("shard_*.npz")))
            rng, gen = sampler.rng, sampler.gen
            sampler = PatchSampler(load_shards(cfg.data_dir), cfg.sampler, PANDA, seed=cfg.seed)
            sampler.rng, sampler.gen = rng, gen
        x, labels = sampler.batch(cfg.images, cfg.per_image)
        if step < cfg.shift_steps and labels.valid.any():
            _, g_ang, b_ang = rngnet_angles(labels.rotations[labels.valid].numpy())
            shift_buf.append(np.stack([g_ang, b_ang]))
        for grp in opt.param_groups:
            grp["lr"] = _lr(cfg, step, (time.perf_counter() - t_start) / 60.0)
        xc = x.contiguous(memory_format=torch.channels_last)
        outs_t = None
        if teacher is not None:
            with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.bf16):
                outs_t = {k: v.float() for k, v in teacher(xc).items()}
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.bf16):
            outs = model(xc) if outs_t is None else model(xc, outs_t["theta"], outs_t["log_width"])
        loss, logs = rngnet_loss({k: v.float() for k, v in outs.items()}, labels, gamma, beta,
                                  quality=cfg.quality_targets)
        logs["distill"] = 0.0
        if outs_t is not None:
            kd, _ = distill_loss({k: v.float() for k, v in outs.items()}, outs_t)
            logs["distill"] = float(kd.detach())
            loss = (1.0 - cfg.distill_weight) * loss + cfg.distill_weight * kd
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_value_(model.parameters(), 1.0)
        opt.step()
        step += 1
        logs["loss"] = float(loss.detach())
        window.append(logs)
        if step < cfg.shift_steps and step % cfg.shift_every == 0 and shift_buf:
            ang = np.concatenate(shift_buf, axis=1)
            g_new, eg = shift_anchors(ang[0], gamma.numpy())
            b_new, eb = shift_anchors(ang[1], beta.numpy())
            gamma = torch.tensor(g_new, dtype=torch.float32)
            beta = torch.tensor(b_new, dtype=torch.float32)
            shift_err = eg + eb
            shift_buf.clear()
        if step % cfg.log_every == 0:
            mean = {k: float(np.mean([w[k] for w in window])) for k in window[0]}
            window.clear()
            with open(log_path, "a", newline="") as f:
                csv.DictWriter(f, fields).writerow({"step": step, "lr": opt.param_groups[0]["lr"], **mean,
                                                    "shift": shift_err, "elapsed_s": time.perf_counter() - t_start})
            bar.set_postfix(loss=f"{mean['loss']:.3f}", pos=f"{mean['anchor_pos_rate']:.3f}")
        bar.update(1)
        if step % cfg.ckpt_every == 0 or step == cfg.steps:
            el = time.perf_counter() - t_start
            torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "gamma": gamma, "beta": beta,
                        "step": step, "elapsed_s": el}, out / ".last.tmp")
            (out / ".last.tmp").replace(last)
            save_checkpoint(out / "model.pt", model, gamma, beta, cfg, step, {"elapsed_s": el, **init_extra})
            plot_log(log_path, out / "loss.png")
    bar.close()
    el = time.perf_counter() - t_start
    save_checkpoint(out / "model.pt", model, gamma, beta, cfg, step, {"elapsed_s": el, **init_extra})
    plot_log(log_path, out / "loss.png")
    n = step * cfg.images * cfg.per_image
    return {"steps": step, "wall_s": el, "patches": n, "images": sampler.n_images,
            "patches_per_s": n / el if el > 0 else 0.0, "gamma": gamma.tolist(), "beta": beta.tolist(),
            "out_dir": str(out)}
