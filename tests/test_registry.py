"""Registries: typed option dataclasses checked generically; detectors and policies by name; resolved configs."""

import inspect
from dataclasses import dataclass, field, fields
from typing import Literal

import numpy as np
import pytest

from dyngrasp.detection.registry import DETECTORS, detector_config, make_detector
from dyngrasp.panda import MAX_OPENING, STATE_SIZE, RobotState
from dyngrasp.registry import NoOptions, OptionError, Registry, parse_options, resolved_config


@dataclass(frozen=True)
class _Opts:
    speed: float = field(default=0.1, metadata={"range": (0.0, 1.0)})
    count: int = 3
    mode: Literal["a", "b"] = "a"
    name: str | None = None
    pair: tuple[float, float] = (0.0, 1.0)
    extra: dict | None = None


def test_parse_options_converts_and_checks():
    o = parse_options(_Opts, {"speed": 1, "pair": [2, 3], "name": "x"})
    assert o.speed == 1.0 and isinstance(o.speed, float) and o.pair == (2.0, 3.0) and o.name == "x"
    assert parse_options(_Opts, None) == _Opts()
    assert parse_options(_Opts, o) == o
    for given, match in [({"speed": 2.0}, r"speed of thing must be in \[0.0, 1.0\], got 2.0"),
                         ({"speed": "fast"}, "speed of thing must be float"),
                         ({"speed": True}, "speed of thing must be float"),
                         ({"speed": float("nan")}, "speed of thing must be float"),
                         ({"count": 2.5}, "count of thing must be int"),
                         ({"mode": "c"}, "mode of thing must be one of 'a', 'b'"),
                         ({"pair": [1.0]}, "pair of thing must be tuple"),
                         ({"extra": 3}, "extra of thing must be dict or null"),
                         ({"speedy": 1}, "unknown option 'speedy' for thing; valid options: speed, count")]:
        with pytest.raises(OptionError, match=match):
            parse_options(_Opts, given, "thing")
    with pytest.raises(OptionError, match="must be a mapping"):
        parse_options(_Opts, [1, 2], "thing")


def test_registry_names_make_and_errors():
    r = Registry("widget")
    r.register("plain", NoOptions, lambda o, **kw: ("plain", o, kw))
    r.register("fast", _Opts, lambda o, **kw: ("fast", o, kw), secret=True)
    assert list(r) == ["plain", "fast"] and r.names(secret=False) == ("plain",) and "fast" in r
    assert r.make("fast", {"count": 5}, seed=1) == ("fast", _Opts(count=5), {"seed": 1})
    with pytest.raises(OptionError, match="unknown widget 'slow'; valid widgets: plain, fast"):
        r.make("slow")
    with pytest.raises(ValueError, match="already registered"):
        r.register("plain", NoOptions, lambda o: o)
    with pytest.raises(TypeError, match="dataclass"):
        r.register("bad", dict, lambda o: o)


@pytest.mark.parametrize("name, module, cls", [
    ("oracle", "dyngrasp.detection.oracle", "OracleDetector"),
    ("random", "dyngrasp.detection.random_detector", "RandomDetector"),
    ("heuristic", "dyngrasp.detection.heuristic", "HeuristicDetector"),
    ("rngnet", "dyngrasp.rngnet.detector", "RNGNetDetector"),
    ("cgn", "dyngrasp.detection.cgn", "CGNDetector"),
])
def test_detector_options_match_the_constructors(name, module, cls):
    """Every option is a constructor argument with the same default (threads: None = as the caller pinned)."""
    import importlib

    sig = inspect.signature(getattr(importlib.import_module(module), cls))
    for f in fields(DETECTORS.entry(name).options):
        assert f.name in sig.parameters, f.name
        if f.name != "threads":
            assert sig.parameters[f.name].default == f.default, f.name


def test_make_detector_and_resolved_config():
    with pytest.raises(OptionError, match="unknown option 'checkpoint' for detector 'heuristic'"):
        make_detector("heuristic", {"checkpoint": "panda"})
    with pytest.raises(OptionError, match=r"num_centers of detector 'rngnet' must be in \[1, 4096\]"):
        make_detector("rngnet", {"num_centers": 0})
    det = make_detector("rngnet", {"checkpoint": "panda-kd", "num_centers": 32, "backend": "eager"})
    cfg = detector_config("rngnet", det, {"checkpoint": "panda-kd", "num_centers": 32, "backend": "eager"})
    assert cfg["options"]["num_centers"] == 32 and cfg["resolved"]["backend"] == "eager"
    assert cfg["resolved"]["checkpoint"].endswith("rngnet_panda_kd.pt")
    assert len(cfg["resolved"]["checkpoint_sha256"]) == 64
    assert resolved_config("x", NoOptions()) == {"name": "x", "options": {}}
    assert DETECTORS.names(privileged=False) == ("random", "heuristic", "rngnet", "cgn")


def test_robot_state_layout_round_trip():
    v = np.arange(STATE_SIZE, dtype=np.float32) / 10
    s = RobotState.from_obs(v)
    assert np.allclose(s.q, v[:7]) and np.allclose(s.dq, v[7:14]) and np.allclose(s.ee_position, v[14:17])
    assert np.allclose(s.ee_quaternion, v[17:21]) and s.width == pytest.approx(v[21]) and s.wrist == pytest.approx(v[6])
    assert np.array_equal(s.to_array(), v)
    with pytest.raises(ValueError, match=f"{STATE_SIZE} values"):
        RobotState.from_obs(v[:-1])
    assert MAX_OPENING == 0.08
