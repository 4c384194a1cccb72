"""Patch centres and depth-adaptive NGS patches.

Images are (H, W) OpenCV-style (u = column, v = row); the camera frame is x right, y down,
z forward (metres). A patch is an (S, S) resampling of the square region of metric side
``PATCH_SIDE_RATIO * w_ref`` (0.2 m for w_ref = 0.06 m) centred on a 3-D point, laid out like the
image (rows = v). Channels: RGB in [0, 1], then XYZ normalised into the Normalized Grasp Space:
(P - centre) / w_ref on pixels with a depth reading, 0 elsewhere.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..detection.heuristic import _voxel_down, dominant_plane

__all__ = ["PATCH_SIDE_RATIO", "xyz_map", "source_map", "lift_pixels", "extract_patches", "uniform_centres",
           "fps", "foreground_centres", "project_points"]

PATCH_SIDE_RATIO = 10.0 / 3.0  # metric patch side / w_ref (0.2 m at w_ref = 0.06 m)


def xyz_map(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(3, H, W) camera-frame coordinates (m) of every pixel; 0 where depth is 0."""
    h, w = depth.shape
    u = np.arange(w, dtype=np.float32)[None, :]
    v = np.arange(h, dtype=np.float32)[:, None]
    z = depth.astype(np.float32)
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z]).astype(np.float32)


def source_map(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray) -> torch.Tensor:
    """(6, H, W) float32 tensor: RGB in [0, 1] and the XYZ map (m)."""
    col = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float() / 255.0
    return torch.cat([col, torch.from_numpy(xyz_map(depth, K))])


def lift_pixels(depth: np.ndarray, K: np.ndarray, uv: np.ndarray, window: int = 8) -> np.ndarray:
    """(N, 3) camera points of pixels uv (N, 2) (u, v); a pixel without depth takes the median depth of
    the valid pixels in a +-window box, or of the whole image if that box is empty too."""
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
    x = (uv[:, 0] - K[0, 2]) / K[0, 0] * z
    y = (uv[:, 1] - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=1)


def project_points(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 2) pixel coordinates (u, v) of camera points (N, 3) with z > 0."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    z = np.maximum(p[:, 2], 1e-9)
    return np.stack([K[0, 0] * p[:, 0] / z + K[0, 2], K[1, 1] * p[:, 1] / z + K[1, 2]], axis=1)


def extract_patches(source: torch.Tensor, K: np.ndarray, centres: torch.Tensor, w_ref: torch.Tensor | float,
                    size: int = 64, rotation: torch.Tensor | None = None, adaptive: bool = True,
                    fixed_side_px: float = 96.0, noise: torch.Tensor | None = None,
                    dropout: torch.Tensor | None = None, generator: torch.Generator | None = None) -> torch.Tensor:
    """NGS patches (M, 6, size, size) of one image.

    source: (6, H, W) from :func:`source_map`. centres: (M, 3) camera points (m). w_ref: scalar or (M,)
    reference width (m); the patch side is ``PATCH_SIDE_RATIO * w_ref * fx / z`` pixels (depth-adaptive),
    or ``fixed_side_px`` when ``adaptive`` is False (the fixed-size ablation). rotation: optional (M,)
    in-plane angles (rad): the patch is cut from a camera rolled by that angle about its optical axis,
    and its XYZ is expressed in the rolled camera, so labels rotate with R' = Rz(-angle) R.
    noise / dropout: optional (M,) depth-noise sigma (m) and pixel-dropout probability per patch (training
    augmentation: a noisy pixel moves along its ray)."""
    m = len(centres)
    if m == 0:
        return torch.zeros((0, 6, size, size))
    _, h, w = source.shape
    c = centres.float()
    w_ref = torch.as_tensor(w_ref, dtype=torch.float32).expand(m)
    fx, fy = float(K[0, 0]), float(K[1, 1])
    z = torch.clamp(c[:, 2], min=1e-3)
    uc = fx * c[:, 0] / z + float(K[0, 2])
    vc = fy * c[:, 1] / z + float(K[1, 2])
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
    rel = (xyz - c[:, :, None, None]) / w_ref[:, None, None, None]
    if rotation is not None:
        cr, sr = torch.cos(rotation)[:, None, None], torch.sin(rotation)[:, None, None]
        x, y = rel[:, 0], rel[:, 1]
        rel = torch.stack([cr * x + sr * y, -sr * x + cr * y, rel[:, 2]], dim=1)
    out[:, 3:] = torch.where(valid, rel, torch.zeros_like(rel))
    if dropout is not None:
        out[:, :3] = out[:, :3] * valid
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
    d = np.linalg.norm(points - points[out[0]], axis=1)
    for i in range(1, n):
        out[i] = int(np.argmax(d))
        d = np.minimum(d, np.linalg.norm(points - points[out[i]], axis=1))
    return out


def foreground_centres(depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None, n: int,
                       rng: np.random.Generator, scale: float = 0.06) -> np.ndarray:
    """(n', 3) camera points: farthest-point samples of the foreground (inside ``mask`` if given, and off the
    dominant support plane, found by RANSAC). ``scale`` (m, the gripper's w_ref) sets the voxel (scale / 12),
    the plane inlier distance (scale / 12) and the foreground margin (scale / 7.5), so a scene scaled with
    its gripper gives the same (scaled) centres."""
    voxel, plane_thresh = scale / 12.0, scale / 7.5
    vs, us = _valid_pixels(depth, mask)
    if len(us) == 0:
        return np.zeros((0, 3))
    z = depth[vs, us].astype(float)
    pts = np.stack([(us - K[0, 2]) / K[0, 0] * z, (vs - K[1, 2]) / K[1, 1] * z, z], axis=1)
    pts = _voxel_down(pts, voxel)
    plane = dominant_plane(pts, rng, scale / 12.0)
    if plane is not None:
        fg = pts[pts @ plane[0] + plane[1] > plane_thresh]
        pts = fg if len(fg) else pts
    return pts[fps(pts, n, rng)]
