"""Wilson intervals and episode summaries (no simulator)."""

import math

import pytest

from dyngrasp.evaluation import summarize, wilson_interval


def test_wilson_known_values():
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=5e-4) and hi == pytest.approx(0.9433, abs=5e-4)
    lo, hi = wilson_interval(47, 50)
    assert (round(100 * lo, 1), round(100 * hi, 1)) == (83.8, 97.9)
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=5e-4) and hi == pytest.approx(0.7634, abs=5e-4)


def test_wilson_edges():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=5e-4)
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(0.7225, abs=5e-4)
    lo99, hi99 = wilson_interval(8, 10, z=2.576)
    assert lo99 < 0.4902 and hi99 > 0.9433
    for bad in ((11, 10), (-1, 10), (0, -1)):
        with pytest.raises(ValueError):
            wilson_interval(*bad)


def _ep(success, failure="", time=1.0, **kw):
    return {"success": success, "failure": failure, "time": time, **kw}


def test_summarize_basic():
    eps = [_ep(True, time=2.0), _ep(True, time=4.0), _ep(True, time=9.0), _ep(False, "timeout", 25.0),
           _ep(False, "dropped", 6.0), _ep(False, "timeout", 25.0)]
    s = summarize(eps)
    assert s["episodes"] == 6 and s["successes"] == 3
    assert s["success_rate"] == pytest.approx(0.5)
    assert s["ci95"] == pytest.approx(list(wilson_interval(3, 6)))
    assert s["time_to_grasp_s"] == {"mean": pytest.approx(5.0), "median": pytest.approx(4.0)}
    assert s["failures"] == {"timeout": 2, "dropped": 1}
    assert list(s["failures"]) == ["timeout", "dropped"]  # most frequent first
    assert "attempt_success_rate" not in s


def test_summarize_no_success_and_empty():
    s = summarize([_ep(False, "missed"), _ep(False, "")])
    assert s["success_rate"] == 0.0
    assert s["time_to_grasp_s"] == {"mean": None, "median": None}
    assert s["failures"] == {"missed": 1, "unknown": 1}
    e = summarize([])
    assert e["episodes"] == 0 and e["success_rate"] is None and e["ci95"] == [0.0, 1.0]


def test_summarize_clutter():
    eps = [_ep(True, attempts=10, successful_attempts=8),
           _ep(False, "missed", attempts=15, successful_attempts=4),
           _ep(True, attempts=5, successful_attempts=5),
           _ep(False, "knocked_off", attempts=0, successful_attempts=0)]
    s = summarize(eps)
    assert s["attempts"] == 30 and s["successful_attempts"] == 17
    assert s["attempt_success_rate"] == pytest.approx(17 / 30)
    assert s["attempt_ci95"] == pytest.approx(list(wilson_interval(17, 30)))
    assert s["clearance_rate"] == pytest.approx(0.5)
    assert not math.isnan(s["clearance_ci95"][0])
    none = summarize([_ep(False, "missed", attempts=0, successful_attempts=0)])
    assert none["attempt_success_rate"] is None


def test_mcnemar_exact_known_values():
    from dyngrasp.evaluation.stats import mcnemar_exact

    assert mcnemar_exact(2, 10) == pytest.approx(2 * 79 / 4096)  # C(12,0)+C(12,1)+C(12,2) = 79
    assert mcnemar_exact(10, 2) == mcnemar_exact(2, 10)
    assert mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(4, 4) == 1.0
    assert mcnemar_exact(0, 6) == pytest.approx(2 / 64)
    with pytest.raises(ValueError, match="discordant counts"):
        mcnemar_exact(-1, 2)


def test_paired_outcomes_table_and_seed_check():
    from dyngrasp.evaluation.stats import paired_outcomes

    a = [{"seed": s, "success": s % 2 == 0} for s in range(6)]
    b = [{"seed": s, "success": s < 4} for s in range(6)]
    t = paired_outcomes(a, b)
    assert (t["pairs"], t["both"], t["a_only"], t["b_only"], t["neither"]) == (6, 2, 1, 2, 1)
    with pytest.raises(ValueError, match="share their seeds"):
        paired_outcomes(a, b[:5])
