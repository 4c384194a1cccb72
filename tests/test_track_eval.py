"""Scoring a policy's target track against the ground truth (dyngrasp.app.track_eval) on synthetic episodes."""

import math

import numpy as np
import pytest

from dyngrasp.app.bench import pool_compute_ms, summarize_tracking
from dyngrasp.app.jobs import compute_summary
from dyngrasp.app.track_eval import TrackingEval, quat_to_matrix

DT = 0.05


def _obj(name, p, q=(0.0, 0.0, 0.0, 1.0), v=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)):
    return {"name": name, "position": np.asarray(p, float), "quaternion": np.asarray(q, float),
            "linear_velocity": np.asarray(v, float), "angular_velocity": np.asarray(w, float)}


def _est(tid, t, p, v, confirmed=True):
    return {"track_id": tid, "t": t, "position": np.asarray(p, float), "velocity": np.asarray(v, float),
            "confirmed": confirmed}


def _quat_z(angle):
    return (0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2))


def test_quat_to_matrix():
    np.testing.assert_allclose(quat_to_matrix((0, 0, 0, 1)), np.eye(3), atol=1e-12)
    r = quat_to_matrix(_quat_z(math.pi / 2))
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


def test_constant_offset_gives_zero_error():
    """A track equal to a point of the object plus a constant (detector) offset: RMSE 0."""
    ev = TrackingEval()
    v = np.array([0.0, 0.2, 0.0])
    offset = np.array([0.01, -0.02, 0.03])
    for k in range(40):
        t = k * DT
        p = np.array([0.5, -0.3, 0.1]) + v * t
        info = {"time": t, "objects": [_obj("a", p, v=v), _obj("b", p + [0.3, 0.0, 0.0])]}
        ev.add(info, _est(7, t, p + offset, v, confirmed=k >= 5))
    s = ev.summary()
    assert s["position_rmse_m"] == pytest.approx(0.0, abs=1e-12)
    assert s["velocity_rmse_mps"] == pytest.approx(0.0, abs=1e-12)
    assert s["first_confirmed_s"] == pytest.approx(5 * DT)
    assert s["samples"] == 40 and s["tracks"] == 1 and s["target_switches"] == 0


def test_known_noise_gives_its_rmse():
    """Position noise of +-s on x (alternating, median 0) and velocity noise of +-u: RMSE s and u."""
    ev = TrackingEval()
    v = np.array([0.1, 0.0, 0.0])
    sigma, u = 0.004, 0.03
    for k in range(100):
        t = k * DT
        p = np.array([0.0, 0.0, 0.05]) + v * t
        sign = 1.0 if k % 2 else -1.0
        ev.add({"time": t, "objects": [_obj("a", p, v=v)]},
               _est(1, t, p + [0.0, 0.02, 0.0] + [sign * sigma, 0.0, 0.0], v + [0.0, 0.0, sign * u]))
    s = ev.summary()
    # the median of an even number of +-s samples is 0: the true point is the offset
    assert s["position_rmse_m"] == pytest.approx(sigma, rel=1e-9)
    assert s["velocity_rmse_mps"] == pytest.approx(u, rel=1e-9)


def test_gaussian_noise_rmse():
    rng = np.random.default_rng(0)
    ev = TrackingEval()
    sigma = 0.002
    for k in range(4000):
        t = k * DT
        p = np.array([0.3, 0.1 * t, 0.05])
        ev.add({"time": t, "objects": [_obj("a", p, v=(0.0, 0.1, 0.0))]},
               _est(1, t, p + rng.normal(0.0, sigma, 3), (0.0, 0.1, 0.0)))
    s = ev.summary()
    assert s["position_rmse_m"] == pytest.approx(sigma * math.sqrt(3), rel=0.03)
    assert s["velocity_rmse_mps"] == pytest.approx(0.0, abs=1e-12)


def test_rotating_object_velocity():
    """A point 5 cm off the centre of an object spinning at 2 rad/s about z moves at w x (R r)."""
    ev = TrackingEval()
    omega, r = 2.0, np.array([0.05, 0.0, 0.0])
    c = np.array([0.4, 0.0, 0.1])
    for k in range(50):
        t = k * DT
        q = _quat_z(omega * t)
        pt = c + quat_to_matrix(q) @ r
        v_true = np.cross([0.0, 0.0, omega], quat_to_matrix(q) @ r)
        assert np.linalg.norm(v_true) == pytest.approx(omega * 0.05)
        ev.add({"time": t, "objects": [_obj("a", c, q=q, w=(0.0, 0.0, omega))]}, _est(3, t, pt, v_true))
    s = ev.summary()
    assert s["position_rmse_m"] == pytest.approx(0.0, abs=1e-12)
    assert s["velocity_rmse_mps"] == pytest.approx(0.0, abs=1e-12)
    # a tracker that reports the centre's velocity (0) for the point is off by |w x r| = 0.1 m/s
    ev.reset()
    for k in range(50):
        t = k * DT
        q = _quat_z(omega * t)
        ev.add({"time": t, "objects": [_obj("a", c, q=q, w=(0.0, 0.0, omega))]},
               _est(3, t, c + quat_to_matrix(q) @ r, (0.0, 0.0, 0.0)))
    assert ev.summary()["velocity_rmse_mps"] == pytest.approx(omega * 0.05, rel=1e-9)


def test_estimate_time_carries_the_pose():
    """An estimate stamped 0.1 s before the info is compared with the object 0.1 s earlier."""
    ev = TrackingEval()
    v = np.array([0.0, 0.3, 0.0])
    for k in range(10):
        t = k * DT
        p = v * t
        ev.add({"time": t + 0.1, "objects": [_obj("a", p + v * 0.1, v=v)]}, _est(1, t, p + [0, 0, 0.02], v))
    assert ev.summary()["position_rmse_m"] == pytest.approx(0.0, abs=1e-12)


def test_switches_and_association():
    ev = TrackingEval()
    objs = [_obj("a", (0.0, 0.0, 0.0)), _obj("b", (1.0, 0.0, 0.0))]
    ids = [1, 1, None, 1, 2, 2, None, None, 2, 1, None, 3]
    for k, tid in enumerate(ids):
        info = {"time": k * DT, "objects": objs}
        if tid is None:
            ev.add(info, None)
        else:
            p = (0.01, 0.0, 0.0) if tid != 2 else (0.98, 0.0, 0.0)
            ev.add(info, _est(tid, k * DT, p, (0.0, 0.0, 0.0), confirmed=tid == 2))
    s = ev.summary()
    # 1 -> (None) 1: no switch; 1 -> 2, 2 -> (None) 2: none, 2 -> 1, 1 -> (None) 3: 3 switches
    assert s["target_switches"] == 3
    assert s["tracks"] == 3 and s["samples"] == 8
    assert s["first_confirmed_s"] == pytest.approx(4 * DT)
    assert ev._assoc == {1: "a", 2: "b", 3: "a"}
    assert s["position_rmse_m"] == pytest.approx(0.0, abs=1e-12)


def test_vanished_object_ends_its_track():
    ev = TrackingEval()
    a, b = _obj("a", (0.0, 0.0, 0.0)), _obj("b", (1.0, 0.0, 0.0))
    ev.add({"time": 0.0, "objects": [a, b]}, _est(1, 0.0, (0.0, 0.0, 0.01), (0, 0, 0)))
    ev.add({"time": 0.05, "objects": [b]}, _est(1, 0.05, (0.9, 0.0, 0.0), (0, 0, 0)))  # a was grasped: gone
    ev.add({"time": 0.10, "objects": [a, b]}, _est(1, 0.10, (5.0, 0.0, 0.0), (0, 0, 0)))  # ended: not counted
    s = ev.summary()
    assert s["samples"] == 1 and s["position_rmse_m"] == pytest.approx(0.0)


def test_empty_episode():
    ev = TrackingEval()
    for k in range(5):
        ev.add({"time": k * DT, "objects": [_obj("a", (0, 0, 0))]}, None)
    s = ev.summary()
    assert s == {"position_rmse_m": None, "velocity_rmse_mps": None, "first_confirmed_s": None,
                 "target_switches": 0, "samples": 0, "tracks": 0}
    # a target while no object is in play is not scored
    ev.add({"time": 0.3, "objects": []}, _est(1, 0.3, (0, 0, 0), (0, 0, 0)))
    assert ev.summary()["samples"] == 0


def test_missing_velocity_and_bad_estimate():
    ev = TrackingEval()
    ev.add({"time": 0.0, "objects": [_obj("a", (0, 0, 0))]},
           {"track_id": 1, "t": 0.0, "position": (0.0, 0.0, 0.0), "velocity": None, "confirmed": False})
    s = ev.summary()
    assert s["position_rmse_m"] == 0.0 and s["velocity_rmse_mps"] is None
    with pytest.raises(ValueError, match="track_id"):
        ev.add({"time": 0.0, "objects": []}, {"position": (0, 0, 0)})
    with pytest.raises(ValueError, match="3 finite"):
        ev.add({"time": 0.0, "objects": [_obj("a", (0, 0, 0))]}, _est(2, 0.0, (0.0, math.nan, 0.0), (0, 0, 0)))


def test_bench_summaries():
    recs = [{"tracking": {"position_rmse_m": 0.002, "velocity_rmse_mps": 0.02, "first_confirmed_s": 0.5,
                          "target_switches": 1}},
            {"tracking": {"position_rmse_m": 0.004, "velocity_rmse_mps": 0.04, "first_confirmed_s": None,
                          "target_switches": 0}},
            {"tracking": {"position_rmse_m": None, "velocity_rmse_mps": None, "first_confirmed_s": None,
                          "target_switches": 2}},
            {}]
    tr = summarize_tracking(recs)
    assert tr["position_rmse_m"] == pytest.approx(0.003) and tr["velocity_rmse_mps"] == pytest.approx(0.03)
    assert tr["first_confirmed_s"] == 0.5 and tr["target_switches"] == pytest.approx(1.0)
    assert tr["episodes"] == 3 and tr["confirmed"] == 1
    assert summarize_tracking([{}, {}]) is None
    # percentiles pooled over the cycles of all episodes, not averaged per episode
    a, b = list(range(1, 11)), list(range(11, 101))
    pooled = pool_compute_ms([{"stage_ms": {"cycle": a, "detect": [5.0]}}, None, {"stage_ms": {"cycle": b}}])
    assert pooled["cycle"] == {"p50": pytest.approx(np.percentile(a + b, 50)),
                               "p95": pytest.approx(np.percentile(a + b, 95)), "count": 100}
    assert pooled["detect"]["count"] == 1 and list(pooled) == ["detect", "cycle"]
    assert pool_compute_ms([None, {}]) is None
    assert compute_summary({"track": []}) == {"track": {"p50": None, "p95": None, "count": 0}}
