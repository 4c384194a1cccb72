"""``--latency`` of ``dyngrasp bench|sweep``, the result's latency / privileged / deterministic facts, and the
tracking and compute-time sections of a policy that reports them (a fake policy on short state-only episodes)."""

import json
import random
from dataclasses import dataclass

import numpy as np
import pytest

import policies
from dyngrasp.app.bench import BenchError, latency_policies, parse_latency, run_episodes, with_latency
from dyngrasp.app.cli import format_report, main
from dyngrasp.app.track_eval import quat_to_matrix
from dyngrasp.registry import Entry

FAST = ["--set", "obs_mode=state", "--set", "task.time_limit=1.0", "--no-progress"]
FAST_OV = {"obs_mode": "state", "task": {"time_limit": 1.0}}
OFFSET = np.array([0.0, 0.0, 0.02])


@dataclass(frozen=True)
class FakeOptions:
    latency: str | float = "auto"

    def __post_init__(self):
        if isinstance(self.latency, str) and self.latency not in ("auto", "measured"):
            raise ValueError(f"latency must be auto, measured or seconds >= 0, got {self.latency!r}")


class FakeTracker:
    """Zero actions; its 'track' is a fixed point of the first object (read from info: a test double), stamped at
    the info's time, and its diagnostics hold random (wall-clock-like) stage times."""

    def __init__(self, env, options):
        self.shape = tuple(env.action_space.shape)
        self.options = options
        self._est = None

    def reset(self, obs, info):
        self._cycles = []
        self._n = 0

    def act(self, obs, info):
        self._n += 1
        self._cycles.append(random.uniform(1.0, 3.0))
        objs = info.get("objects") or []
        if objs:
            o = objs[0]
            r = quat_to_matrix(o["quaternion"]) @ OFFSET  # a fixed point of the (tumbling) object
            self._est = {"track_id": 1, "t": float(info["time"]), "position": np.asarray(o["position"]) + r,
                         "velocity": np.asarray(o["linear_velocity"]) + np.cross(o["angular_velocity"], r),
                         "confirmed": True}
        else:
            self._est = None
        return np.zeros(self.shape, dtype=np.float32)

    def target_estimate(self):
        return self._est

    def diagnostics(self):
        return {"stage_ms": {"detect": self._cycles[::4], "track": [0.1] * self._n, "cycle": list(self._cycles)},
                "target_switches": 0, "first_confirmed_s": 0.0, "counts": {"acts": self._n}}

    def resolved(self):
        lat = self.options.latency
        mode = lat if isinstance(lat, str) else "fixed"
        return {"privileged": False,
                "latency": {"mode": mode, "compute_s": None if mode == "measured" else 0.025 if mode == "auto" else lat,
                            "sensor_s": 0.0, "deterministic": mode != "measured"}}


@pytest.fixture
def fake(monkeypatch):
    def factory(o, env, seed=None):
        return FakeTracker(env, o)

    monkeypatch.setitem(policies.POLICIES._entries, "fake_latency", Entry("fake_latency", FakeOptions, factory))
    return "fake_latency"


@pytest.mark.parametrize("text, want", [("auto", "auto"), ("measured", "measured"), (" Measured ", "measured"),
                                        ("0", 0.0), ("0.05", 0.05), ("1e-2", 0.01)])
def test_parse_latency(text, want):
    got = parse_latency(text)
    assert got == want and type(got) is type(want)


@pytest.mark.parametrize("bad", ["fast", "", "50ms", "-0.1", "-0", "nan", "inf"])
def test_parse_latency_rejects(bad):
    if bad == "-0":
        assert parse_latency(bad) == 0.0  # -0 is 0 s
        return
    with pytest.raises(BenchError, match="--latency"):
        parse_latency(bad)


@pytest.mark.parametrize("cmd", ["bench", "sweep"])
@pytest.mark.parametrize("bad", ["fast", "-0.05", "nan"])
def test_bad_latency_exits_2_with_one_line(cmd, bad, capsys):
    extra = ["--param", "conveyor.speed", "--values", "0.1"] if cmd == "sweep" else []
    assert main([cmd, "--env", "ConveyorGrasp-v0", "--policy", "closed_loop", f"--latency={bad}", *extra,
                 *FAST]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("dyngrasp: error: --latency") and repr(bad) in err


@pytest.mark.parametrize("policy", ["expert", "idle", "random"])
def test_latency_with_a_policy_without_it_exits_2(policy, fake, capsys):
    assert main(["bench", "--env", "ConveyorGrasp-v0", "--policy", policy, "--latency", "auto", *FAST]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and repr(policy) in err and fake in err
    assert fake in latency_policies() and "expert" not in latency_policies()


def test_latency_conflicts_with_policy_arg(fake, capsys):
    assert main(["bench", "--env", "ConveyorGrasp-v0", "--policy", fake, "--latency", "0.05",
                 "--policy-arg", "latency=auto", *FAST]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "conflicts" in err and "latency=" in err
    # the same value twice is no conflict; None leaves the options alone; the input is not modified
    given = {"latency": 0.05}
    assert with_latency(fake, given, 0.05) == {"latency": 0.05}
    assert with_latency(fake, {"latency": 0}, 0.0) == {"latency": 0.0}
    assert with_latency(fake, {"latency": "auto"}, "auto") == {"latency": "auto"}
    assert with_latency(fake, {}, "measured") == {"latency": "measured"} and given == {"latency": 0.05}
    assert with_latency("expert", {"grasp_source": "oracle"}, None) == {"grasp_source": "oracle"}
    with pytest.raises(BenchError, match="unknown policy 'bogus'"):
        with_latency("bogus", {}, "auto")


def test_measured_latency_result_and_report(fake, tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["bench", "--env", "ConveyorGrasp-v0", "--policy", fake, "--latency", "measured", "--episodes", "2",
                 "--out", str(out), *FAST]) == 0
    text = capsys.readouterr().out
    res = json.loads(out.read_text())
    assert res["policy_options"] == {"latency": "measured"}
    assert res["latency"]["mode"] == "measured" and res["deterministic"] is False and res["privileged"] is False
    assert "NOT DETERMINISTIC" in text and "latency        measured" in text
    assert "tracking" in text and "compute ms" in text
    # the fake's track is a fixed point of the object at the pre-step info's time: no error, confirmed at t=0 (the
    # object tumbles as it lands on the belt: scoring it against the post-step info would not give 0)
    tr = res["tracking"]
    assert tr["position_rmse_m"] == pytest.approx(0.0, abs=1e-9) and tr["velocity_rmse_mps"] == pytest.approx(0.0)
    assert tr["first_confirmed_s"] == 0.0 and tr["target_switches"] == 0.0 and tr["episodes"] == 2
    ep = res["per_episode"][0]
    assert ep["tracking"]["samples"] == ep["steps"] == 20 and ep["policy_counts"] == {"acts": 20}
    assert "compute_ms" not in ep and "stage_ms" not in ep and "timing" not in ep
    cm = res["compute_ms"]
    assert list(cm) == ["detect", "track", "cycle"] and cm["cycle"]["count"] == 40 and cm["detect"]["count"] == 10
    assert 1.0 <= cm["cycle"]["p50"] <= cm["cycle"]["p95"] <= 3.0 and cm["track"]["p95"] == pytest.approx(0.1)
    assert [t["seed"] for t in res["per_episode_timing"]] == [0, 1]
    assert res["per_episode_timing"][0]["compute_ms"]["cycle"]["count"] == 20


def test_records_do_not_hold_wall_clock(fake):
    """Two runs: the stage times differ (wall clock), the records do not."""
    a = run_episodes("ConveyorGrasp-v0", fake, 2, 5, FAST_OV, progress=False, policy_options={"latency": 0.0})
    b = run_episodes("ConveyorGrasp-v0", fake, 2, 5, FAST_OV, progress=False, policy_options={"latency": 0.0})
    assert a["per_episode"] == b["per_episode"] and a["tracking"] == b["tracking"]
    assert a["compute_ms"] != b["compute_ms"]
    assert a["latency"] == {"mode": "fixed", "compute_s": 0.0, "sensor_s": 0.0, "deterministic": True}
    assert "deterministic" not in a
    assert "NOT DETERMINISTIC" not in format_report(a) and "latency        fixed: compute 0.0 ms" in format_report(a)


def test_privileged_and_plain_policies():
    res = run_episodes("ConveyorGrasp-v0", "idle", 1, 0, FAST_OV, progress=False)
    assert res["privileged"] is False
    assert not {"latency", "deterministic", "tracking", "compute_ms"} & set(res)
    assert "privileged" not in format_report(res)
    ex = run_episodes("ConveyorGrasp-v0", "expert", 1, 0, {"obs_mode": "state", "task": {"time_limit": 0.5}},
                      progress=False)
    assert ex["privileged"] is True and "privileged     yes" in format_report(ex)
