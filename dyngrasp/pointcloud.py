"""Point clouds of depth images: the pixel convention, deprojection and projection, the voxel filter and the
RANSAC plane fit. Every module of dyngrasp and envs lifts or projects pixels through this one.

**The pixel convention** (stated here only): pixel (u, v), column u and row v as integer indices
(``depth[v, u]``), covers the image area [u, u + 1) x [v, v + 1); its centre (u + 0.5, v + 0.5) is where the
renderer's ray passes (:mod:`envs.render` casts :func:`rays`). The camera frame is OpenCV's (x right, y down,
z forward), in metres; depth is z along the optical axis, 0 (or not finite) where there is no reading. So
pixel (u, v) with depth z is the point ((u + 0.5 - cx) z / fx, (v + 0.5 - cy) z / fy, z), and a point p
projects to the continuous image coordinates (fx p_x / p_z + cx, fy p_y / p_z + cy), whose floor is the index
of the pixel holding it.

Every lift computes x = (u + 0.5 - cx) * z / fx in float64 in that order, so the same pixel gives the same
bits in :func:`deproject`, :func:`organized_cloud`, :func:`deproject_pixels` and the compiled voxel cloud.

The voxel filter (:func:`voxel_filter`, :func:`voxel_cloud`) and the plane fit (:func:`fit_plane`) each have a
compiled path (Numba, used when :data:`dyngrasp.kernels.ENABLED`; compiled on first use under
:func:`dyngrasp.kernels.cache_lock`) and a NumPy reference path beside it (``DYNGRASP_KERNELS=0``);
``tests/test_pointcloud.py`` holds them equal.
"""

from __future__ import annotations

import threading
from typing import Any, Literal

import numpy as np

from . import kernels

__all__ = ["rays", "organized_cloud", "deproject", "deproject_pixels", "project", "voxel_filter", "voxel_cloud",
           "fit_plane"]


# ---------------------------------------------------------------------------------------------- pixels
def _centres(n: int, c: float) -> np.ndarray:
    """(n,) ``index + 0.5 - c`` of the pixel indices 0..n-1 (the numerator of every lift)."""
    return np.arange(n) + 0.5 - c


def rays(K: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) float64 camera-frame rays through the pixel centres of an image of ``shape`` (H, W), z = 1:
    pixel (u, v) has ((u + 0.5 - cx) / fx, (v + 0.5 - cy) / fy, 1), so its point at depth z is ray * z."""
    h, w = (int(s) for s in shape)
    out = np.ones((h, w, 3))
    out[:, :, 0] = (_centres(w, K[0, 2]) / K[0, 0])[None, :]
    out[:, :, 1] = (_centres(h, K[1, 2]) / K[1, 1])[:, None]
    return out


def organized_cloud(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W, 3) float64 camera-frame point of every pixel of ``depth`` (H, W) (m); (0, 0, 0) where there is no
    reading. Valid pixels hold the values :func:`deproject` gives them."""
    z = np.asarray(depth, dtype=float)
    z = np.where(np.isfinite(z) & (z > 0), z, 0.0)
    out = np.empty((*z.shape, 3))
    out[:, :, 0] = _centres(z.shape[1], K[0, 2])[None, :] * z / K[0, 0]
    out[:, :, 1] = _centres(z.shape[0], K[1, 2])[:, None] * z / K[1, 1]
    out[:, :, 2] = z
    return out


def deproject_pixels(u: np.ndarray, v: np.ndarray, z: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points of pixels (integer column ``u``, row ``v``, (N,) each) at depths ``z`` (N,) (m):
    the points on the rays through their centres."""
    z = np.asarray(z, dtype=float)
    x = (np.asarray(u) + 0.5 - K[0, 2]) * z / K[0, 0]
    y = (np.asarray(v) + 0.5 - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=-1).reshape(-1, 3)


def deproject(depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) camera-frame points of the pixels of ``depth`` (H, W, m) with a reading (finite, > 0) inside
    ``mask`` (H, W bool; all pixels if None), in row-major pixel order."""
    depth = np.asarray(depth)
    valid = np.isfinite(depth) & (depth > 0)
    if mask is not None:
        valid &= np.asarray(mask, dtype=bool)
    v, u = np.nonzero(valid)
    return deproject_pixels(u, v, depth[v, u], K)


def project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 2) continuous image coordinates (u, v) of camera-frame points (N, 3); ``np.floor`` of them is the
    index of the pixel holding each point (the centre of pixel (i, j) projects to (i + 0.5, j + 0.5)). Points
    with |z| < 1e-9 are projected as if z = 1e-9."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    z = np.where(np.abs(p[:, 2]) < 1e-9, 1e-9, p[:, 2])
    return np.stack([K[0, 0] * p[:, 0] / z + K[0, 2], K[1, 1] * p[:, 1] / z + K[1, 2]], axis=1)


# ---------------------------------------------------------------------------------------------- voxel filter
Origin = Literal["grid", "open3d"]


def _origin(points: np.ndarray, voxel: float, origin: Origin) -> np.ndarray | None:
    """Corner of the voxel grid: None for ``grid`` (cells [k, k + 1) x voxel, k integer, in the frame's own
    coordinates), the points' minimum less half a voxel for ``open3d`` (Open3D's ``voxel_down_sample``)."""
    if origin == "grid":
        return None
    if origin == "open3d":
        return points.min(axis=0) - voxel / 2.0
    raise ValueError(f"origin must be 'grid' or 'open3d', got {origin!r}")


def voxel_filter(points: np.ndarray, voxel: float, origin: Origin = "grid") -> np.ndarray:
    """(M, 3) centroids of the ``points`` (N, 3) in each occupied cube of side ``voxel`` (m), in the cells'
    lexicographic (x, y, z) order. Cell k holds the points with floor((p - o) / voxel) = k, o = 0 for
    ``origin="grid"`` (the detectors' clouds) or the points' minimum less voxel / 2 for ``"open3d"`` (the AP's
    model points). A cell's sum adds its points one at a time in input order, so the compiled and the NumPy
    paths give the same bits."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(pts) == 0:
        return np.zeros((0, 3))
    o = _origin(pts, voxel, origin)
    if not kernels.ENABLED:
        return _voxel_reference(pts, voxel, o)
    _LOOPS.ready()
    px, py, pz = np.ascontiguousarray(pts.T)
    o0, o1, o2 = (0.0, 0.0, 0.0) if o is None else (float(c) for c in o)
    kx, ky, kz = _buffers("keys", len(pts), 3)
    _cell_keys(px, py, pz, o is not None, o0, o1, o2, float(voxel), kx, ky, kz)
    keys, sums = _voxel_slots(px, py, pz, kx, ky, kz, len(pts), *_tables(len(pts)))
    return _centroids(keys, sums)


def voxel_cloud(depth: np.ndarray, K: np.ndarray, voxel: float, mask: np.ndarray | None = None) -> np.ndarray:
    """``voxel_filter(deproject(depth, K, mask), voxel)`` (the same bits); compiled, it hashes the pixels'
    points into their cells in one pass (:func:`_cloud_cells`) instead of building the (N, 3) cloud."""
    if not kernels.ENABLED:
        return voxel_filter(deproject(depth, K, mask), voxel)
    _LOOPS.ready()
    d = np.asarray(depth)
    d = np.ascontiguousarray(d if d.dtype in (np.float32, np.float64) else d.astype(np.float32))  # float16: exact
    use = mask is not None
    mk = np.ascontiguousarray(mask, dtype=np.bool_) if use else _NO_MASK2
    h, w = d.shape
    cu, cv = _centres(w, K[0, 2]), _centres(h, K[1, 2])
    size = getattr(_local, "cloud_size", 1 << 15)  # this thread's last table size: frames of a stream are alike
    while True:
        tables = _cloud_tables(size, w)
        used = _cloud_cells(d, mk, use, cu, cv, float(K[0, 0]), float(K[1, 1]), float(voxel), *tables)
        if used != -1:
            break
        size *= 2
    _local.cloud_size = size
    if used == -2:  # a cell beyond the hash's range (a reading kilometres away): the NumPy path
        return voxel_filter(deproject(depth, K, mask), voxel)
    return _centroids(tables[4][:used], tables[5][:used])


def _cloud_tables(size: int, width: int) -> tuple[np.ndarray, ...]:
    """This thread's reused tables of :func:`_cloud_cells` for a hash of ``size`` slots and an image ``width``
    pixels wide: hash keys and cells (size,), column keys and cells (width,), cell keys (C,) and sums (C, 4) for
    C = 2/3 of size."""
    ws = getattr(_local, "cloud_tables", None)
    if ws is None or len(ws[0]) != size or len(ws[2]) != width:
        c = (2 * size) // 3
        ws = (np.empty(size, np.int64), np.empty(size, np.int64), np.empty(width, np.int64), np.empty(width, np.int64),
              np.empty(c, np.int64), np.empty((c, 4)))
        _local.cloud_tables = ws
    return ws


def _voxel_reference(pts: np.ndarray, voxel: float, o: np.ndarray | None) -> np.ndarray:
    """The NumPy path of :func:`voxel_filter`: integer cell keys, their rank, per-cell sums by ``bincount``
    (sequential in input order, as ``np.add.at``)."""
    keys = np.floor((pts if o is None else pts - o) / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]  # one int64 per cell: a fast 1-D rank
    inv = _rank(flat)
    m = int(inv.max()) + 1
    counts = np.bincount(inv, minlength=m)
    sums = np.stack([np.bincount(inv, weights=pts[:, k], minlength=m) for k in range(3)], axis=1)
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


def _centroids(keys: np.ndarray, sums: np.ndarray) -> np.ndarray:
    """Centroids (x, y, z sums / count) of the cells (``keys`` distinct, ``sums`` (m, 4)) in key order: one value
    sort of key * 2**b + position (as :func:`_rank`) when they fit in 63 bits, else an arg-sort."""
    n = len(keys)
    if n == 0:
        return np.zeros((0, 3))
    b = max(int(n - 1).bit_length(), 1)
    if int(keys.min()) >= 0 and int(keys.max()) < 1 << (62 - b):
        order = np.sort((keys << b) | np.arange(n, dtype=np.int64)) & ((1 << b) - 1)
    else:
        order = np.argsort(keys)
    out = np.empty((n, 3))
    _mean_rows(np.ascontiguousarray(sums), order, out)
    return out


def _mean_rows(sums, order, out):
    """out[i] = sums[order[i], :3] / sums[order[i], 3] (the x, y, z sums of a cell over its count)."""
    for i in range(len(order)):
        j = order[i]
        c = sums[j, 3]
        out[i, 0], out[i, 1], out[i, 2] = sums[j, 0] / c, sums[j, 1] / c, sums[j, 2] / c


_NO_MASK2 = np.zeros((1, 1), np.bool_)
_local = threading.local()


def _buffers(name: str, n: int, count: int, dtype: Any = np.float64) -> tuple[np.ndarray, ...]:
    """This thread's ``count`` reused (n,) buffers ``name`` (fresh large arrays each frame cost more in page faults
    than the work itself)."""
    ws = getattr(_local, name, None)
    if ws is None or len(ws[0]) != n:
        ws = tuple(np.empty(n, dtype) for _ in range(count))
        setattr(_local, name, ws)
    return ws


def _tables(n: int) -> tuple[np.ndarray, np.ndarray]:
    """This thread's reused hash table (keys, sums) with room for ``n`` distinct cells (grown when needed)."""
    size = 1
    while size < 1.5 * n:
        size *= 2
    ws = getattr(_local, "tables", None)
    if ws is None or len(ws[0]) < size:
        ws = (np.empty(size, np.int64), np.empty((size, 4)))
        _local.tables = ws
    return ws


#: the cells of :func:`_cloud_cells` are hashed by their coordinates plus _CELL_OFFSET, _CELL_BITS bits each (cells
#: within 2**20 voxels of the camera: 5 km at 5 mm)
_CELL_BITS = 21
_CELL_OFFSET = 1 << (_CELL_BITS - 1)


def _cloud_cells(depth, mask, use_mask, cu, cv, fx, fy, voxel, hash_keys, hash_cells, col_keys, col_cells,
                 cell_keys, cell_sums):
    """Hash the points of the pixels of ``depth`` with a finite depth > 0 (inside ``mask`` when ``use_mask``),
    in row-major order, into voxel cells, in one pass: no point is stored. x = cu[u] z / fx with cu[u] = u + 0.5
    - cx, as :func:`deproject_pixels` computes it; the cell is floor(p / voxel). Each point is added to its
    cell's sums (x, y, z and count) one at a time in input order, as :func:`_voxel_reference` adds them.

    The cells are numbered in the order they first appear (``cell_sums`` (C, 4), so the cells of the rows just
    scanned stay in cache); the cell of a run of points is found where the run starts, first in ``col_keys`` /
    ``col_cells`` (W,), the cell last seen in each column (a cell spans a few rows), else in the hash table
    (``hash_keys`` / ``hash_cells``, open addressing, Fibonacci hashing, linear probing; its size a power of two).
    ``cell_keys`` (C,) gets each cell's key, x-major, its coordinates less their minimum over the cells, the key
    of :func:`_voxel_reference`. Returns the number of cells, -1 when they fill more than 2/3 of the table or
    more than C (call again with larger ones) or -2 when a cell lies outside the hash's range."""
    h, w = depth.shape
    size = len(hash_keys)
    bits = 0
    while (1 << bits) < size:
        bits += 1
    shift = np.uint64(64 - bits)
    limit = min((2 * size) // 3, len(cell_keys))
    hash_keys[:] = -1
    col_keys[:] = -1
    top = np.int64(1) << _CELL_BITS
    lo0 = lo1 = lo2 = top
    hi0 = hi1 = hi2 = np.int64(-1)
    cur = np.int64(-1)
    cell = 0
    used = 0
    a0 = a1 = a2 = c = 0.0
    for v in range(h):
        for u in range(w):
            z = np.float64(depth[v, u])
            if not ((z > 0.0) & (z < np.inf)):
                continue
            if use_mask and not mask[v, u]:
                continue
            x, y = cu[u] * z / fx, cv[v] * z / fy
            i0 = np.int64(np.floor(x / voxel)) + _CELL_OFFSET
            i1 = np.int64(np.floor(y / voxel)) + _CELL_OFFSET
            i2 = np.int64(np.floor(z / voxel)) + _CELL_OFFSET
            if i0 < 0 or i0 >= top or i1 < 0 or i1 >= top or i2 < 0 or i2 >= top:
                return -2
            key = (i0 << (2 * _CELL_BITS)) | (i1 << _CELL_BITS) | i2
            if key != cur:
                if cur >= 0:
                    cell_sums[cell, 0], cell_sums[cell, 1], cell_sums[cell, 2], cell_sums[cell, 3] = a0, a1, a2, c
                if col_keys[u] == key:
                    cell = col_cells[u]
                else:
                    slot = np.int64((np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)) >> shift)
                    while hash_keys[slot] != key and hash_keys[slot] != -1:
                        slot = (slot + 1) & (size - 1)
                    if hash_keys[slot] == -1:
                        if used >= limit:
                            return -1
                        hash_keys[slot] = key
                        hash_cells[slot] = used
                        cell_sums[used, 0] = cell_sums[used, 1] = cell_sums[used, 2] = cell_sums[used, 3] = 0.0
                        cell_keys[used] = key
                        lo0, lo1, lo2 = min(lo0, i0), min(lo1, i1), min(lo2, i2)
                        hi0, hi1, hi2 = max(hi0, i0), max(hi1, i1), max(hi2, i2)
                        used += 1
                    cell = hash_cells[slot]
                a0, a1, a2, c = cell_sums[cell, 0], cell_sums[cell, 1], cell_sums[cell, 2], cell_sums[cell, 3]
                cur = key
            col_keys[u] = key
            col_cells[u] = cell
            a0 += x
            a1 += y
            a2 += z
            c += 1.0
    if cur >= 0:
        cell_sums[cell, 0], cell_sums[cell, 1], cell_sums[cell, 2], cell_sums[cell, 3] = a0, a1, a2, c
    m = (np.int64(1) << _CELL_BITS) - 1
    s1, s2 = hi1 - lo1 + 1, hi2 - lo2 + 1
    for k in range(used):
        key = cell_keys[k]
        cell_keys[k] = ((key >> (2 * _CELL_BITS)) - lo0) * s1 * s2 + (((key >> _CELL_BITS) & m) - lo1) * s2 \
            + ((key & m) - lo2)
    return used


def _cell_keys(px, py, pz, shifted, o0, o1, o2, voxel, kx, ky, kz):
    """Per point: floor((p - o) / voxel) (o subtracted when ``shifted``), as float (a branch-free loop)."""
    for i in range(len(px)):
        if shifted:
            kx[i] = np.floor((px[i] - o0) / voxel)
            ky[i] = np.floor((py[i] - o1) / voxel)
            kz[i] = np.floor((pz[i] - o2) / voxel)
        else:
            kx[i] = np.floor(px[i] / voxel)
            ky[i] = np.floor(py[i] / voxel)
            kz[i] = np.floor(pz[i] / voxel)


def _voxel_slots(px, py, pz, kx, ky, kz, n, table_keys, table_sums):
    """Hash the first ``n`` points (px, py, pz) into voxel cells: (keys (m,), sums (m, 4): x, y, z and count) of
    the occupied cells, unordered. Keys are the cell coordinates (kx, ky, kz) minus their minimum over the points,
    flattened x-major, as :func:`_voxel_reference` forms them. Each point is added to its cell's sums in input
    order: when a run of consecutive points in one cell ends, its cell is looked up (open addressing, Fibonacci
    hashing, linear probing) and the run's points are added to the cell's sums one at a time."""
    big = 1e300
    lo0, lo1, lo2 = big, big, big
    hi0, hi1, hi2 = -big, -big, -big
    runs = 0
    p0, p1, p2 = big, big, big
    for i in range(n):
        k0, k1, k2 = kx[i], ky[i], kz[i]
        lo0, lo1, lo2 = min(lo0, k0), min(lo1, k1), min(lo2, k2)
        hi0, hi1, hi2 = max(hi0, k0), max(hi1, k1), max(hi2, k2)
        if k0 != p0 or k1 != p1 or k2 != p2:
            runs += 1
            p0, p1, p2 = k0, k1, k2
    if runs == 0:
        return np.zeros(0, np.int64), np.zeros((0, 4))
    s1, s2 = np.int64(hi1 - lo1 + 1), np.int64(hi2 - lo2 + 1)
    size = 1
    bits = 0
    while size < 1.5 * runs:
        size *= 2
        bits += 1
    shift = np.uint64(64 - bits)
    keys = table_keys[:size]
    keys[:] = -1
    sums = table_sums[:size]  # x, y, z sums and the count of each slot: one cache line per run
    cur = np.int64(-1)
    start = 0
    for i in range(n + 1):  # i = n ends the last run
        key = np.int64(-2)
        if i < n:
            key = (np.int64(kx[i] - lo0) * s1 + np.int64(ky[i] - lo1)) * s2 + np.int64(kz[i] - lo2)
        if key == cur:
            continue
        if cur >= 0:  # inline (a function call per run measured ~3 ms slower on a 640 x 360 frame)
            slot = np.int64((np.uint64(cur) * np.uint64(0x9E3779B97F4A7C15)) >> shift)
            while keys[slot] != cur and keys[slot] != -1:
                slot = (slot + 1) & (size - 1)
            if keys[slot] == -1:
                keys[slot] = cur
                a0 = a1 = a2 = c = 0.0
            else:
                a0, a1, a2, c = sums[slot, 0], sums[slot, 1], sums[slot, 2], sums[slot, 3]
            for j in range(start, i):
                a0 += px[j]
                a1 += py[j]
                a2 += pz[j]
                c += 1.0
            sums[slot, 0], sums[slot, 1], sums[slot, 2], sums[slot, 3] = a0, a1, a2, c
        cur = key
        start = i
    occ = np.flatnonzero(keys >= 0)
    return keys[occ], sums[occ]


# ---------------------------------------------------------------------------------------------- plane fit
def fit_plane(points: np.ndarray, rng: np.random.Generator, thresh: float = 0.005, iters: int = 80, *,
              min_fraction: float = 0.15, viewpoint: np.ndarray | None = None,
              min_norm: float = 1e-9) -> tuple[np.ndarray, float] | None:
    """The dominant plane n . p + c = 0 of ``points`` (N, 3) by RANSAC, or None when it holds fewer than
    ``min_fraction`` of the points (or N < 50).

    ``iters`` hypotheses through three points drawn with one ``rng.integers(0, N, (iters, 3))`` (triangles whose
    cross product is shorter than ``min_norm`` are skipped); each is scored by its inliers |p . n - p_a . n| <
    ``thresh`` (m) and the first with the most wins. Its inliers are refitted by least squares (SVD) and the
    normal turned toward ``viewpoint`` (the camera; None: the origin of the points' frame)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(pts) < 50:
        return None
    tri = rng.integers(0, len(pts), (iters, 3))
    pa, pb, pc = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    normals = np.cross(pb - pa, pc - pa)  # row by row the same as one cross at a time
    # norms and dot products summed left to right, (a0 b0 + a1 b1) + a2 b2: the bits of np.linalg.norm and of a
    # 3-vector @ on this package's NumPy, with no BLAS in the way
    nn = np.sqrt((normals[:, 0] * normals[:, 0] + normals[:, 1] * normals[:, 1]) + normals[:, 2] * normals[:, 2])
    good = nn >= min_norm
    normals[good] /= nn[good, None]
    offsets = (normals[:, 0] * pa[:, 0] + normals[:, 1] * pa[:, 1]) + normals[:, 2] * pa[:, 2]
    counts = _inlier_counts(pts, normals, offsets, thresh)
    counts[~good] = -1
    ib = int(np.argmax(counts))  # the first best, as a sequential search with a strict '>'
    best_n = int(counts[ib])
    if best_n <= 0 or best_n < min_fraction * len(pts):
        return None
    return _refine_plane(pts, normals[ib].copy(), -float(offsets[ib]), thresh, viewpoint)


def _refine_plane(pts: np.ndarray, n: np.ndarray, c: float, thresh: float,
                  viewpoint: np.ndarray | None) -> tuple[np.ndarray, float]:
    """The plane n . p + c = 0 refitted by least squares to its inliers (distance < thresh, m), its normal turned
    toward ``viewpoint`` (None: the origin)."""
    q = pts[np.abs(pts @ n + c) < thresh]
    centroid = q.mean(axis=0)
    _, _, vt = np.linalg.svd(q - centroid, full_matrices=False)
    n = vt[2]
    c = -float(n @ centroid)
    side = c if viewpoint is None else float(n @ (np.asarray(viewpoint, dtype=float) - centroid))
    if side < 0:
        n, c = -n, -c
    return n, c


def _inlier_counts(pts: np.ndarray, normals: np.ndarray, offsets: np.ndarray, thresh: float) -> np.ndarray:
    """(K,) int64: how many ``pts`` (N, 3) lie within ``thresh`` of each plane p . normals[k] = offsets[k]."""
    if kernels.ENABLED:
        _LOOPS.ready()
        px, py, pz = np.ascontiguousarray(pts.T)
        return _plane_counts(px, py, pz, np.ascontiguousarray(normals, dtype=float),
                             np.ascontiguousarray(offsets, dtype=float), float(thresh))
    dist = np.empty((len(normals), len(pts)))
    for i in range(len(normals)):  # one matrix-vector product per plane (an (N, 3) x (3, K) product rounds otherwise)
        np.matmul(pts, normals[i], out=dist[i])
        dist[i] -= offsets[i]
    np.abs(dist, out=dist)
    return np.count_nonzero(dist < thresh, axis=1).astype(np.int64)


def _plane_counts(px, py, pz, normals, offsets, thresh):
    k = len(normals)
    out = np.zeros(k, np.int64)
    for i in range(k):
        a, b, c, o = normals[i, 0], normals[i, 1], normals[i, 2], offsets[i]
        cnt = 0
        for j in range(len(px)):
            if abs(px[j] * a + py[j] * b + pz[j] * c - o) < thresh:
                cnt += 1
        out[i] = cnt
    return out


def _signatures(t: Any) -> dict[str, list[tuple]]:
    f8, b1, a1 = t.float64, t.boolean, t.float64[::1]
    return {
        "_cloud_cells": [(d[:, ::1], b1[:, ::1], b1, a1, a1, f8, f8, f8, *(t.int64[::1],) * 5, f8[:, ::1])
                         for d in (t.float32, f8)],
        "_cell_keys": [(a1, a1, a1, b1, f8, f8, f8, f8, a1, a1, a1)],
        "_voxel_slots": [(a1, a1, a1, a1, a1, a1, t.int64, t.int64[::1], f8[:, ::1])],
        "_plane_counts": [(a1, a1, a1, f8[:, ::1], a1, f8)],
        "_mean_rows": [(f8[:, ::1], t.int64[::1], f8[:, ::1])],
    }


_LOOPS = kernels.LoopSet(globals(), ("_cloud_cells", "_cell_keys", "_voxel_slots", "_plane_counts", "_mean_rows"),
                         _signatures, __file__)
