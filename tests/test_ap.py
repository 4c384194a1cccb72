"""GraspNet-style AP: known answers of the protocol, the test-set builder and the baseline detectors."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from dyngrasp.detection.heuristic import HeuristicDetector
from dyngrasp.detection.random_detector import RandomDetector
from dyngrasp.evaluation.ap import MU_LIST, TOP_K, eval_image, precision_at_k, summarize_accuracy
from dyngrasp.evaluation.protocols import gripper_box_test
from dyngrasp.evaluation.runner import eval_scene, eval_split
from dyngrasp.evaluation.scene_models import table_points
from dyngrasp.geometry import RGBDFrame, intrinsics_from_fov, invert_transform, look_at
from dyngrasp.grasps import GraspSet
from dyngrasp.grippers import PANDA

# ---------------------------------------------------------------------- a box on the table
BOX = (0.06, 0.04, 0.05)  # m, full extents; the grasps close along world y (the 4 cm side)
T_OBJ = np.eye(4)
T_OBJ[:3, 3] = (0.5, 0.0, BOX[2] / 2)  # resting on the table plane z = 0
T_CAM = look_at([0.5, -0.3, 0.6], [0.5, 0.0, 0.0])
T_TABLE = np.eye(4)
T_TABLE[:3, 3] = (0.5, 0.0, 0.0)
# top-down gripper: approach x = world -z, closing y = world +y, height z = x cross y = world +x
R_DOWN = np.stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], axis=1)


def _scene() -> dict:
    return {"meshes": [trimesh.creation.box(extents=BOX)], "object_catalogue": np.array(["box"]),
            "T_world_obj": T_OBJ[None], "T_world_cam": T_CAM[None], "T_world_table": T_TABLE}


def _grasps(points_world, width: float, scores=None, depth: float = 0.02, R_world=R_DOWN) -> GraspSet:
    """Camera-frame grasps with grasp points ``points_world`` (N, 3)."""
    p = np.atleast_2d(np.asarray(points_world, dtype=float))
    Tc = invert_transform(T_CAM)
    R = np.repeat((Tc[:3, :3] @ R_world)[None], len(p), axis=0)
    scores = np.linspace(1.0, 0.5, len(p)) if scores is None else scores
    return GraspSet(p @ Tc[:3, :3].T + Tc[:3, 3], R, np.full(len(p), width), depth, scores, frame="camera")


GOOD = [0.5, 0.0, 0.05]  # t; fingertips 2 cm lower (z = 0.03), fingers z in (0.03, 0.07), outside |y| = 0.03


@pytest.mark.parametrize("protocol", ["panda", "panda-hull", "graspnet"])
def test_box_grasp_across_parallel_faces_passes_at_lowest_mu(protocol):
    acc, det = eval_image(_grasps(GOOD, 0.06), _scene(), 0, return_details=True, protocol=protocol)
    assert acc.shape == (TOP_K, len(MU_LIST))
    assert acc[0, 0] == 1.0  # P@1 at mu = 0.2
    assert (acc[0] == 1.0).all()
    assert det["mu"].tolist() == [0.2] and not det["collision"][0] and not det["empty"][0]


@pytest.mark.parametrize("name,point,width,why", [
    ("beside", [0.62, 0.0, 0.05], 0.06, "empty"),  # 12 cm away along x: nothing between the fingers
    ("finger_in_object", GOOD, 0.03, "collision"),  # 3 cm opening on a 4 cm box: fingers inside it
    ("in_table", [0.5, 0.0, 0.01], 0.06, "collision"),  # fingers reach z = -0.01, into the table slab
    ("above", [0.5, 0.0, 0.12], 0.06, "empty"),  # fingertips 5 cm above the box
])
@pytest.mark.parametrize("protocol", ["panda", "panda-hull", "graspnet"])
def test_failures_score_zero(name, point, width, why, protocol):
    acc, det = eval_image(_grasps(point, width), _scene(), 0, return_details=True, protocol=protocol)
    assert np.array_equal(acc, np.zeros((TOP_K, len(MU_LIST)))), name
    assert det["mu"].tolist() == [-1.0]
    assert det[why][0], f"{name}: expected {why}"


def test_fewer_than_k_grasps_keep_denominator_k():
    acc = eval_image(_grasps(GOOD, 0.06), _scene(), 0)
    np.testing.assert_allclose(acc[:, 0], 1.0 / np.arange(1, TOP_K + 1))
    assert acc[TOP_K - 1, 0] == pytest.approx(1.0 / TOP_K)


def test_nms_removes_duplicates_and_ranking_uses_scores():
    # a good grasp, a near-duplicate (suppressed by NMS) and a higher-scored failure
    g = _grasps([GOOD, [0.505, 0.0, 0.05], [0.5, 0.0, 0.12]], 0.06, scores=[0.8, 0.7, 0.9])
    acc, det = eval_image(g, _scene(), 0, return_details=True)
    assert len(det["mu"]) == 2
    assert det["mu"].tolist() == [-1.0, 0.2]  # by descending confidence
    assert acc[0, 0] == 0.0 and acc[1, 0] == 0.5


def test_width_clipped_to_graspnet_max():
    acc, det = eval_image(_grasps(GOOD, 0.30), _scene(), 0, return_details=True)
    assert det["grasps"].widths.tolist() == [pytest.approx(0.10)]
    assert acc[0, 0] == 1.0


def test_empty_grasp_set_scores_zero_not_nan():
    acc = eval_image(GraspSet.empty("camera"), _scene(), 0)
    assert acc.shape == (TOP_K, len(MU_LIST)) and np.isfinite(acc).all() and not acc.any()
    s = summarize_accuracy(acc[None])
    assert s["AP"] == 0.0 and s["AP0.8"] == 0.0 and s["AP0.4"] == 0.0
    assert summarize_accuracy(np.zeros((0, TOP_K, len(MU_LIST))))["AP"] == 0.0


def test_precision_at_k_known_values():
    acc = precision_at_k(np.array([0.2, -1.0, 0.8]))
    assert acc[0].tolist() == [1.0] * 6
    assert acc[1, 0] == 0.5
    assert acc[2, MU_LIST.index(0.8)] == pytest.approx(2 / 3) and acc[2, MU_LIST.index(0.6)] == pytest.approx(1 / 3)
    assert acc[TOP_K - 1, MU_LIST.index(1.2)] == pytest.approx(2 / TOP_K)
    assert not precision_at_k(np.zeros(0)).any()


def test_gripper_box_model():
    # one point between the fingers, one in the right finger, one in the palm (gripper frame = identity)
    t, R, w, d = np.zeros((1, 3)), np.eye(3)[None], np.array([0.04]), np.array([0.02])
    col, inner = gripper_box_test(np.array([[0.0, 0.0, 0.0]]), t, R, w, d)
    assert not col[0] and inner[0] == 1
    assert gripper_box_test(np.array([[0.0, 0.025, 0.0]]), t, R, w, d)[0][0]
    assert gripper_box_test(np.array([[-0.025, 0.0, 0.0]]), t, R, w, d)[0][0]
    assert not gripper_box_test(np.array([[0.0, 0.025, 0.015]]), t, R, w, d)[0][0]  # above the finger height
    tp = table_points()
    assert tp[:, 2].max() == pytest.approx(0.0) and tp[:, 2].min() == pytest.approx(-0.05)


# ---------------------------------------------------------------------- test set and baselines
@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    from envs.datasets import TestSet

    root = tmp_path_factory.mktemp("testset")
    ts = TestSet("seen", root=root, scenes=1, views=2, width=128, height=72)
    return ts, ts[0]


def test_test_scene_deterministic_and_cached(small_scene):
    from envs.datasets import build_test_scene

    ts, cached = small_scene
    again = build_test_scene("seen", 0, views=2, width=128, height=72)
    assert ts.path(0).exists() and ts.fingerprint in str(ts.dir)
    loaded = ts[0]
    for k in ("rgb", "depth", "seg", "K", "T_world_cam", "T_world_obj", "object_names", "object_catalogue"):
        assert np.array_equal(cached[k], again[k]), k
        assert np.array_equal(loaded[k], again[k]), k
    m = len(again["object_names"])
    assert again["rgb"].shape == (2, 72, 128, 3) and again["depth"].dtype == np.float32
    assert 6 <= m <= 12 and again["T_world_obj"].shape == (m, 4, 4)
    assert again["seg"].min() >= -1 and again["seg"].max() < m and (again["seg"] >= 0).any()
    # cameras 0.5-0.9 m from the workspace centre, 35-75 degrees above the table
    eye = again["T_world_cam"][:, :3, 3] - np.array([0.5, 0.0, 0.0])
    dist = np.linalg.norm(eye, axis=1)
    assert ((dist > 0.45) & (dist < 0.95)).all()
    el = np.degrees(np.arcsin(eye[:, 2] / dist))
    assert ((el > 33) & (el < 77)).all()


def test_validation_split_is_seen_objects_on_its_own_seeds(tmp_path):
    from dyngrasp.objects import object_names
    from envs.datasets import TEST_SPLITS, TestSet, scene_seed

    v = TestSet("val", root=tmp_path, scenes=1, views=1, width=64, height=36)[0]
    assert v["seed"] == scene_seed("val", 0) == 20_000 and v["split"] == "val"
    assert set(v["object_catalogue"]) <= set(object_names("seen"))
    assert all(scene_seed(s, i) != scene_seed("val", j) for s in TEST_SPLITS for i in range(30) for j in range(30))
    with pytest.raises(ValueError, match="unknown test split"):
        TestSet("train")


def _frame(depth: np.ndarray) -> RGBDFrame:
    h, w = depth.shape
    return RGBDFrame(np.zeros((h, w, 3), np.uint8), depth, intrinsics_from_fov(w, h, 50.0),
                     look_at([0.5, 0.0, 0.6], [0.5, 0.0, 0.0]))


def _box_on_plane_depth(w: int = 160, h: int = 120) -> np.ndarray:
    """Top view 0.6 m above a plane with a 6 x 4 cm box 5 cm tall in the middle."""
    K = intrinsics_from_fov(w, h, 50.0)
    depth = np.full((h, w), 0.6, np.float32)
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    x, y = (u - K[0, 2]) * 0.55 / K[0, 0], (v - K[1, 2]) * 0.55 / K[1, 1]
    depth[(np.abs(x) < 0.03) & (np.abs(y) < 0.02)] = 0.55
    return depth


def _valid(g: GraspSet, max_width: float) -> None:
    assert isinstance(g, GraspSet) and g.frame == "camera"
    for a in (g.translations, g.rotations, g.widths, g.depths, g.scores):
        assert np.isfinite(a).all()
    assert (g.widths >= 0).all() and (g.widths <= max_width + 1e-9).all()


@pytest.mark.parametrize("make", [lambda: RandomDetector(seed=0), lambda: HeuristicDetector(seed=0)])
def test_baselines_valid_and_handle_empty_depth(make, small_scene):
    det = make()
    _, scene = small_scene
    empty = _frame(np.zeros((72, 128), np.float32))
    g0 = det.detect(empty)
    assert len(g0) == 0 and g0.frame == "camera"
    assert len(det.detect(empty, mask=np.zeros((72, 128), bool))) == 0
    assert not eval_image(g0, scene, 0).any()
    g = det.detect(_frame(_box_on_plane_depth()))
    assert len(g) > 0
    _valid(g, 0.10 if isinstance(det, RandomDetector) else PANDA.max_width)
    accs, _ = eval_scene(det, scene)
    assert accs.shape == (2, TOP_K, len(MU_LIST)) and np.isfinite(accs).all()
    assert ((accs >= 0) & (accs <= 1)).all()


def test_heuristic_grasps_the_box_from_above():
    g = HeuristicDetector(seed=0).detect(_frame(_box_on_plane_depth()))
    T = look_at([0.5, 0.0, 0.6], [0.5, 0.0, 0.0])
    tips = (g.translations + g.depths[:, None] * g.approaches) @ T[:3, :3].T + T[:3, 3]
    best = tips[0]
    assert abs(best[0] - 0.5) < 0.04 and abs(best[1]) < 0.03 and 0.0 < best[2] < 0.05
    assert (g.approaches @ (T[:3, :3].T @ [0.0, 0.0, -1.0]) > 0).all()  # approaches point away from the camera


def test_eval_split_smoke(small_scene):
    from dyngrasp.app.scene_sources import CachedTestScenes

    ts, _ = small_scene
    source = CachedTestScenes(root=str(ts.dir.parents[2]), views=2, width=128, height=72)
    res = eval_split(RandomDetector(seed=0), "seen", scenes=1, source=source, progress=False)
    for k in ("detector", "split", "scenes", "images", "AP", "AP0.8", "AP0.4", "AP_mu", "views", "resolution",
              "protocol", "depth_noise", "sensor", "testset", "per_scene", "wall_time_s", "detect_time_s"):
        assert k in res
    assert res["detector"] == "random" and res["scenes"] == 1 and res["images"] == 2
    assert res["views"] == 2 and res["resolution"] == [128, 72] and res["testset"] == {"seen": ts.fingerprint}
    assert 0.0 <= res["AP"] <= 100.0 and np.isfinite([res["AP"], res["AP0.8"], res["AP0.4"]]).all()
    with pytest.raises(TypeError, match="detector object"):
        eval_split("random", "seen", scenes=1, source=source)
    with pytest.raises(ValueError, match="unknown split"):
        eval_split(RandomDetector(seed=0), "train", scenes=1, source=source)


def test_eval_split_takes_any_scene_source():
    """The runner needs no envs: a source of in-memory scenes is enough."""
    scene = {**_scene(), "rgb": np.zeros((1, 120, 160, 3), np.uint8), "depth": _box_on_plane_depth()[None],
             "K": intrinsics_from_fov(160, 120, 50.0)[None], "T_world_cam": T_CAM[None], "seed": 3}

    class Scenes(list):
        fingerprint, views, width, height = "mem", 1, 160, 120

    class Source:
        def splits(self, split):
            return (split,)

        def scene_set(self, split, scenes):
            return Scenes([scene] * scenes)

    res = eval_split(HeuristicDetector(seed=0), "mine", scenes=2, source=Source(), progress=False)
    assert res["testset"] == {"mine": "mem"} and res["images"] == 2 and res["resolution"] == [160, 120]
    assert res["per_scene"][0]["AP"] == res["per_scene"][1]["AP"]


def test_cli_eval_ap(tmp_path, monkeypatch, capsys):
    import json

    from dyngrasp.app.cli import main

    monkeypatch.setenv("DYNGRASP_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "ap.json"
    assert main(["eval-ap", "--detector", "random", "--split", "seen", "--scenes", "1", "--out", str(out),
                 "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "AP0.8" in text and "random" in text
    res = json.loads(out.read_text())
    assert {"detector", "split", "scenes", "images", "AP", "AP0.8", "AP0.4"} <= set(res)
    assert res["images"] == 4 and res["scenes"] == 1
    assert (tmp_path / "cache" / "testsets").exists()
    assert res["protocol"] == "panda-hull"
    # graspnetAPI's protocol and the hand filter: the same scene (cached now), the options recorded
    out2 = tmp_path / "ap2.json"
    assert main(["eval-ap", "--detector", "heuristic", "--split", "seen", "--scenes", "1", "--out", str(out2),
                 "--no-progress", "--protocol", "graspnet", "--hand-filter"]) == 0
    res2 = json.loads(out2.read_text())
    assert res2["protocol"] == "graspnet" and res2["detector"] == "heuristic+hand"
    assert "protocol graspnet" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["eval-ap", "--detector", "random", "--protocol", "graspnetAPI"])
