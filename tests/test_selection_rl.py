"""The learnt selector (issue 16): its observation, mask and decision clock offline; ``GraspSelect-v0`` under
Gymnasium's and SB3's checkers; no masked action in a MaskablePPO rollout; a short training run; clear errors for a
missing or corrupt selector zip."""

import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest
from test_selection import LIMITS, inp, trk

import envs  # noqa: F401 - registers the scenes
import policies  # noqa: F401 - registers GraspSelect-v0
from dyngrasp.registry import OptionError
from dyngrasp.selection import KEEP, SELECTORS
from dyngrasp.selection_rl import (
    ROBOT_FEATURES,
    SLOT_FEATURES,
    SelectionObserver,
    SelectorModelError,
    load_model,
    obs_size,
)

K = 4
COL = {n: i for i, n in enumerate(SLOT_FEATURES)}


def observer(interval=0.25) -> SelectionObserver:
    return SelectionObserver(SELECTORS.make("best", {}, limits=LIMITS), K, interval)


def test_observation_layout_and_mask():
    ob = observer()
    tracks = [trk(1, (0.5, 0.0, 0.1), score=0.9), trk(2, (0.5, 0.1, 0.1), score=0.5),
              trk(3, (2.0, 0.0, 0.1), score=0.7)]  # 3: beyond the reach
    obs, mask = ob.observe(inp(tracks))
    assert obs.shape == (obs_size(K),) and obs.dtype == np.float32 and len(ROBOT_FEATURES) == 10
    rows = obs[: K * len(SLOT_FEATURES)].reshape(K, -1)
    # slots by score: 1, 3, 2, empty
    assert rows[:, COL["present"]].tolist() == [1, 1, 1, 0] and not rows[3].any()
    assert mask.tolist() == [True, False, True, False, False]  # no current target: "keep" is masked out
    assert rows[0, COL["score_gap"]] == 0.0 and rows[2, COL["score_gap"]] == pytest.approx(-1.0)
    assert rows[:3, COL["rank"]].tolist() == [0.0, 0.25, 0.5]
    assert rows[1, COL["reach_margin"]] < 0 < rows[0, COL["reach_margin"]]
    assert rows[:, COL["feasible"]].tolist() == [1, 0, 1, 0]
    assert ob.due(inp(tracks), mask)  # no target: decide now
    # with a feasible current target "keep" is valid, and the next decision waits for the interval
    _, m = ob.observe(inp(tracks, current=2, t=1.0))
    assert m[K] and ob.due(inp(tracks, current=2, t=1.0), m)
    sel = ob.decide(np.int64(K), inp(tracks, current=2, t=1.0), m)
    assert sel.choice is KEEP and ob.last_decision == 1.0
    _, m = ob.observe(inp(tracks, current=2, t=1.2))
    assert not ob.due(inp(tracks, current=2, t=1.2), m) and ob.between(inp(tracks, current=2, t=1.2)).choice is KEEP
    _, m = ob.observe(inp(tracks, current=2, t=1.25))
    assert ob.due(inp(tracks, current=2, t=1.25), m)
    # an infeasible current target with a feasible rival: "keep" is masked out and a decision is due at once
    _, m = ob.observe(inp(tracks, current=3, t=1.3))
    assert not m[K] and ob.due(inp(tracks, current=3, t=1.3), m)
    assert ob.between(inp(tracks, current=3, t=1.3)).choice is None
    with pytest.raises(ValueError, match="masked out"):
        ob.decide(np.int64(1), inp(tracks, current=3, t=1.3), m)
    # nothing feasible: no decision, nothing selected
    far = [trk(5, (2.0, 0.0, 0.1))]
    _, m = ob.observe(inp(far))
    assert not m[:K].any() and not ob.due(inp(far), m)


def test_bad_observer_arguments():
    with pytest.raises(ValueError, match="k must be an int >= 1"):
        SelectionObserver(SELECTORS.make("best", {}), 0, 0.25)
    with pytest.raises(ValueError, match="decision_interval"):
        SelectionObserver(SELECTORS.make("best", {}), 4, -1.0)


def _env(**kw):
    return gym.make("GraspSelect-v0", scene="conveyor", detector="oracle", k=K,
                    overrides={"conveyor": {"speed": 0.2}}, **kw)


def test_grasp_select_passes_the_gymnasium_and_sb3_checkers():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = _env()
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)
    env.close()


def test_no_masked_action_in_a_maskable_ppo_rollout():
    from sb3_contrib import MaskablePPO

    env = _env(strict=True)  # a masked action would raise
    model = MaskablePPO("MlpPolicy", env, n_steps=16, batch_size=16, seed=0, device="cpu")
    obs, info = env.reset(seed=7)
    taken, episodes = 0, 0
    while taken < 40:
        mask = env.unwrapped.action_masks()
        rows = obs[: K * len(SLOT_FEATURES)].reshape(K, -1)
        assert not mask[:K][rows[:, COL["present"]] == 0].any()  # empty slots are never valid
        assert mask.any()
        a, _ = model.predict(obs, action_masks=mask, deterministic=False)
        assert mask[int(a)]
        obs, r, term, trunc, info = env.step(int(a))
        assert not info["invalid_action"] and np.isfinite(r)
        taken += 1
        if term or trunc:
            episodes += 1
            obs, info = env.reset()
    assert episodes >= 1
    env.close()


def test_masked_action_is_replaced_and_flagged_unless_strict():
    env = _env()
    obs, info = env.reset(seed=3)
    mask = env.unwrapped.action_masks()
    bad = int(np.nonzero(~mask)[0][0])
    _, _, _, _, info = env.step(bad)
    assert info["invalid_action"]
    strict = _env(strict=True)
    strict.reset(seed=3)
    with pytest.raises(ValueError, match="masked out"):
        strict.step(bad)
    for e in (env, strict):
        e.close()


def test_bad_env_arguments():
    with pytest.raises(ValueError, match="scene must be one of"):
        gym.make("GraspSelect-v0", scene="kitchen")
    with pytest.raises(ValueError, match="selector must be best or score"):
        gym.make("GraspSelect-v0", policy_options={"selector": "greedy"})


def test_missing_and_corrupt_selector_zips_give_clear_errors(tmp_path):
    env = gym.make("ConveyorGrasp-v0", obs_mode="state")
    missing = tmp_path / "nothing.zip"
    with pytest.raises(OptionError, match="does not exist"):
        policies.make_policy("closed_loop", env, options={"detector": "oracle", "selector": str(missing)})
    junk = tmp_path / "junk.zip"
    junk.write_bytes(b"not a zip at all")
    with pytest.raises(OptionError, match="is not an SB3 zip"):
        policies.make_policy("closed_loop", env, options={"detector": "oracle", "selector": str(junk)})
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(other, "w") as z:
        z.writestr("data", json.dumps({"hello": 1}))
    with pytest.raises(SelectorModelError, match="could not be loaded"):
        load_model(other, 8)
    env.close()


def test_a_short_training_run_writes_its_outputs(tmp_path):
    """train-selector end to end at a tiny budget: clone, learn, evaluate, checkpoint, plot, card; then the
    trained zip drives the closed loop as selector=PATH.zip."""
    from dyngrasp.app.cli import main

    out = tmp_path / "sel"
    rc = main(["train-selector", "--scene", "conveyor", "--detector", "oracle", "--timesteps", "32", "--n-steps",
               "8", "--n-envs", "2", "--out", str(out), "--init", "bc", "--bc-decisions", "8", "--eval-every", "16",
               "--eval-episodes", "1", "--checkpoint-every", "16", "--no-progress", "--set", "conveyor.speed=0.2"])
    assert rc == 0
    for f in ("selector.zip", "selector.json", "bc_init.zip", "learning_curve.png", "evaluations.json",
              "logs/progress.csv"):
        assert (out / f).is_file(), f
    card = json.loads((out / "selector.json").read_text())
    assert card["timesteps"] >= 32 and card["init"] == "bc" and card["k"] == 8
    assert list((out / "checkpoints").glob("selector_*_steps.zip"))
    env = gym.make("ConveyorGrasp-v0", obs_mode="state")
    pol = policies.make_policy("closed_loop", env,
                               options={"detector": "oracle", "selector": str(out / "selector.zip")})
    assert pol.selector_name == "rl" and pol.resolved()["selector"]["name"] == "rl"
    obs, info = env.reset(seed=0)
    pol.reset(obs, info)
    for _ in range(40):
        obs, _, term, trunc, info = env.step(pol.act(obs, info))
        if term or trunc:
            break
    env.close()


@pytest.mark.slow
def test_a_1000_step_training_smoke_run(tmp_path):
    from dyngrasp.app.cli import main

    rc = main(["train-selector", "--scene", "conveyor", "--detector", "noisy_oracle", "--timesteps", "1000",
               "--n-envs", "2", "--out", str(tmp_path / "s"), "--eval-every", "500", "--eval-episodes", "2",
               "--no-progress", "--set", "conveyor.speed=0.2"])
    assert rc == 0 and json.loads((tmp_path / "s" / "selector.json").read_text())["timesteps"] >= 1000


def test_the_shipped_selector_loads_and_decides():
    """selector=rl: the shipped zip and its card; on a scene with two feasible tracks it picks a valid slot."""
    from dyngrasp.selection_rl import RLSelector

    sel = SELECTORS.make("rl", {}, limits=LIMITS)
    assert isinstance(sel, RLSelector) and sel.card["scene"] == "conveyor" and sel.card["timesteps"] > 0
    assert sel.resolved()["card"]["detector"] == "noisy_oracle"
    tracks = [trk(1, (0.5, 0.0, 0.1), score=0.9), trk(2, (0.5, 0.1, 0.1), score=0.5)]
    s = sel.select(inp(tracks))
    assert s.choice in (1, 2)
    assert sel.select(inp(tracks, current=s.choice, t=0.1)).choice is KEEP  # between decisions
