"""Depth noise: a frame's per-pixel noise estimate and the edge-preserving filter that removes it, used by the
RNGNet detector on its input and by the Perceiver before its mask and observed-clearance test.

Why the Perceiver filters too: the clearance test (:class:`dyngrasp.perception.ClearanceOptions`) sees points
scattered off a surface as obstacles in the fingers' path; under 1 cm of Gaussian depth noise it rejected every
grasp (``benchmarks/clearance_under_noise.py``). Depth is in metres, 0 where there is no reading.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from . import kernels

NOISE_FLOOR = 1e-3  # m: depth noise below this is left alone by denoise_depth (a clean render estimates as 0)


def estimate_depth_noise(depth: np.ndarray, stride: int = 2) -> float:
    """Robust estimate (m) of per-pixel Gaussian depth noise: the median absolute second difference along rows
    (every ``stride``-th row, pixels with depth only) over sqrt(6), scaled to a standard deviation. Depth edges
    are outliers the median ignores, and a smooth surface's second difference is ~0, so a clean render gives
    ~0 and sigma-noise gives ~sigma."""
    if kernels.ENABLED:
        lap = kernels.second_differences(depth, stride)
    else:
        d = np.asarray(depth, dtype=np.float32)[::stride]
        a, b, c = d[:, :-2], d[:, 1:-1], d[:, 2:]
        lap = np.abs((a - 2 * b + c)[(a > 0) & (b > 0) & (c > 0)])
    if len(lap) < 100:
        return 0.0
    return float(1.4826 * np.median(lap) / np.sqrt(6.0))


def residual_noise(sigma: float) -> float:
    """Noise (m) left by :func:`denoise_depth` on depth with noise ``sigma``: about sigma / 6 for the median +
    bilateral filter (measured on the test scenes), unchanged below NOISE_FLOOR (no filtering)."""
    return sigma if sigma < NOISE_FLOOR else sigma / 6.0


def denoise_depth(depth: np.ndarray, sigma: float) -> np.ndarray:
    """Edge-preserving denoising of a depth image (m) with noise ``sigma`` (m): two 5 x 5 median passes (which
    keep depth steps) and a bilateral filter whose range kernel (3 x the noise left by the medians) does not
    smooth across them. Pixels without depth stay 0 and are not filled. Below NOISE_FLOOR the image is returned
    unchanged, so clean depth is not touched."""
    if sigma < NOISE_FLOOR:
        return depth
    d = np.ascontiguousarray(depth, dtype=np.float32)
    valid = d > 0
    f = cv2.medianBlur(cv2.medianBlur(d, 5), 5)
    f = cv2.bilateralFilter(f, 9, 3.0 * sigma / 5.0, 3.0)
    return np.where(valid & (f > 0), f, 0).astype(np.float32)


@dataclass(frozen=True)
class DenoiseOptions:
    """When the Perceiver filters a frame's depth (:func:`filter_frame_depth`): ``mode`` ``auto`` when its
    estimated noise is at least ``floor`` (m; a floor below :data:`NOISE_FLOOR` acts as NOISE_FLOOR, under which
    :func:`denoise_depth` leaves depth alone), ``never`` not at all."""

    mode: str = field(default="auto", metadata={"choices": ("auto", "never")})
    floor: float = field(default=NOISE_FLOOR, metadata={"range": (0.0, 0.1), "help": "m"})

    def __post_init__(self) -> None:
        if self.mode not in ("auto", "never"):
            raise ValueError(f"DenoiseOptions.mode must be 'auto' or 'never', got {self.mode!r}")
        f = self.floor
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not 0.0 <= f <= 0.1:
            raise ValueError(f"DenoiseOptions.floor must be a number in [0, 0.1] m, got {f!r}")
        object.__setattr__(self, "floor", float(f))


def filter_frame_depth(depth: np.ndarray, options: DenoiseOptions) -> tuple[np.ndarray, float, bool]:
    """(depth to use, estimated noise std in m, whether it was filtered) for ``depth`` (H, W, m) under
    ``options``; ``never`` returns the depth as it is and a noise estimate of 0.0 (not computed)."""
    if not isinstance(options, DenoiseOptions):
        raise TypeError(f"options must be DenoiseOptions, got {type(options).__name__}")
    if options.mode == "never":
        return depth, 0.0, False
    sigma = estimate_depth_noise(depth)
    if sigma < max(options.floor, NOISE_FLOOR):
        return depth, sigma, False
    return denoise_depth(depth, sigma), sigma, True
