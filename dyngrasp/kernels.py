"""Compiled loops (Numba) of the detector's CPU stages: the voxel cloud of a depth image, farthest-point
sampling, RANSAC plane scoring, the gripper point-box test and grasp NMS.

Each kernel gives the answer of a NumPy function elsewhere in the package (named in its docstring, and held
equal to it by ``tests/test_kernels.py``); the NumPy function stays the reference and is what runs when Numba
is not installed (``pip install dyngrasp[speed]`` brings it). Units: metres; points in the camera frame.

``ENABLED`` is True when Numba is installed and ``DYNGRASP_KERNELS`` is not ``0``; set that variable to 0 to run the
NumPy reference paths (for comparison or debugging). The first call of each kernel compiles it (a few seconds),
cached on disk next to this file after that.
"""

from __future__ import annotations

import importlib.util
import os
import threading

import numpy as np

CELL = 0.5  # box_free_kernel's grid cell side over the largest bounding-ball radius (measured: 0.25-0.5 best)
ENABLED = importlib.util.find_spec("numba") is not None and os.environ.get("DYNGRASP_KERNELS", "1") != "0"

__all__ = ["ENABLED", "voxel_cloud", "fps_indices", "plane_counts", "box_free_kernel", "nms_kernel"]

_COMPILED = False
_LOCK = threading.Lock()
_LOOPS = ("_insert", "_cell_coords", "_voxel_slots", "_fps", "_plane_counts", "_box_free", "_nms")


def _ready() -> None:
    """Turn the loops below into Numba functions on first use (numba is imported only then: importing dyngrasp
    stays light). Compiled code is cached on disk, so later processes only load it."""
    global _COMPILED
    if _COMPILED:
        return
    with _LOCK:
        if _COMPILED:
            return
        from numba import njit

        g = globals()
        for name in _LOOPS:  # all replaced before any runs: a loop that calls another resolves it when it compiles
            g[name] = njit(cache=True, nogil=True)(g[name])
        _COMPILED = True


# ---------------------------------------------------------------------------------------------- voxel cloud
def _cell_coords(depth, cf, rf, voxel, kx, ky, kz):
    """Per pixel: the voxel coordinates floor(p / voxel) of its lifted point (every pixel, valid or not: a
    branch-free loop)."""
    h, w = depth.shape
    for v in range(h):
        for u in range(w):
            z = np.float64(depth[v, u])
            kx[v, u] = np.floor(cf[u] * z / voxel)
            ky[v, u] = np.floor(rf[v] * z / voxel)
            kz[v, u] = np.floor(z / voxel)


def _insert(keys, sums, key, a0, a1, a2, c, shift):
    """Add a run (sums a0, a1, a2 of c points) to cell ``key`` of the open-addressing table ``keys`` / ``sums``
    (Fibonacci hashing, linear probing); 1 when the cell is new."""
    size = len(keys)
    slot = np.int64((np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)) >> shift)
    while keys[slot] != key and keys[slot] != -1:
        slot = (slot + 1) & (size - 1)
    new = keys[slot] == -1
    if new:
        keys[slot] = key
        sums[slot, 0], sums[slot, 1], sums[slot, 2], sums[slot, 3] = a0, a1, a2, c
    else:
        sums[slot, 0] += a0
        sums[slot, 1] += a1
        sums[slot, 2] += a2
        sums[slot, 3] += c
    return 1 if new else 0


def _voxel_slots(depth, mask, use_mask, cf, rf, voxel, kx, ky, kz, table_keys, table_sums):
    """Hash the lifted pixels of ``depth`` into voxel cells: (keys (m,), sums (m, 4): x, y, z and count) of the
    occupied cells, unordered. Keys are floor(p / voxel) minus their minimum over the valid pixels, flattened x-major;
    runs of consecutive pixels in one cell are summed before they are hashed."""
    h, w = depth.shape
    _cell_coords(depth, cf, rf, voxel, kx, ky, kz)
    big = 1e300
    lo0, lo1, lo2 = big, big, big
    hi0, hi1, hi2 = -big, -big, -big
    runs = 0
    p0, p1, p2 = big, big, big
    for v in range(h):
        for u in range(w):
            if not depth[v, u] > 0 or (use_mask and not mask[v, u]):
                continue
            k0, k1, k2 = kx[v, u], ky[v, u], kz[v, u]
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
    sums = table_sums[:size]  # x, y, z sums and the count of each slot: one cache line per insert
    m = 0
    cur = np.int64(-1)
    a0 = a1 = a2 = c = 0.0
    for v in range(h):
        for u in range(w):
            if not depth[v, u] > 0 or (use_mask and not mask[v, u]):
                continue
            key = (np.int64(kx[v, u] - lo0) * s1 + np.int64(ky[v, u] - lo1)) * s2 + np.int64(kz[v, u] - lo2)
            if key != cur:
                if cur >= 0:
                    m += _insert(keys, sums, cur, a0, a1, a2, c, shift)
                cur = key
                a0 = a1 = a2 = c = 0.0
            z = np.float64(depth[v, u])
            a0 += cf[u] * z
            a1 += rf[v] * z
            a2 += z
            c += 1.0
    m += _insert(keys, sums, cur, a0, a1, a2, c, shift)
    occ = np.flatnonzero(keys >= 0)
    return keys[occ], sums[occ]


_local = threading.local()


def _workspace(h: int, w: int) -> tuple[np.ndarray, ...]:
    """This thread's reused buffers of :func:`voxel_cloud` for (h, w) images: fresh large arrays each frame cost
    more in page faults than the work itself."""
    ws = getattr(_local, "voxel", None)
    if ws is None or ws[0].shape != (h, w):
        size = 1
        while size < 1.5 * h * w:
            size *= 2
        ws = (np.empty((h, w)), np.empty((h, w)), np.empty((h, w)), np.empty(size, np.int64), np.empty((size, 4)))
        _local.voxel = ws
    return ws


def voxel_cloud(depth: np.ndarray, K: np.ndarray, voxel: float, mask: np.ndarray | None = None) -> np.ndarray:
    """:func:`dyngrasp.rngnet.patches.scene_cloud`: centroids (M, 3) of the pixels with depth (inside ``mask``)
    in each occupied ``voxel`` (m) cell, in the order of the cells' flat keys (the same cells and order; the
    sums may differ in the last bit, as they are added in another order)."""
    _ready()
    d = np.asarray(depth)
    d = np.ascontiguousarray(d if d.dtype in (np.float32, np.float64) else d.astype(np.float32))
    use = mask is not None
    mk = np.ascontiguousarray(mask, dtype=np.bool_) if use else np.zeros((1, 1), np.bool_)
    h, w = d.shape
    cf = (np.arange(w) - K[0, 2]) / K[0, 0]  # x = cf[u] z and y = rf[v] z, as scene_cloud forms them
    rf = (np.arange(h) - K[1, 2]) / K[1, 1]
    kx, ky, kz, tk, ts = _workspace(h, w)
    keys, sums = _voxel_slots(d, mk, use, cf, rf, float(voxel), kx, ky, kz, tk, ts)
    if len(keys) == 0:
        return np.zeros((0, 3))
    s = sums[np.argsort(keys)]
    return s[:, :3] / s[:, 3:]


# ---------------------------------------------------------------------------------------------- sampling
def _fps(px, py, pz, n, first):
    m = len(px)
    out = np.empty(n, np.int64)
    out[0] = first
    d = np.empty(m)
    j = first
    for i in range(m):
        dx, dy, dz = px[i] - px[j], py[i] - py[j], pz[i] - pz[j]
        d[i] = (dx * dx + dy * dy) + dz * dz
    for s in range(1, n):
        j = 0
        best = d[0]
        for i in range(1, m):
            if d[i] > best:
                best, j = d[i], i
        out[s] = j
        for i in range(m):
            dx, dy, dz = px[i] - px[j], py[i] - py[j], pz[i] - pz[j]
            e = (dx * dx + dy * dy) + dz * dz
            if e < d[i]:
                d[i] = e
    return out


def fps_indices(points: np.ndarray, n: int, first: int) -> np.ndarray:
    """:func:`dyngrasp.rngnet.patches.fps` from start index ``first`` (bit for bit: the same squared distances)."""
    _ready()
    px, py, pz = np.ascontiguousarray(np.asarray(points, dtype=float).T)
    return _fps(px, py, pz, int(n), int(first))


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


def plane_counts(points: np.ndarray, normals: np.ndarray, offsets: np.ndarray, thresh: float) -> np.ndarray:
    """(K,) number of ``points`` (N, 3) with |p . n_k - o_k| < ``thresh`` for each hypothesis (n_k, o_k): the
    inlier counts of :func:`dyngrasp.rngnet.patches._dominant_plane`."""
    _ready()
    px, py, pz = np.ascontiguousarray(np.asarray(points, dtype=float).T)
    return _plane_counts(px, py, pz, np.ascontiguousarray(normals, dtype=float),
                         np.ascontiguousarray(offsets, dtype=float), float(thresh))


# ---------------------------------------------------------------------------------------------- collision
def _box_free(P, T, Rc, hw, hw_lo, hw_hi, centres, rmax, x_lo, x_hi, xf_lo, xf_hi, xp_lo, xp_hi, zh, zi, zhm,
              min_inner):
    n = T.shape[1]
    m = P.shape[1]
    free = np.zeros(n, np.bool_)
    if n == 0 or m == 0:
        return free
    # bucket the points inside the grasps' balls' bounding box in a grid of cells of side CELL x rmax; each
    # grasp visits the cells its ball touches
    cell = CELL * rmax
    lo = np.empty(3)
    hi = np.empty(3)
    dims = np.empty(3, np.int64)
    for k in range(3):
        lo[k] = centres[k].min() - rmax
        hi[k] = centres[k].max() + rmax
        dims[k] = np.int64((hi[k] - lo[k]) / cell) + 1
    while dims[0] * dims[1] * dims[2] > 8 * m + 4096:  # spread-out grasps: coarser cells keep the grid small
        cell *= 2.0
        for k in range(3):
            dims[k] = np.int64((hi[k] - lo[k]) / cell) + 1
    ncell = dims[0] * dims[1] * dims[2]
    cid = np.empty(m, np.int64)
    start = np.zeros(ncell + 1, np.int64)
    for j in range(m):
        cid[j] = -1
        x, y, z = P[0, j], P[1, j], P[2, j]
        if x < lo[0] or x > hi[0] or y < lo[1] or y > hi[1] or z < lo[2] or z > hi[2]:
            continue  # no grasp's box reaches it
        c0 = min(np.int64((x - lo[0]) / cell), dims[0] - 1)
        c1 = min(np.int64((y - lo[1]) / cell), dims[1] - 1)
        c2 = min(np.int64((z - lo[2]) / cell), dims[2] - 1)
        cid[j] = (c0 * dims[1] + c1) * dims[2] + c2
        start[cid[j] + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    Q = np.empty((3, start[ncell]), np.float32)  # the points in cell order, float32 as the pair arithmetic
    for j in range(m):
        if cid[j] >= 0:
            q = fill[cid[j]]
            fill[cid[j]] += 1
            for k in range(3):
                Q[k, q] = P[k, j]
    for g in range(n):
        a = np.empty(3, np.int64)
        b = np.empty(3, np.int64)
        for k in range(3):
            a[k] = max(np.int64(np.floor((centres[k, g] - rmax - lo[k]) / cell)), 0)
            b[k] = min(np.int64(np.floor((centres[k, g] + rmax - lo[k]) / cell)), dims[k] - 1)
        t0, t1, t2 = T[0, g], T[1, g], T[2, g]
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = (Rc[0, g], Rc[1, g], Rc[2, g], Rc[3, g], Rc[4, g], Rc[5, g],
                                              Rc[6, g], Rc[7, g], Rc[8, g])
        hwp, flo, fhi = hw[g], hw_lo[g], hw_hi[g]
        inner = 0
        col = False
        for c0 in range(a[0], b[0] + 1):
            for c1 in range(a[1], b[1] + 1):
                base = (c0 * dims[1] + c1) * dims[2]
                for j in range(start[base + a[2]], start[base + b[2] + 1]):
                    dx, dy, dz = Q[0, j] - t0, Q[1, j] - t1, Q[2, j] - t2
                    z = abs(dx * r2 + dy * r5 + dz * r8)
                    if not z < zh:
                        continue
                    x = dx * r0 + dy * r3 + dz * r6
                    y = abs(dx * r1 + dy * r4 + dz * r7)
                    if z < zi and x > x_lo and x < x_hi and y <= hwp:
                        inner += 1
                    if z < zhm and ((x > xf_lo and x < xf_hi and y > flo and y < fhi)
                                    or (x > xp_lo and x <= xp_hi and y < fhi)):
                        col = True
                        break
                if col:
                    break
            if col:
                break
        free[g] = (not col) and inner > min_inner
    return free


def box_free_kernel(points: np.ndarray, t: np.ndarray, R: np.ndarray, w: np.ndarray, depth: float, gripper,
                    margin: float = 0.0, min_inner: int = 2) -> np.ndarray:
    """:func:`dyngrasp.rngnet.decode.box_free` (the same float32 pair arithmetic and thresholds, so the same
    answer): (N,) True for grasps whose fingers and palm hold none of ``points`` (M, 3) and whose closing region
    holds more than ``min_inner``. Points are bucketed in a grid; each grasp visits the cells its bounding ball
    touches and stops at its first colliding point."""
    _ready()
    t = np.asarray(t, dtype=float).reshape(-1, 3)
    n = len(t)
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if n == 0 or len(pts) == 0:
        return np.zeros(n, dtype=bool)
    R = np.asarray(R, dtype=float).reshape(n, 3, 3)
    w = np.asarray(w, dtype=float).reshape(n)
    L, fw, h, pd = gripper.finger_length, gripper.finger_width, gripper.height, gripper.palm_depth
    half_x = (L + pd) / 2.0
    centres = t + (depth - half_x) * R[:, :, 0]
    radius = np.sqrt(half_x ** 2 + (w / 2.0 + fw) ** 2 + (h / 2.0) ** 2)
    rmax = float(radius.max()) * (1.0 + 1e-6) + 1e-6
    f32 = np.float32
    hw = w.astype(f32) / f32(2.0)
    mg = margin
    # the thresholds as box_free compares them: NumPy casts a Python float to the float32 of the array
    th = [f32(v) for v in (depth - L, depth, depth - L + mg, depth - mg, depth - L - pd + mg, depth - L - mg,
                           max(h / 2.0, h / 2.0 - mg), h / 2.0, h / 2.0 - mg)]
    hw_lo, hw_hi = hw + margin, hw + fw - margin  # float32, as box_free forms them
    return _box_free(np.ascontiguousarray(pts.T), np.ascontiguousarray(t.T, dtype=f32),
                     np.ascontiguousarray(R.reshape(n, 9).T, dtype=f32), hw, hw_lo, hw_hi,
                     np.ascontiguousarray(centres.T), rmax, *th, int(min_inner))


# ---------------------------------------------------------------------------------------------- NMS
def _nms(t, Rf, order, thresh2, cos_thr, symmetric):
    n = len(order)
    alive = np.ones(n, np.bool_)
    keep = np.empty(n, np.int64)
    nk = 0
    for ii in range(n):
        if not alive[ii]:
            continue
        i = order[ii]
        keep[nk] = i
        nk += 1
        for jj in range(ii + 1, n):
            if not alive[jj]:
                continue
            j = order[jj]
            d0, d1, d2 = t[i, 0] - t[j, 0], t[i, 1] - t[j, 1], t[i, 2] - t[j, 2]
            if not (d0 * d0 + d1 * d1) + d2 * d2 < thresh2:
                continue
            tr = 0.0
            for k in range(9):
                tr += Rf[i, k] * Rf[j, k]
            close = (tr - 1.0) / 2.0 > cos_thr
            if not close and symmetric:  # the 180-degree twin about the approach axis (columns y, z negated)
                tr2 = 0.0
                for r in range(3):
                    tr2 += Rf[i, 3 * r] * Rf[j, 3 * r] - Rf[i, 3 * r + 1] * Rf[j, 3 * r + 1] \
                        - Rf[i, 3 * r + 2] * Rf[j, 3 * r + 2]
                close = (tr2 - 1.0) / 2.0 > cos_thr
            if close:
                alive[jj] = False
    return keep[:nk]


def nms_kernel(t: np.ndarray, R: np.ndarray, order: np.ndarray, translation_thresh: float, rotation_thresh: float,
               symmetric: bool) -> np.ndarray:
    """Indices kept by :func:`dyngrasp.grasps.grasp_nms` given the descending-score ``order`` (the same greedy
    rule; distances and traces agree with it to rounding)."""
    _ready()
    n = len(order)
    return _nms(np.ascontiguousarray(t, dtype=float).reshape(n, 3), np.ascontiguousarray(R, dtype=float).reshape(n, 9),
                np.ascontiguousarray(order, dtype=np.int64), float(translation_thresh) ** 2,
                float(np.cos(rotation_thresh)), bool(symmetric))
