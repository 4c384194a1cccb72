"""``dyngrasp demo``'s drawing, composition and plot (no episodes are run)."""

import argparse
import json

import numpy as np
import pytest

from dyngrasp.app.demo import (
    CANDIDATE,
    PATH,
    TARGET,
    add_parser,
    draw_overlay,
    plot_success_vs_speed,
    project_world,
    side_by_side,
    sweep_label,
)
from dyngrasp.geometry import look_at

H, W = 120, 160
K = np.array([[100.0, 0.0, W / 2], [0.0, 100.0, H / 2], [0.0, 0.0, 1.0]])


def _camera() -> np.ndarray:
    """A camera 1 m above the origin looking straight down (OpenCV frame, camera-to-world)."""
    return look_at(np.array([0.0, 0.0, 1.0]), np.zeros(3), up=(0.0, 1.0, 0.0))


def _pixel(T: np.ndarray, p_world) -> tuple[int, int]:
    uv, ok = project_world(np.asarray(p_world)[None], K, T, (H, W))
    assert ok[0]
    return int(np.floor(uv[0, 0])), int(np.floor(uv[0, 1]))


def test_point_in_front_lands_at_expected_pixel():
    T = np.eye(4)  # world = camera frame
    uv, ok = project_world(np.array([[0.1, -0.05, 1.0], [0.0, 0.0, 2.0]]), K, T, (H, W))
    assert ok.all()
    # u = fx x / z + cx: 100 * 0.1 + 80 = 90, v = 100 * -0.05 + 60 = 55; the optical axis hits the centre
    np.testing.assert_allclose(uv, [[90.0, 55.0], [80.0, 60.0]])
    img = draw_overlay(np.zeros((H, W, 3), np.uint8), {"target": [0.1, -0.05, 1.0]}, K, T)
    # the cross's centre is the pixel holding the point (pixel (i, j) spans [i, i + 1) x [j, j + 1))
    assert tuple(img[55, 90]) == TARGET
    assert img.sum() > 0


def test_overlay_draws_each_part_and_skips_points_behind():
    T = _camera()
    u0, v0 = _pixel(T, [0.0, 0.0, 0.0])
    assert (u0, v0) == (W // 2, H // 2)
    blank = np.full((H, W, 3), 50, np.uint8)
    ov = {
        "candidates": np.array([[0.2, 0.1, 0.0], [0.0, 0.0, 2.0]]),  # the second is behind the camera
        "target": np.array([0.0, 0.0, 0.0]),
        "path": np.array([[-0.3, -0.2, 0.0], [-0.1, -0.2, 0.0], [0.0, 0.0, 5.0], [0.1, 0.2, 0.0], [0.2, 0.2, 0.0]]),
        "phase": "approach",
    }
    img = draw_overlay(blank, ov, K, T, ["phase approach  t = 1.00 s"])
    assert img.shape == blank.shape and img.dtype == np.uint8
    assert (blank == 50).all()  # the input is not changed
    colours = {tuple(c) for c in img.reshape(-1, 3)}
    assert {CANDIDATE, TARGET, PATH} <= colours
    assert tuple(img[v0, u0]) == TARGET
    uc, vc = _pixel(T, [0.2, 0.1, 0.0])
    ring = img[vc - 4:vc + 5, uc - 4:uc + 5].reshape(-1, 3)
    assert any(tuple(c) == CANDIDATE for c in ring)
    _, ok = project_world(ov["candidates"], K, T, (H, W))
    assert ok.tolist() == [True, False]
    # all points behind the camera, empty and malformed entries: nothing drawn, no error
    for bad in ({"candidates": [[0, 0, 3.0]], "target": [0, 0, 1.0], "path": [[0, 0, 2.0], [0, 0, 4.0]]},
                {"candidates": np.zeros((0, 3)), "target": None, "path": []},
                {"candidates": "nonsense", "target": [1.0, 2.0]}, {}, None):
        out = draw_overlay(blank, bad, K, T)
        assert (out == blank).all()


def test_side_by_side_shape():
    left = np.zeros((360, 640, 3), np.uint8)
    right = np.full((180, 240, 3), 200, np.uint8)
    both = side_by_side(left, right)
    assert both.shape == (360, 640 + 480, 3) and both.dtype == np.uint8
    assert (both[:, 640:] == 200).all() and (both[:, :640] == 0).all()
    assert side_by_side(left, np.zeros((360, 480, 3), np.uint8)).shape == (360, 1120, 3)


def _sweep(path, policy, options, rates, n=10):
    rows = []
    for v, k in zip([0.02, 0.05, 0.1], rates, strict=True):
        rows.append({"param": "conveyor.speed", "value": v, "env": "ConveyorGrasp-v0", "policy": policy,
                     "episodes": n, "successes": k, "success_rate": k / n, "ci95": [max(0, k / n - 0.2),
                                                                                   min(1, k / n + 0.1)]})
    path.write_text(json.dumps({"env": "ConveyorGrasp-v0", "policy": policy, "policy_options": options,
                                "param": "conveyor.speed", "values": [0.02, 0.05, 0.1], "rows": rows}))
    return str(path)


def test_plot_two_sweeps(tmp_path):
    a = _sweep(tmp_path / "oracle.json", "expert", {}, [10, 9, 7])
    b = _sweep(tmp_path / "rgbd.json", "closed_loop", {"detector": "rngnet"}, [8, 6, 3])
    out = plot_success_vs_speed([a, b], str(tmp_path / "plots" / "speed.png"))
    assert out == str(tmp_path / "plots" / "speed.png")
    with open(out, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    labels = [sweep_label(json.loads(open(p).read())) for p in (a, b)]
    assert labels == ["oracle tier (expert)", "RGB-D rngnet"]


def test_missing_sweep_gives_a_note(tmp_path, capsys):
    a = _sweep(tmp_path / "oracle.json", "expert", {}, [10, 9, 7])
    missing = str(tmp_path / "nope.json")
    out = plot_success_vs_speed([a, missing], str(tmp_path / "speed.png"))
    assert out is None
    assert not (tmp_path / "speed.png").exists()
    text = capsys.readouterr().out
    assert missing in text and "not found" in text


@pytest.mark.parametrize("argv,expect", [
    ([], {"out": "out/demo", "episodes": 2, "seed": 0, "scenes": "conveyor,handover", "no_video": False}),
    (["--out", "x", "--episodes", "1", "--scenes", "handover", "--no-video", "--sweeps", "a.json", "b.json"],
     {"out": "x", "episodes": 1, "scenes": "handover", "no_video": True, "sweeps": ["a.json", "b.json"]}),
])
def test_parser(argv, expect):
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    add_parser(sub, int)
    args = vars(parser.parse_args(["demo", *argv]))
    assert {k: args[k] for k in expect} == expect
    assert len(args["sweeps"]) == len(expect.get("sweeps", [1, 2]))
