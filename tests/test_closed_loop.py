"""The perception-driven closed-loop policy: registration, option errors, no privileged info, and one
short clutter episode in which it closes the gripper on an object (heuristic detector)."""

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401 - registers the envs
from dyngrasp.app.cli import main
from dyngrasp.panda import RobotState, link_frames
from policies import POLICIES, make_policy
from policies.servo import PREGRASP_HEIGHT


class NoPeeking(dict):
    """An ``info`` that fails the test on any read."""

    def _fail(self, *a, **k):
        raise AssertionError("the closed_loop policy read info")

    __getitem__ = get = __contains__ = keys = items = values = __iter__ = _fail


@pytest.fixture(scope="module")
def clutter():
    env = gym.make("ClutterGrasp-v0")
    yield env
    env.close()


def test_registered():
    assert "closed_loop" in POLICIES
    opts = POLICIES.options("closed_loop")
    assert opts.detector == "rngnet" and opts.detect_every >= 1
    for key in ("num_centers", "detector_options", "mask", "max_tilt_deg", "fg_height", "workspace_margin"):
        assert hasattr(opts, key)


@pytest.mark.parametrize("options, match", [
    ({"detector": "bogus"}, "unknown detector 'bogus'.*heuristic"),
    ({"detector": "noisy_oracle", "noise_position": -0.01}, "noise_position of policy 'closed_loop' must be in"),
    ({"loop": "algorithm2"}, "loop of policy 'closed_loop' must be one of"),
    ({"tracker": "particle"}, "unknown tracker 'particle'.*kalman"),
    ({"selector": "random"}, "unknown selector 'random'.*best"),
    ({"controller": "mpc"}, "unknown controller 'mpc'.*ruckig"),
    ({"tracker_options": {"measurement_noise": -1.0}}, "measurement_noise"),
    ({"latency": "soon"}, "latency must be auto, measured or seconds"),
    ({"latency": -0.1}, "latency must be auto, measured"),
    ({"detect_every": 0}, "detect_every"),
    ({"mask": "everything"}, "mask of policy 'closed_loop' must be one of"),
    ({"detector": "heuristic", "num_centers": 8}, "unknown option 'num_centers' for detector 'heuristic'"),
    ({"detector_options": {"checkpoint": 3}}, "checkpoint of detector 'rngnet' must be str or null"),
    ({"no_such_option": 1}, "unknown option 'no_such_option'.*detect_every"),
])
def test_bad_options(clutter, options, match):
    with pytest.raises(ValueError, match=match):
        make_policy("closed_loop", clutter, options=options)


def test_needs_images_and_twist_control():
    env = gym.make("ClutterGrasp-v0", obs_mode="state")
    with pytest.raises(ValueError, match="obs_mode='rgbd'"):
        make_policy("closed_loop", env, options={"detector": "heuristic"})
    env.close()
    env = gym.make("ConveyorGrasp-v0", robot={"control_mode": "joint_velocity"})
    with pytest.raises(ValueError, match="ee_twist"):
        make_policy("closed_loop", env, options={"detector": "heuristic"})
    env.close()


def test_bench_rejects_unknown_detector(capsys):
    assert main(["bench", "--env", "ConveyorGrasp-v0", "--policy", "closed_loop", "--policy-arg", "detector=bogus",
                 "--episodes", "1", "--no-progress"]) == 2
    assert "unknown detector" in capsys.readouterr().err


def test_forward_kinematics_matches_the_ee(clutter):
    obs, _ = clutter.reset(seed=3)
    for _ in range(10):
        obs, *_ = clutter.step(np.array([0.3, -0.3, -0.2, 0.4, 0.2, -0.5, 0.0], np.float32))
    r = RobotState.from_obs(obs["robot"])
    ee = link_frames(r.q)[-1]
    assert np.abs(ee[:3, 3] - r.ee_position).max() < 1e-4


def _robot_pixels(u) -> np.ndarray:
    labels = list(u.renderer.labels)
    seg = u.camera.last_segmentation
    ids = [i for i, name in enumerate(labels) if name.split(":")[0] == "panda"]
    return np.isin(seg, ids)


def test_clutter_episode_closes_on_an_object_without_info(clutter):
    pol = make_policy("closed_loop", clutter, options={"detector": "heuristic", "detect_every": 4, "latency": 0.0})
    obs, _ = clutter.reset(seed=0)
    pol.reset(obs, NoPeeking())
    u = clutter.unwrapped
    touched, checked = False, 0
    for _ in range(320):
        if pol.phase == "descend" and checked < 3:  # the hand is over the objects: its pixels stay out of the mask
            state = RobotState.from_obs(obs["robot"])
            mask = pol.workspace_mask(u.frame(obs), state.q, state.width)
            robot = _robot_pixels(u)
            assert robot.sum() > 500 and mask.sum() > 1000
            assert (mask & robot).sum() == 0
            checked += 1
        a = pol.act(obs, NoPeeking())
        assert a.shape == (7,) and np.isfinite(a).all() and np.abs(a).max() <= 1.0
        obs, _, term, trunc, info = clutter.step(a)
        touched |= any(o["held"] for o in info["objects"]) or info["successful_attempts"] > 0
        if touched or term or trunc:
            break
    assert checked > 0
    assert info["attempts"] >= 1
    assert touched, pol.counts


def _episode(env, pol, seed: int) -> dict:
    pol.seed(seed)
    obs, info = env.reset(seed=seed)
    pol.reset(obs, info)
    while True:
        obs, _, term, trunc, info = env.step(pol.act(obs, info))
        if term or trunc:
            return info


def test_oracle_tier_reads_info_and_says_it_is_privileged():
    env = gym.make("ConveyorGrasp-v0", obs_mode="state")
    pol = make_policy("closed_loop", env, options={"detector": "oracle"})
    res = pol.resolved()
    assert res["privileged"] is True and res["tier"] == "oracle"
    assert res["latency"]["compute_s"] == 0.0 and res["latency"]["deterministic"] is True
    obs, _ = env.reset(seed=200)
    pol.reset(obs, {})
    with pytest.raises(ValueError, match="reads ground truth from info"):
        pol.act(obs, {})
    env.close()


def test_loops_resolve_their_stages(clutter):
    a1 = make_policy("closed_loop", clutter, options={"detector": "heuristic", "latency": 0.0, "loop": "algorithm1"})
    assert (a1.tracker_name, a1.selector_name, a1.controller_name) == ("none", "greedy", "p")
    mixed = make_policy("closed_loop", clutter, options={"detector": "heuristic", "latency": 0.0, "loop": "algorithm1",
                                                         "tracker": "kalman", "controller": "ruckig"})
    assert (mixed.tracker_name, mixed.selector_name, mixed.controller_name) == ("kalman", "greedy", "ruckig")
    staged = make_policy("closed_loop", clutter, options={"detector": "heuristic", "latency": 0.05})
    res = staged.resolved()
    assert res["privileged"] is False and res["loop"] == "staged"
    assert res["tracker"]["name"] == "kalman" and res["controller"]["name"] == "ruckig"
    assert res["latency"]["compute_s"] == 0.05 and res["latency"]["mode"] == "fixed"
    with pytest.raises(ValueError, match="latency=auto has no reference compute time for detector 'heuristic'"):
        make_policy("closed_loop", clutter, options={"detector": "heuristic"})


def test_the_loop_keeps_panda_unless_told_otherwise(clutter):
    """The loop's RNGNet is panda (LOOP_RNGNET_CHECKPOINT), not the detector's default panda-kd, which did worse in the
    loop; a checkpoint in detector_options wins; latency auto charges the checkpoint's reference time."""
    from dyngrasp.latency import REFERENCE_COMPUTE_MS

    pol = make_policy("closed_loop", clutter, options={"detector": "rngnet"})
    res = pol.resolved()["detector"]
    assert res["options"]["checkpoint"] == "panda" and res["resolved"]["checkpoint"].endswith("rngnet_panda.pt")
    ms = REFERENCE_COMPUTE_MS[("rngnet", "panda", "onnx", 32, 48)][0]
    assert pol.resolved()["latency"]["compute_s"] == pytest.approx(ms / 1000)
    kd = make_policy("closed_loop", clutter, options={"detector": "rngnet",
                                                      "detector_options": {"checkpoint": "panda-kd"}})
    assert kd.resolved()["detector"]["resolved"]["backend"] == "onnx-int8"


def test_the_descent_stops_detecting_only_where_a_camera_would_see_the_hand(clutter):
    """lock_dist's default: a camera tier follows the prediction through the whole descent, the oracle tiers
    (ground truth, which the hand does not hide) keep detecting; a value given wins; results record it."""
    assert make_policy("closed_loop", clutter, options={"detector": "rngnet"}).resolved()["lock_dist"] \
        == PREGRASP_HEIGHT
    env = gym.make("HandoverGrasp-v0", obs_mode="state")
    for tier in ("oracle", "noisy_oracle"):
        assert make_policy("closed_loop", env, options={"detector": tier}).lock_dist == 0.0
    assert make_policy("closed_loop", env, options={"detector": "oracle", "lock_dist": 0.05}).lock_dist == 0.05
    with pytest.raises(ValueError, match="lock_dist"):
        make_policy("closed_loop", env, options={"detector": "oracle", "lock_dist": -0.1})
    env.close()


def test_skin_stays_out_of_the_mask_where_the_scene_has_a_giver(clutter):
    """exclude_skin's default follows the public scene description: on in the handover, off elsewhere; a value
    given wins; results record it."""
    assert make_policy("closed_loop", clutter, options={"detector": "heuristic", "latency": 0}
                       ).resolved()["exclude_skin"] is False
    env = gym.make("HandoverGrasp-v0")
    assert make_policy("closed_loop", env).resolved()["exclude_skin"] is True
    assert make_policy("closed_loop", env, options={"exclude_skin": False}).perceiver.exclude_skin is False
    env.close()


def test_oracle_tier_grasps_a_belt_object():
    env = gym.make("ConveyorGrasp-v0", obs_mode="state")
    pol = make_policy("closed_loop", env, options={"detector": "oracle"})
    info = _episode(env, pol, 200)
    assert info["success"], (info["failure"], pol.counts)
    d = pol.diagnostics()
    assert d["counts"]["lifts"] >= 1 and d["first_confirmed_s"] is not None
    assert len(d["stage_ms"]["cycle"]) == round(info["time"] / env.unwrapped.control_dt)
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("env_id, overrides", [("ConveyorGrasp-v0", {"conveyor": {"speed": 0.15}}),
                                               ("HandoverGrasp-v0", {}), ("ClutterGrasp-v0", {})])
def test_oracle_tier_grasps_on_a_few_seeds(env_id, overrides):
    env = gym.make(env_id, obs_mode="state", **overrides)
    pol = make_policy("closed_loop", env, options={"detector": "oracle"})
    wins = sum(bool(_episode(env, pol, seed)["success"]) for seed in (201, 202, 203))
    env.close()
    assert wins >= 2
