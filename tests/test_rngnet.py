"""RNGNet: anchors, NGS patch properties, targets, detector errors, scale equivariance, training smoke run."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dyngrasp.geometry import RGBDFrame
from dyngrasp.grasps import GraspSet, rngnet_angles, rngnet_rotation
from dyngrasp.grippers import PANDA
from dyngrasp.pointcloud import deproject, project, rays, voxel_filter
from dyngrasp.rngnet.anchors import (
    anchor_grid,
    decode_theta,
    encode_theta,
    initial_anchors,
    rotation_matrices,
    shift_anchors,
)
from dyngrasp.rngnet.detector import (
    RETIRED_CHECKPOINTS,
    SHIPPED_CHECKPOINTS,
    CheckpointError,
    RNGNetDetector,
    default_checkpoint,
    load_checkpoint,
)
from dyngrasp.rngnet.model import ModelConfig, RNGNet
from dyngrasp.rngnet.patches import extract_patches, lift_pixels, source_map
from dyngrasp.rngnet.sampler import pad_labels
from dyngrasp.rngnet.targets import (
    anchor_labels,
    focal_loss,
    label_quality,
    quality_focal_loss,
    rngnet_loss,
    theta_targets,
)
from dyngrasp.rngnet.train import TrainConfig, save_checkpoint, train

K = np.array([[386.0, 0.0, 320.0], [0.0, 386.0, 180.0], [0.0, 0.0, 1.0]])


def _scene(shift_px: int = 0, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A table plane at 0.7 m with a 6 x 6 cm box top 5 cm above it (depth, rgb)."""
    depth = np.full((360, 640), 0.7, np.float32)
    u0, v0 = 300 + shift_px, 170
    half = int(round(0.03 * 386 / 0.65))
    depth[v0 - half:v0 + half, u0 - half:u0 + half] = 0.65
    rgb = np.zeros((360, 640, 3), np.uint8)
    rgb[depth < 0.7] = (200, 40, 40)
    return depth * np.float32(scale), rgb


def _tiny_checkpoint(path, seed: int = 0) -> None:
    torch.manual_seed(seed)
    model = RNGNet(ModelConfig(width=8, embed=32)).eval()
    g = torch.tensor(initial_anchors(), dtype=torch.float32)
    save_checkpoint(path, model, g, g.clone(), TrainConfig("d", "o"), step=0)


def test_theta_bins_round_trip_and_rotation_convention():
    theta = torch.tensor([-1.5, -0.3, 0.0, 0.7, 1.5])
    k, off = encode_theta(theta)
    assert torch.allclose(decode_theta(k, off), theta, atol=1e-6)
    assert k.min() >= 0 and k.max() <= 5
    t, g, b = np.array([0.4, -1.0]), np.array([0.3, -0.2]), np.array([-0.5, 0.6])
    R = rotation_matrices(torch.tensor(t), torch.tensor(g), torch.tensor(b)).numpy()
    np.testing.assert_allclose(R, rngnet_rotation(t, g, b), atol=1e-9)
    tt, gg, bb = rngnet_angles(R)
    np.testing.assert_allclose(np.stack([tt, gg, bb]), np.stack([t, g, b]), atol=1e-6)


def test_anchor_shift_moves_toward_the_labels_and_cell_order():
    a = initial_anchors()
    vals = np.full(500, 0.5)  # every label at +0.5 rad: the anchor bin holding 0.318 moves toward it
    new, err = shift_anchors(vals, a)
    assert err > 0
    j = np.argmin(np.abs(a - 0.5 / (np.pi / 2)))
    assert abs(new[j] - 0.318) < abs(a[j] - 0.318)
    g, b = anchor_grid(torch.tensor(a), torch.tensor(a))
    assert g[1] == pytest.approx(a[1] * np.pi / 2) and b[7] == pytest.approx(a[1] * np.pi / 2)  # k = i_g + 7 i_b


def _box_scene(x0: float, y0: float) -> np.ndarray:
    """Ray-cast depth of an infinite table at z = 0.7 m and a 6 x 6 cm box top at z = 0.65 m centred at (x0, y0)."""
    r = rays(K, (360, 640))
    u, v = r[:, :, 0], r[:, :, 1]
    on_top = (np.abs(u * 0.65 - x0) < 0.03) & (np.abs(v * 0.65 - y0) < 0.03)
    return np.where(on_top, 0.65, 0.7).astype(np.float32)


def test_ngs_patch_is_translation_invariant():
    """Moving the object 5 cm sideways (a 3-D translation, rendered again) leaves its normalised patch unchanged
    up to pixel sampling."""
    rgb = np.zeros((360, 640, 3), np.uint8)
    patches = []
    for x0 in (-0.02, 0.03):
        d = _box_scene(x0, 0.01)
        c = torch.tensor([[x0, 0.01, 0.65]]).float()
        patches.append(extract_patches(source_map(rgb, d, K), K, c, 0.06, 32)[0, 3:])
    diff = (patches[0] - patches[1]).abs()
    top = (patches[0][2].abs() < 1e-6) & (patches[1][2].abs() < 1e-6)  # both on the box top (z rel = 0)
    assert top.sum() > 50
    assert float(diff[:, top].max()) < 0.02  # the object itself: equal up to pixel sampling (1 mm)
    # the table behind it is seen from a slightly different angle: parallax 5 cm x 5 cm / 0.65 m = 3.8 mm
    assert float(diff.max()) < (0.05 * 0.05 / 0.65 + 0.002) / 0.06
    # while the raw camera coordinates of the two patches differ by the 5 cm translation
    assert float((patches[0][0] * 0.06 + -0.02 - (patches[1][0] * 0.06 + 0.03)).abs().median()) > 0.04


def test_ngs_patch_is_scale_invariant_with_w_ref():
    d, rgb = _scene()
    d2, _ = _scene(scale=2.0)
    c = torch.tensor(lift_pixels(d, K, [[300, 170], [200, 100]])).float()
    p = extract_patches(source_map(rgb, d, K), K, c, 0.06, 32)
    p2 = extract_patches(source_map(rgb, d2, K), K, 2 * c, 0.12, 32)
    assert (p - p2).abs().max() < 1e-5
    corner = p[1, 3:, 0, 0]  # centre on the table: the corner lies at the same depth
    assert corner[:2].abs().max() == pytest.approx(0.5 * 10 / 3, abs=0.05)  # patch side = (10/3) w_ref


def test_anchor_label_positive_at_matching_cell_and_theta_targets():
    a = torch.tensor(initial_anchors(), dtype=torch.float32)
    g, b = anchor_grid(a, a)
    cell = 3 + 7 * 2
    theta = torch.tensor([0.2])
    R = rotation_matrices(theta, g[cell:cell + 1], b[cell:cell + 1]).numpy()
    labels = pad_labels([(np.array([[0.1, -0.2, 0.3]]), R, np.array([0.0]))], 8)
    pos, off, qual = anchor_labels(theta, a, a, labels)
    assert pos[0, cell] and pos.sum() == 1
    assert qual[0, cell] == 1.0 and qual.sum() == 1.0  # no qualities given: every label counts as 1
    np.testing.assert_allclose(off[0, cell].numpy(), [0.1, -0.2, 0.3], atol=1e-6)
    tt = theta_targets(labels)
    assert tt["mask"].sum() == 1 and tt["cls"].max() == pytest.approx(2 / (1 + np.exp(-1.0)) - 1)
    # the gripper symmetry: the flipped twin of the label is the same grasp
    twin = R @ np.diag([1.0, -1.0, -1.0])
    labels2 = pad_labels([(np.array([[0.1, -0.2, 0.3]]), twin, np.array([0.0]))], 8)
    assert anchor_labels(theta, a, a, labels2)[0][0, cell]


def test_loss_is_finite_and_backpropagates():
    model = RNGNet(ModelConfig(width=8, embed=32))
    x = torch.randn(4, 6, 16, 16)
    a = torch.tensor(initial_anchors(), dtype=torch.float32)
    labels = pad_labels([(np.zeros((2, 3)), np.tile(np.eye(3), (2, 1, 1)), np.zeros(2))] + [
        (np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0))] * 3, 4)
    loss, logs = rngnet_loss(model(x), labels, a, a)
    assert torch.isfinite(loss)
    loss.backward()
    assert all(np.isfinite(v) for v in logs.values())


def test_checkpoint_errors(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        RNGNetDetector(checkpoint=tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    _tiny_checkpoint(bad)
    ck = torch.load(bad, weights_only=False)
    ck["model"]["stem.0.weight"] = torch.zeros(3, 3, 5, 5)
    torch.save(ck, bad)
    with pytest.raises(CheckpointError, match="shape mismatch: stem.0.weight"):
        load_checkpoint(bad)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot read"):
        load_checkpoint(tmp_path / "junk.pt")
    with pytest.raises(CheckpointError, match="no shipped RNGNet checkpoint named 'pand'"):
        default_checkpoint("pand")


def test_shipped_checkpoints_load_by_name():
    for name in SHIPPED_CHECKPOINTS:
        net, ck = load_checkpoint(name)
        assert ck["format"] and net.cfg.width in (16, 32)
    assert default_checkpoint() == default_checkpoint("panda-kd")  # the default since 2026-12-18
    default, kd = load_checkpoint(None)[1]["model"], load_checkpoint("panda-kd")[1]["model"]
    assert default.keys() == kd.keys() and all(torch.equal(default[k], kd[k]) for k in kd)


def test_detector_bad_input_and_empty_frame(tmp_path):
    path = tmp_path / "m.pt"
    _tiny_checkpoint(path)
    det = RNGNetDetector(checkpoint=path, num_centers=8, patch_size=16)
    d, rgb = _scene()
    holes = d > 0.68
    with pytest.warns(RuntimeWarning, match=f"depth: {int(holes.sum())} NaN/inf pixels of {d.size}"):
        f_nan = RGBDFrame(rgb, np.where(holes, np.nan, d).astype(np.float32), K, np.eye(4))
    g_nan, g_zero = det.detect(f_nan), det.detect(RGBDFrame(rgb, np.where(holes, 0.0, d).astype(np.float32), K,
                                                            np.eye(4)))
    assert len(g_nan) == len(g_zero) and np.array_equal(g_nan.translations, g_zero.translations)
    late = RGBDFrame(rgb, d, K, np.eye(4))
    late.depth = np.where(holes, np.inf, d).astype(np.float32)  # replaced after construction: the same rule
    with pytest.warns(RuntimeWarning, match="NaN/inf pixels"):
        g_late = det.detect(late)
    assert np.array_equal(g_late.scores, g_zero.scores) and np.isinf(late.depth).any()  # the frame is not changed
    empty = det.detect(RGBDFrame(rgb, np.zeros_like(d), K, np.eye(4)))
    assert isinstance(empty, GraspSet) and len(empty) == 0
    with pytest.raises(ValueError, match="center_mode"):
        RNGNetDetector(checkpoint=path, center_mode="saliency")
    g = det.detect(RGBDFrame(rgb, d, K, np.eye(4)))
    assert g.frame == "camera" and np.isfinite(g.scores).all() and (g.widths <= PANDA.max_width + 1e-9).all()


def test_int8_backend_is_built_once_and_tracks_fp32(tmp_path, monkeypatch):
    """onnx-int8: quantized on first use from the shipped calibration frames, cached by the weights, and close
    to the fp32 network on patches of a frame it was not calibrated on."""
    pytest.importorskip("onnxruntime")
    monkeypatch.setenv("DYNGRASP_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "m.pt"
    _tiny_checkpoint(path)
    det = RNGNetDetector(checkpoint=path, num_centers=16, patch_size=16, backend="onnx-int8")
    files = list((tmp_path / "cache" / "rngnet_int8").glob("*.onnx"))
    assert len(files) == 1
    mtime = files[0].stat().st_mtime_ns
    RNGNetDetector(checkpoint=path, num_centers=16, patch_size=16, backend="onnx-int8")
    assert files[0].stat().st_mtime_ns == mtime  # the cached model, not a rebuild
    other = tmp_path / "m2.pt"
    _tiny_checkpoint(other, seed=1)
    RNGNetDetector(checkpoint=other, num_centers=16, patch_size=16, backend="onnx-int8")
    assert len(list((tmp_path / "cache" / "rngnet_int8").glob("*.onnx"))) == 2  # keyed by the weights
    d, rgb = _scene()
    x = det._calibration_patches(RGBDFrame(rgb, d, K, np.eye(4)))
    ref = RNGNetDetector(checkpoint=path, num_centers=16, patch_size=16, backend="onnx")._forward(torch.from_numpy(x))
    q = det._forward(torch.from_numpy(x))
    # a random tiny net: loose, but a wrong scale fails. Its int8 error varies with the weights' seed and with the
    # patches (seeds 0-3: correlations 0.92-0.999, relative errors up to 0.48 for one output)
    for k in ("theta_logits", "log_widths", "anchor_logits"):
        err = float((q[k] - ref[k]).abs().max() / ref[k].abs().max())
        corr = float(np.corrcoef(q[k].numpy().ravel(), ref[k].numpy().ravel())[0, 1])
        assert err < 0.6 and corr > 0.9, (k, err, corr)
    g = det.detect(RGBDFrame(rgb, d, K, np.eye(4)))
    assert g.frame == "camera" and np.isfinite(g.scores).all()


def test_int8_recipe_keeps_the_heads_matrix_products_in_fp32(tmp_path):
    """The detector's recipe quantizes every operator but the Gemm nodes (the heads), whose weights stay float;
    keep_fp32=() quantizes those too; an unknown calibration method is refused."""
    pytest.importorskip("onnxruntime")
    import onnx

    from dyngrasp.rngnet.quantize import INT8_KEEP_FP32, quantize_network

    _tiny_checkpoint(tmp_path / "m.pt")
    net, _ = load_checkpoint(tmp_path / "m.pt")
    patches = [np.random.default_rng(0).normal(size=(8, 6, 16, 16)).astype(np.float32)]

    def int8_gemms(keep: tuple[str, ...]) -> tuple[int, int]:
        g = onnx.load(str(quantize_network(net, 16, patches, tmp_path / f"q{len(keep)}.onnx", keep_fp32=keep))).graph
        made_by = {o: n.op_type for n in g.node for o in n.output}
        gemms = [n for n in g.node if n.op_type == "Gemm"]
        return sum(made_by.get(n.input[1]) == "DequantizeLinear" for n in gemms), len(gemms)

    assert INT8_KEEP_FP32 == ("Gemm",)
    quantized, gemms = int8_gemms(INT8_KEEP_FP32)
    assert gemms > 0 and quantized == 0
    quantized, gemms = int8_gemms(())
    assert quantized == gemms > 0
    with pytest.raises(ValueError, match="calibration"):
        quantize_network(net, 16, patches, tmp_path / "x.onnx", calibration="kl")


def test_auto_backend_is_int8_only_where_it_was_measured_accurate(tmp_path, monkeypatch):
    """backend='auto': int8 ONNX for panda-kd at its trained S (32) and panda-fast-64 at its (64), fp32 ONNX at
    another S and for the half-width checkpoint or a user's."""
    pytest.importorskip("onnxruntime")
    monkeypatch.setenv("DYNGRASP_CACHE", str(tmp_path / "cache"))
    assert RNGNetDetector("panda-kd").backend == "onnx-int8"
    assert RNGNetDetector().backend == "onnx-int8"  # the default checkpoint, unnamed
    assert RNGNetDetector("panda-kd", patch_size=64).backend == "onnx"
    fast64 = RNGNetDetector("panda-fast-64")
    assert fast64.patch_size == 64 and fast64.backend == "onnx-int8"
    assert RNGNetDetector("panda").backend == "onnx"
    path = tmp_path / "m.pt"
    _tiny_checkpoint(path)
    assert RNGNetDetector(path).backend == "onnx"


def test_a_retired_checkpoint_name_says_what_replaced_it():
    assert set(RETIRED_CHECKPOINTS.values()) <= set(SHIPPED_CHECKPOINTS)
    assert not set(RETIRED_CHECKPOINTS) & set(SHIPPED_CHECKPOINTS)
    with pytest.raises(CheckpointError, match="'panda-fast' was retired.*use 'panda-kd'"):
        RNGNetDetector("panda-fast")
    with pytest.raises(CheckpointError, match="no shipped RNGNet checkpoint named 'panda-xl'"):
        default_checkpoint("panda-xl")


def test_width_margin_opens_each_jaw_beyond_the_predicted_width(tmp_path):
    """The opening is the predicted width + 2 x width_margin, clipped to the gripper's; the default margin is
    w_ref / 6 (1 cm for the Panda); a negative margin is refused."""
    path = tmp_path / "m.pt"
    _tiny_checkpoint(path, seed=1)
    d, rgb = _scene()
    kw = dict(checkpoint=path, num_centers=16, patch_size=16, collision_check=False, nms=False, max_grasps=None)
    frame = RGBDFrame(rgb, d, K, np.eye(4))
    tight = RNGNetDetector(width_margin=0.0, **kw).detect(frame)
    default = RNGNetDetector(**kw)
    assert default.width_margin == pytest.approx(0.01)
    wide = default.detect(frame)
    assert len(tight) > 0 and len(wide) == len(tight)
    np.testing.assert_allclose(wide.widths, np.minimum(tight.widths + 0.02, PANDA.max_width), atol=1e-9)
    np.testing.assert_allclose(wide.translations, tight.translations, atol=1e-12)
    with pytest.raises(ValueError, match="width_margin"):
        RNGNetDetector(width_margin=-0.01, **kw)


def test_grasp_depth_keeps_the_grasp_points_and_sets_the_fingertip_depth(tmp_path):
    path = tmp_path / "m.pt"
    _tiny_checkpoint(path, seed=1)
    d, rgb = _scene()
    kw = dict(checkpoint=path, num_centers=16, patch_size=16, collision_check=False, nms=False, max_grasps=None)
    frame = RGBDFrame(rgb, d, K, np.eye(4))
    label = RNGNetDetector(grasp_depth=0.02, **kw).detect(frame)  # w_ref / 3, the training labels' depth
    np.testing.assert_allclose(label.depths, 0.02)
    default = RNGNetDetector(**kw).detect(frame)
    np.testing.assert_allclose(default.depths, 0.01)  # w_ref / 6
    shallow = RNGNetDetector(grasp_depth=0.005, **kw).detect(frame)
    np.testing.assert_allclose(shallow.depths, 0.005)
    np.testing.assert_allclose(shallow.translations, label.translations, atol=1e-12)
    np.testing.assert_allclose(default.translations, label.translations, atol=1e-12)
    for bad in (0.0, -0.01, float("nan"), 0.2):
        with pytest.raises(ValueError, match="grasp_depth"):
            RNGNetDetector(grasp_depth=bad, **kw)


def test_scaled_gripper_on_scaled_scene_finds_scaled_grasps(tmp_path):
    path = tmp_path / "m.pt"
    _tiny_checkpoint(path, seed=3)
    d, rgb = _scene()
    d2, _ = _scene(scale=2.0)
    kw = dict(checkpoint=path, num_centers=16, patch_size=16, collision_check=False, max_grasps=None)
    g1 = RNGNetDetector(gripper=PANDA, **kw).detect(RGBDFrame(rgb, d, K, np.eye(4)))
    big = PANDA.scaled(2.0)
    assert big.max_width == pytest.approx(0.16)
    g2 = RNGNetDetector(gripper=big, **kw).detect(RGBDFrame(rgb, d2, K, np.eye(4)))
    assert len(g1) > 0 and len(g1) == len(g2)
    np.testing.assert_allclose(g2.translations, 2 * g1.translations, atol=1e-4)
    np.testing.assert_allclose(g2.widths, 2 * g1.widths, atol=1e-4)
    np.testing.assert_allclose(g2.rotations, g1.rotations, atol=1e-4)
    np.testing.assert_allclose(g2.scores, g1.scores, atol=1e-4)


def _fake_dataset(folder) -> None:
    rng = np.random.default_rng(0)
    d, rgb = _scene()
    n = 3
    t = np.tile(lift_pixels(d, K, [[300, 170]]), (n, 1)).astype(np.float32) + rng.normal(0, 0.005, (n, 3))
    R = rngnet_rotation(rng.uniform(-1, 1, n), np.zeros(n), np.zeros(n)).astype(np.float32)
    np.savez_compressed(folder / "shard_0000.npz", rgb=rgb[None], depth=d[None].astype(np.float16), K=K[None],
                        grasp_t=t.astype(np.float32), grasp_R=R, grasp_w=np.full(n, 0.05, np.float32),
                        grasp_score=np.ones(n, np.float32), grasp_image=np.zeros(n, np.int32),
                        cand_uv=np.array([[300, 170], [100, 50]], np.int16), cand_image=np.zeros(2, np.int32),
                        cand_kind=np.array([2, 0], np.int8))


def test_training_smoke_run_checkpoints_and_resumes(tmp_path):
    _fake_dataset(tmp_path)
    from dyngrasp.rngnet.sampler import SamplerConfig

    cfg = TrainConfig(str(tmp_path), str(tmp_path / "run"), steps=4, images=1, per_image=4, warmup=1, ckpt_every=2,
                      log_every=2, shift_steps=3, shift_every=2, threads=1, model=ModelConfig(width=8, embed=32),
                      sampler=SamplerConfig(patch_size=16))
    res = train(cfg, progress=False)
    assert res["steps"] == 4 and (tmp_path / "run" / "model.pt").exists() and (tmp_path / "run" / "loss.png").exists()
    cfg.steps = 6
    res2 = train(cfg, resume=True, progress=False)
    assert res2["steps"] == 6
    rows = (tmp_path / "run" / "log.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 3  # header + steps 2, 4, 6
    net, ck = load_checkpoint(tmp_path / "run" / "model.pt")
    assert ck["step"] == 6 and len(ck["gamma"]) == 7


def test_fine_tuning_starts_from_the_init_checkpoint(tmp_path):
    _fake_dataset(tmp_path)
    from dyngrasp.rngnet.sampler import SamplerConfig

    init = tmp_path / "init.pt"
    _tiny_checkpoint(init, seed=3)
    net0, ck0 = load_checkpoint(init)
    cfg = TrainConfig(str(tmp_path), str(tmp_path / "ft"), steps=1, images=1, per_image=4, warmup=1, lr=1e-9,
                      threads=1, model=ModelConfig(width=8, embed=32), sampler=SamplerConfig(patch_size=16),
                      init=str(init))
    train(cfg, progress=False)
    net1, ck1 = load_checkpoint(tmp_path / "ft" / "model.pt")
    assert ck1["init"] == str(init) and ck1["step"] == 1
    assert torch.equal(ck1["gamma"], ck0["gamma"])  # no anchor shifting from a learned start
    w0 = {k: v.detach() for k, v in net0.named_parameters()}
    w1 = {k: v.detach() for k, v in net1.named_parameters()}
    assert max(float((w0[k] - w1[k]).abs().max()) for k in w0) < 1e-6  # one step at lr 1e-9 from the init weights
    fresh = {k: v.detach() for k, v in RNGNet(ModelConfig(width=8, embed=32)).named_parameters()}
    assert max(float((fresh[k] - w1[k]).abs().max()) for k in w0) > 1e-2
    with pytest.raises(ValueError, match="differs"):
        train(TrainConfig(str(tmp_path), str(tmp_path / "ft2"), steps=1, images=1, per_image=4, threads=1,
                          model=ModelConfig(width=16, embed=32), sampler=SamplerConfig(patch_size=16),
                          init=str(init)), progress=False)


def test_distillation_matches_the_teacher_and_takes_its_anchors(tmp_path):
    """With distill_weight 1 the student learns only the teacher's outputs: its distillation loss falls, it keeps
    the teacher's anchors, and the card names the teacher."""
    _fake_dataset(tmp_path)
    from dyngrasp.rngnet.sampler import SamplerConfig
    from dyngrasp.rngnet.targets import distill_loss

    teacher = tmp_path / "teacher.pt"
    _tiny_checkpoint(teacher, seed=5)
    _, ck_t = load_checkpoint(teacher)
    cfg = TrainConfig(str(tmp_path), str(tmp_path / "kd"), steps=30, images=1, per_image=8, warmup=1, lr=3e-3,
                      log_every=5, threads=1, model=ModelConfig(width=8, embed=32),
                      sampler=SamplerConfig(patch_size=16), teacher=str(teacher), distill_weight=1.0)
    train(cfg, progress=False)
    net, ck = load_checkpoint(tmp_path / "kd" / "model.pt")
    assert ck["teacher"] == str(teacher) and torch.equal(ck["gamma"], ck_t["gamma"])
    rows = (tmp_path / "kd" / "log.csv").read_text().strip().splitlines()
    col = rows[0].split(",").index("distill")
    kd = [float(r.split(",")[col]) for r in rows[1:]]
    assert kd[-1] < kd[0]
    # the loss itself: zero gap on identical outputs' regressions, and it rises with a wrong student
    t_out = {"theta_logits": torch.tensor([[4.0, -4.0]]), "theta_offsets": torch.zeros(1, 2),
             "log_widths": torch.zeros(1, 2), "anchor_logits": torch.tensor([[4.0, -4.0, -4.0]]),
             "anchor_offsets": torch.zeros(1, 3, 3)}
    same, _ = distill_loss(t_out, t_out)
    wrong, _ = distill_loss({**t_out, "theta_logits": -t_out["theta_logits"],
                             "anchor_logits": -t_out["anchor_logits"]}, t_out)
    assert wrong > same
    with pytest.raises(ValueError, match="distill_weight"):
        train(TrainConfig(str(tmp_path), str(tmp_path / "kd2"), steps=1, images=1, per_image=4, threads=1,
                          model=ModelConfig(width=8, embed=32), sampler=SamplerConfig(patch_size=16),
                          teacher=str(teacher), distill_weight=1.5), progress=False)


def test_panda_label_protocol_rescores_with_pads_and_drops_hand_collisions():
    """The panda protocol's training labels: the pad-model mu, and no grasp whose hand body hits a neighbour."""
    from dyngrasp.objects import get_object
    from dyngrasp.rngnet.data import _panda_rescored

    box = get_object("proc_box_00")  # 5.3 x 3.8 x 5.8 cm
    h = box.dims[2]
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.0, h / 2]
    R_top = np.stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], axis=1)  # top-down, closing +y
    R_turn = np.stack([[0.0, 0.0, -1.0], [np.sin(0.5), np.cos(0.5), 0.0], [np.cos(0.5), -np.sin(0.5), 0.0]], axis=1)
    t = np.array([[0.5, 0.0, h], [0.5, 0.0, h]])
    g = GraspSet(t, np.stack([R_top, R_turn]), np.array([0.06, 0.07]), np.array([0.02, 0.02]), np.ones(2),
                 np.array([0, 0]), "camera")
    out = _panda_rescored(g, {0: ("proc_box_00", T)}, PANDA, 0.4)
    assert np.allclose(out.scores, [1.1 - 0.2, 1.1 - 0.4])  # parallel faces: mu 0.2; turned 29 deg: edges, 0.4
    out = _panda_rescored(g, {0: ("proc_box_00", T)}, PANDA, 0.2)
    assert len(out) == 1 and np.allclose(out.rotations[0], R_top)
    # a second box 7 cm away along the closing axis sits under the hand body: the grasp is dropped
    T2 = T.copy()
    T2[1, 3] = 0.075
    T2[2, 3] += 0.03
    assert len(_panda_rescored(g[np.array([0])], {0: ("proc_box_00", T), 1: ("proc_box_00", T2)}, PANDA, 0.4)) == 0


def test_detect_command_writes_json_and_overlay(tmp_path):
    import json

    import cv2

    from dyngrasp.app.cli import main

    path = tmp_path / "m.pt"
    _tiny_checkpoint(path)
    d, rgb = _scene()
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb)
    cv2.imwrite(str(tmp_path / "depth.png"), (d * 1000).astype(np.uint16))
    args = ["detect", "--rgb", str(tmp_path / "rgb.png"), "--depth", str(tmp_path / "depth.png"), "--fx", "386",
            "--fy", "386", "--cx", "320", "--cy", "180", "--checkpoint", str(path), "--num-centers", "8",
            "--out", str(tmp_path / "out" / "g.json")]
    assert main(args) == 0
    res = json.loads((tmp_path / "out" / "g.json").read_text())
    assert "grasps" in res and (tmp_path / "out" / "g.png").exists()
    bad = list(args)
    bad[bad.index("--depth") + 1] = str(tmp_path / "missing.png")
    assert main(bad) == 2


def test_detect_command_reads_nan_holes_in_npy_depth_as_no_reading(tmp_path, capsys):
    """A ``.npy`` depth in metres with NaN / inf holes (ROS float depth): the same grasps as with zeros there, and
    one warning line that counts them; a negative depth is a user error (exit 2)."""
    import json

    import cv2

    from dyngrasp.app.cli import main

    path = tmp_path / "m.pt"
    _tiny_checkpoint(path)
    d, rgb = _scene()
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb)
    holes = np.zeros(d.shape, bool)
    holes[100:140, 200:260] = True
    holes[0, :] = True
    nan = np.where(holes, np.nan, d).astype(np.float32)
    nan[0, :5] = np.inf
    np.save(tmp_path / "nan.npy", nan)
    np.save(tmp_path / "zero.npy", np.where(holes, 0.0, d).astype(np.float32))
    np.save(tmp_path / "neg.npy", np.where(holes, -1.0, d).astype(np.float32))

    def run(depth: str) -> tuple[int, str, list]:
        out = tmp_path / depth / "g.json"
        rc = main(["detect", "--rgb", str(tmp_path / "rgb.png"), "--depth", str(tmp_path / f"{depth}.npy"),
                   "--fx", "386", "--fy", "386", "--cx", "320", "--cy", "180", "--checkpoint", str(path),
                   "--num-centers", "8", "--out", str(out)])
        err = capsys.readouterr().err
        return rc, err, json.loads(out.read_text())["grasps"] if rc == 0 else []

    rc, err, g_nan = run("nan")
    assert rc == 0
    assert err.strip().splitlines() == [f"dyngrasp: warning: depth image {tmp_path / 'nan.npy'}: {int(holes.sum())} "
                                        f"NaN/inf pixels of {d.size} treated as no reading (0)"]
    rc, err, g_zero = run("zero")
    assert rc == 0 and "warning" not in err
    assert g_nan == g_zero and len(g_nan) > 0
    rc, err, _ = run("neg")
    assert rc == 2 and "negative" in err and "neg.npy" in err


# ---------------------------------------------------------------------------- fast pre/post-processing, denoising
def test_gather_patches_equals_grid_sample_patches():
    from dyngrasp.rngnet.patches import gather_patches

    d, rgb = _scene()
    d[:40, :60] = 0.0  # a hole: no depth there
    c = lift_pixels(d, K, [[300, 170], [200, 100], [5, 5], [630, 350], [320, 10]])
    for size, adaptive in ((16, True), (32, True), (32, False)):
        a = gather_patches(rgb, d, K, c, 0.06, size, adaptive=adaptive, fixed_side_px=110.0)
        b = extract_patches(source_map(rgb, d, K), K, torch.from_numpy(c).float(), 0.06, size, adaptive=adaptive,
                            fixed_side_px=110.0).numpy()
        np.testing.assert_array_equal(a, b)
    assert gather_patches(rgb, d, K, np.zeros((0, 3)), 0.06, 16).shape == (0, 6, 16, 16)


def test_numpy_decode_matches_the_anchor_rotations():
    from dyngrasp.rngnet.decode import MAX_GAMMA, decode

    gen = torch.Generator().manual_seed(0)
    n = 6
    out = {"theta_logits": torch.randn(n, 6, generator=gen), "theta_offsets": torch.randn(n, 6, generator=gen),
           "log_widths": 0.3 * torch.randn(n, 6, generator=gen), "anchor_logits": torch.randn(n, 49, generator=gen),
           "anchor_offsets": torch.randn(n, 49, 3, generator=gen)}
    a = torch.tensor(initial_anchors(), dtype=torch.float32)
    c = torch.rand(n, 3, generator=gen) + torch.tensor([0.0, 0.0, 0.5])
    g = decode(out, c, 0.06, a, a, PANDA, top_k=4)
    k = out["theta_logits"].argmax(1)
    theta = decode_theta(k, out["theta_offsets"].gather(1, k[:, None])[:, 0])
    score, cell = torch.sigmoid(out["anchor_logits"]).topk(4, dim=1)
    gg, bb = anchor_grid(a, a)
    R = rotation_matrices(theta[:, None].expand(-1, 4), gg[cell], bb[cell]).reshape(-1, 3, 3).numpy()
    t = (c[:, None] + 0.02 * out["anchor_offsets"].gather(1, cell[..., None].expand(-1, -1, 3)).clamp(-1, 1))
    keep = (gg[cell].abs() < MAX_GAMMA).reshape(-1).numpy()
    assert len(g) == keep.sum() > 0
    np.testing.assert_allclose(g.rotations, R[keep], atol=1e-6)
    np.testing.assert_allclose(g.translations, t.reshape(-1, 3).numpy()[keep], atol=1e-6)
    np.testing.assert_allclose(g.scores, score.reshape(-1).numpy()[keep], atol=1e-6)
    w = 0.06 * torch.exp(out["log_widths"].gather(1, k[:, None])[:, 0])
    np.testing.assert_allclose(g.widths, np.repeat(np.minimum(w.numpy(), PANDA.max_width), 4)[keep], atol=1e-6)


def test_box_test_in_float32_matches_float64():
    from scipy.spatial import cKDTree

    from dyngrasp.detection.heuristic import box_test

    rng = np.random.default_rng(0)
    d, _ = _scene()
    cloud = voxel_filter(deproject(d, K), 0.005)
    n = 200
    t = cloud[rng.integers(len(cloud), size=n)] + rng.normal(0, 0.02, (n, 3))
    R = rngnet_rotation(rng.uniform(-1.5, 1.5, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, n))
    w = rng.uniform(0.02, 0.08, n)
    tree = cKDTree(cloud)
    col, inner = box_test(tree, cloud, t, R, w, 0.02, PANDA, dtype=np.float32)  # RNGNet's arithmetic
    col0, inner0 = box_test(tree, cloud, t, R, w, 0.02, PANDA)  # the float64 reference
    np.testing.assert_array_equal(col, col0)
    np.testing.assert_array_equal(inner, inner0)
    assert 0 < col.sum() < n


def test_box_free_matches_box_test():
    """decode.box_free (two passes, dual-tree pairs, height-slab prefilter) == ~col & (inner > k) of box_test."""
    from scipy.spatial import cKDTree

    from dyngrasp.detection.heuristic import box_test
    from dyngrasp.rngnet.decode import box_free

    rng = np.random.default_rng(1)
    d, _ = _scene()
    cloud = voxel_filter(deproject(d, K), 0.004)
    n = 400
    t = cloud[rng.integers(len(cloud), size=n)] + rng.normal(0, 0.02, (n, 3))
    t[::2] = [-0.034, -0.017, 0.655] + rng.normal(0, [0.005, 0.005, 0.01], (n // 2, 3))  # over the box top
    R = rngnet_rotation(rng.uniform(-1.5, 1.5, n), rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n))
    w = rng.uniform(0.05, 0.08, n)
    tree = cKDTree(cloud)
    sums = []
    for margin, k in ((0.0, 2), (0.002, 0), (0.0, 20)):
        col, inner = box_test(tree, cloud, t, R, w, 0.02, PANDA, margin, dtype=np.float32)
        free = box_free(cloud, t, R, w, 0.02, PANDA, margin, k)
        np.testing.assert_array_equal(free, ~col & (inner > k))
        sums.append(int(free.sum()))
    assert 0 < sums[0] < n
    assert not box_free(np.zeros((0, 3)), t, R, w, 0.02, PANDA).any()


def test_fps_matches_the_one_at_a_time_reference(monkeypatch):
    """fps == the one-at-a-time reference: the NumPy path (the compiled one is held to it in test_kernels.py; the
    voxel filter and plane fit are held to theirs in test_pointcloud.py)."""
    from dyngrasp import kernels

    monkeypatch.setattr(kernels, "ENABLED", False)
    from dyngrasp.pointcloud import voxel_cloud
    from dyngrasp.rngnet.patches import fps

    rng = np.random.default_rng(2)
    d, _ = _scene()
    d = d + rng.normal(0, 0.002, d.shape).astype(np.float32)
    d[rng.random(d.shape) < 0.05] = 0
    cloud = voxel_cloud(d, K, 0.005)
    ref = [int(np.random.default_rng(4).integers(len(cloud)))]
    dist = ((cloud - cloud[ref[0]]) ** 2).sum(axis=1)
    for _ in range(29):
        ref.append(int(np.argmax(dist)))
        dist = np.minimum(dist, ((cloud - cloud[ref[-1]]) ** 2).sum(axis=1))
    np.testing.assert_array_equal(fps(cloud, 30, np.random.default_rng(4)), ref)


def test_grasp_nms_matches_the_greedy_reference():
    from dyngrasp.grasps import grasp_nms

    def reference(t, R, scores, tt, rt, symmetric):
        order = np.argsort(-scores, kind="stable")
        keep, alive = [], np.ones(len(t), dtype=bool)
        for a in range(len(order)):
            i = order[a]
            if not alive[a]:
                continue
            keep.append(i)
            for b in range(a + 1, len(order)):
                j = order[b]
                tr = np.trace(R[i].T @ R[j])
                if symmetric:
                    tr = max(tr, np.trace((R[i] @ np.diag([1.0, -1.0, -1.0])).T @ R[j]))
                if np.linalg.norm(t[i] - t[j]) < tt and (tr - 1) / 2 > np.cos(rt):
                    alive[b] = False
        return np.asarray(keep)

    rng = np.random.default_rng(1)
    n = 300
    t = rng.uniform(0, 0.1, (n, 3))
    R = rngnet_rotation(rng.uniform(-1.5, 1.5, n), rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n))
    scores = rng.uniform(size=n)
    for sym in (False, True):
        got = grasp_nms(t, R, scores, 0.03, np.deg2rad(30.0), sym)
        np.testing.assert_array_equal(got, reference(t, R, scores, 0.03, np.deg2rad(30.0), sym))
        assert 10 < len(got) < n


def test_depth_noise_estimate_and_edge_preserving_denoise():
    from dyngrasp.rngnet.patches import denoise_depth, estimate_depth_noise

    d, _ = _scene()
    d[:20, :30] = 0.0
    assert estimate_depth_noise(d) < 1e-4
    assert denoise_depth(d, estimate_depth_noise(d)) is d  # clean depth: untouched
    rng = np.random.default_rng(0)
    for sigma in (0.005, 0.01, 0.02):
        noisy = np.where(d > 0, d + rng.normal(0, sigma, d.shape), 0).astype(np.float32)
        est = estimate_depth_noise(noisy)
        assert abs(est - sigma) < 0.15 * sigma
        f = denoise_depth(noisy, est)
        assert (f[d == 0] == 0).all()
        err = np.abs(f - d)[d > 0]
        assert np.median(err) < 0.25 * sigma
        # the 5 cm step of the box top survives: the box centre and the table far from it keep their depths
        assert abs(float(np.median(f[160:180, 290:310])) - 0.65) < 0.2 * sigma
        assert abs(float(np.median(f[300:340, 50:100])) - 0.7) < 0.2 * sigma


def test_denoised_centres_stay_on_the_object_under_depth_noise(tmp_path):
    path = tmp_path / "m.pt"
    _tiny_checkpoint(path)
    d, rgb = _scene()
    noisy = (d + np.random.default_rng(0).normal(0, 0.01, d.shape)).astype(np.float32)
    frame = RGBDFrame(rgb, noisy, K, np.eye(4))
    on_box = {}
    for mode in ("auto", "off"):
        det = RNGNetDetector(checkpoint=path, num_centers=16, patch_size=16, denoise=mode)
        uv = project(det.centres(frame), K)  # the box top covers pixels u 282-317, v 152-187
        on_box[mode] = float(np.mean((np.abs(uv[:, 0] - 300) < 21) & (np.abs(uv[:, 1] - 170) < 21)))
        assert len(det.detect(frame)) >= 0
    assert on_box["auto"] == 1.0 and on_box["off"] < 0.5
    clean = RGBDFrame(rgb, d, K, np.eye(4))
    a, b = (RNGNetDetector(checkpoint=path, num_centers=16, patch_size=16, denoise=m) for m in ("auto", "off"))
    np.testing.assert_array_equal(a.centres(clean), b.centres(clean))
    with pytest.raises(ValueError, match="denoise"):
        RNGNetDetector(checkpoint=path, denoise="median")


def test_quality_targets_rank_low_friction_labels_higher():
    np.testing.assert_allclose(label_quality(np.array([0.9, 0.7, 0.5, 2.1])), [1.0, 0.5, 0.2 / 0.6, 0.0])
    a = torch.tensor(initial_anchors(), dtype=torch.float32)
    g, b = anchor_grid(a, a)
    cell = 3 + 7 * 2
    theta = torch.tensor([0.2])
    R = rotation_matrices(theta, g[cell:cell + 1], b[cell:cell + 1]).numpy()
    two = np.concatenate([R, R])  # two labels in the same cell: mu = 0.4 at one place, mu = 0.2 at another
    labels = pad_labels([(np.array([[0.5, 0.0, 0.0], [-0.5, 0.0, 0.0]]), two, np.zeros(2), np.array([0.5, 1.0]))], 4)
    pos, off, qual = anchor_labels(theta, a, a, labels)
    assert qual[0, cell] == 1.0 and off[0, cell, 0] == -0.5  # the better label's quality and offset
    logits = torch.zeros(1, pos.shape[1])
    # a soft target of 1 penalises p = 0.5 as the 0/1 focal loss does; a target of 0.5 leaves it alone
    assert quality_focal_loss(logits, qual, pos) == pytest.approx(float(focal_loss(logits, pos, alpha=0.5)))
    one = slice(cell, cell + 1)
    assert quality_focal_loss(logits[:, one], qual[:, one], pos[:, one]) > 0.05
    assert quality_focal_loss(logits[:, one], 0.5 * qual[:, one], pos[:, one]) == pytest.approx(0.0, abs=1e-7)
    model = RNGNet(ModelConfig(width=8, embed=32))
    out = {k: v[:1] for k, v in model(torch.randn(2, 6, 16, 16)).items()}  # batch norm needs 2 in training
    loss, _ = rngnet_loss(out, labels, a, a, quality=True)
    assert torch.isfinite(loss)
    with pytest.raises(ValueError, match="quality"):
        rngnet_loss(out, pad_labels([(np.zeros((1, 3)), R, np.zeros(1))], 4), a, a, quality=True)


def test_panda_hull_label_protocol_uses_the_hull_pads():
    """panda-hull labels take the mu of the pads on the finger hull's face; parallel faces still pass at 0.2."""
    from dyngrasp.objects import get_object
    from dyngrasp.panda_hulls import hull_pad
    from dyngrasp.rngnet.data import _panda_rescored

    h = get_object("proc_box_00").dims[2]
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.0, h / 2]
    R_top = np.stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], axis=1)
    g = GraspSet(np.array([[0.5, 0.0, h]]), R_top[None], np.array([0.06]), np.array([0.02]), np.ones(1),
                 np.array([0]), "camera")
    out = _panda_rescored(g, {0: ("proc_box_00", T)}, PANDA, 0.4, hull_pad())
    assert len(out) == 1 and np.allclose(out.scores, [1.1 - 0.2])
    # turned 17 degrees, the jaws meet the box's vertical edges; the flat 4.6 cm pads and the hull's receding
    # face find different contacts there, and different mu
    a = 0.3
    R_turn = np.stack([[0.0, 0.0, -1.0], [np.sin(a), np.cos(a), 0.0], [np.cos(a), -np.sin(a), 0.0]], axis=1)
    g2 = GraspSet(np.array([[0.5, 0.0, h]]), R_turn[None], np.array([0.07]), np.array([0.02]), np.ones(1),
                  np.array([0]), "camera")
    assert np.allclose(_panda_rescored(g2, {0: ("proc_box_00", T)}, PANDA, 1.2).scores, [1.1 - 0.6])
    assert np.allclose(_panda_rescored(g2, {0: ("proc_box_00", T)}, PANDA, 1.2, hull_pad()).scores, [1.1 - 0.4])


def test_uncentred_patches_keep_camera_xyz_in_metres():
    from dyngrasp.rngnet.patches import gather_patches

    d, rgb = _scene()
    c = lift_pixels(d, K, [[300, 170], [200, 100]])
    raw = gather_patches(rgb, d, K, c, 0.06, 16, centred=False)
    ngs = gather_patches(rgb, d, K, c, 0.06, 16)
    valid = raw[:, 5] > 0
    # NGS = (camera XYZ - centre) / w_ref on pixels with depth; both 0 elsewhere
    np.testing.assert_allclose((raw[:, 3:] - c[:, :, None, None]) / 0.06 * valid[:, None], ngs[:, 3:], atol=1e-5)
    assert np.all(raw[:, 3:][~np.broadcast_to(valid[:, None], raw[:, 3:].shape)] == 0)
    tor = extract_patches(source_map(rgb, d, K), K, torch.from_numpy(c).float(), 0.06, 16, centred=False).numpy()
    np.testing.assert_array_equal(raw, tor)


def test_ablations_combine_and_reject_unknown_names():
    from dyngrasp.app.cli_rngnet import UserError, _sampler_for
    from dyngrasp.rngnet.sampler import SamplerConfig

    s, m = _sampler_for("fixed-size+no-scale-aug+no-norm", 32)
    assert (s.adaptive, s.scale_aug, s.normalise, s.centre, m.gate) == (False, False, False, False, True)
    s, m = _sampler_for("z-only+no-gate", 16)
    assert (m.inputs, m.gate, s.patch_size, s.centre) == ("z", False, 16, True)
    with pytest.raises(UserError, match="no-nrom"):
        _sampler_for("no-gate+no-nrom", 32)
    with pytest.raises(ValueError, match="normalise=False"):
        SamplerConfig(centre=False)


def test_z_only_model_ignores_rgb_and_xy():
    torch.manual_seed(0)
    net = RNGNet(ModelConfig(width=8, embed=32, inputs="z")).eval()
    x = torch.randn(3, 6, 16, 16)
    y = x.clone()
    y[:, :5] = torch.randn(3, 5, 16, 16)
    with torch.no_grad():
        a, b = net(x), net(y)
    for k in a:
        torch.testing.assert_close(a[k], b[k])


def test_uncentred_sampler_patches_hold_camera_xyz_and_the_detector_cuts_them_alike(tmp_path):
    """The no-norm ablation end to end: its training patches hold camera-frame metres, its labels the fixed
    w_ref's units, and a detector loading its checkpoint cuts the same kind of patch."""
    from dyngrasp.rngnet.data import load_shards
    from dyngrasp.rngnet.sampler import PatchSampler, SamplerConfig

    _fake_dataset(tmp_path)
    sc = SamplerConfig(patch_size=16, normalise=False, centre=False, noise_max=0.0, dropout_max=0.0,
                       rotate_aug=False, centre_depth_aug=False)
    x, _ = PatchSampler(load_shards(str(tmp_path)), sc, seed=0).batch(1, 4)
    z = x[:, 5]
    assert float(z[z > 0].min()) > 0.5  # depths in metres (the scene lies 0.65-0.7 m away), not NGS units
    cfg = TrainConfig(str(tmp_path), str(tmp_path / "raw"), steps=1, images=1, per_image=4, warmup=1, threads=1,
                      model=ModelConfig(width=8, embed=32), sampler=sc)
    train(cfg, progress=False)
    det = RNGNetDetector(tmp_path / "raw" / "model.pt", backend="eager")
    assert not det.centred and not det.normalise
    d, rgb = _scene()
    p = det._patches(rgb, d, K, lift_pixels(d, K, [[300, 170]]))
    assert 0.6 < float(p[0, 5][p[0, 5] > 0].min()) < 0.7
