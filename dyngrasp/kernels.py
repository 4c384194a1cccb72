"""Compiled loops (Numba) of the detector's CPU stages: farthest-point sampling, the gripper point-box test,
grasp NMS, the patch gather and the depth noise's second differences, and :class:`LoopSet`, the one way a module
of dyngrasp compiles its loops (:mod:`dyngrasp.pointcloud` compiles its voxel cloud and plane scoring with it).

Each kernel gives the answer of a NumPy function elsewhere in the package (named in its docstring, and held
equal to it by ``tests/test_kernels.py``); the NumPy function stays the reference and is what runs when Numba
is not installed (``pip install dyngrasp[speed]`` brings it). Units: metres; points in the camera frame.

``ENABLED`` is True when Numba is installed and ``DYNGRASP_KERNELS`` is not ``0``; set that variable to 0 to run the
NumPy reference paths (for comparison or debugging). The first use of a module's kernels compiles them (a few
seconds), cached on disk after that (Numba's cache: ``__pycache__`` beside the module, or ``NUMBA_CACHE_DIR``).
Compiling and loading the cache happen under a thread lock and an exclusive ``flock`` on
``dyngrasp-numba.lock`` in that cache folder, so threads and worker processes that start together never read a
cache file another one is still writing: the first compiles, the others wait and load its files.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

CELL = 0.5  # box_free_kernel's grid cell side over the largest bounding-ball radius (measured: 0.25-0.5 best)
CULL_SLACK = 1e-4  # m: box_free_kernel skips a cell only when it is this far outside the box's slabs
ENABLED = importlib.util.find_spec("numba") is not None and os.environ.get("DYNGRASP_KERNELS", "1") != "0"

__all__ = ["ENABLED", "LoopSet", "cache_lock", "file_lock", "fps_indices", "box_free_kernel", "nms_kernel",
           "gather_kernel", "second_differences"]

_THREAD_LOCK = threading.RLock()
LOCK_NAME = "dyngrasp-numba.lock"


def _cache_dir(source: str) -> Path:
    """The folder Numba caches the loops of ``source`` in: ``NUMBA_CACHE_DIR`` when set, else ``__pycache__``
    beside the file when it can be written, else a folder in the temporary directory."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        return Path(env)
    here = Path(source).resolve().parent / "__pycache__"
    fallback = Path(tempfile.gettempdir()) / "dyngrasp-numba"
    try:
        here.mkdir(exist_ok=True)
    except OSError:  # a read-only install
        return fallback
    return here if os.access(here, os.W_OK) else fallback


@contextlib.contextmanager
def cache_lock(source: str) -> Iterator[None]:
    """Hold this process's compile lock and an exclusive ``flock`` on the lock file in the Numba cache folder of
    ``source`` (a module's file): one thread of one process compiles or loads cached loops at a time. Where
    ``fcntl`` is missing (Windows) only the thread lock is held."""
    with file_lock(_cache_dir(source) / LOCK_NAME):
        yield


@contextlib.contextmanager
def file_lock(path: str | Path) -> Iterator[None]:
    """This process's lock and an exclusive ``flock`` on ``path`` (created, with its folder, if missing): one thread
    of one process at a time builds a cache on first use (compiled loops, the int8 model). Where ``fcntl`` is missing
    (Windows) only the thread lock is held."""
    with _THREAD_LOCK:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not on POSIX
            yield
            return
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        with open(p, "a+b") as f:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)


class LoopSet:
    """The plain-Python loops ``names`` of a module (its ``namespace``, ``globals()``) turned into Numba functions on
    first use (numba is imported only then: importing dyngrasp stays light).

    ``signatures(numba.types)`` returns, for the loops the module calls from Python, the argument types they are
    called with; :meth:`ready` compiles exactly those (or loads them from the on-disk cache) under
    :func:`cache_lock` and then forbids further compilation, so no call can start a compile outside the lock (a
    call with other types raises ``TypeError``; the wrappers pass contiguous arrays of fixed dtypes). Loops only
    called from other loops get no signature: they compile as part of their caller."""

    def __init__(self, namespace: dict[str, Any], names: tuple[str, ...],
                 signatures: Callable[[Any], dict[str, list[tuple]]], source: str) -> None:
        self.namespace, self.names, self.signatures, self.source = namespace, names, signatures, source
        self.compiled = False

    def ready(self) -> None:
        """Compile (or load) the loops once per process; safe to call from any thread or process at any time."""
        if self.compiled:
            return
        with cache_lock(self.source):
            if self.compiled:
                return
            from numba import njit, types

            g = self.namespace
            for name in self.names:  # all replaced before any compiles: a loop calling another resolves it then
                g[name] = njit(cache=True, nogil=True)(g[name])
            for name, sigs in self.signatures(types).items():
                for sig in sigs:
                    g[name].compile(sig)
                g[name].disable_compile()
            self.compiled = True


def _signatures(t: Any) -> dict[str, list[tuple]]:
    f8, f4 = t.float64, t.float32
    return {
        "_fps": [(f8[::1], f8[::1], f8[::1], t.int64, t.int64)],
        "_box_free": [(f8[:, ::1], f4[:, ::1], f4[:, ::1], f4[::1], f4[::1], f4[::1], f8[:, ::1], f8,
                       *(f4,) * 9, t.int64)],
        "_nms": [(f8[:, ::1], f8[:, ::1], t.int64[::1], f8, f8, t.boolean)],
        "_gather": [(f4[:, ::1], t.uint8[:, :, ::1], t.int64[:, ::1], t.int64[:, ::1], t.boolean[:, ::1],
                     t.boolean[:, ::1], f8, f8, f8, f8, f4[:, ::1], f4, f4[:, :, :, ::1])],
        "_second_differences": [(f4[:, ::1], t.int64, f4[::1])],
    }


_LOOPS = LoopSet(globals(), ("_fps", "_box_free", "_nms", "_gather", "_second_differences"), _signatures, __file__)
_ready = _LOOPS.ready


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
    # the bounds of every point the exact test can count or hit, in box coordinates, padded by CULL_SLACK
    # against the float32 rounding of the pair arithmetic
    x_min = min(x_lo, xf_lo, xp_lo) - CULL_SLACK
    x_max = max(x_hi, xf_hi, xp_hi) + CULL_SLACK
    z_max = zh + CULL_SLACK
    hw_max = np.maximum(hw, hw_hi) + CULL_SLACK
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
        # a cell is skipped when it lies outside the slab of the box along one of the box's axes (none of its
        # points can pass the exact test below): along axis u the cell spans its centre's coordinate +- half its
        # side times sum |u_k|
        e = 0.5 * cell
        ex = e * (abs(r0) + abs(r3) + abs(r6))
        ey = e * (abs(r1) + abs(r4) + abs(r7))
        ez = e * (abs(r2) + abs(r5) + abs(r8))
        inner = 0
        col = False
        for c0 in range(a[0], b[0] + 1):
            q0 = lo[0] + (c0 + 0.5) * cell - t0
            for c1 in range(a[1], b[1] + 1):
                q1 = lo[1] + (c1 + 0.5) * cell - t1
                base = (c0 * dims[1] + c1) * dims[2]
                for c2 in range(a[2], b[2] + 1):
                    q2 = lo[2] + (c2 + 0.5) * cell - t2
                    if abs(q0 * r2 + q1 * r5 + q2 * r8) - ez > z_max:
                        continue
                    if abs(q0 * r1 + q1 * r4 + q2 * r7) - ey > hw_max[g]:
                        continue
                    xc = q0 * r0 + q1 * r3 + q2 * r6
                    if xc - ex > x_max or xc + ex < x_min:
                        continue
                    for j in range(start[base + c2], start[base + c2 + 1]):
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
    hw_lo, hw_hi = hw + margin, hw + fw - margin  # float32, as box_free forms them (margin a Python float)
    hw_lo, hw_hi = hw_lo.astype(f32, copy=False), hw_hi.astype(f32, copy=False)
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


# ---------------------------------------------------------------------------------------------- patches
def _gather(depth, rgb, iu, iv, inside_u, inside_v, cx, cy, fx, fy, ref, wr, out):
    m, size = iu.shape
    for p in range(m):
        r0, r1, r2 = ref[p, 0], ref[p, 1], ref[p, 2]
        for i in range(size):  # patch row: image row iv[p, i]
            v = iv[p, i]
            yn = np.float64(v) + 0.5 - cy
            for j in range(size):  # patch column: image column iu[p, j]
                u = iu[p, j]
                if inside_u[p, j] and inside_v[p, i]:
                    z = depth[v, u]
                    out[p, 0, i, j] = np.float32(rgb[v, u, 0]) / np.float32(255.0)
                    out[p, 1, i, j] = np.float32(rgb[v, u, 1]) / np.float32(255.0)
                    out[p, 2, i, j] = np.float32(rgb[v, u, 2]) / np.float32(255.0)
                else:
                    z = np.float32(0.0)
                    out[p, 0, i, j] = out[p, 1, i, j] = out[p, 2, i, j] = np.float32(0.0)
                if z > 0:
                    x = np.float32((np.float64(u) + 0.5 - cx) * np.float64(z) / fx)
                    y = np.float32(yn * np.float64(z) / fy)
                    out[p, 3, i, j] = (x - r0) / wr
                    out[p, 4, i, j] = (y - r1) / wr
                    out[p, 5, i, j] = (z - r2) / wr
                else:
                    out[p, 3, i, j] = out[p, 4, i, j] = out[p, 5, i, j] = np.float32(0.0)


def gather_kernel(depth: np.ndarray, rgb: np.ndarray, iu: np.ndarray, iv: np.ndarray, inside_u: np.ndarray,
                  inside_v: np.ndarray, K: np.ndarray, ref: np.ndarray, wr: np.float32) -> np.ndarray:
    """The patches (M, 6, S, S) float32 of :func:`dyngrasp.rngnet.patches.gather_patches` (bit for bit) from its
    pixel indices: column ``iu`` (M, S) and row ``iv`` (M, S) of each patch column and row, whether they lie in
    the image (``inside_u``, ``inside_v``), ``depth`` (H, W) float32 (m), ``rgb`` (H, W, 3) uint8, the patch
    reference points ``ref`` (M, 3) float32 and the XYZ scale ``wr`` (float32)."""
    _ready()
    m, size = iu.shape
    out = np.empty((m, 6, size, size), np.float32)
    _gather(np.ascontiguousarray(depth, dtype=np.float32), np.ascontiguousarray(rgb, dtype=np.uint8),
            np.ascontiguousarray(iu, dtype=np.int64), np.ascontiguousarray(iv, dtype=np.int64),
            np.ascontiguousarray(inside_u, dtype=np.bool_), np.ascontiguousarray(inside_v, dtype=np.bool_),
            float(K[0, 2]), float(K[1, 2]), float(K[0, 0]), float(K[1, 1]),
            np.ascontiguousarray(ref, dtype=np.float32), np.float32(wr), out)
    return out


# ---------------------------------------------------------------------------------------------- depth noise
def _second_differences(d, stride, out):
    n = 0
    for v in range(0, d.shape[0], stride):
        for u in range(d.shape[1] - 2):
            a, b, c = d[v, u], d[v, u + 1], d[v, u + 2]
            if a > 0 and b > 0 and c > 0:
                out[n] = abs(a - np.float32(2.0) * b + c)
                n += 1
    return n


def second_differences(depth: np.ndarray, stride: int) -> np.ndarray:
    """|a - 2 b + c| (float32) of the horizontal pixel triples with depth > 0 in every ``stride``-th row of
    ``depth`` (H, W, m), row-major: the values :func:`dyngrasp.depth_filter.estimate_depth_noise` takes the median
    of."""
    _ready()
    d = np.ascontiguousarray(depth, dtype=np.float32)
    out = np.empty(max(((d.shape[0] + stride - 1) // stride) * max(d.shape[1] - 2, 0), 0), np.float32)
    return out[:_second_differences(d, int(stride), out)]
