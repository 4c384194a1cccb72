"""Policies see only the public interface of an env: ``reset``, ``step``, the spaces and, through ``unwrapped``,
``scene_description()`` and ``frame(obs)``. A guard around the env raises ``AttributeError`` on anything else."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401 - registers the envs
from dyngrasp.perception import SceneDescription, SceneLayout
from policies import make_policy
from policies.options import ClosedLoopOptions

ENV_ALLOWED = ("reset", "step", "action_space", "observation_space")
UNWRAPPED_ALLOWED = ("scene_description", "frame")


class Guard:
    """A proxy around ``target`` that gives only the attributes ``allowed`` (plus ``unwrapped``, answered with
    ``unwrapped_guard`` when given) and raises ``AttributeError`` naming any other; every access is logged."""

    def __init__(self, target, allowed, label, unwrapped_guard=None, log=None) -> None:
        object.__setattr__(self, "_g", {"target": target, "allowed": frozenset(allowed), "label": label,
                                        "unwrapped": unwrapped_guard, "log": [] if log is None else log})

    def __getattribute__(self, name):
        g = object.__getattribute__(self, "_g")
        if name == "unwrapped" and g["unwrapped"] is not None:
            g["log"].append((g["label"], name, True))
            return g["unwrapped"]
        if name in g["allowed"]:
            g["log"].append((g["label"], name, True))
            return getattr(g["target"], name)
        g["log"].append((g["label"], name, False))
        raise AttributeError(f"{g['label']}.{name} is not part of the public interface a policy may use")

    def __setattr__(self, name, value):
        raise AttributeError(f"{object.__getattribute__(self, '_g')['label']}.{name} may not be set by a policy")


def guarded(env):
    """(guard, log): ``env`` behind the public interface."""
    log: list[tuple[str, str, bool]] = []
    inner = Guard(env.unwrapped, UNWRAPPED_ALLOWED, "env.unwrapped", log=log)
    return Guard(env, ENV_ALLOWED, "env", unwrapped_guard=inner, log=log), log


SCENES = {"clutter": "ClutterGrasp-v0", "conveyor": "ConveyorGrasp-v0", "handover": "HandoverGrasp-v0"}


@pytest.fixture(scope="module", params=sorted(SCENES))
def env(request):
    e = gym.make(SCENES[request.param])
    yield e
    e.close()


def test_guard_refuses_everything_else(env):
    g, log = guarded(env)
    for name in ("cfg", "camera", "control_dt", "scene", "task", "sim", "robot", "render", "close", "spec"):
        with pytest.raises(AttributeError, match=rf"env\.{name} is not part"):
            getattr(g, name)
        with pytest.raises(AttributeError, match=rf"env\.unwrapped\.{name} is not part"):
            getattr(g.unwrapped, name)
    with pytest.raises(AttributeError):
        g.unwrapped.cfg = None
    assert isinstance(g.unwrapped.scene_description(), SceneDescription)
    assert g.action_space == env.action_space


def test_closed_loop_acts_through_the_public_interface(env):
    g, log = guarded(env)
    policy = make_policy("closed_loop", g, options={"detector": "heuristic", "latency": 0.0})
    obs, info = g.reset(seed=0)
    policy.reset(obs, info)
    steps = 0
    for _ in range(40):
        action = policy.act(obs, info)
        assert g.action_space.contains(np.asarray(action, np.float32))
        obs, _, terminated, truncated, info = g.step(action)
        steps += 1
        if terminated or truncated:
            break
    assert steps == 40
    refused = [(who, name) for who, name, ok in log if not ok]
    assert refused == [], f"the policy touched non-public attributes: {refused}"
    used = {(who, name) for who, name, ok in log}
    assert ("env.unwrapped", "scene_description") in used and ("env.unwrapped", "frame") in used
    assert used <= {("env", n) for n in (*ENV_ALLOWED, "unwrapped")} | {("env.unwrapped", n) for n in UNWRAPPED_ALLOWED}


EXPECTED = {  # scene: (support height, workspace lo, hi) with ClosedLoopOptions' margin 0.03 m and max_height 0.3 m
    "clutter": (0.0, (0.22, -0.28, -0.01), (0.78, 0.28, 0.30)),
    "conveyor": (0.06, (0.35, -0.40, 0.05), (0.65, 0.33, 0.36)),
    "handover": (None, (0.30, -0.30, 0.12), (0.75, 0.30, 0.55)),
}


def test_scene_description_values(env):
    u = env.unwrapped
    o = ClosedLoopOptions()
    d = u.scene_description(margin=o.workspace_margin, max_height=o.max_height)
    scene = d.scene
    assert scene in SCENES and SCENES[scene] == env.spec.id
    support, lo, hi = EXPECTED[scene]
    assert isinstance(d.layout, SceneLayout)
    if support is None:
        assert d.layout.support_height is None
    else:
        assert d.layout.support_height == pytest.approx(support, abs=1e-12)
    np.testing.assert_allclose(d.layout.lo, lo, atol=1e-12)
    np.testing.assert_allclose(d.layout.hi, hi, atol=1e-12)
    assert (d.margin, d.max_height) == (o.workspace_margin, o.max_height)
    assert d.control_dt == pytest.approx(0.05) and d.max_linear_speed == 0.85 and d.max_angular_speed == 2.0
    assert (d.control_mode, d.obs_mode) == ("ee_twist", "rgbd")
    assert d.camera_K.shape == (3, 3) and not d.camera_K.flags.writeable
    obs, _ = env.reset(seed=1)
    np.testing.assert_array_equal(d.camera_K, u.frame(obs).K)
    with pytest.raises(AttributeError):
        d.control_dt = 1.0  # frozen
    raw = u.scene_description()  # margin 0: the scene's own region
    if scene == "clutter":
        np.testing.assert_allclose(raw.layout.lo, (0.25, -0.25, -0.01), atol=1e-12)
    else:  # the straight belt and the handover region are not grown
        np.testing.assert_array_equal(raw.layout.lo, d.layout.lo)
        np.testing.assert_array_equal(raw.layout.hi, d.layout.hi)


def test_curved_conveyor_layout():
    e = gym.make("ConveyorGrasp-v0", conveyor={"motion": "curved"})
    try:
        d = e.unwrapped.scene_description(margin=0.03, max_height=0.3)
        np.testing.assert_allclose(d.layout.lo, (0.0, -0.58, 0.05), atol=1e-12)
        np.testing.assert_allclose(d.layout.hi, (0.70, 0.58, 0.36), atol=1e-12)
        assert d.layout.support_height == pytest.approx(0.06)
    finally:
        e.close()


def test_state_mode_and_joint_velocity_are_described():
    e = gym.make("ClutterGrasp-v0", obs_mode="state", robot={"control_mode": "joint_velocity"})
    try:
        d = e.unwrapped.scene_description()
        assert (d.obs_mode, d.control_mode) == ("state", "joint_velocity")
    finally:
        e.close()


@pytest.mark.parametrize("field, value, match", [
    ("control_dt", 0.0, "control_dt must be > 0"),
    ("max_linear_speed", float("nan"), "max_linear_speed must be a finite number"),
    ("camera_K", np.eye(2), "camera_K must be a finite 3x3"),
    ("layout", ((0, 0, 0), (1, 1, 1)), "layout must be a SceneLayout"),
])
def test_scene_description_checks(field, value, match):
    kw = dict(scene="clutter", layout=SceneLayout(0.0, ((0, 0, 0), (1, 1, 1))), margin=0.0, max_height=0.3,
              control_dt=0.05, max_linear_speed=0.6, max_angular_speed=2.0, control_mode="ee_twist",
              obs_mode="rgbd", camera_K=np.eye(3))
    kw[field] = value
    with pytest.raises(ValueError, match=match):
        SceneDescription(**kw)
