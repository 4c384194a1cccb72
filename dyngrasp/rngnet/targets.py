"""Training targets and losses of RNGNet (per patch, in the Normalized Grasp Space).

A patch's labels are the ground-truth grasps whose grasp point lies within alpha = w_ref / 3 of the
patch centre, with translations relative to the centre (camera frame of the patch) and angles in
the RNGNet decomposition. Stage-1 targets (theta bins, offsets, log-widths) are computed here in
numpy; the (gamma, beta) anchor-cell labels depend on the network's own predicted theta and are built
inside :func:`rngnet_loss`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .anchors import THETA_BINS, anchor_grid, encode_theta, rotation_matrices

__all__ = ["PatchLabels", "theta_targets", "focal_loss", "quality_focal_loss", "label_quality", "rngnet_loss",
           "ANCHOR_POS_TRACE", "LOSS_WEIGHTS", "distill_loss"]

# positive anchor cell iff cos(angle / 2) >= 0.99 to the nearest label (gripper symmetry): trace >= 4 * 0.99^2 - 1
ANCHOR_POS_TRACE = 4.0 * 0.99 ** 2 - 1.0
LOSS_WEIGHTS = {"theta_cls": 1.0, "theta_off": 5.0, "width": 1.0, "anchor_cls": 1.0, "anchor_off": 1.0}
_FLIP = torch.diag(torch.tensor([1.0, -1.0, -1.0]))  # 180 degrees about the approach axis


@dataclass
class PatchLabels:
    """Padded labels of N patches, K slots each. offsets (N, K, 3) in units of alpha, rotations (N, K, 3, 3),
    theta (N, K), log_width (N, K) = log(width / w_ref), valid (N, K) bool, quality (N, K) in [0, 1]
    (:func:`label_quality`; None: every label counts as 1)."""

    offsets: torch.Tensor
    rotations: torch.Tensor
    theta: torch.Tensor
    log_width: torch.Tensor
    valid: torch.Tensor
    quality: torch.Tensor | None = None


def label_quality(score: np.ndarray) -> np.ndarray:
    """Quality in [0, 1] of labels with score 1.1 - mu: 0.2 / mu, so 1 for mu = 0.2 (the strictest friction
    the metric tests), 0.5 for mu = 0.4, 0.33 for mu = 0.6; 0 for a failed label (mu = -1)."""
    mu = 1.1 - np.asarray(score, dtype=float)
    return np.where(mu > 0, np.clip(0.2 / np.maximum(mu, 1e-6), 0.0, 1.0), 0.0)


def theta_targets(labels: PatchLabels) -> dict[str, torch.Tensor]:
    """Per-bin class target in [0, 0.462] (2 sigmoid(n_k / max n) - 1), mean offset and mean log-width,
    and the regression mask n_k > 0; all (N, THETA_BINS)."""
    k, off = encode_theta(labels.theta)
    onehot = F.one_hot(k, THETA_BINS).float() * labels.valid[..., None].float()  # (N, K, B)
    n = onehot.sum(1)
    nmax = n.max(dim=1, keepdim=True).values.clamp(min=1.0)
    cls = torch.where(n > 0, 2.0 * torch.sigmoid(n / nmax) - 1.0, torch.zeros_like(n))
    denom = n.clamp(min=1.0)
    return {"cls": cls, "mask": n > 0, "offset": (onehot * off[..., None]).sum(1) / denom,
            "log_width": (onehot * labels.log_width[..., None]).sum(1) / denom}


def focal_loss(logits: torch.Tensor, positive: torch.Tensor, alpha: float, gamma: float = 2.0) -> torch.Tensor:
    """Binary focal loss summed and divided by the number of positives (by 1 if there are none)."""
    p = torch.sigmoid(logits.float()).clamp(1e-4, 1 - 1e-4)
    pos = positive.float()
    loss = -alpha * (1 - p) ** gamma * torch.log(p) * pos - (1 - alpha) * p ** gamma * torch.log(1 - p) * (1 - pos)
    return loss.sum() / pos.sum().clamp(min=1.0)


def quality_focal_loss(logits: torch.Tensor, target: torch.Tensor, positive: torch.Tensor,
                       gamma: float = 2.0) -> torch.Tensor:
    """Quality focal loss (soft targets ``target`` in [0, 1]): |t - p|^gamma * BCE(p, t), halved so that with
    0/1 targets it equals :func:`focal_loss` with alpha = 0.5; summed and divided by the number of
    ``positive`` cells (by 1 if there are none)."""
    p = torch.sigmoid(logits.float()).clamp(1e-4, 1 - 1e-4)
    t = target.float()
    loss = 0.5 * (t - p).abs() ** gamma * -(t * torch.log(p) + (1 - t) * torch.log(1 - p))
    return loss.sum() / positive.float().sum().clamp(min=1.0)


def _masked_smooth_l1(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.float()
    while m.dim() < pred.dim():
        m = m[..., None]
    loss = F.smooth_l1_loss(pred.float(), target, reduction="none", beta=1.0) * m
    return loss.sum() / mask.float().sum().clamp(min=1.0)


def anchor_labels(theta: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor,
                  labels: PatchLabels) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Positive mask (N, A*A) of the anchor cells around predicted angles ``theta`` (N,), the offset
    target (N, A*A, 3) and the quality (N, A*A; 0 off the positives) of each cell's label: the best-quality
    label within the positive angle of the cell, else the rotation-nearest one."""
    g, b = anchor_grid(gamma, beta)
    Ra = rotation_matrices(theta[:, None], g[None], b[None])  # (N, C, 3, 3)
    Rg = labels.rotations
    tr = torch.einsum("ncij,nkij->nck", Ra, Rg)
    tr_flip = torch.einsum("ncij,nkij->nck", Ra, Rg @ _FLIP)
    tr = torch.maximum(tr, tr_flip).masked_fill(~labels.valid[:, None, :], -10.0)
    q = labels.quality.float() if labels.quality is not None else labels.valid.float()
    match = tr >= ANCHOR_POS_TRACE
    key = torch.where(match, 10.0 + q[:, None, :] + 1e-3 * tr, tr)  # matched: best quality first
    idx = key.argmax(dim=2)
    pos = match.any(dim=2)
    off = torch.gather(labels.offsets, 1, idx[..., None].expand(-1, -1, 3))
    qual = torch.gather(q, 1, idx) * pos.float()
    return pos, off, qual


def rngnet_loss(out: dict[str, torch.Tensor], labels: PatchLabels, gamma: torch.Tensor,
                beta: torch.Tensor, weights: dict[str, float] | None = None,
                quality: bool = False) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss and its named terms (floats) for the raw outputs of :class:`RNGNet` on labelled patches.
    quality: anchor cells learn their label's quality (:func:`quality_focal_loss`) instead of 0/1, so the
    score ranks low-friction grasps first; needs ``labels.quality``."""
    w = {**LOSS_WEIGHTS, **(weights or {})}
    tt = theta_targets(labels)
    terms = {
        "theta_cls": focal_loss(out["theta_logits"], tt["cls"] >= 0.4, alpha=0.25),
        "theta_off": _masked_smooth_l1(out["theta_offsets"], tt["offset"], tt["mask"]),
        "width": _masked_smooth_l1(out["log_widths"], tt["log_width"], tt["mask"]),
    }
    pos, off, qual = anchor_labels(out["theta"].float(), gamma, beta, labels)
    if quality:
        if labels.quality is None:
            raise ValueError("quality targets need PatchLabels.quality (the labels' scores)")
        terms["anchor_cls"] = quality_focal_loss(out["anchor_logits"], qual, pos)
    else:
        terms["anchor_cls"] = focal_loss(out["anchor_logits"], pos, alpha=0.5)
    terms["anchor_off"] = _masked_smooth_l1(out["anchor_offsets"], off, pos)
    total = sum(w[k] * v for k, v in terms.items())
    logs = {k: float(v.detach()) for k, v in terms.items()}
    logs["anchor_pos_rate"] = float(pos.float().mean())
    return total, logs


def distill_loss(student: dict[str, torch.Tensor], teacher: dict[str, torch.Tensor],
                 weights: dict[str, float] | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """Knowledge distillation of RNGNet's raw outputs: the student's classifiers learn the teacher's
    probabilities as soft targets (:func:`quality_focal_loss`, normalised by the cells where the teacher is
    confident: theta bins at p >= 0.4, anchor cells at p >= 0.5), its regressions (angle offsets, widths, anchor
    offsets) the teacher's values where the teacher is confident. The student must be conditioned on the teacher's
    angle and width (``RNGNet.forward(x, theta, log_width)``), so that their anchor cells mean the same."""
    w = {**LOSS_WEIGHTS, **(weights or {})}
    pt = torch.sigmoid(teacher["theta_logits"].float())
    pa = torch.sigmoid(teacher["anchor_logits"].float())
    conf_t, conf_a = pt >= 0.4, pa >= 0.5
    terms = {
        "theta_cls": quality_focal_loss(student["theta_logits"], pt, conf_t),
        "theta_off": _masked_smooth_l1(student["theta_offsets"], teacher["theta_offsets"].float(), conf_t),
        "width": _masked_smooth_l1(student["log_widths"], teacher["log_widths"].float(), conf_t),
        "anchor_cls": quality_focal_loss(student["anchor_logits"], pa, conf_a),
        "anchor_off": _masked_smooth_l1(student["anchor_offsets"], teacher["anchor_offsets"].float(), conf_a),
    }
    total = sum(w[k] * v for k, v in terms.items())
    return total, {f"kd_{k}": float(v.detach()) for k, v in terms.items()}
