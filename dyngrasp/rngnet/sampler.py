"""Training batches of RNGNet: NGS patches cut on the fly from stored images, with their labels.

Augmentations (each switchable for the ablations): optionally the active-stereo camera model on the whole
image (``stereo``, off by default), depth noise and pixel dropout on the image,
patch-scale randomisation (the patch is cut and normalised with w = w_ref * 2^U(-1, 1), i.e. in
[w_ref/2, 2 w_ref], and its labels are normalised by the same w), a random shift of the patch centre
along its viewing ray (+-w/6), and in-plane rotation (the patch is cut from a camera rolled about its
optical axis by U(-pi, pi); labels rotate with it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..grasps import rngnet_angles
from ..grippers import PANDA, GripperSpec
from ..sensor_model import stereo_depth
from .patches import extract_patches, lift_pixels, source_map
from .targets import PatchLabels, label_quality

__all__ = ["SamplerConfig", "PatchSampler"]


@dataclass(frozen=True)
class SamplerConfig:
    """patch_size: S. max_labels: label slots per patch. kind_probs: chance that a centre is drawn
    near a label / on an object / anywhere. noise_max: depth noise sigma ~ U(0, noise_max) (m).
    fixed_side_px: patch side when ``adaptive`` is False. normalise: divide XYZ and labels by the
    patch's w (NGS) or by the fixed w_ref (the no-scale-normalisation ablation). centre: re-centre XYZ on the
    patch centre; False keeps camera-frame XYZ in metres, the paper's "without Patch Normalization" (needs
    ``normalise=False``: labels are then in units of the fixed w_ref). stereo: chance that an image is seen
    through the active-stereo camera model (:func:`dyngrasp.sensor_model.stereo_depth`: occlusion shadows, invalid
    depth edges, range-dependent noise, dark-surface dropout) before its patches are cut; 0 = never (the default)."""

    patch_size: int = 32
    max_labels: int = 48
    kind_probs: tuple[float, float, float] = (0.5, 0.3, 0.2)
    noise_max: float = 0.01
    dropout_max: float = 0.02
    scale_aug: bool = True
    rotate_aug: bool = True
    centre_depth_aug: bool = True
    adaptive: bool = True
    fixed_side_px: float = 110.0
    normalise: bool = True
    centre: bool = True
    stereo: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.stereo <= 1.0:
            raise ValueError(f"SamplerConfig.stereo is a probability in [0, 1], got {self.stereo}")
        if not self.centre and self.normalise:
            raise ValueError("SamplerConfig(centre=False) keeps XYZ in metres, so it needs normalise=False")


class PatchSampler:
    """Draws labelled patch batches from :func:`dyngrasp.rngnet.data.load_shards` arrays."""

    def __init__(self, data: dict[str, np.ndarray], cfg: SamplerConfig = SamplerConfig(),
                 gripper: GripperSpec = PANDA, seed: int = 0) -> None:
        self.d, self.cfg, self.gripper = data, cfg, gripper
        self.rng = np.random.default_rng(seed)
        self.gen = torch.Generator().manual_seed(int(seed))
        n = len(data["K"])
        self.n_images = n
        gi, ci = data["grasp_image"], data["cand_image"]
        self.g_slices = _slices(gi, n)
        self.c_slices = _slices(ci, n)
        self._trees: dict[int, cKDTree | None] = {}

    def _tree(self, i: int) -> cKDTree | None:
        if i not in self._trees:
            a, b = self.g_slices[i]
            self._trees[i] = cKDTree(self.d["grasp_t"][a:b]) if b > a else None
        return self._trees[i]

    def _centres(self, i: int, n: int) -> np.ndarray:
        a, b = self.c_slices[i]
        kinds = self.d["cand_kind"][a:b]
        uv = self.d["cand_uv"][a:b]
        pools = [np.nonzero(kinds == 2)[0], np.nonzero(kinds == 1)[0], np.arange(len(kinds))]
        p = np.array([pr if len(pool) else 0.0 for pr, pool in zip(self.cfg.kind_probs, pools)])
        choice = self.rng.choice(3, size=n, p=p / p.sum())
        idx = np.array([pools[c][self.rng.integers(len(pools[c]))] for c in choice])
        return uv[idx].astype(float)

    def image_batch(self, i: int, n: int) -> tuple[torch.Tensor, list[tuple[np.ndarray, ...]]]:
        """Patches (n, 6, S, S) of image ``i`` and per-patch raw labels (rel. offsets / alpha, rotations,
        log widths)."""
        cfg, rng, g = self.cfg, self.rng, self.gripper
        K = self.d["K"][i].astype(float)
        depth = self.d["depth"][i].astype(np.float32)
        if cfg.stereo > 0 and rng.random() < cfg.stereo:
            depth = stereo_depth(depth, K, rng, rgb=self.d["rgb"][i])
        src = source_map(self.d["rgb"][i], depth, K)
        c = lift_pixels(depth, K, self._centres(i, n))
        w = g.w_ref * (2.0 ** rng.uniform(-1, 1, n) if cfg.scale_aug else np.ones(n))
        if cfg.centre_depth_aug:
            dz = rng.uniform(-1, 1, n) * w / 6.0
            c = c * ((c[:, 2] + dz) / np.maximum(c[:, 2], 1e-6))[:, None]
        rot = rng.uniform(-np.pi, np.pi, n) if cfg.rotate_aug else np.zeros(n)
        w_norm = w if cfg.normalise else np.full(n, g.w_ref)
        patches = extract_patches(src, K, torch.from_numpy(c).float(), torch.from_numpy(w).float(),
                                  cfg.patch_size, torch.from_numpy(rot).float(), cfg.adaptive, cfg.fixed_side_px,
                                  noise=torch.from_numpy(rng.uniform(0, cfg.noise_max, n)).float(),
                                  dropout=torch.from_numpy(rng.uniform(0, cfg.dropout_max, n)).float(),
                                  generator=self.gen, centred=cfg.centre)
        if not cfg.normalise and cfg.centre:  # undo the division by w, use the fixed reference instead
            patches[:, 3:] *= torch.from_numpy(w / g.w_ref).float()[:, None, None, None]
        labels = []
        tree = self._tree(i)
        a, _ = self.g_slices[i]
        for j in range(n):
            alpha = w_norm[j] / 3.0
            if tree is None:
                labels.append(_empty())
                continue
            d, idx = tree.query(c[j], k=cfg.max_labels, distance_upper_bound=w[j] / 3.0)
            idx = np.atleast_1d(idx)[np.isfinite(np.atleast_1d(d))] + a
            if len(idx) == 0:
                labels.append(_empty())
                continue
            cr, sr = np.cos(rot[j]), np.sin(rot[j])
            Rz = np.array([[cr, sr, 0.0], [-sr, cr, 0.0], [0.0, 0.0, 1.0]])  # Rz(-rot)
            rel = (self.d["grasp_t"][idx] - c[j]) @ Rz.T / alpha
            R = Rz @ self.d["grasp_R"][idx]
            logw = np.log(np.maximum(self.d["grasp_w"][idx], 1e-3) / w_norm[j])
            labels.append((rel, R, logw, label_quality(self.d["grasp_score"][idx])))
        return patches, labels

    def batch(self, images: int, per_image: int) -> tuple[torch.Tensor, PatchLabels]:
        """``images`` random images x ``per_image`` patches with padded :class:`PatchLabels`."""
        ids = self.rng.choice(self.n_images, size=images, replace=images > self.n_images)
        ps, raw = [], []
        for i in ids:
            p, lab = self.image_batch(int(i), per_image)
            ps.append(p)
            raw.extend(lab)
        return torch.cat(ps), pad_labels(raw, self.cfg.max_labels)


def _empty() -> tuple[np.ndarray, ...]:
    return np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), np.zeros(0)


def _slices(index: np.ndarray, n: int) -> list[tuple[int, int]]:
    """(start, stop) of each image's rows in an array sorted by image index."""
    starts = np.searchsorted(index, np.arange(n), side="left")
    stops = np.searchsorted(index, np.arange(n), side="right")
    return list(zip(starts.tolist(), stops.tolist()))


def pad_labels(raw: list[tuple[np.ndarray, ...]], k: int) -> PatchLabels:
    """Stack per-patch (offsets, rotations, log widths[, qualities]) into padded :class:`PatchLabels` with
    K = k slots; quality is None unless every patch gives one."""
    n = len(raw)
    off = np.zeros((n, k, 3), np.float32)
    rot = np.tile(np.eye(3, dtype=np.float32), (n, k, 1, 1))
    theta = np.zeros((n, k), np.float32)
    logw = np.zeros((n, k), np.float32)
    valid = np.zeros((n, k), bool)
    has_q = n > 0 and all(len(r) > 3 for r in raw)
    qual = np.zeros((n, k), np.float32)
    counts = [min(len(r[0]), k) for r in raw]
    if sum(counts):
        allR = np.concatenate([r[1][:m] for r, m in zip(raw, counts)])
        th, _, _ = rngnet_angles(allR)
    pos = 0
    for j, (r, m) in enumerate(zip(raw, counts)):
        if m == 0:
            continue
        off[j, :m], rot[j, :m], logw[j, :m], valid[j, :m] = r[0][:m], r[1][:m], r[2][:m], True
        theta[j, :m] = th[pos:pos + m]
        if has_q:
            qual[j, :m] = r[3][:m]
        pos += m
    return PatchLabels(torch.from_numpy(off), torch.from_numpy(rot), torch.from_numpy(theta), torch.from_numpy(logw),
                       torch.from_numpy(valid), torch.from_numpy(qual) if has_q else None)
