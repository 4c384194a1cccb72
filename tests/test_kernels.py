"""The compiled loops of dyngrasp.kernels against the NumPy references they replace."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from dyngrasp import kernels
from dyngrasp.geometry import RGBDFrame
from dyngrasp.grasps import GraspSet, grasp_nms, rngnet_rotation
from dyngrasp.grippers import PANDA
from dyngrasp.pointcloud import voxel_cloud

pytestmark = pytest.mark.skipif(not kernels.ENABLED, reason="numba not installed (the `speed` extra)")

K = np.array([[386.0, 0.0, 320.0], [0.0, 386.0, 180.0], [0.0, 0.0, 1.0]])


@pytest.fixture
def reference(monkeypatch):
    """Run the body with the NumPy reference paths (kernels off)."""

    def run(fn, *args, **kw):
        on = kernels.ENABLED
        monkeypatch.setattr(kernels, "ENABLED", False)
        try:
            return fn(*args, **kw)
        finally:
            monkeypatch.setattr(kernels, "ENABLED", on)

    return run


def _depth(rng: np.random.Generator) -> np.ndarray:
    """A noisy table at 0.7 m with two boxes (tops 4 x 4 cm at 0.64 m and 3 x 5 cm at 0.61 m), 5 % of the pixels
    without depth."""
    d = np.full((360, 640), 0.7, np.float32)
    d[160:184, 268:292] = 0.64
    d[230:249, 420:452] = 0.61
    d += rng.normal(0, 0.002, d.shape).astype(np.float32)
    d[rng.random(d.shape) < 0.05] = 0
    return d


def test_fps_matches_the_reference(reference):
    """(The voxel cloud and the plane fit moved to dyngrasp.pointcloud: tests/test_pointcloud.py.)"""
    from dyngrasp.rngnet.patches import fps

    rng = np.random.default_rng(1)
    cloud = voxel_cloud(_depth(rng), K, 0.005)
    for n in (1, 30, len(cloud) + 5):
        np.testing.assert_array_equal(fps(cloud, n, np.random.default_rng(4)),
                                      reference(fps, cloud, n, np.random.default_rng(4)))


def _grasps(rng: np.random.Generator, cloud: np.ndarray, n: int) -> tuple[np.ndarray, ...]:
    """n grasps near the cloud, half of them top-down over the first box (many of those are free)."""
    t = cloud[rng.integers(len(cloud), size=n)] + rng.normal(0, 0.02, (n, 3))
    t[::2] = [-40 / 386 * 0.64, -8 / 386 * 0.64, 0.645] + rng.normal(0, [0.004, 0.004, 0.005], (len(t[::2]), 3))
    R = rngnet_rotation(rng.uniform(-1.5, 1.5, n), rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n))
    return t, R, rng.uniform(0.05, 0.08, n)


def test_box_free_kernel_gives_the_reference_answer(reference):
    from dyngrasp.rngnet.decode import box_free

    rng = np.random.default_rng(2)
    cloud = voxel_cloud(_depth(rng), K, 0.004)
    t, R, w = _grasps(rng, cloud, 500)
    for margin, k in ((0.0, 2), (0.002, 0), (0.0, 20), (-0.001, 2)):
        a = kernels.box_free_kernel(cloud, t, R, w, 0.02, PANDA, margin, k)
        b = reference(box_free, cloud, t, R, w, 0.02, PANDA, margin, k)
        np.testing.assert_array_equal(a, b)
        assert 0 < a.sum() < len(t) or k == 20
    # grasps spread far apart (the grid coarsens) and far-away points (outside every grasp's reach)
    far = np.concatenate([cloud, cloud[:50] + [5.0, 0.0, 3.0], [[100.0, 100.0, 100.0]]])
    t2 = np.concatenate([t[:50], t[:50] + [5.0, 0.0, 3.0]])
    R2, w2 = np.concatenate([R[:50], R[:50]]), np.concatenate([w[:50], w[:50]])
    np.testing.assert_array_equal(kernels.box_free_kernel(far, t2, R2, w2, 0.01, PANDA),
                                  reference(box_free, far, t2, R2, w2, 0.01, PANDA))
    assert kernels.box_free_kernel(np.zeros((0, 3)), t, R, w, 0.02, PANDA).shape == (500,)
    assert kernels.box_free_kernel(cloud, t[:0], R[:0], w[:0], 0.02, PANDA).shape == (0,)


def test_nms_kernel_matches_grasp_nms(reference):
    rng = np.random.default_rng(3)
    n = 600
    t = rng.uniform(-0.04, 0.04, (n, 3))
    R = rngnet_rotation(rng.uniform(-np.pi, np.pi, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, n))
    scores = rng.random(n)
    scores[:20] = 0.5  # ties keep the stable order
    for sym in (False, True):
        for tt, rt in ((0.03, np.deg2rad(30.0)), (0.01, np.deg2rad(15.0))):
            a = grasp_nms(t, R, scores, tt, rt, sym)
            b = reference(grasp_nms, t, R, scores, tt, rt, sym)
            np.testing.assert_array_equal(a, b)
            assert 0 < len(a) < n


def test_detector_gives_the_same_grasps_with_and_without_kernels(reference):
    from dyngrasp.rngnet import RNGNetDetector

    rng = np.random.default_rng(4)
    d = _depth(rng)
    rgb = np.zeros((360, 640, 3), np.uint8)
    rgb[d < 0.67] = (200, 40, 40)
    frame = RGBDFrame(rgb, d, K, np.eye(4))
    det = RNGNetDetector("panda-kd", backend="eager")
    a = det.detect(frame)
    b = reference(det.detect, frame)
    assert len(a) == len(b) > 0
    np.testing.assert_allclose(a.translations, b.translations, atol=1e-9)
    np.testing.assert_allclose(a.scores, b.scores, atol=1e-6)


def test_kernels_can_be_switched_off_and_are_imported_lazily():
    code = ("import sys, dyngrasp.kernels as k, dyngrasp.pointcloud, dyngrasp.rngnet.patches; "
            "assert 'numba' not in sys.modules; print(k.ENABLED)")
    env = dict(os.environ, DYNGRASP_KERNELS="0")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, env=env)
    assert out.stdout.strip() == "False"


def test_grasp_subsets_skip_no_field():
    rng = np.random.default_rng(5)
    n = 6
    g = GraspSet(rng.normal(size=(n, 3)), rngnet_rotation(rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)),
                 rng.uniform(0, 0.08, n), 0.02, rng.random(n), np.arange(n), "world", rng.uniform(0.01, 0.02, n))
    for idx in (2, np.int64(3), np.array(4), slice(1, 4), np.array([5, 0]), g.scores > 0.5, [1, 1]):
        sub = g[idx]
        ref = np.atleast_1d(np.arange(n)[idx])
        assert len(sub) == len(ref) and sub.frame == "world"
        for name in ("translations", "rotations", "widths", "depths", "scores", "object_ids", "heights"):
            np.testing.assert_array_equal(getattr(sub, name), getattr(g, name)[ref])
    assert g[3].translations.shape == (1, 3) and g[np.array(4)].rotations.shape == (1, 3, 3)


def test_cache_lock_excludes_other_processes(tmp_path, monkeypatch):
    """While one process holds the compile lock of a cache folder, another waits for it (so it never loads a cache
    file that is still being written)."""
    import time

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    marker = tmp_path / "held"
    code = ("import sys, time, pathlib; from dyngrasp import kernels; "
            "cm = kernels.cache_lock(kernels.__file__); cm.__enter__(); pathlib.Path(sys.argv[1]).touch(); "
            "time.sleep(1.5); cm.__exit__(None, None, None)")
    holder = subprocess.Popen([sys.executable, "-c", code, str(marker)])
    try:
        t0 = time.monotonic()
        while not marker.exists():
            assert time.monotonic() - t0 < 60 and holder.poll() is None
            time.sleep(0.01)
        t1 = time.monotonic()
        with kernels.cache_lock(kernels.__file__):
            waited = time.monotonic() - t1
    finally:
        holder.wait(timeout=60)
    assert waited > 1.0 and (tmp_path / kernels.LOCK_NAME).exists()


def test_gather_kernel_gives_the_reference_patches(reference):
    """Patches inside and across the image border, NGS and raw XYZ, two sizes: the same bits."""
    from dyngrasp.rngnet.patches import gather_patches, lift_pixels

    rng = np.random.default_rng(6)
    d = _depth(rng)
    rgb = rng.integers(0, 256, (*d.shape, 3), dtype=np.uint8)
    uv = np.stack([rng.integers(0, 640, 40), rng.integers(0, 360, 40)], axis=1).astype(float)
    uv[:4] = [[0, 0], [639, 359], [3, 200], [600, 5]]  # patches that leave the image
    c = lift_pixels(d, K, uv)
    c = c[c[:, 2] > 0]
    for size in (16, 33):
        for centred in (True, False):
            a = gather_patches(rgb, d, K, c, 0.06, size, centred=centred)
            b = reference(gather_patches, rgb, d, K, c, 0.06, size, centred=centred)
            assert a.dtype == np.float32 and a.tobytes() == b.tobytes()


def test_second_differences_give_the_reference_noise(reference):
    from dyngrasp.depth_filter import estimate_depth_noise

    rng = np.random.default_rng(7)
    for d in (_depth(rng), _depth(rng).astype(np.float64), np.zeros((6, 9), np.float32)):
        for stride in (1, 2, 3):
            assert estimate_depth_noise(d, stride) == reference(estimate_depth_noise, d, stride)
    assert 0.0015 < estimate_depth_noise(_depth(rng)) < 0.0025  # the 2 mm of noise _depth adds
