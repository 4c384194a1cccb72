"""Heatmap-guided patch centres: a compact grasp-heatmap network and the peak picking that turns its heat into
RNGNet's patch centres (the paper's Grasp Heatmap Model stage, reimplemented small enough for a CPU).

The network sees the frame at 1/``HeatmapConfig.stride`` resolution (80 x 45 cells for 640 x 360 at stride 8, each
sampled at its centre pixel): RGB in [0, 1], the depth relative to the frame's median valid depth (m), and the
validity mask. It predicts, per pixel
of that grid, the logit of "a good grasp's centre projects here" (targets: a Gaussian of ``sigma`` cells around
each label's projected centre, merged by maximum; the penalty-reduced focal loss of CornerNet, negatives weighted
by (1 - y)^4, the loss the paper's heatmap uses).

Centres (:func:`peak_centres`): the heat's local maxima (3 x 3), best first, each lifted with the full-resolution
depth; greedy 3-D suppression keeps centres at least ``min_sep`` apart; when too few peaks clear ``min_heat``
the rest are filled with farthest-point samples of the foreground (:func:`~dyngrasp.rngnet.patches.
foreground_centres`), so a frame always gets its ``n`` centres where there is something to grasp.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

__all__ = ["HeatmapConfig", "HeatmapNet", "heatmap_input", "heatmap_targets", "focal_loss", "peak_pixels",
           "peak_centres", "heatmap_path", "load_heatmap", "save_heatmap", "SHIPPED_HEATMAPS", "HEATMAP_FORMAT",
           "HeatmapError"]

HEATMAP_FORMAT = 1
CHECKPOINT_DIR = Path(__file__).parent / "checkpoints"
#: shipped heatmap networks by name (``dyngrasp train-heatmap``; cards beside them)
SHIPPED_HEATMAPS = {"panda": CHECKPOINT_DIR / "heatmap_panda.pt"}


class HeatmapError(ValueError):
    """A heatmap checkpoint that is missing, unreadable or not of this format."""


@dataclass(frozen=True)
class HeatmapConfig:
    """stride: input and output resolution is the frame's / stride. width: channels of the first stage (the
    three stages have width, 2 width, 4 width). sigma: target Gaussian (cells of the output grid)."""

    stride: int = 8
    width: int = 8
    sigma: float = 1.0

    def __post_init__(self) -> None:
        if self.stride < 1 or self.width < 4 or self.sigma <= 0:
            raise ValueError(f"HeatmapConfig needs stride >= 1, width >= 4 and sigma > 0, got {self}")


def _conv(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, dilation, dilation=dilation, bias=False),
                         nn.BatchNorm2d(cout), nn.LeakyReLU(0.01, inplace=True))


class HeatmapNet(nn.Module):
    """A small encoder-decoder: (B, 5, h, w) -> (B, 1, h, w) heat logits (h, w: the frame / stride)."""

    def __init__(self, cfg: HeatmapConfig = HeatmapConfig()) -> None:
        super().__init__()
        w = cfg.width
        self.cfg = cfg
        self.e1 = nn.Sequential(_conv(5, w), _conv(w, w))
        self.e2 = nn.Sequential(_conv(w, 2 * w, 2), _conv(2 * w, 2 * w))
        self.e3 = nn.Sequential(_conv(2 * w, 4 * w, 2), _conv(4 * w, 4 * w, dilation=2), _conv(4 * w, 4 * w,
                                                                                                dilation=4))
        self.d2 = _conv(4 * w + 2 * w, 2 * w)
        self.d1 = _conv(2 * w + w, w)
        self.out = nn.Conv2d(w, 1, 1)
        nn.init.constant_(self.out.bias, -4.0)  # start near "no grasp" (the focal loss's prior)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f1 = self.e1(x)
        f2 = self.e2(f1)
        f3 = self.e3(f2)
        u2 = F.interpolate(f3, size=f2.shape[-2:], mode="bilinear", align_corners=False)
        u2 = self.d2(torch.cat([u2, f2], 1))
        u1 = F.interpolate(u2, size=f1.shape[-2:], mode="bilinear", align_corners=False)
        return self.out(self.d1(torch.cat([u1, f1], 1)))


def heatmap_input(rgb: np.ndarray, depth: np.ndarray, stride: int) -> np.ndarray:
    """The network input (5, H // stride, W // stride) float32 of one frame, sampled at each cell's centre pixel:
    RGB in [0, 1], the depth relative to the frame's median valid depth (m; 0 where there is no reading) and the
    validity mask."""
    h, w = depth.shape
    hh, ww = h // stride, w // stride
    o = stride // 2
    d = np.asarray(depth[o:hh * stride:stride, o:ww * stride:stride], dtype=np.float32)
    ok = d > 0
    med = float(np.median(d[ok])) if ok.any() else 0.0
    rel = np.where(ok, d - np.float32(med), np.float32(0.0))
    c = np.asarray(rgb[o:hh * stride:stride, o:ww * stride:stride], dtype=np.float32) * np.float32(1.0 / 255.0)
    return np.concatenate([c.transpose(2, 0, 1), rel[None], ok[None].astype(np.float32)])


def heatmap_targets(uv: np.ndarray, shape: tuple[int, int], stride: int, sigma: float) -> np.ndarray:
    """(H // stride, W // stride) float32 target of full-resolution pixels ``uv`` (N, 2): a Gaussian of ``sigma``
    cells around each one's cell, merged by maximum (1 at the centre cells)."""
    hh, ww = shape[0] // stride, shape[1] // stride
    out = np.zeros((hh, ww), np.float32)
    if len(uv) == 0:
        return out
    cu = np.asarray(uv[:, 0], float) / stride - 0.5  # cell coordinates of the pixel centres
    cv = np.asarray(uv[:, 1], float) / stride - 0.5
    r = int(np.ceil(3 * sigma))
    for u, v in zip(np.round(cu).astype(int), np.round(cv).astype(int)):
        if not (0 <= u < ww and 0 <= v < hh):
            continue
        u0, u1, v0, v1 = max(u - r, 0), min(u + r + 1, ww), max(v - r, 0), min(v + r + 1, hh)
        yy, xx = np.mgrid[v0:v1, u0:u1]
        g = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * sigma ** 2)).astype(np.float32)
        np.maximum(out[v0:v1, u0:u1], g, out=out[v0:v1, u0:u1])
    return out


def focal_loss(logits: torch.Tensor, target: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """CornerNet's penalty-reduced focal loss (alpha 2, beta 4) of heat ``logits`` against Gaussian ``target``
    (same shape), averaged over the positive cells (target 1); ``valid`` masks cells out."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = (target >= 0.999).float()
    neg = 1.0 - pos
    if valid is not None:
        pos, neg = pos * valid, neg * valid
    lp = -torch.log(p) * (1 - p) ** 2 * pos
    ln = -torch.log(1 - p) * p ** 2 * (1 - target) ** 4 * neg
    return (lp.sum() + ln.sum()) / pos.sum().clamp(min=1.0)


def peak_pixels(heat: np.ndarray, stride: int, k: int, min_heat: float) -> tuple[np.ndarray, np.ndarray]:
    """The heat's 3 x 3 local maxima above ``min_heat``, best first, at most ``k``: full-resolution pixels (k', 2)
    (u, v; the centre of the peak's cell) and their heat (k',)."""
    t = torch.from_numpy(np.ascontiguousarray(heat, dtype=np.float32))[None, None]
    peak = (t == F.max_pool2d(t, 3, 1, 1))[0, 0].numpy() & (heat >= min_heat)
    vs, us = np.nonzero(peak)
    order = np.argsort(-heat[vs, us], kind="stable")[:k]
    vs, us = vs[order], us[order]
    uv = np.stack([(us + 0.5) * stride, (vs + 0.5) * stride], axis=1)
    return uv, heat[vs, us]


def peak_centres(heat: np.ndarray, depth: np.ndarray, K: np.ndarray, n: int, stride: int, min_sep: float,
                 mask: np.ndarray | None = None, min_heat: float = 0.05) -> np.ndarray:
    """(n', 3) camera-frame patch centres (m) from a heat map (probabilities, (H // stride, W // stride)): its
    peaks best first (only inside ``mask``, full resolution, when given; only where there is depth), lifted with
    ``depth``, each at least ``min_sep`` (m) from the centres kept before it; n' <= n."""
    from .patches import lift_pixels

    h, w = depth.shape
    uv, _ = peak_pixels(heat, stride, 4 * n, min_heat)
    if len(uv):
        ui = np.clip(uv[:, 0].astype(int), 0, w - 1)
        vi = np.clip(uv[:, 1].astype(int), 0, h - 1)
        keep = depth[vi, ui] > 0
        if mask is not None:
            keep &= np.asarray(mask, bool)[vi, ui]
        uv = uv[keep]
    if len(uv) == 0:
        return np.zeros((0, 3))
    pts = lift_pixels(depth, K, uv)
    chosen: list[int] = []
    for i, p in enumerate(pts):
        if all(np.linalg.norm(p - pts[j]) >= min_sep for j in chosen):
            chosen.append(i)
            if len(chosen) == n:
                break
    return pts[chosen]


def save_heatmap(path: str | Path, net: HeatmapNet, extra: dict[str, Any] | None = None) -> None:
    """Write a heatmap checkpoint (weights, config, format and ``extra``: step, elapsed_s, ...)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp")
    torch.save({"format": HEATMAP_FORMAT, "kind": "heatmap", "config": asdict(net.cfg), "model": net.state_dict(),
                **(extra or {})}, tmp)
    tmp.replace(p)


def heatmap_path(checkpoint: str | Path | None = None) -> Path:
    """The file of a heatmap checkpoint: a path, or a shipped name of :data:`SHIPPED_HEATMAPS` (None: ``panda``)."""
    name = "panda" if checkpoint is None else str(checkpoint)
    return SHIPPED_HEATMAPS.get(name, Path(name))


def load_heatmap(checkpoint: str | Path | None = None) -> tuple[HeatmapNet, dict[str, Any]]:
    """A heatmap network in eval mode and its checkpoint dict: a path, or a shipped name (None: ``panda``)."""
    p = heatmap_path(checkpoint)
    if not p.exists():
        shipped = ", ".join(SHIPPED_HEATMAPS)
        raise HeatmapError(f"heatmap checkpoint {str(p)!r} not found (shipped: {shipped}; train one with "
                           "`dyngrasp train-heatmap`)")
    try:
        ck = torch.load(p, map_location="cpu", weights_only=False)
    except Exception as e:  # a truncated or foreign file
        raise HeatmapError(f"{p}: not a readable heatmap checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(ck, dict) or ck.get("kind") != "heatmap" or ck.get("format") != HEATMAP_FORMAT:
        raise HeatmapError(f"{p}: not a heatmap checkpoint of format {HEATMAP_FORMAT}")
    net = HeatmapNet(HeatmapConfig(**ck["config"]))
    net.load_state_dict(ck["model"])
    net.eval()
    return net, ck
