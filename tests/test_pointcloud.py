"""dyngrasp.pointcloud: the pixel convention, deprojection and projection, the voxel filter and the plane fit
(compiled and NumPy paths), and the renderer's rays against it."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dyngrasp import kernels, pointcloud
from dyngrasp.pointcloud import (
    deproject,
    deproject_pixels,
    fit_plane,
    organized_cloud,
    project,
    rays,
    voxel_cloud,
    voxel_filter,
)

# an off-centre principal point and unequal focal lengths, so that x / y and u / v mix-ups show
K = np.array([[386.0, 0.0, 318.3], [0.0, 391.0, 181.7], [0.0, 0.0, 1.0]])
needs_numba = pytest.mark.skipif(importlib.util.find_spec("numba") is None, reason="numba not installed (`speed`)")


@pytest.fixture
def paths(monkeypatch):
    """Run a function with the compiled paths on (when Numba is installed) and with the NumPy references."""

    def run(fn, *args, fast: bool, **kw):
        monkeypatch.setattr(kernels, "ENABLED", fast)
        try:
            return fn(*args, **kw)
        finally:
            monkeypatch.undo()

    return run


def _depth(rng: np.random.Generator, shape=(360, 640)) -> np.ndarray:
    """A noisy table at 0.7 m with two boxes, 5 % of the pixels without depth, one NaN and one inf."""
    d = np.full(shape, 0.7, np.float32)
    d[160:184, 268:292] = 0.64
    d[230:249, 420:452] = 0.61
    d += rng.normal(0, 0.002, d.shape).astype(np.float32)
    d[rng.random(d.shape) < 0.05] = 0
    d[5, 7], d[9, 11] = np.nan, np.inf
    return d


# ---------------------------------------------------------------------------------------------- convention
def test_a_pixel_is_the_point_on_the_ray_through_its_centre():
    depth = np.zeros((4, 6), np.float32)
    depth[2, 3] = 0.5  # pixel (u, v) = (3, 2)
    p = deproject(depth, K)
    np.testing.assert_array_equal(p, [[(3 + 0.5 - K[0, 2]) * 0.5 / K[0, 0], (2 + 0.5 - K[1, 2]) * 0.5 / K[1, 1], 0.5]])
    np.testing.assert_allclose(project(p, K), [[3.5, 2.5]], atol=1e-9)  # the centre of the pixel
    # pixel (u, v) covers [u, u + 1) x [v, v + 1): points anywhere inside it project into it
    corners = deproject_pixels(np.array([3.0 - 0.5 + 0.001, 3.0 + 0.5 - 0.001]), np.array([2.0, 2.0]), [0.5, 0.9], K)
    assert (np.floor(project(corners, K)) == [[3, 2], [3, 2]]).all()
    r = rays(K, (4, 6))
    assert r.shape == (4, 6, 3) and (r[..., 2] == 1).all()
    np.testing.assert_array_equal(r[2, 3] * 0.5, p[0])


def test_round_trip_and_one_arithmetic_for_every_lift():
    rng = np.random.default_rng(0)
    d = _depth(rng)
    mask = rng.random(d.shape) < 0.7
    for m in (None, mask):
        pts = deproject(d, K, m)
        v, u = np.nonzero(np.isfinite(d) & (d > 0) & (True if m is None else m))
        assert len(pts) == len(u) and (pts[:, 2] > 0).all()
        uv = project(pts, K)
        np.testing.assert_allclose(uv, np.stack([u + 0.5, v + 0.5], 1), atol=1e-9)
        assert (np.floor(uv) == np.stack([u, v], 1)).all()
        # the same bits from every way of lifting a pixel
        np.testing.assert_array_equal(deproject_pixels(u, v, d[v, u], K), pts)
        np.testing.assert_array_equal(organized_cloud(d, K)[v, u], pts)
    cloud = organized_cloud(d, K)
    bad = ~(np.isfinite(d) & (d > 0))
    assert bad.sum() > 100 and (cloud[bad] == 0).all()
    assert deproject(np.zeros((3, 4)), K).shape == (0, 3) and project(np.zeros((0, 3)), K).shape == (0, 2)


# ---------------------------------------------------------------------------------------------- voxel filter
def _brute_voxels(points: np.ndarray, voxel: float, origin: np.ndarray) -> np.ndarray:
    """An independent reference: a dict of cells, each point added in input order, cells in sorted key order."""
    cells: dict[tuple, list] = {}
    for p in points:
        k = tuple(np.floor((p - origin) / voxel).astype(int))
        s = cells.setdefault(k, [0.0, 0.0, 0.0, 0])
        s[0] += p[0]
        s[1] += p[1]
        s[2] += p[2]
        s[3] += 1
    return np.array([[s[0] / s[3], s[1] / s[3], s[2] / s[3]] for _, s in sorted(cells.items())]).reshape(-1, 3)


@pytest.mark.parametrize("fast", [pytest.param(True, marks=needs_numba), False])
def test_voxel_filter_matches_a_brute_force_reference(paths, fast):
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.05, 0.05, (3000, 3))
    np.testing.assert_array_equal(paths(voxel_filter, pts, 0.01, fast=fast), _brute_voxels(pts, 0.01, np.zeros(3)))
    o = pts.min(axis=0) - 0.004
    np.testing.assert_array_equal(paths(voxel_filter, pts, 0.008, "open3d", fast=fast), _brute_voxels(pts, 0.008, o))
    two = np.array([[0.001, 0.002, 0.003], [0.004, 0.001, 0.002], [0.011, 0.0, 0.0]])
    np.testing.assert_allclose(paths(voxel_filter, two, 0.01, fast=fast), [[0.0025, 0.0015, 0.0025], [0.011, 0, 0]])
    assert paths(voxel_filter, np.zeros((0, 3)), 0.01, fast=fast).shape == (0, 3)
    with pytest.raises(ValueError, match="origin"):
        voxel_filter(pts, 0.01, "centre")


@needs_numba
def test_voxel_filter_fast_equals_reference(paths):
    rng = np.random.default_rng(2)
    d = _depth(rng)
    mask = rng.random(d.shape) < 0.8
    image_order = deproject(d, K)
    for pts in (image_order, rng.uniform(-0.1, 0.1, (5000, 3)), image_order[::-1]):
        for voxel in (0.005, 0.002):
            for origin in ("grid", "open3d"):
                a = paths(voxel_filter, pts, voxel, origin, fast=True)
                b = paths(voxel_filter, pts, voxel, origin, fast=False)
                assert len(a) > 10
                np.testing.assert_array_equal(a, b)  # the same cells, order and bits
    for m in (None, mask):
        for voxel in (0.005, 0.002):
            a = paths(voxel_cloud, d, K, voxel, m, fast=True)
            b = paths(voxel_cloud, d, K, voxel, m, fast=False)
            np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(a, paths(voxel_filter, deproject(d, K, m), voxel, fast=False))
    half = np.nan_to_num(d, posinf=0.0).astype(np.float16)  # the training shards store depth as float16
    np.testing.assert_array_equal(paths(voxel_cloud, half, K, 0.005, fast=True),
                                  paths(voxel_cloud, half, K, 0.005, fast=False))
    small = d[:100, :200].astype(np.float64)  # another size and dtype get their own buffers
    np.testing.assert_array_equal(paths(voxel_cloud, small, K, 0.005, fast=True),
                                  paths(voxel_cloud, small, K, 0.005, fast=False))
    assert paths(voxel_cloud, np.zeros((4, 5), np.float32), K, 0.005, fast=True).shape == (0, 3)


@needs_numba
def test_voxel_cloud_grows_its_table_and_takes_far_readings(paths):
    """More cells than the compiled path's first hash table holds (it grows and starts again), and a reading
    beyond the range of its cell keys (it hands the frame to the NumPy path): the same cells as the reference."""
    rng = np.random.default_rng(5)
    d = rng.uniform(0.3, 3.0, (360, 640)).astype(np.float32)  # about 200 000 cells at 2 mm
    for voxel in (0.002, 0.005):
        a = paths(voxel_cloud, d, K, voxel, fast=True)
        np.testing.assert_array_equal(a, paths(voxel_cloud, d, K, voxel, fast=False))
        if voxel == 0.002:
            assert len(a) > 100_000
    far = np.where(np.arange(640) == 7, 6000.0, d).astype(np.float32)  # 6 km: 1.2e6 cells of 5 mm out
    a = paths(voxel_cloud, far, K, 0.005, fast=True)
    np.testing.assert_array_equal(a, paths(voxel_cloud, far, K, 0.005, fast=False))
    assert a[:, 2].max() > 5000.0


def test_rank_is_uniques_inverse():
    rng = np.random.default_rng(3)
    for keys in (rng.integers(0, 50, 1000), rng.integers(0, 1 << 60, 1000), np.array([7])):
        np.testing.assert_array_equal(pointcloud._rank(keys), np.unique(keys, return_inverse=True)[1].reshape(-1))


# ---------------------------------------------------------------------------------------------- plane fit
@pytest.mark.parametrize("fast", [pytest.param(True, marks=needs_numba), False])
def test_fit_plane_finds_the_table(paths, fast):
    rng = np.random.default_rng(4)
    cloud = paths(voxel_cloud, _depth(rng), K, 0.005, fast=fast)
    plane = paths(fit_plane, cloud, np.random.default_rng(0), 0.005, fast=fast)
    assert plane is not None
    n, c = plane
    # the camera looks straight at the table 0.7 m away: n toward the camera (-z), 0.7 m from it
    assert n[2] < -0.999 and abs(c - 0.7) < 0.002
    flipped = paths(fit_plane, cloud, np.random.default_rng(0), 0.005, viewpoint=[0.0, 0.0, 2.0], fast=fast)
    np.testing.assert_array_equal(flipped[0], -n)
    assert paths(fit_plane, cloud[:49], np.random.default_rng(0), fast=fast) is None
    assert paths(fit_plane, rng.uniform(-1, 1, (500, 3)), np.random.default_rng(0), 1e-4, fast=fast) is None


@needs_numba
def test_fit_plane_fast_equals_reference(paths):
    rng = np.random.default_rng(5)
    cloud = voxel_cloud(_depth(rng), K, 0.005)
    sub = cloud[rng.choice(len(cloud), 3000, replace=False)]
    for pts in (sub, cloud):
        for thr, iters in ((0.005, 80), (1e-3, 100), (1e-4, 80)):
            r1, r2 = np.random.default_rng(6), np.random.default_rng(6)
            a = paths(fit_plane, pts, r1, thr, iters, fast=True)
            b = paths(fit_plane, pts, r2, thr, iters, fast=False)
            assert (a is None) == (b is None)
            if a is not None:
                np.testing.assert_array_equal(a[0], b[0])
                assert a[1] == b[1]
            assert r1.integers(1 << 30) == r2.integers(1 << 30)  # the same draws
    normals = rng.normal(size=(50, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    normals[0] = [0.0, 0.0, 1.0]
    offsets = rng.uniform(0.5, 0.8, 50)
    offsets[0] = 0.7
    counts = paths(pointcloud._inlier_counts, sub, normals, offsets, 0.005, fast=True)
    np.testing.assert_array_equal(counts, paths(pointcloud._inlier_counts, sub, normals, offsets, 0.005, fast=False))
    assert counts[0] > 1000


# ---------------------------------------------------------------------------------------------- compiled loops
@needs_numba
def test_compiled_loops_accept_only_their_signatures():
    """After the first use nothing compiles outside the cache lock: other argument types are refused."""
    voxel_cloud(np.full((4, 5), 0.5, np.float32), K, 0.01)
    a = np.zeros(3, np.float32)
    with pytest.raises(TypeError):
        pointcloud._plane_counts(a, a, a, np.zeros((1, 3)), np.zeros(1), 0.01)


@needs_numba
def test_first_use_in_two_processes_at_once(tmp_path):
    """Two workers start together on an empty Numba cache: one compiles under the file lock, the other waits and
    loads its files; both give the same cloud."""
    code = ("import numpy as np, sys; from dyngrasp import pointcloud as pc; "
            "d = np.full((60, 80), 0.7, np.float32); d[20:30, 30:50] = 0.6; "
            "K = np.array([[80.0, 0, 40], [0, 80.0, 30], [0, 0, 1]]); "
            "c = pc.voxel_cloud(d, K, 0.004); p = pc.fit_plane(c, np.random.default_rng(0)); "
            "np.save(sys.argv[1], np.concatenate([c.ravel(), p[0], [p[1]]]))")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), DYNGRASP_KERNELS="1")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path / f"{i}.npy")], env=env,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-3000:]
    np.testing.assert_array_equal(np.load(tmp_path / "0.npy"), np.load(tmp_path / "1.npy"))
    assert (tmp_path / "cache" / kernels.LOCK_NAME).exists()
    assert any(Path(tmp_path / "cache").rglob("*.nbi"))  # the index files Numba wrote under the lock


def test_kernels_off_never_import_numba():
    code = ("import sys, numpy as np; from dyngrasp import pointcloud as pc; "
            "d = np.full((40, 50), 0.7, np.float32); K = np.array([[50.0, 0, 25], [0, 50.0, 20], [0, 0, 1]]); "
            "c = pc.voxel_cloud(d, K, 0.01); pc.fit_plane(c, np.random.default_rng(0)); "
            "assert 'numba' not in sys.modules; print(len(c))")
    env = dict(os.environ, DYNGRASP_KERNELS="0")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, env=env)
    assert int(out.stdout) > 0


# ---------------------------------------------------------------------------------------------- renderer
def test_the_renderer_casts_through_the_pixel_centres():
    """A box on a table rendered by envs.render's ray caster and deprojected by pointcloud lies on the true
    surfaces to well under 0.1 mm (a half-pixel mismatch puts it ~1 mm off the tilted table)."""
    pytest.importorskip("embreex")
    from scipy.spatial.transform import Rotation

    from dyngrasp.geometry import intrinsics_from_fov, look_at, transform_points
    from envs.render import RaycastRenderer
    from envs.sim import Sim

    sim = Sim()
    try:
        half = np.array([0.03, 0.02, 0.025])
        q = Rotation.from_euler("z", 30, degrees=True).as_quat()
        centre = np.array([0.05, 0.02, 0.025])
        sim.create_box("table", [0.5, 0.5, 0.01], [0.0, 0.0, -0.01])
        sim.create_box("block", half, centre, q)
        r = RaycastRenderer(sim)
        r.add_body("table", static=True)
        r.add_body("block")
        K_ = intrinsics_from_fov(160, 120, 50.0)
        K_[0, 2], K_[1, 2] = 81.3, 58.6  # off-centre, non-integer
        T = look_at([0.25, -0.3, 0.45], [0.05, 0.02, 0.0])
        res = r.render(K_, T, 160, 120)
    finally:
        sim.close()
    labels = res.labels
    for name, check in (("table", lambda p: np.abs(p[:, 2])),
                        ("block", lambda p: np.abs(np.max(np.abs(
                            (p - centre) @ Rotation.from_quat(q).as_matrix()) - half, axis=1)))):
        ids = [i for i, lab in enumerate(labels) if lab.startswith(name + ":")]
        sel = np.isin(res.seg, ids) & (res.depth > 0)
        assert sel.sum() > 150, name
        world = transform_points(T, deproject(res.depth, K_, sel))
        err = check(world)
        assert err.max() < 1e-4, (name, float(err.max()))
    # with the pixel corners instead of the centres the same depth misses the table by about a millimetre
    v, u = np.nonzero((res.depth > 0) & np.isin(res.seg, [i for i, lab in enumerate(labels) if "table" in lab]))
    off = transform_points(T, deproject_pixels(u - 0.5, v - 0.5, res.depth[v, u], K_))
    assert np.median(np.abs(off[:, 2])) > 5e-4
