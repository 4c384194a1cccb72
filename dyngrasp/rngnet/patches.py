"""Patch centres and depth-adaptive NGS patches.

Images are (H, W) OpenCV-style (u = column, v = row); the camera frame is x right, y down, z forward
(metres); pixels are lifted and projected as :mod:`dyngrasp.pointcloud` states (pixel (u, v) is the point on
the ray through its centre (u + 0.5, v + 0.5)). A patch is an (S, S) resampling of the square region of
metric side ``PATCH_SIDE_RATIO * w_ref`` (0.2 m for w_ref = 0.06 m) centred on a 3-D point, laid out like the
image (rows = v). Channels: RGB in [0, 1], then XYZ normalised into the Normalized Grasp Space:
(P - centre) / w_ref on pixels with a depth reading, 0 elsewhere.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from .. import kernels
from ..depth_filter import NOISE_FLOOR, denoise_depth, estimate_depth_noise, residual_noise
from ..pointcloud import deproject_pixels, fit_plane, organized_cloud, voxel_cloud

__all__ = ["PATCH_SIDE_RATIO", "xyz_map", "source_map", "lift_pixels", "extract_patches", "gather_patches",
           "uniform_centres", "fps", "foreground_centres", "estimate_depth_noise", "denoise_depth", "residual_noise",
           "NOISE_FLOOR"]

PATCH_SIDE_RATIO = 10.0 / 3.0  # metric patch side / w_ref (0.2 m at w_ref = 0.06 m)
RANSAC_POINTS = 4000  # plane hypotheses are scored on at most this many points of the cloud


def xyz_map(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(3, H, W) float32 camera-frame coordinates (m) of every pixel (:func:`dyngrasp.pointcloud.organized_cloud`
    of the depth as float32, as :func:`gather_patches` reads it); 0 where there is no reading."""
    cloud = organized_cloud(np.asarray(depth, dtype=np.float32), K)
    return np.ascontiguousarray(np.moveaxis(cloud, 2, 0), dtype=np.float32)


def source_map(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray) -> torch.Tensor:
    """(6, H, W) float32 tensor: RGB in [0, 1] and the XYZ map (m)."""
    col = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float() / 255.0
    return torch.cat([col, torch.from_numpy(xyz_map(depth, K))])


def lift_pixels(depth: np.ndarray, K: np.ndarray, uv: np.ndarray, window: int = 8) -> np.ndarray:
    """(N, 3) camera points of pixels uv (N, 2) (integer column u, row v; rounded and clipped into the image);
    a pixel without depth takes the median depth of the valid pixels in a +-window box, or of the whole image if
    that box is empty too."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    h, w = depth.shape
    ui = np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)
    vi = np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1)
    z = depth[vi, ui].astype(float)
    fallback = None
    for i in np.nonzero(z <= 0)[0]:
        box = depth[max(vi[i] - window, 0):vi[i] + window, max(ui[i] - window, 0):ui[i] + window]
        vals = box[box > 0]
        if len(vals) == 0 and fallback is None:
            valid_all = depth[depth > 0]
            fallback = float(np.median(valid_all)) if len(valid_all) else 0.0
        z[i] = float(np.median(vals)) if len(vals) else fallback
    return deproject_pixels(ui, vi, z, K)


def extract_patches(source: torch.Tensor, K: np.ndarray, centres: torch.Tensor, w_ref: torch.Tensor | float,
                    size: int = 64, rotation: torch.Tensor | None = None, adaptive: bool = True,
                    fixed_side_px: float = 96.0, noise: torch.Tensor | None = None,
                    dropout: torch.Tensor | None = None, generator: torch.Generator | None = None,
                    centred: bool = True) -> torch.Tensor:
    """NGS patches (M, 6, size, size) of one image.

    source: (6, H, W) from :func:`source_map`. centres: (M, 3) camera points (m). w_ref: scalar or (M,)
    reference width (m); the patch side is ``PATCH_SIDE_RATIO * w_ref * fx / z`` pixels (depth-adaptive),
    or ``fixed_side_px`` when ``adaptive`` is False (the fixed-size ablation). rotation: optional (M,)
    in-plane angles (rad): the patch is cut from a camera rolled by that angle about its optical axis,
    and its XYZ is expressed in the rolled camera, so labels rotate with R' = Rz(-angle) R.
    noise / dropout: optional (M,) depth-noise sigma (m) and pixel-dropout probability per patch (training
    augmentation: a noisy pixel moves along its ray). centred: False keeps XYZ in the (rolled) camera frame in
    metres, neither re-centred nor divided by w_ref (the no-normalisation ablation)."""
    m = len(centres)
    if m == 0:
        return torch.zeros((0, 6, size, size))
    _, h, w = source.shape
    c = centres.float()
    w_ref = torch.as_tensor(w_ref, dtype=torch.float32).expand(m)
    fx, fy = float(K[0, 0]), float(K[1, 1])
    z = torch.clamp(c[:, 2], min=1e-3)
    # the centre's image coordinates less half a pixel: grid_sample(align_corners=True) puts pixel i at i, and
    # its nearest pixel to continuous coordinate c is round(c - 0.5) = floor(c), the pixel holding c
    uc = fx * c[:, 0] / z + (float(K[0, 2]) - 0.5)
    vc = fy * c[:, 1] / z + (float(K[1, 2]) - 0.5)
    side = PATCH_SIDE_RATIO * w_ref * fx / z if adaptive else torch.full((m,), float(fixed_side_px))
    lin = (torch.arange(size, dtype=torch.float32) / (size - 1) - 0.5)
    du = lin[None, None, :].expand(m, size, size) * side[:, None, None]  # columns
    dv = lin[None, :, None].expand(m, size, size) * side[:, None, None] * fy / fx  # rows
    if rotation is not None:
        cr, sr = torch.cos(rotation)[:, None, None], torch.sin(rotation)[:, None, None]
        du, dv = cr * du - sr * dv, sr * du + cr * dv
    gu = (uc[:, None, None] + du) / (w - 1) * 2 - 1
    gv = (vc[:, None, None] + dv) / (h - 1) * 2 - 1
    grid = torch.stack([gu, gv], dim=-1).reshape(1, m * size, size, 2)
    out = F.grid_sample(source[None], grid, mode="nearest", padding_mode="zeros", align_corners=True)
    out = out.reshape(6, m, size, size).permute(1, 0, 2, 3).contiguous()
    xyz = out[:, 3:]
    valid = xyz[:, 2:3] > 0
    if noise is not None:
        z = xyz[:, 2:3]
        zn = z + torch.randn(z.shape, generator=generator) * noise[:, None, None, None]
        xyz = torch.where(valid, xyz * (zn / z.clamp(min=1e-6)), xyz)
    if dropout is not None:
        valid = valid & (torch.rand(valid.shape, generator=generator) >= dropout[:, None, None, None])
    rel = (xyz - c[:, :, None, None]) / w_ref[:, None, None, None] if centred else xyz
    if rotation is not None:
        cr, sr = torch.cos(rotation)[:, None, None], torch.sin(rotation)[:, None, None]
        x, y = rel[:, 0], rel[:, 1]
        rel = torch.stack([cr * x + sr * y, -sr * x + cr * y, rel[:, 2]], dim=1)
    out[:, 3:] = torch.where(valid, rel, torch.zeros_like(rel))
    if dropout is not None:
        out[:, :3] = out[:, :3] * valid
    return out


def gather_patches(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, centres: np.ndarray, w_ref: float,
                   size: int = 64, adaptive: bool = True, fixed_side_px: float = 96.0,
                   centred: bool = True) -> np.ndarray:
    """NGS patches (M, 6, size, size) float32 of one image, as :func:`extract_patches` without augmentation
    (same nearest-pixel sampling and values), but gathered with NumPy from ``rgb`` (H, W, 3) uint8 and ``depth``
    (H, W) directly: no full-image XYZ map is built and torch's thread pool is not touched (on a busy 2-core
    machine its parallel regions cost more than the work here). centred: as in :func:`extract_patches`."""
    c = np.asarray(centres, dtype=np.float32).reshape(-1, 3)
    m = len(c)
    if m == 0:
        return np.zeros((0, 6, size, size), np.float32)
    h, w = depth.shape
    fx, fy = np.float32(K[0, 0]), np.float32(K[1, 1])
    z = np.maximum(c[:, 2], np.float32(1e-3))
    uc = fx * c[:, 0] / z + np.float32(K[0, 2] - 0.5)  # as extract_patches: in pixel-index space
    vc = fy * c[:, 1] / z + np.float32(K[1, 2] - 0.5)
    side = (np.float32(PATCH_SIDE_RATIO) * np.float32(w_ref) * fx / z if adaptive
            else np.full(m, fixed_side_px, np.float32))
    lin = np.arange(size, dtype=np.float32) / np.float32(size - 1) - np.float32(0.5)
    du = lin[None, None, :] * side[:, None, None]  # columns
    dv = lin[None, :, None] * side[:, None, None] * fy / fx  # rows
    # the same float32 round trip as grid_sample(align_corners=True), then round half to even like it
    gu = (uc[:, None, None] + du) / np.float32(w - 1) * np.float32(2) - np.float32(1)
    gv = (vc[:, None, None] + dv) / np.float32(h - 1) * np.float32(2) - np.float32(1)
    iu = np.rint((gu + np.float32(1)) / np.float32(2) * np.float32(w - 1))
    iv = np.rint((gv + np.float32(1)) / np.float32(2) * np.float32(h - 1))
    # separable: the column index depends on (patch, column) only, the row index on (patch, row) only
    inside_u = (iu >= 0) & (iu <= w - 1)  # (M, 1, S)
    inside_v = (iv >= 0) & (iv <= h - 1)  # (M, S, 1)
    inside = inside_u & inside_v
    iu = np.where(inside_u, iu, 0).astype(np.int64)  # any pixel index will do outside: those values are masked
    iv = np.where(inside_v, iv, 0).astype(np.int64)
    wr = np.float32(w_ref) if centred else np.float32(1)
    ref = c if centred else np.zeros_like(c)
    if kernels.ENABLED:
        return kernels.gather_kernel(depth, rgb, iu[:, 0, :], iv[:, :, 0], inside_u[:, 0, :], inside_v[:, :, 0], K,
                                     ref, wr)
    flat = iv * w + iu  # (M, S, S)
    out = np.empty((m, 6, size, size), np.float32)
    zz = np.asarray(depth, dtype=np.float32).reshape(-1).take(flat)
    clipped = not inside.all()  # usually every patch lies inside the image
    if clipped:
        zz *= inside  # 0 outside the image (depth >= 0)
    col = np.take(np.asarray(rgb).reshape(-1, 3), flat, axis=0)  # (M, S, S, 3) uint8
    for ch in range(3):
        np.divide(col[..., ch], np.float32(255.0), out=out[:, ch])
        if clipped:
            out[:, ch] *= inside
    # camera coordinates as xyz_map computes them ((i + 0.5 - c) z / f in float64, then float32), the numerators
    # per column / row
    x = ((iu + 0.5 - K[0, 2]) * zz / K[0, 0]).astype(np.float32)
    y = ((iv + 0.5 - K[1, 2]) * zz / K[1, 1]).astype(np.float32)
    valid = zz > 0
    out[:, 3] = np.where(valid, (x - ref[:, 0, None, None]) / wr, np.float32(0))
    out[:, 4] = np.where(valid, (y - ref[:, 1, None, None]) / wr, np.float32(0))
    out[:, 5] = np.where(valid, (zz - ref[:, 2, None, None]) / wr, np.float32(0))
    return out


def _valid_pixels(depth: np.ndarray, mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the pixels with a depth reading (inside ``mask`` when given)."""
    ok = depth > 0
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool)
    return np.nonzero(ok)


def uniform_centres(depth: np.ndarray, mask: np.ndarray | None, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n', 2) pixels (u, v) drawn uniformly among valid pixels inside ``mask`` (all valid pixels if None);
    n' = min(n, available)."""
    vs, us = _valid_pixels(depth, mask)
    if len(us) == 0:
        return np.zeros((0, 2))
    idx = rng.choice(len(us), size=min(n, len(us)), replace=False)
    return np.stack([us[idx], vs[idx]], axis=1).astype(float)


def fps(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``n`` farthest-point samples of points (N, 3), starting from a random point."""
    m = len(points)
    if m <= n:
        return np.arange(m)
    out = np.empty(n, dtype=np.int64)
    out[0] = int(rng.integers(m))
    if kernels.ENABLED:
        return kernels.fps_indices(points, n, int(out[0]))
    px, py, pz = np.ascontiguousarray(np.asarray(points, dtype=float).T)  # rows: fast, and the same sums
    d, e, f = np.empty(m), np.empty(m), np.empty(m)

    def sq(j: int, r: np.ndarray) -> np.ndarray:
        # squared distances (dx dx + dy dy) + dz dz: ((p - p[j]) ** 2).sum(axis=1) bit for bit, no square roots
        np.subtract(px, px[j], out=r)
        np.multiply(r, r, out=r)
        np.subtract(py, py[j], out=f)
        np.multiply(f, f, out=f)
        r += f
        np.subtract(pz, pz[j], out=f)
        np.multiply(f, f, out=f)
        r += f
        return r

    sq(out[0], d)
    for i in range(1, n):
        out[i] = int(np.argmax(d))
        np.minimum(d, sq(out[i], e), out=d)
    return out


def foreground_centres(depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None, n: int,
                       rng: np.random.Generator, scale: float = 0.06, noise: float = 0.0,
                       cloud: np.ndarray | None = None) -> np.ndarray:
    """(n', 3) camera points: farthest-point samples of the foreground (inside ``mask`` if given, and off the
    dominant support plane, found by RANSAC). ``scale`` (m, the gripper's w_ref) sets the voxel (scale / 12),
    the plane inlier distance (scale / 12) and the foreground margin (scale / 7.5), so a scene scaled with
    its gripper gives the same (scaled) centres. ``noise`` (m): the depth noise left in ``depth``; the inlier
    distance and the margin grow to 4 and 6 times it, so noise on the table is not taken for foreground (on
    the similar test scenes at sigma 0.02 m: AP 18.2 with 2 and 3 times, 22.8 with 4 and 6, 14.6 with 6 and 9).
    RANSAC (:func:`dyngrasp.pointcloud.fit_plane`) scores its hypotheses on at most RANSAC_POINTS of the voxel
    cloud. ``cloud``: that voxel cloud (:func:`dyngrasp.pointcloud.voxel_cloud`), when the caller already has it."""
    voxel = scale / 12.0
    inlier, margin = max(scale / 12.0, 4.0 * noise), max(scale / 7.5, 6.0 * noise)
    if cloud is None:
        cloud = voxel_cloud(depth, K, voxel, mask)
    pts = cloud
    if len(pts) == 0:
        return np.zeros((0, 3))
    sub = pts if len(pts) <= RANSAC_POINTS else pts[rng.choice(len(pts), RANSAC_POINTS, replace=False)]
    plane = fit_plane(sub, rng, inlier)
    if plane is not None:
        fg = pts[pts @ plane[0] + plane[1] > margin]
        pts = fg if len(fg) else pts
    return pts[fps(pts, n, rng)]
