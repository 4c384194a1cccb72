"""The active-stereo camera model: where it removes depth, how noisy it is, and its errors."""

from __future__ import annotations

import numpy as np
import pytest

from dyngrasp.geometry import RGBDFrame
from dyngrasp.sensor_model import StereoModel, edge_band, occlusion_shadow, stereo_depth

K = np.array([[400.0, 0.0, 160.0], [0.0, 400.0, 120.0], [0.0, 0.0, 1.0]])


def _box_on_table() -> np.ndarray:
    """A table at 0.8 m with a box top at 0.6 m over columns 140-179."""
    d = np.full((240, 320), 0.8, np.float32)
    d[100:140, 140:180] = 0.6
    return d


def test_shadow_falls_left_of_the_nearer_surface_and_is_as_wide_as_the_disparity_step():
    d = _box_on_table()
    s = occlusion_shadow(d, K[0, 0], 0.05)
    step = K[0, 0] * 0.05 * (1 / 0.6 - 1 / 0.8)  # 8.3 px
    rows = s[100:140]
    assert not s[:100].any() and not s[140:].any()  # rows without the box: nothing hidden
    assert not rows[:, 140:].any()  # the box and the table on its right are seen by both imagers
    width = rows[:, :140].sum(axis=1)
    assert np.all(np.abs(width - step) <= 1.5)  # 7 px: the half-pixel tolerance
    assert rows[:, 140 - int(step) + 1:140].all()  # right against the box's left edge
    tilted = np.tile(np.linspace(0.5, 1.0, 320, dtype=np.float32), (240, 1))  # a slanted plane hides nothing
    assert not occlusion_shadow(tilted, K[0, 0], 0.05).any()


def test_edge_band_marks_both_sides_of_a_step_only():
    d = _box_on_table()
    e = edge_band(d, 0.01, 2)
    assert e[120, 137:143].all() and e[120, 177:183].all()
    assert not e[120, 150:170].any() and not e[120, :130].any() and not e[50].any()
    assert edge_band(d, 0.01, 0)[120].sum() == 4  # the two pixels each side of the two steps


def test_stereo_depth_drops_shadows_and_edges_and_adds_range_noise():
    d = _box_on_table()
    m = StereoModel(edge_drop=0.5, subpixel=0.1)
    out = stereo_depth(d, K, np.random.default_rng(0), m)
    assert out.dtype == np.float32 and out.shape == d.shape
    shadow = occlusion_shadow(d, K[0, 0], m.baseline)
    assert (out[shadow] == 0).all()
    band = edge_band(d, m.edge_jump, m.edge_px) & ~shadow
    assert 0.35 < (out[band] == 0).mean() < 0.65
    flat = out[10:90, 10:310]
    sigma = m.subpixel * 0.8 ** 2 / (K[0, 0] * m.baseline)  # 3.2 mm at 0.8 m
    assert abs(flat.std() - sigma) < 0.1 * sigma and abs(flat.mean() - 0.8) < 1e-3
    np.testing.assert_array_equal(out, stereo_depth(d, K, np.random.default_rng(0), m))  # seeded
    clean = stereo_depth(d, K, np.random.default_rng(0), StereoModel(edge_drop=0.0, subpixel=0.0))
    np.testing.assert_array_equal(clean[~shadow], d[~shadow])
    holes = d.copy()
    holes[:5] = 0
    assert (stereo_depth(holes, K, np.random.default_rng(1))[:5] == 0).all()


def test_bad_input_is_refused():
    d = _box_on_table()
    bad = d.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        stereo_depth(bad, K, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        stereo_depth(d[None], K, np.random.default_rng(0))
    with pytest.raises(ValueError, match="StereoModel"):
        StereoModel(baseline=0.0)
    from dyngrasp.evaluation.runner import sensor_frame
    from dyngrasp.rngnet.sampler import SamplerConfig

    f = RGBDFrame(np.zeros((240, 320, 3), np.uint8), d, K, np.eye(4))
    assert sensor_frame(f, "ideal", 0) is f
    assert (sensor_frame(f, "stereo", 3).depth == sensor_frame(f, "stereo", 3).depth).all()
    with pytest.raises(ValueError, match="sensor"):
        sensor_frame(f, "kinect", 0)
    with pytest.raises(ValueError, match="stereo"):
        SamplerConfig(stereo=1.5)
