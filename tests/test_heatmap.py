"""The grasp-heatmap network and heatmap-guided patch centres (center_mode="heatmap")."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dyngrasp.geometry import RGBDFrame, intrinsics_from_fov
from dyngrasp.pointcloud import deproject_pixels
from dyngrasp.rngnet.heatmap import (
    HeatmapConfig,
    HeatmapError,
    HeatmapNet,
    focal_loss,
    heatmap_input,
    heatmap_targets,
    load_heatmap,
    peak_centres,
    peak_pixels,
    save_heatmap,
)
from dyngrasp.rngnet.heatmap_train import HeatmapTrainConfig, centre_recall, train_heatmap

H, W = 72, 128
K = intrinsics_from_fov(W, H, 50.0)


def _image(rng: np.random.Generator, n_boxes: int = 2):
    """A table at 0.6 m with raised square blocks (5 cm nearer, red); labels at the block centres (camera frame)."""
    depth = np.full((H, W), 0.6, np.float32)
    rgb = np.full((H, W, 3), 90, np.uint8)
    t = []
    for _ in range(n_boxes):
        u, v = int(rng.integers(12, W - 12)), int(rng.integers(12, H - 12))
        depth[v - 6:v + 6, u - 6:u + 6] = 0.55
        rgb[v - 6:v + 6, u - 6:u + 6] = (200, 40, 40)
        t.append(deproject_pixels(np.array([u]), np.array([v]), np.array([0.55]), K)[0])
    return rgb, depth, np.asarray(t)


def _dataset(n: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    imgs = [_image(rng) for _ in range(n)]
    return {"rgb": np.stack([i[0] for i in imgs]), "depth": np.stack([i[1] for i in imgs]).astype(np.float16),
            "K": np.repeat(K[None].astype(np.float32), n, axis=0),
            "grasp_t": np.concatenate([i[2] for i in imgs]).astype(np.float32),
            "grasp_image": np.concatenate([np.full(len(i[2]), k, np.int32) for k, i in enumerate(imgs)])}


def test_input_and_targets():
    rng = np.random.default_rng(0)
    rgb, depth, t = _image(rng, 1)
    x = heatmap_input(rgb, depth, 4)
    assert x.shape == (5, H // 4, W // 4) and x.dtype == np.float32
    assert x[4].all() and np.isclose(x[3].min(), -0.05) and np.isclose(np.median(x[3]), 0.0)
    depth[:8, :8] = 0
    assert not heatmap_input(rgb, depth, 4)[4, :2, :2].any()
    from dyngrasp.pointcloud import project

    uv = project(t, K)
    y = heatmap_targets(uv, (H, W), 4, 1.5)
    v, u = np.unravel_index(np.argmax(y), y.shape)
    assert y.max() == 1.0 and (u, v) == (int(uv[0, 0] // 4), int(uv[0, 1] // 4))
    assert heatmap_targets(np.zeros((0, 2)), (H, W), 4, 1.5).sum() == 0
    assert heatmap_targets(np.array([[-50.0, 10.0]]), (H, W), 4, 1.5).sum() == 0  # outside: no target


def test_focal_loss_prefers_the_right_heat():
    y = torch.zeros(1, 1, 8, 8)
    y[0, 0, 3, 3] = 1.0
    good, bad = torch.full_like(y, -6.0), torch.full_like(y, -6.0)
    good[0, 0, 3, 3] = 6.0
    bad[0, 0, 5, 5] = 6.0
    assert focal_loss(good, y) < 0.01 < focal_loss(bad, y)


def test_peaks_are_local_maxima_best_first_and_centres_keep_apart():
    heat = np.zeros((10, 10), np.float32)
    heat[2, 2], heat[2, 3], heat[7, 7], heat[5, 1] = 0.9, 0.8, 0.7, 0.02
    uv, h = peak_pixels(heat, 4, 10, 0.05)
    assert h.tolist() == pytest.approx([0.9, 0.7]) and uv[0].tolist() == [10.0, 10.0]  # (2 + 0.5) * 4
    depth = np.full((40, 40), 0.5, np.float32)
    Kc = intrinsics_from_fov(40, 40, 50.0)
    c = peak_centres(heat, depth, Kc, 5, 4, 0.0)
    assert len(c) == 2 and np.allclose(c[:, 2], 0.5)
    assert len(peak_centres(heat, depth, Kc, 5, 4, 10.0)) == 1  # the second lies within min_sep
    assert len(peak_centres(heat, depth, Kc, 1, 4, 0.0)) == 1
    mask = np.zeros((40, 40), bool)
    mask[25:, 25:] = True
    c = peak_centres(heat, depth, Kc, 5, 4, 0.0, mask)
    assert len(c) == 1 and c[0, 0] > 0  # only the peak inside the mask
    depth[:20, :20] = 0
    assert len(peak_centres(heat, depth, Kc, 5, 4, 0.0)) == 1  # no depth under the first peak


def test_checkpoint_round_trip_and_errors(tmp_path):
    net = HeatmapNet(HeatmapConfig(width=8))
    p = tmp_path / "h.pt"
    save_heatmap(p, net, {"step": 3})
    net2, ck = load_heatmap(p)
    assert ck["step"] == 3 and net2.cfg == net.cfg
    x = torch.rand(1, 5, 18, 32)
    net.eval()
    assert torch.equal(net(x), net2(x)) and net(x).shape == (1, 1, 18, 32)
    with pytest.raises(HeatmapError, match="not found"):
        load_heatmap(tmp_path / "missing.pt")
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(HeatmapError, match="not a readable"):
        load_heatmap(tmp_path / "bad.pt")
    torch.save({"model": {}}, tmp_path / "other.pt")
    with pytest.raises(HeatmapError, match="not a heatmap checkpoint"):
        load_heatmap(tmp_path / "other.pt")


def test_training_learns_the_blocks_and_resumes(tmp_path):
    """A short run on synthetic blocks: the held-out recall rises far above an untrained net's, and --resume goes
    on from the checkpoint."""
    torch.manual_seed(0)
    data = _dataset(24)
    untrained = centre_recall(HeatmapNet(HeatmapConfig(width=8, stride=4)), data, np.arange(20, 24), n=2)
    cfg = HeatmapTrainConfig("unused", str(tmp_path / "run"), steps=120, batch=4, lr=3e-3, val_images=4,
                             val_every=60, ckpt_every=60, log_every=20, threads=1, noise_max=0.002, warmup=10,
                             model=HeatmapConfig(width=8, stride=4))
    res = train_heatmap(cfg, progress=False, data=data)
    assert res["steps"] == 120 and (tmp_path / "run" / "loss.png").exists()
    net, ck = load_heatmap(tmp_path / "run" / "heatmap.pt")
    trained = centre_recall(net, data, np.arange(20, 24), n=2)
    assert trained >= 0.75 and trained > untrained
    cfg.steps = 140
    res2 = train_heatmap(cfg, resume=True, progress=False, data=data)
    assert res2["steps"] == 140
    rows = (tmp_path / "run" / "log.csv").read_text().strip().splitlines()
    assert int(rows[-1].split(",")[0]) == 140 and int(rows[1].split(",")[0]) == 20


def test_rngnet_heatmap_mode(tmp_path):
    """center_mode=heatmap: the centres come from the heat (inside the mask), topped up with foreground samples;
    a missing heatmap checkpoint is a clear error."""
    from dyngrasp.detection.registry import make_detector
    from dyngrasp.registry import OptionError

    torch.manual_seed(0)
    p = tmp_path / "h.pt"
    save_heatmap(p, HeatmapNet(HeatmapConfig(width=8)))
    rgb, depth, t = _image(np.random.default_rng(1))
    frame = RGBDFrame(rgb, depth, K, np.eye(4))
    det = make_detector("rngnet", {"center_mode": "heatmap", "heatmap": str(p), "num_centers": 8,
                                   "checkpoint": "panda-kd"})
    c = det.centres(frame)
    assert det.last_heat is not None and det.last_heat.shape == (H // 8, W // 8)
    assert 1 <= len(c) <= 8
    g = det.detect(frame)
    assert g.frame == "camera"
    assert det.resolved()["heatmap"] == str(p)
    with pytest.raises((OptionError, HeatmapError)):
        make_detector("rngnet", {"center_mode": "heatmap", "heatmap": str(tmp_path / "nope.pt")})


def test_the_shipped_heatmap_loads_and_guides_the_detector():
    from dyngrasp.rngnet.detector import RNGNetDetector

    net, ck = load_heatmap()  # "panda", shipped
    assert ck["config"]["stride"] == 8 and "optimizer" not in ck
    rgb, depth, _ = _image(np.random.default_rng(2))
    det = RNGNetDetector("panda-kd", center_mode="heatmap", num_centers=8)
    assert 1 <= len(det.centres(RGBDFrame(rgb, depth, K, np.eye(4)))) <= 8
    assert det.resolved()["heatmap"].endswith("heatmap_panda.pt")
