"""Env options the closed loop needs: faster belts, the active-stereo sensor and the (H, W, 1) depth layout.

The defaults (``camera.sensor="ideal"``, ``camera.depth_layout="hw"``) leave every scene bit-identical; that is
checked with ``benchmarks/scene_hashes.py``, too slow for this suite.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from dyngrasp.geometry import RGBDFrame
from envs.config import ConfigError, load_config

SMALL = {"width": 160, "height": 90}
OPTIONS = {"stereo": {"sensor": "stereo"}, "hw1": {"depth_layout": "hw1"}}


def _equal(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    return a.shape == b.shape and np.array_equal(a, b)


def _rollout(env, seed: int, steps: int = 5) -> list[dict]:
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        out.append(env.step(rng.uniform(-0.5, 0.5, env.action_space.shape).astype(np.float32))[0])
    return out


# ---------------------------------------------------------------- conveyor speed
def test_belt_carries_objects_at_0_6_m_s():
    env = gym.make("ConveyorGrasp-v0", obs_mode="state", conveyor={"speed": 0.6})
    _, info = env.reset(seed=0)
    y0 = np.array([o["position"][1] for o in info["objects"]])
    a = np.zeros(env.action_space.shape, np.float32)
    for _ in range(20):  # 1 s
        _, _, term, trunc, info = env.step(a)
        assert not (term or trunc)
    vy = np.array([o["linear_velocity"][1] for o in info["objects"]])
    dy = np.array([o["position"][1] for o in info["objects"]]) - y0
    np.testing.assert_allclose(vy, 0.6, atol=0.03)
    assert np.all((dy > 0.5) & (dy < 0.62)), dy  # about 0.6 m in the first second, less the start-up slip
    env.close()


def test_belt_speed_cap_is_1_m_s():
    assert load_config("conveyor", {"conveyor": {"speed": 1.0}}).scene.speed == 1.0
    with pytest.raises(ConfigError, match=r"conveyor.speed must be in \(0, 1.0\] m/s, got 1.2"):
        load_config("conveyor", {"conveyor": {"speed": 1.2}})
    with pytest.raises(ConfigError, match="conveyor.speed"):
        gym.make("ConveyorGrasp-v0", **{"conveyor.speed": 1.01})


# ---------------------------------------------------------------- bad names
@pytest.mark.parametrize("key, value", [("sensor", "realsense"), ("depth_layout", "chw")])
def test_unknown_option_names_raise(key, value):
    with pytest.raises(ConfigError, match=rf"camera.{key}='{value}' is not one of"):
        gym.make("ConveyorGrasp-v0", camera={key: value})


@pytest.mark.parametrize("scene", ["conveyor", "handover", "clutter"])
def test_defaults_are_ideal_and_hw(scene):
    cam = load_config(scene).camera
    assert (cam.sensor, cam.depth_layout) == ("ideal", "hw")


# ---------------------------------------------------------------- checker
@pytest.mark.parametrize("option", sorted(OPTIONS))
@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_check_env_with_option(env_id, option):
    env = gym.make(env_id, camera={**SMALL, **OPTIONS[option]})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    unexpected = [str(w.message) for w in caught if "pybullet" not in str(w.filename)]
    assert not unexpected, unexpected
    env.close()


# ---------------------------------------------------------------- stereo sensor
def test_stereo_is_seeded_by_reset():
    env = gym.make("ConveyorGrasp-v0", camera={**SMALL, "sensor": "stereo", "depth_noise": 0.002, "dropout": 0.01})
    a, b = _rollout(env, 5), _rollout(env, 5)
    assert all(_equal(x, y) for x, y in zip(a, b))
    c = _rollout(env, 6)
    assert not _equal(a[0], c[0])
    env.close()


def test_stereo_seed_reproduces_across_instances():
    cam = {**SMALL, "sensor": "stereo"}
    e1, e2 = gym.make("ConveyorGrasp-v0", camera=cam), gym.make("ConveyorGrasp-v0", camera=cam)
    np.random.seed(0)  # a global RNG must play no part
    a = _rollout(e1, 11)
    np.random.seed(1)
    b = _rollout(e2, 11)
    assert all(_equal(x, y) for x, y in zip(a, b))
    e1.close()
    e2.close()


def test_stereo_degrades_the_ideal_depth():
    ideal = gym.make("ConveyorGrasp-v0", camera=SMALL)
    stereo = gym.make("ConveyorGrasp-v0", camera={**SMALL, "sensor": "stereo"})
    di, ds = ideal.reset(seed=2)[0]["depth"], stereo.reset(seed=2)[0]["depth"]
    assert np.array_equal(ideal.reset(seed=2)[0]["rgb"], stereo.reset(seed=2)[0]["rgb"])  # colour untouched
    assert (ds > 0).sum() < (di > 0).sum()  # shadows, edges and dark surfaces lose their readings
    kept = (ds > 0) & (di > 0)
    assert not np.array_equal(ds[kept], di[kept])  # range-dependent noise
    assert np.abs(ds[kept] - di[kept]).mean() < 0.01
    ideal.close()
    stereo.close()


# ---------------------------------------------------------------- depth layout
def test_hw1_layout_matches_hw():
    hw = gym.make("ConveyorGrasp-v0", camera=SMALL)
    hw1 = gym.make("ConveyorGrasp-v0", camera={**SMALL, "depth_layout": "hw1"})
    space = hw1.observation_space["depth"]
    assert space.shape == (90, 160, 1) and space.dtype == np.float32
    assert hw.observation_space["depth"].shape == (90, 160)
    o, _ = hw.reset(seed=4)
    o1, _ = hw1.reset(seed=4)
    assert o1["depth"].shape == (90, 160, 1) and o1["depth"].dtype == np.float32 and o1 in hw1.observation_space
    np.testing.assert_array_equal(o1["depth"][..., 0], o["depth"])
    a = np.zeros(hw.action_space.shape, np.float32)
    s, s1 = hw.step(a)[0], hw1.step(a)[0]
    np.testing.assert_array_equal(s1["depth"][..., 0], s["depth"])
    for env, obs in ((hw, s), (hw1, s1)):
        frame = env.unwrapped.frame(obs)
        assert isinstance(frame, RGBDFrame) and frame.depth.shape == (90, 160)
        np.testing.assert_array_equal(frame.depth, s["depth"])
    hw.close()
    hw1.close()
