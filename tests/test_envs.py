"""Gymnasium contract of every registered scene: checker, determinism, pickling,
vectorisation, closing, memory and bad input."""

from __future__ import annotations

import gc
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs.config import ConfigError

SMALL = {"camera": {"width": 160, "height": 90}}


def _equal(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return a.shape == b.shape and np.array_equal(a, b)
    return a == b


def _actions(env, n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(-0.5, 0.5, env.action_space.shape).astype(np.float32) for _ in range(n)]


def test_registry():
    assert envs.ENV_IDS == ["ConveyorGrasp-v0", "HandoverGrasp-v0", "ClutterGrasp-v0"]
    for eid in envs.ENV_IDS:
        assert eid in gym.registry


def test_make_with_module_prefix_without_import():
    code = ("import gymnasium as gym; e = gym.make('envs:ConveyorGrasp-v0', obs_mode='state'); "
            "e.reset(seed=0); e.close()")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_check_env(env_id):
    env = gym.make(env_id, **SMALL)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    unexpected = [str(w.message) for w in caught if "pybullet" not in str(w.filename)]
    assert not unexpected, unexpected
    env.close()


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_two_instances_stay_identical(env_id):
    a, b = gym.make(env_id, **SMALL), gym.make(env_id, **SMALL)
    # b first plays an intervening episode with other actions
    b.reset(seed=123)
    for act in _actions(b, 10, seed=9):
        b.step(act)
    oa, ia = a.reset(seed=7)
    ob, ib = b.reset(seed=7)
    assert _equal(oa, ob) and _equal(ia, ib)
    for act in _actions(a, 100):
        ra, rb = a.step(act), b.step(act)
        assert _equal(ra, rb), "diverged"
        if ra[2] or ra[3]:
            break
    a.close()
    b.close()


def test_pickle_round_trip():
    env = gym.make("ConveyorGrasp-v0", obs_mode="state", conveyor={"speed": 0.1})
    clone = pickle.loads(pickle.dumps(env))
    assert clone.unwrapped.cfg.scene.speed == 0.1
    o1, _ = env.reset(seed=3)
    o2, _ = clone.reset(seed=3)
    assert _equal(o1, o2)
    act = _actions(env, 1)[0]
    assert _equal(env.step(act)[0], clone.step(act)[0])
    env.close()
    clone.close()


def test_async_vector_env():
    vec = gym.make_vec("ConveyorGrasp-v0", num_envs=2, vectorization_mode="async", obs_mode="state")
    obs, _ = vec.reset(seed=0)
    assert obs["robot"].shape == (2, 22)
    for _ in range(3):
        obs, rew, term, trunc, _ = vec.step(vec.action_space.sample())
    assert rew.shape == (2,)
    vec.close()


def test_close_twice_and_render_modes():
    env = gym.make("ConveyorGrasp-v0", render_mode="rgb_array", **SMALL)
    env.reset(seed=0)
    img = env.render()
    assert img.dtype == np.uint8 and img.shape == (360, 480, 3)
    env.close()
    env.close()
    with pytest.raises(ValueError, match="render_mode"), pytest.warns(UserWarning, match="render_mode='video'"):
        gym.make("ConveyorGrasp-v0", render_mode="video")  # gymnasium warns, then our env raises


def test_memory_does_not_grow():
    psutil = pytest.importorskip("psutil")
    env = gym.make("ConveyorGrasp-v0", obs_mode="state")
    proc = psutil.Process()

    def cycles(n):
        for i in range(n):
            env.reset(seed=i % 5)
            env.step(np.zeros(7, np.float32))

    cycles(30)
    gc.collect()
    before = proc.memory_info().rss
    cycles(200)
    gc.collect()
    grown = (proc.memory_info().rss - before) / 2**20
    assert grown < 25, f"RSS grew by {grown:.1f} MiB over 200 reset/step cycles"
    env.close()


def test_spaces_and_info_contents():
    env = gym.make("ConveyorGrasp-v0", **SMALL)
    obs, info = env.reset(seed=1)
    u = env.unwrapped
    assert obs["rgb"].shape == (90, 160, 3) and obs["depth"].dtype == np.float32
    assert u.camera.K.shape == (3, 3) and u.camera.T_world_cam.shape == (4, 4)
    assert np.allclose(info["camera_K"], u.camera.K)
    assert u.control_dt == pytest.approx(0.05)
    assert {"success", "dropped", "knocked_off", "missed", "collision", "timeout", "failure"} <= set(info)
    assert all("position" in o and "linear_velocity" in o for o in info["objects"])
    frame = u.frame(obs)
    assert frame.depth.shape == (90, 160)
    # the depth agrees with the camera model: a table pixel deprojects to z ~ 0 in the world
    pts = frame.points_world()
    assert np.median(pts[:, 2]) == pytest.approx(0.0, abs=0.08)
    state = gym.make("ConveyorGrasp-v0", obs_mode="state")
    o, _ = state.reset(seed=1)
    assert set(o) == {"robot"}
    env.close()
    state.close()


def test_belt_carries_objects_by_friction():
    env = gym.make("ConveyorGrasp-v0", obs_mode="state", conveyor={"speed": 0.1})
    _, info = env.reset(seed=0)
    y0 = [o["position"][1] for o in info["objects"]]
    for _ in range(40):  # 2 s
        _, _, term, trunc, info = env.step(np.zeros(7, np.float32))
    moved = np.array([o["position"][1] for o in info["objects"]]) - y0
    assert np.all(moved > 0.15) and np.all(moved < 0.21), moved
    env.close()


def test_sensor_noise_dropout_and_latency():
    base = dict(camera={"width": 160, "height": 90})
    clean = gym.make("ConveyorGrasp-v0", **base)
    noisy = gym.make("ConveyorGrasp-v0", camera={"width": 160, "height": 90, "depth_noise": 0.01, "dropout": 0.2})
    oc, _ = clean.reset(seed=0)
    on, _ = noisy.reset(seed=0)
    valid = (oc["depth"] > 0) & (on["depth"] > 0)
    diff = (on["depth"] - oc["depth"])[valid]
    assert 0.007 < diff.std() < 0.013
    assert 0.15 < np.mean(on["depth"] == 0) - np.mean(oc["depth"] == 0) < 0.25
    late = gym.make("ConveyorGrasp-v0", camera={"width": 160, "height": 90, "latency_steps": 3})
    late.reset(seed=0)
    stamps = [late.step(np.full(7, 0.3, np.float32))[4]["frame_stamp"] for _ in range(5)]
    assert stamps[:3] == [0.0, 0.0, 0.0] and stamps[3] == pytest.approx(0.05) and stamps[4] == pytest.approx(0.10)
    for e in (clean, noisy, late):
        e.close()


def test_tiny_renderer_agrees_with_raycast():
    kw = {"camera": {"width": 160, "height": 90}}
    ray = gym.make("ConveyorGrasp-v0", **{"camera": {**kw["camera"], "renderer": "raycast"}})
    tiny = gym.make("ConveyorGrasp-v0", **{"camera": {**kw["camera"], "renderer": "tiny"}})
    dr, dt = ray.reset(seed=0)[0]["depth"], tiny.reset(seed=0)[0]["depth"]
    both = (dr > 0) & (dt > 0)
    assert both.mean() > 0.9
    assert np.median(np.abs(dr - dt)[both]) < 0.01
    ray.close()
    tiny.close()


def test_wrist_camera_moves_with_the_hand():
    env = gym.make("ConveyorGrasp-v0", camera={"mount": "wrist", "width": 80, "height": 45})
    env.reset(seed=0)
    T0 = env.unwrapped.camera.T_world_cam
    for _ in range(5):
        env.step(np.array([0.5, 0, 0, 0, 0, 0, -1], np.float32))
    assert np.linalg.norm(env.unwrapped.camera.T_world_cam[:3, 3] - T0[:3, 3]) > 0.05
    env.close()


@pytest.mark.parametrize("motion", ["stop_and_go", "varying", "curved"])
def test_motion_families_move_objects(motion):
    env = gym.make("ConveyorGrasp-v0", obs_mode="state", conveyor={"motion": motion, "speed": 0.1})
    _, info = env.reset(seed=0)
    p0 = np.array([o["position"] for o in info["objects"]])
    for _ in range(40):
        _, _, term, trunc, info = env.step(np.zeros(7, np.float32))
    p1 = np.array([o["position"] for o in info["objects"]])
    assert np.all(np.linalg.norm((p1 - p0)[:, :2], axis=1) > 0.03)
    assert not info["knocked_off"]
    env.close()


def test_handover_hand_brings_the_object():
    env = gym.make("HandoverGrasp-v0", obs_mode="state")
    _, info = env.reset(seed=0)
    x0 = info["objects"][0]["position"][0]
    for _ in range(60):
        _, _, term, trunc, info = env.step(np.zeros(7, np.float32))
    x1 = info["objects"][0]["position"][0]
    assert x0 > 0.85 and 0.35 < x1 < 0.65
    env.close()


def test_clutter_spawns_6_to_12_objects_in_the_workspace():
    env = gym.make("ClutterGrasp-v0", obs_mode="state")
    counts = []
    for s in range(4):
        _, info = env.reset(seed=s)
        counts.append(len(info["objects"]))
        xy = np.array([o["position"][:2] for o in info["objects"]])
        assert np.all(np.abs(xy - [0.5, 0.0]) < 0.25 + 0.1)
    assert all(6 <= c <= 12 for c in counts)
    env.close()


# ---------------------------------------------------------------- bad input
def test_unknown_kwarg_names_valid_keys():
    with pytest.raises(ConfigError, match="valid keys"):
        gym.make("ConveyorGrasp-v0", conveyer={"speed": 0.1})
    with pytest.raises(ConfigError, match="speedd"):
        gym.make("ConveyorGrasp-v0", conveyor={"speedd": 0.1})


@pytest.mark.parametrize("speed", [0.0, -0.1, 1.5])
def test_bad_speed(speed):
    with pytest.raises(ConfigError, match="conveyor.speed"):
        gym.make("ConveyorGrasp-v0", conveyor={"speed": speed})


def test_missing_object_folder(tmp_path):
    env = gym.make("ConveyorGrasp-v0", obs_mode="state", objects=str(tmp_path / "nope"))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        env.reset(seed=0)


def test_user_object_folder(tmp_path):
    import trimesh

    trimesh.creation.box(extents=(0.04, 0.05, 0.06)).export(tmp_path / "block.obj")
    env = gym.make("ConveyorGrasp-v0", obs_mode="state", objects=str(tmp_path))
    _, info = env.reset(seed=0)
    assert {o["object"] for o in info["objects"]} == {"user_block"}
    env.close()


def test_nan_and_bad_actions():
    env = gym.make("ConveyorGrasp-v0", obs_mode="state")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan, 0, 0, 0, 0, 0, 0], np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(6, np.float32))
    # out-of-range actions are clipped to [-1, 1]: same result as the clipped action
    other = gym.make("ConveyorGrasp-v0", obs_mode="state")
    other.reset(seed=0)
    env.reset(seed=0)
    big = np.array([5, 0, -5, 0, 0, 0, 1], np.float32)
    assert _equal(env.step(big)[0], other.step(np.clip(big, -1, 1))[0])
    env.close()
    other.close()


def test_non_json_kwarg_is_rejected():
    with pytest.raises(ConfigError, match="JSON"):
        gym.make("ConveyorGrasp-v0", objects=object())


def test_resting_rotation_lays_a_hull_face_flat():
    from scipy.spatial.transform import Rotation

    from dyngrasp.objects import CatalogueObject
    from envs.tasks.clutter import resting_rotation

    box = CatalogueObject(name="test_box", split="novel", kind="box", dims=(0.10, 0.06, 0.03))
    v0 = box.mesh().vertices
    for seed in range(10):
        rot = Rotation.random(random_state=seed)
        rest = resting_rotation(box, rot)
        z = rest.apply(v0)[:, 2]
        assert (z < z.min() + 1e-9).sum() == 4  # a whole face on the support
        # the smallest tilt: the yaw of the object's long axis is kept (up to the tilt)
        assert rest.magnitude() >= 0 and (rest * rot.inv()).magnitude() <= np.pi / 2 + 1e-9


def test_clutter_stack_spawn_settles_quickly_and_test_scenes_keep_drop():
    env = gym.make("ClutterGrasp-v0", obs_mode="state")
    u = env.unwrapped
    steps = {"n": 0}
    orig = u.sim.step

    def counted() -> None:
        steps["n"] += 1
        orig()

    u.sim.step = counted
    env.reset(seed=3)
    assert u.cfg.scene.spawn == "stack"
    assert steps["n"] < 120  # at 120 Hz: at rest before the 1 s cap
    assert u.task.at_rest(0.01)
    env.close()
    import inspect

    from envs import datasets

    assert '"spawn": "drop"' in inspect.getsource(datasets.render_clutter_scene)
