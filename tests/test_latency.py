"""dyngrasp.latency: sensor + compute latency charged in sim time, at control-step resolution, one detection at a
time; the reference table of compute times and where its numbers come from."""

import ast
import math
import re
from pathlib import Path

import pytest

from dyngrasp.latency import (
    LATENCIES,
    REFERENCE_COMPUTE_MS,
    LatencyModel,
    LatencyOptions,
    MissingReferenceError,
    reference_compute_s,
    reference_key,
)
from dyngrasp.registry import OptionError

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_NAMES = ("panda", "panda-kd", "panda-fast-64")


def _model(sensor: float = 0.0, compute: float | str = 0.0, dt: float = 0.05, **kw) -> LatencyModel:
    return LatencyModel(LatencyOptions(sensor_s=sensor, compute=compute), dt=dt, **kw)


def _resolved(checkpoint: str, backend: str, patch_size: int, num_centers: int = 48) -> dict:
    """What RNGNetDetector.resolved() reports (the fields the key uses, a shipped checkpoint's installed path)."""
    path = f"/site-packages/dyngrasp/rngnet/checkpoints/{checkpoint}"
    return {"checkpoint": path, "checkpoint_sha256": "0" * 64, "backend": backend, "patch_size": patch_size,
            "num_centers": num_centers, "center_mode": "auto", "top_k": 10, "torch_threads": 2}


def test_release_at_first_step_at_or_after_sensor_plus_compute():
    for t in (0.0, 0.35, 1.2):  # whole steps of 0.05 s
        m = _model(sensor=0.03, compute=0.05)
        assert m.submit(t, t)
        rec = m.complete("grasps", compute_s=0.123)  # wall clock is recorded, not charged (compute is fixed)
        assert rec.release == pytest.approx(t + 0.1) and rec.stamp == t and rec.compute_s == 0.05
        assert rec.measured_s == 0.123
        assert m.ready(t) == [] and m.ready(t + 0.05) == []
        out = m.ready(t + 0.1)
        assert [(r.result, r.stamp) for r in out] == [("grasps", t)]
        assert m.ready(t + 0.15) == []  # handed out once


def test_a_late_delivered_frame_is_not_charged_the_sensor_twice():
    m = _model(sensor=0.03, compute=0.05)
    assert m.submit(0.0, 0.1)  # the camera delivered it 0.1 s after capture: it arrives now, not at 0.03
    assert m.complete(None).release == pytest.approx(0.15)  # 0.1 + 0.05, not 0.1 + 0.08


def test_zero_latency_releases_on_the_same_step():
    m = _model(sensor=0.0, compute=0.0)
    for k in range(5):
        now = k * 0.05
        assert m.submit(now, now)
        m.complete(k)
        assert [r.result for r in m.ready(now)] == [k]
    assert m.skipped == 0 and m.stats() == {"started": 5, "completed": 5, "skipped": 0}


def test_one_detection_at_a_time_skips_frames_and_caps_throughput():
    dt, compute = 0.01, 0.035
    m = _model(sensor=0.0, compute=compute, dt=dt)
    started, released, offered = [], [], 0
    for k in range(300):  # 3 s, a frame every step
        now = k * dt
        offered += 1
        if m.submit(now, now):
            assert m.busy  # started and not completed yet
            with pytest.raises(RuntimeError, match="complete"):
                m.submit(now, now)
            started.append(now)
            m.complete(k)
        else:
            assert m.busy
        released += m.ready(now)
    gaps = [b - a for a, b in zip(started, started[1:])]
    assert min(gaps) >= compute - 1e-9  # no detection starts while one computes
    assert gaps == pytest.approx([0.04] * len(gaps))  # 0.035 s, then the next frame (steps of 0.01 s)
    assert len(started) / 3.0 <= 1.0 / compute
    assert m.skipped == offered - len(started) == 300 - 75
    assert [r.stamp for r in released] == pytest.approx(started[:len(released)])
    assert all(r.release == pytest.approx(r.stamp + 0.04) for r in released)
    m.reset()
    assert m.skipped == 0 and not m.busy and m.pending() == [] and m.busy_until == -math.inf


def test_a_frame_arriving_after_the_detector_frees_starts():
    m = _model(sensor=0.03, compute=0.05, dt=0.01)
    assert m.submit(0.0, 0.0)
    m.complete("a")                      # busy until 0.08
    assert not m.submit(0.04, 0.04)      # arrives at 0.07: busy
    assert m.submit(0.05, 0.05)          # arrives at 0.08: free
    assert m.complete("b").release == pytest.approx(0.13)
    assert m.skipped == 1


def test_measured_uses_the_wall_clock_and_is_not_deterministic():
    m = _model(sensor=0.01, compute="measured", dt=0.01)
    assert m.submit(0.0, 0.0)
    with pytest.raises(ValueError, match="compute_s"):
        m.complete("x")
    m = _model(sensor=0.01, compute="measured", dt=0.01)
    assert m.submit(0.0, 0.0)
    assert m.complete("x", compute_s=0.042).release == pytest.approx(0.06)
    r = m.resolved()
    assert r["mode"] == "measured" and r["deterministic"] is False and "not deterministic" in r["note"]
    assert r["compute_s"] == pytest.approx(0.042) and r["detections"] == 1
    fixed = _model(compute=0.02).resolved()
    assert fixed["mode"] == "fixed" and fixed["deterministic"] is True and fixed["compute_s"] == 0.02


def test_auto_finds_the_shipped_entries():
    cases = [("rngnet_panda_kd.pt", "onnx-int8", 32, ("rngnet", "panda-kd", "onnx-int8", 32, 48), 0.0218),
             ("rngnet_panda_fast64.pt", "onnx-int8", 64, ("rngnet", "panda-fast-64", "onnx-int8", 64, 48), 0.0506),
             ("rngnet_panda.pt", "onnx", 32, ("rngnet", "panda", "onnx", 32, 48), 0.0509)]
    for file, backend, size, key, seconds in cases:
        d = _resolved(file, backend, size)
        assert reference_key(d) == key
        assert reference_key({"name": "rngnet", "options": {}, "resolved": d}) == key  # a resolved_config record
        assert reference_compute_s(key, kernels=True) == pytest.approx(seconds)
        m = _model(sensor=0.0, compute="auto", dt=0.01, detector=d, kernels=True)
        r = m.resolved()
        assert r["mode"] == "auto" and r["deterministic"] is True and r["compute_s"] == pytest.approx(seconds)
        assert r["reference_key"] == list(key) and r["kernels"] == "on" and "rngnet-speed.md" in r["reference"]
    assert reference_compute_s(("rngnet", "panda-kd", "onnx-int8", 32, 48), kernels=False) == pytest.approx(0.0551)
    made = LATENCIES.make("sim-time", {"sensor_s": 0.03}, dt=0.01, detector=_resolved("rngnet_panda_kd.pt",
                                                                                      "onnx-int8", 32), kernels=True)
    assert made.submit(0.0, 0.0) and made.complete(None).release == pytest.approx(0.06)  # 0.03 + 0.0218: step 6
    # a detector without a named checkpoint is the default one
    assert reference_key({**_resolved("x", "onnx-int8", 32), "checkpoint": None})[1] == "panda-kd"


def test_auto_raises_a_clear_error_for_an_unknown_key():
    with pytest.raises(MissingReferenceError, match=r"panda-kd.*onnx.*96.*rngnet_speed\.py.*compute=SECONDS"):
        _model(compute="auto", detector=_resolved("rngnet_panda_kd.pt", "onnx", 32, num_centers=96))
    with pytest.raises(MissingReferenceError, match="/data/run/model.pt"):  # an own checkpoint is not a shipped one
        reference_compute_s(reference_key({**_resolved("x", "onnx", 32), "checkpoint": "/data/run/model.pt"}))
    with pytest.raises(MissingReferenceError, match="needs the detector"):
        _model(compute="auto")
    with pytest.raises(MissingReferenceError, match="patch_size"):
        reference_key({"checkpoint": "panda", "backend": "onnx", "num_centers": 48})
    with pytest.raises(MissingReferenceError, match="auto"):
        reference_key({"checkpoint": "panda", "backend": "auto", "patch_size": 32, "num_centers": 48})


@pytest.mark.parametrize("bad", [{"sensor_s": -0.01}, {"compute": -0.5}, {"compute": "fast"},
                                 {"compute": math.nan}, {"sensor_s": math.inf}, {"compute": True}])
def test_bad_option_values_raise(bad):
    with pytest.raises(ValueError):
        LatencyOptions(**bad)
    with pytest.raises(OptionError):
        LATENCIES.options("sim-time", bad)


def test_bad_times_raise():
    with pytest.raises(ValueError, match="dt"):
        _model(dt=0.0)
    m = _model(compute=0.01)
    with pytest.raises(ValueError, match="after now"):
        m.submit(0.2, 0.1)
    assert m.submit(0.1, 0.1)
    m.complete(None)
    with pytest.raises(ValueError, match="backwards"):
        m.ready(0.05)
    with pytest.raises(RuntimeError, match="submit"):
        m.complete(None)
    assert LATENCIES.options("sim-time", {"compute": 1}).compute == 1.0


def test_reference_table_is_the_speed_page():
    """Every entry is a row of the reference section of docs/benchmarks/rngnet-speed.md (total ms, kernels on /
    off), and nothing else; the page's older sections are history."""
    text = (ROOT / "docs" / "benchmarks" / "rngnet-speed.md").read_text()
    section = text.split("\n## Reference times", 1)[1].split("\n## ", 1)[0]
    rows: dict = {}
    for line in section.splitlines():
        cells = [c.strip().replace("**", "") for c in line.strip().strip("|").split("|")]
        if len(cells) == 8 and cells[0] in SHIPPED_NAMES and cells[3] == "on / off":
            ck, s, backend, total = cells[0], cells[1], cells[2], cells[7]
        else:
            continue
        on, off = (float(x) for x in total.split(" / "))
        rows[("rngnet", ck, re.sub(r" \(auto\)$", "", backend), int(s), 48)] = (on, off)
    assert rows == REFERENCE_COMPUTE_MS


def test_shipped_checkpoint_files_match_the_detector():
    """latency.py repeats the detector's SHIPPED_CHECKPOINTS and DEFAULT_CHECKPOINT (read from its source: importing
    it loads torch)."""
    import dyngrasp.latency as lat

    src = (ROOT / "dyngrasp" / "rngnet" / "detector.py").read_text()

    def value(name: str):
        node = next(n for n in ast.walk(ast.parse(src)) if isinstance(n, ast.Assign)
                    and any(getattr(t, "id", None) == name for t in n.targets))
        return ast.literal_eval(node.value)

    assert {v: k for k, v in value("SHIPPED_CHECKPOINTS").items()} == lat._SHIPPED_FILES
    assert value("DEFAULT_CHECKPOINT") == lat._DEFAULT_CHECKPOINT
