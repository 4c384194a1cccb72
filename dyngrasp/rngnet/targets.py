"""Training targets and losses of RNGNet (per patch, in the Normalized Grasp Space).

A patch's labels are the ground-truth grasps whose grasp point lies within alpha = w_ref / 3 of the
patch centre, with translations relative to the centre (camera frame of the patch) and angles in
the RNGNet decomposition. Stage-1 targets (theta bins, offsets, log-widths) are computed here in
numpy; the (gamma, beta) anchor-cell labels depend on the network's own predicted theta and are built
inside :func:`rngnet_loss`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .anchors import THETA_BINS, anchor_grid, encode_theta, rotation_matrices

__all__ = ["PatchLabels", "theta_targets", "focal_loss", "rngnet_loss", "ANCHOR_POS_TRACE", "LOSS_WEIGHTS"]

# positive anchor cell iff cos(angle / 2) >= 0.99 to the nearest label (gripper symmetry): trace >= 4 * 0.99^2 - 1
ANCHOR_POS_TRACE = 4.0 * 0.99 ** 2 - 1.0
LOSS_WEIGHTS = {"theta_cls": 1.0, "theta_off": 5.0, "width": 1.0, "anchor_cls": 1.0, "anchor_off": 1.0}
_FLIP = torch.diag(torch.tensor([1.0, -1.0, -1.0]))  # 180 degrees about the approach axis


@dataclass
class PatchLabels:
    """Padded labels of N patches, K slots each. offsets (N, K, 3) in units of alpha, rotations (N, K, 3, 3),
    theta (N, K), log_width (N, K) = log(width / w_ref), valid (N, K) bool."""

    offsets: torch.Tensor
    rotations: torch.Tensor
    theta: torch.Tensor
    log_width: torch.Tensor
    valid: torch.Tensor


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


def _masked_smooth_l1(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.float()
    while m.dim() < pred.dim():
        m = m[..., None]
    loss = F.smooth_l1_loss(pred.float(), target, reduction="none", beta=1.0) * m
    return loss.sum() / mask.float().sum().clamp(min=1.0)


def anchor_labels(theta: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor,
                  labels: PatchLabels) -> tuple[torch.Tensor, torch.Tensor]:
    """Positive mask (N, A*A) of the anchor cells around predicted angles ``theta`` (N,) and the offset
    target (N, A*A, 3) of each cell's rotation-nearest label."""
    g, b = anchor_grid(gamma, beta)
    Ra = rotation_matrices(theta[:, None], g[None], b[None])  # (N, C, 3, 3)
    Rg = labels.rotations
    tr = torch.einsum("ncij,nkij->nck", Ra, Rg)
    tr_flip = torch.einsum("ncij,nkij->nck", Ra, Rg @ _FLIP)
    tr = torch.maximum(tr, tr_flip).masked_fill(~labels.valid[:, None, :], -10.0)
    best, idx = tr.max(dim=2)
    pos = best >= ANCHOR_POS_TRACE
    off = torch.gather(labels.offsets, 1, idx[..., None].expand(-1, -1, 3))
    return pos, off


def rngnet_loss(out: dict[str, torch.Tensor], labels: PatchLabels, gamma: torch.Tensor,
                beta: torch.Tensor, weights: dict[str, float] | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss and its named terms (floats) for the raw outputs of :class:`RNGNet` on labelled patches."""
    w = {**LOSS_WEIGHTS, **(weights or {})}
    tt = theta_targets(labels)
    terms = {
        "theta_cls": focal_loss(out["theta_logits"], tt["cls"] >= 0.4, alpha=0.25),
        "theta_off": _masked_smooth_l1(out["theta_offsets"], tt["offset"], tt["mask"]),
        "width": _masked_smooth_l1(out["log_widths"], tt["log_width"], tt["mask"]),
    }
    pos, off = anchor_labels(out["theta"].float(), gamma, beta, labels)
    terms["anchor_cls"] = focal_loss(out["anchor_logits"], pos, alpha=0.5)
    terms["anchor_off"] = _masked_smooth_l1(out["anchor_offsets"], off, pos)
    total = sum(w[k] * v for k, v in terms.items())
    logs = {k: float(v.detach()) for k, v in terms.items()}
    logs["anchor_pos_rate"] = float(pos.float().mean())
    return total, logs
