"""Artefacts of an active-stereo depth camera (RealSense D400-like) applied to an ideal depth image.

A ray-cast or rasterised depth image is exact wherever the surface is seen. A stereo camera is not: it
matches the reference imager against a second one ``baseline`` metres to its right, so

- surfaces the second imager cannot see (the band on the left of every nearer object, as wide as the
  disparity step) get no depth (occlusion shadows);
- pixels at depth discontinuities are unreliable and often invalid (the matching window straddles two
  depths);
- the depth error grows with the square of the range: sigma_z = z^2 sigma_d / (f b) for a disparity error of
  sigma_d pixels;
- dark surfaces return little of the infrared pattern, so they lose much of their depth (a pixel of luminance
  L < dark_level loses it with chance dark_drop (1 - L / dark_level)).

Colour is not affected, so where depth is missing the RGB image still shows the object: this is what lets an
RGB-D network use colour at all. Depth in metres, 0 = no reading; images (H, W), OpenCV camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["StereoModel", "stereo_depth", "SENSORS"]

SENSORS = ("ideal", "stereo")


@dataclass(frozen=True)
class StereoModel:
    """baseline (m): distance to the second imager (+x). edge_jump (m): a step between neighbouring pixels larger
    than this (and than 2 % of the depth) is a discontinuity; edge_px: its band of unreliable pixels (each side);
    edge_drop: chance that a band pixel has no reading. subpixel: disparity noise sigma (px); 0 = none.
    dark_level, dark_drop: the dark-surface dropout (luminance in [0, 1]; needs the RGB image)."""

    baseline: float = 0.05
    edge_jump: float = 0.01
    edge_px: int = 2
    edge_drop: float = 0.5
    subpixel: float = 0.08
    dark_level: float = 0.3
    dark_drop: float = 0.9

    def __post_init__(self) -> None:
        if not (self.baseline > 0 and self.edge_jump > 0 and self.edge_px >= 0 and 0 <= self.edge_drop <= 1
                and self.subpixel >= 0 and self.dark_level > 0 and 0 <= self.dark_drop <= 1):
            raise ValueError(f"invalid StereoModel {self}: baseline, edge_jump, dark_level > 0; edge_px, subpixel "
                             ">= 0; edge_drop and dark_drop in [0, 1]")


def occlusion_shadow(depth: np.ndarray, fx: float, baseline: float) -> np.ndarray:
    """(H, W) bool: pixels with depth that the second imager (``baseline`` m to the right) cannot see. A pixel
    at column u and depth z lands at u - fx b / z there; it is hidden when a pixel to its right lands at or to
    the left of it (half a pixel of tolerance keeps slanted surfaces)."""
    d = np.asarray(depth, dtype=np.float64)
    valid = d > 0
    u = np.arange(d.shape[1], dtype=np.float64)[None, :]
    u2 = np.where(valid, u - fx * baseline / np.where(valid, d, 1.0), np.inf)
    right_min = np.minimum.accumulate(u2[:, ::-1], axis=1)[:, ::-1]  # min over columns >= u
    nxt = np.concatenate([right_min[:, 1:], np.full((d.shape[0], 1), np.inf)], axis=1)  # columns > u
    return valid & (nxt < u2 - 0.5)


def edge_band(depth: np.ndarray, jump: float, px: int) -> np.ndarray:
    """(H, W) bool: pixels within ``px`` of a depth discontinuity (a step > max(jump, 2 % of the depth) between
    4-neighbours, or between a reading and no reading)."""
    d = np.asarray(depth, dtype=np.float32)
    thr = np.maximum(jump, 0.02 * d)
    e = np.zeros(d.shape, bool)
    dx = np.abs(np.diff(d, axis=1)) > np.minimum(thr[:, 1:], thr[:, :-1])
    dy = np.abs(np.diff(d, axis=0)) > np.minimum(thr[1:], thr[:-1])
    e[:, 1:] |= dx
    e[:, :-1] |= dx
    e[1:] |= dy
    e[:-1] |= dy
    if px > 0:
        e = cv2.dilate(e.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)).astype(bool)
    return e & (d > 0)


def stereo_depth(depth: np.ndarray, K: np.ndarray, rng: np.random.Generator, model: StereoModel = StereoModel(),
                 rgb: np.ndarray | None = None) -> np.ndarray:
    """``depth`` (H, W, m) as the stereo camera of ``model`` would measure it (float32; 0 = no reading): shadows and
    edge bands removed, range-dependent noise added, and with ``rgb`` (H, W, 3) uint8 the dark-surface dropout.
    Deterministic for a given ``rng`` state."""
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {d.shape}")
    if not np.isfinite(d).all():
        raise ValueError("depth holds NaN or inf; use 0 for pixels without a reading")
    fx = float(K[0, 0])
    drop = occlusion_shadow(d, fx, model.baseline)
    band = edge_band(d, model.edge_jump, model.edge_px)
    u = rng.random(d.shape)
    drop |= band & (u < model.edge_drop)
    if rgb is not None and model.dark_drop > 0:
        c = np.asarray(rgb)
        if c.shape[:2] != d.shape:
            raise ValueError(f"rgb shape {c.shape} does not match depth {d.shape}")
        lum = (0.299 * c[..., 0] + 0.587 * c[..., 1] + 0.114 * c[..., 2]) / 255.0
        drop |= rng.random(d.shape) < model.dark_drop * np.clip(1.0 - lum / model.dark_level, 0.0, 1.0)
    out = d.copy()
    if model.subpixel > 0:
        sigma = model.subpixel * d.astype(np.float64) ** 2 / (fx * model.baseline)
        out = (d + rng.normal(0.0, 1.0, d.shape) * sigma).astype(np.float32)
    out[drop | (d <= 0)] = 0.0
    return np.maximum(out, 0.0)
