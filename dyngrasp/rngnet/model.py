"""The Regional Normalized Grasp Network: a half-width ResNet-18 on NGS patches with Point-wise Gates.

Input (N, 6, S, S): RGB in [0, 1] and NGS-normalised XYZ (see :mod:`dyngrasp.rngnet.patches`).
Stage 1 predicts, per patch, THETA_BINS in-plane angle logits with per-bin offsets and per-bin
log-widths (width = w_ref * exp(value)); stage 2, conditioned on the arg-max angle and its width,
predicts A*A (gamma, beta) anchor-cell logits and a 3-D centre offset per cell (units of
alpha = w_ref / 3).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .anchors import ANCHORS, THETA_BINS, decode_theta

__all__ = ["ModelConfig", "RNGNet", "CHECKPOINT_FORMAT"]

#: Version of the ``model.pt`` layout that :func:`dyngrasp.rngnet.detector.load_checkpoint` reads and
#: :func:`dyngrasp.rngnet.train.save_checkpoint` writes.
CHECKPOINT_FORMAT = 1


@dataclass(frozen=True)
class ModelConfig:
    """Architecture switches (the ablations flip them).

    inputs: ``rgbxyz`` (6 channels), ``xyz`` (depth only) or ``z`` (the depth channel alone: the paper's
    Z-only row; its gates, if on, see only z). gate: Point-wise Gates before each stage.
    width: channels of the first stage (32 = half-width ResNet-18). embed: head width."""

    inputs: str = "rgbxyz"
    gate: bool = True
    width: int = 32
    embed: int = 256
    anchors: int = ANCHORS

    def __post_init__(self) -> None:
        if self.inputs not in ("rgbxyz", "xyz", "z"):
            raise ValueError(f"ModelConfig.inputs must be 'rgbxyz', 'xyz' or 'z', got {self.inputs!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def _act() -> nn.Module:
    return nn.LeakyReLU(0.01, inplace=True)


class _Block(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int) -> None:
        super().__init__()
        self.c1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.b1 = nn.BatchNorm2d(cout)
        self.c2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.b2 = nn.BatchNorm2d(cout)
        self.act = _act()
        self.short = None
        if stride != 1 or cin != cout:
            self.short = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.act(self.b1(self.c1(x)))
        y = self.b2(self.c2(y))
        return self.act(y + (x if self.short is None else self.short(x)))


class _Gate(nn.Module):
    """Per-pixel, per-channel sigmoid gate computed from the normalised XYZ alone."""

    def __init__(self, c: int, cin: int = 3) -> None:
        super().__init__()
        h = max(c // 2, 8)
        self.mlp = nn.Sequential(nn.Conv2d(cin, h, 1), nn.BatchNorm2d(h), _act(), nn.Conv2d(h, c, 1), nn.BatchNorm2d(c),
                                 _act(), nn.Conv2d(c, c, 1), nn.Sigmoid())

    def forward(self, feat: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        if xyz.shape[-1] != feat.shape[-1]:
            xyz = F.interpolate(xyz, size=feat.shape[-2:], mode="nearest")
        return feat * self.mlp(xyz)


def _mlp(cin: int, cout: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(cin, hidden), nn.LayerNorm(hidden), nn.ReLU(inplace=True), nn.Dropout(0.2),
                         nn.Linear(hidden, cout))


class RNGNet(nn.Module):
    """See the module docstring. ``forward`` returns a dict of raw outputs."""

    def __init__(self, cfg: ModelConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or ModelConfig()
        w = cfg.width
        half = w // 2
        geo = 1 if cfg.inputs == "z" else 3
        self.embed_xyz = nn.Sequential(nn.Conv2d(geo, half, 1, bias=False), nn.BatchNorm2d(half))
        self.embed_rgb = nn.Sequential(nn.Conv2d(3, half, 1, bias=False), nn.BatchNorm2d(half)) \
            if cfg.inputs == "rgbxyz" else None
        cin = w if cfg.inputs == "rgbxyz" else half
        self.stem = nn.Sequential(nn.Conv2d(cin, w, 5, 1, 2, bias=False), nn.BatchNorm2d(w), _act())
        chans = [w, 2 * w, 4 * w, 8 * w]
        ins = [w] + chans[:-1]
        self.stages = nn.ModuleList(nn.Sequential(_Block(i, o, 2), _Block(o, o, 1)) for i, o in zip(ins, chans))
        self.gates = nn.ModuleList(_Gate(i, geo) for i in ins) if cfg.gate else None
        feat, e = chans[-1], cfg.embed
        self.proj = nn.Linear(feat, e) if feat != e else nn.Identity()
        self.theta_cls = _mlp(e, THETA_BINS, e)
        self.theta_off = _mlp(e, THETA_BINS, e)
        self.width = _mlp(e, THETA_BINS, e)
        self.info = nn.Sequential(nn.Linear(2, 32), nn.LayerNorm(32), nn.ReLU(inplace=True))
        self.fuse_in = nn.Sequential(nn.Linear(e + 32, e // 4), nn.LayerNorm(e // 4), nn.ReLU(inplace=True))
        self.fuse_out = nn.Sequential(nn.Linear(e // 4, e), nn.LayerNorm(e))
        cells = cfg.anchors ** 2
        self.anchor_cls = _mlp(e, cells, e)
        self.anchor_off = _mlp(e, cells * 3, e)
        self._init()

    def _init(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="leaky_relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.Linear):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                nn.init.zeros_(m.bias)
        # start the classifiers at a low positive rate (focal-loss practice)
        for head in (self.theta_cls, self.anchor_cls):
            nn.init.constant_(head[-1].bias, -float(np.log(99.0)))

    def features(self, x: torch.Tensor) -> torch.Tensor:
        xyz = x[:, 5:6] if self.cfg.inputs == "z" else x[:, 3:6]
        f = self.embed_xyz(xyz)
        if self.embed_rgb is not None:
            f = torch.cat([self.embed_rgb(x[:, :3]), f], dim=1)
        f = self.stem(F.leaky_relu(f, 0.01))
        for i, stage in enumerate(self.stages):
            if self.gates is not None:
                f = self.gates[i](f, xyz)
            f = stage(f)
        return self.proj(f.mean(dim=(2, 3)))

    def forward(self, x: torch.Tensor, theta: torch.Tensor | None = None,
                log_width: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Raw outputs. ``theta``/``log_width`` (N,) override the conditioning (default: the network's own
        arg-max bin, detached)."""
        f = self.features(x)
        t_cls, t_off, w_log = self.theta_cls(f), self.theta_off(f), self.width(f)
        with torch.no_grad():
            k = t_cls.argmax(dim=1)
            th = decode_theta(k, t_off.gather(1, k[:, None])[:, 0]) if theta is None else theta
            wl = w_log.gather(1, k[:, None])[:, 0] if log_width is None else log_width
        info = self.info(torch.stack([th, wl], dim=1).to(f.dtype))
        g = self.fuse_in(torch.cat([f, info], dim=1))
        f2 = F.relu(f + self.fuse_out(g))
        cells = self.cfg.anchors ** 2
        return {"theta_logits": t_cls, "theta_offsets": t_off, "log_widths": w_log, "theta": th, "log_width": wl,
                "anchor_logits": self.anchor_cls(f2), "anchor_offsets": self.anchor_off(f2).view(-1, cells, 3)}
