"""Patch centres and depth-adaptive NGS patches.

Images are (H, W) OpenCV-style (u = column, v = row); the camera frame is x right, y down,
z forward (metres). A patch is an (S, S) resampling of the square region of metric side
``PATCH_SIDE_RATIO * w_ref`` (0.2 m for w_ref = 0.06 m) centred on a 3-D point, laid out like the
image (rows = v). Channels: RGB in [0, 1], then XYZ normalised into the Normalized Grasp Space:
(P - centre) / w_ref on pixels with a depth reading, 0 elsewhere.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from .. import kernels
from ..detection.heuristic import refine_plane

__all__ = ["PATCH_SIDE_RATIO", "xyz_map", "source_map", "lift_pixels", "extract_patches", "gather_patches",
           "uniform_centres", "fps", "foreground_centres", "project_points", "estimate_depth_noise", "denoise_depth",
           "residual_noise", "strided_points", "scene_cloud", "voxel_down"]

PATCH_SIDE_RATIO = 10.0 / 3.0  # metric patch side / w_ref (0.2 m at w_ref = 0.06 m)
NOISE_FLOOR = 1e-3  # m: depth noise below this is left alone by denoise_depth (a clean render estimates as 0)
RANSAC_POINTS = 4000  # plane hypotheses are scored on at most this many points of the cloud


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
    uc = fx * c[:, 0] / z + np.float32(K[0, 2])
    vc = fy * c[:, 1] / z + np.float32(K[1, 2])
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
    # camera coordinates as xyz_map computes them (float64, then float32), the factors per column / row
    x = ((iu.astype(np.float32) - K[0, 2]) / K[0, 0] * zz).astype(np.float32)
    y = ((iv.astype(np.float32) - K[1, 2]) / K[1, 1] * zz).astype(np.float32)
    valid = zz > 0
    wr = np.float32(w_ref) if centred else np.float32(1)
    ref = c if centred else np.zeros_like(c)
    out[:, 3] = np.where(valid, (x - ref[:, 0, None, None]) / wr, np.float32(0))
    out[:, 4] = np.where(valid, (y - ref[:, 1, None, None]) / wr, np.float32(0))
    out[:, 5] = np.where(valid, (zz - ref[:, 2, None, None]) / wr, np.float32(0))
    return out


def estimate_depth_noise(depth: np.ndarray, stride: int = 2) -> float:
    """Robust estimate (m) of per-pixel Gaussian depth noise: the median absolute second difference along rows
    (every ``stride``-th row, pixels with depth only) over sqrt(6), scaled to a standard deviation. Depth edges
    are outliers the median ignores, and a smooth surface's second difference is ~0, so a clean render gives
    ~0 and sigma-noise gives ~sigma."""
    d = np.asarray(depth, dtype=np.float32)[::stride]
    a, b, c = d[:, :-2], d[:, 1:-1], d[:, 2:]
    ok = (a > 0) & (b > 0) & (c > 0)
    if ok.sum() < 100:
        return 0.0
    lap = np.abs((a - 2 * b + c)[ok])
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


def strided_points(depth: np.ndarray, K: np.ndarray, stride: int = 1, mask: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) camera points of every ``stride``-th pixel (rows and columns) with depth (inside ``mask``), lifted
    like :func:`xyz_map` (pixel (u, v) at x = (u - cx) z / fx)."""
    d = np.asarray(depth)[::stride, ::stride]
    ok = d > 0
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool)[::stride, ::stride]
    vs, us = np.nonzero(ok)
    z = d[vs, us].astype(float)
    us, vs = us * stride, vs * stride
    return np.stack([(us - K[0, 2]) / K[0, 0] * z, (vs - K[1, 2]) / K[1, 1] * z, z], axis=1)


def scene_cloud(depth: np.ndarray, K: np.ndarray, voxel: float, mask: np.ndarray | None = None) -> np.ndarray:
    """The voxel-filtered cloud (M, 3) of the pixels with depth (inside ``mask``): every pixel is lifted (a
    stride of 2 lost 1-2 AP through the collision check's point counts) and voxel cells keep their centroid.
    ``voxel_down(strided_points(depth, K, 1, mask), voxel)`` (the same values), without the (N, 3) point array:
    the coordinates are lifted straight into rows, x and y from per-column / per-row factors. With Numba, the
    compiled :func:`dyngrasp.kernels.voxel_cloud` (the same cells and order)."""
    if kernels.ENABLED:
        return kernels.voxel_cloud(depth, K, voxel, mask)
    d = np.asarray(depth)
    h, w = d.shape
    ok = d > 0
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool)
    z = d.astype(float)
    # (u - cx) / fx * z as strided_points computes it: the factor is the same float64 for every pixel of a column
    x = ((np.arange(w) - K[0, 2]) / K[0, 0])[None, :] * z
    y = ((np.arange(h) - K[1, 2]) / K[1, 1])[:, None] * z
    q = np.empty((3, int(np.count_nonzero(ok))))
    if len(q[0]) == ok.size:
        q[0], q[1], q[2] = x.reshape(-1), y.reshape(-1), z.reshape(-1)
    else:
        flat = ok.reshape(-1)
        for k, c in enumerate((x, y, z)):
            q[k] = c.reshape(-1)[flat]
    return _voxel_rows(q, voxel)


def voxel_down(points: np.ndarray, voxel: float) -> np.ndarray:
    """Centroids (M, 3) of the points in each occupied ``voxel`` (m) cell, in the order of the cells' flat keys:
    the same cells, centroids and order as the heuristic detector's voxel filter. Faster on points in image
    order (as :func:`strided_points` gives them): runs of consecutive points in one cell are summed first, so
    the sort sees one key per run."""
    if len(points) == 0:
        return np.zeros((0, 3))
    return _voxel_rows(np.ascontiguousarray(np.asarray(points, dtype=float).T), voxel)  # (3, N): fast row reductions


def _voxel_rows(q: np.ndarray, voxel: float) -> np.ndarray:
    """:func:`voxel_down` of the points in the rows of ``q`` (3, N) float64 (C-contiguous)."""
    n = q.shape[1]
    if n == 0:
        return np.zeros((0, 3))
    # integer-valued float64 keys (exact below 2**53): floor(q / voxel) - its minimum, as int64 would give
    keys = np.divide(q, voxel)
    np.floor(keys, out=keys)
    span = []
    for k in range(3):  # row by row: much faster than broadcasting a (3, 1) column
        keys[k] -= keys[k].min()
        span.append(keys[k].max() + 1)
    flat = keys[0]
    flat *= span[1]
    flat += keys[1]
    flat *= span[2]
    flat += keys[2]
    starts = np.flatnonzero(np.concatenate([[True], flat[1:] != flat[:-1]]))
    run_sums = np.add.reduceat(q, starts, axis=1)
    run_counts = np.diff(np.append(starts, n))
    inv = _rank(flat[starts].astype(np.int64))
    m = int(inv.max()) + 1
    counts = np.bincount(inv, weights=run_counts, minlength=m)
    sums = np.stack([np.bincount(inv, weights=run_sums[k], minlength=m) for k in range(3)], axis=1)
    return sums / counts[:, None]


def _rank(keys: np.ndarray) -> np.ndarray:
    """``np.unique(keys, return_inverse=True)[1]`` of int64 keys >= 0: the index of each key among the sorted
    distinct keys. When the keys and their positions fit in 63 bits together, one (SIMD) value sort of
    key * 2**b + position replaces the arg-sort."""
    n = len(keys)
    b = max(int(n - 1).bit_length(), 1)
    if n == 0 or int(keys.max()) >= 1 << (62 - b):
        return np.unique(keys, return_inverse=True)[1].reshape(-1)
    packed = np.sort((keys << b) | np.arange(n, dtype=np.int64))
    order = packed & ((1 << b) - 1)
    s = packed >> b
    new = np.empty(n, dtype=bool)
    new[0] = True
    np.not_equal(s[1:], s[:-1], out=new[1:])
    inv = np.empty(n, dtype=np.int64)
    inv[order] = np.cumsum(new) - 1
    return inv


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


def _dominant_plane(pts: np.ndarray, rng: np.random.Generator, thresh: float = 0.005,
                    iters: int = 80) -> tuple[np.ndarray, float] | None:
    """:func:`dyngrasp.detection.heuristic.dominant_plane` (the same random draws, arithmetic, hypotheses and
    plane) with the Python loop cut to one matrix-vector product per hypothesis: the normals are formed together
    and the inliers of all hypotheses counted together. With Numba the counts come from
    :func:`dyngrasp.kernels.plane_counts` (the same up to a rounding at the threshold)."""
    if len(pts) < 50:
        return None
    tri = rng.integers(0, len(pts), (iters, 3))
    pa, pb, pc = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    normals = np.cross(pb - pa, pc - pa)  # row by row the same as one cross at a time
    nn = np.array([np.linalg.norm(v) for v in normals])
    good = nn >= 1e-9
    normals[good] /= nn[good, None]
    if kernels.ENABLED:
        counts = kernels.plane_counts(pts, normals, np.einsum("ij,ij->i", normals, pa), thresh)
    else:
        dist = np.empty((iters, len(pts)))
        for i in range(iters):  # the same matrix-vector products (a (N, 3) x (3, K) product may round differently)
            np.matmul(pts, normals[i], out=dist[i])
            dist[i] -= normals[i] @ pa[i]
        np.abs(dist, out=dist)
        counts = np.count_nonzero(dist < thresh, axis=1)
    counts[~good] = -1
    ib = int(np.argmax(counts))  # the first best, as the strict '>' of the sequential search
    best_n = int(counts[ib])
    if best_n <= 0 or best_n < 0.15 * len(pts):
        return None
    return refine_plane(pts, normals[ib].copy(), -float(normals[ib] @ pa[ib]), thresh)


def foreground_centres(depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None, n: int,
                       rng: np.random.Generator, scale: float = 0.06, noise: float = 0.0,
                       cloud: np.ndarray | None = None) -> np.ndarray:
    """(n', 3) camera points: farthest-point samples of the foreground (inside ``mask`` if given, and off the
    dominant support plane, found by RANSAC). ``scale`` (m, the gripper's w_ref) sets the voxel (scale / 12),
    the plane inlier distance (scale / 12) and the foreground margin (scale / 7.5), so a scene scaled with
    its gripper gives the same (scaled) centres. ``noise`` (m): the depth noise left in ``depth``; the inlier
    distance and the margin grow to 4 and 6 times it, so noise on the table is not taken for foreground (on
    the similar test scenes at sigma 0.02 m: AP 18.2 with 2 and 3 times, 22.8 with 4 and 6, 14.6 with 6 and 9).
    RANSAC scores its hypotheses on at most RANSAC_POINTS of the voxel cloud. ``cloud``: that voxel cloud
    (:func:`scene_cloud`), when the caller already has it."""
    voxel = scale / 12.0
    inlier, margin = max(scale / 12.0, 4.0 * noise), max(scale / 7.5, 6.0 * noise)
    if cloud is None:
        cloud = scene_cloud(depth, K, voxel, mask)
    pts = cloud
    if len(pts) == 0:
        return np.zeros((0, 3))
    sub = pts if len(pts) <= RANSAC_POINTS else pts[rng.choice(len(pts), RANSAC_POINTS, replace=False)]
    plane = _dominant_plane(sub, rng, inlier)
    if plane is not None:
        fg = pts[pts @ plane[0] + plane[1] > margin]
        pts = fg if len(fg) else pts
    return pts[fps(pts, n, rng)]
