"""Perception latency charged in simulation time (simulator-free).

Without it the simulated world waits while the policy computes: a detection that takes 60 ms of wall clock costs
0 s of sim time. :class:`LatencyModel` charges it instead. A frame captured at sim time ``stamp`` reaches the
detector at ``stamp + sensor_s`` (or when the policy gets it, if later: a camera that already delivers frames late,
``latency_steps``, is not charged twice), its detection takes ``compute`` seconds, and the result becomes available
at the first control step at or after that time. One detection runs at a time: frames that arrive while one is
computing are skipped (counted), so the model charges the detector's throughput (at most ``1 / compute`` detections
per second) as well as its delay.

    from dyngrasp.latency import LATENCIES
    lat = LATENCIES.make("sim-time", {"sensor_s": 0.03, "compute": "auto"}, dt=env_dt, detector=det.resolved())
    # every control step, at sim time now:
    if frame is not None and lat.submit(frame.stamp, now):
        t0 = time.perf_counter()
        grasps = detector.detect(frame)
        lat.complete(grasps, time.perf_counter() - t0)           # wall-clock seconds (used by compute="measured")
    for r in lat.ready(now):                                     # the results whose release time has come
        tracks = tracker.update(candidates(r.result, r.stamp), r.stamp)   # stamped at capture time
    target = tracker.predict(track_id, now)                      # the tracker bridges the latency

``compute``: a number of seconds (fixed, deterministic); ``"auto"``: the reference time of the detector's
configuration in :data:`REFERENCE_COMPUTE_MS` (deterministic; measured on the 2-core machine of
``docs/benchmarks/rngnet-speed.md``); ``"measured"``: the wall-clock time each detection took in this run (not
deterministic: it depends on the machine and its load). Times are seconds of sim time unless a name says ms.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import PurePath
from typing import Any, Literal, NamedTuple

from .registry import Registry

__all__ = ["LatencyOptions", "LatencyModel", "Released", "MissingReferenceError", "REFERENCE_COMPUTE_MS",
           "reference_key", "reference_compute_s", "LATENCIES"]

ReferenceKey = tuple[str, str, str, int, int]  # (detector, checkpoint, backend, patch size S, centres)

#: Reference compute time (ms per frame: kernels on, kernels off) of a detector configuration, keyed by
#: :func:`reference_key`. Only numbers printed in the "Reference times" section of docs/benchmarks/rngnet-speed.md
#: (one run of 2026-12-18, 17:40 UTC: 2 cores of an AMD EPYC with AVX2, 2 threads, a 640x360 frame, 48 centres, median
#: of 16 frames; the "total" column, "on / off" = dyngrasp.kernels compiled / NumPy). The page says how much the
#: machine varies between runs (up to 20 %). Add a row only from a measurement on that machine.
REFERENCE_COMPUTE_MS: dict[ReferenceKey, tuple[float, float]] = {
    ("rngnet", "panda", "torchscript", 32, 48): (74.0, 159.0),
    ("rngnet", "panda", "onnx", 32, 48): (50.9, 104.6),  # its auto backend
    ("rngnet", "panda", "onnx-int8", 32, 48): (35.1, 73.2),
    ("rngnet", "panda", "torchscript", 64, 48): (202.3, 230.1),
    ("rngnet", "panda", "onnx", 64, 48): (164.1, 194.0),
    ("rngnet", "panda", "onnx-int8", 64, 48): (109.3, 140.6),
    ("rngnet", "panda-kd", "torchscript", 32, 48): (27.2, 77.6),
    ("rngnet", "panda-kd", "onnx", 32, 48): (25.5, 64.2),
    ("rngnet", "panda-kd", "onnx-int8", 32, 48): (21.8, 55.1),  # its auto backend: the default detector
    ("rngnet", "panda-kd", "torchscript", 64, 48): (60.2, 89.7),
    ("rngnet", "panda-kd", "onnx", 64, 48): (61.3, 89.6),
    ("rngnet", "panda-kd", "onnx-int8", 64, 48): (49.4, 76.5),
    ("rngnet", "panda-fast-64", "torchscript", 64, 48): (81.1, 173.1),
    ("rngnet", "panda-fast-64", "onnx", 64, 48): (62.0, 125.3),
    ("rngnet", "panda-fast-64", "onnx-int8", 64, 48): (50.6, 92.4),  # its auto backend
}
_REFERENCE_SOURCE = ("docs/benchmarks/rngnet-speed.md, Reference times (2026-12-18; 2 cores AMD EPYC AVX2, 2 threads, "
                     "48 centres)")

#: file names of the checkpoints shipped in dyngrasp/rngnet/checkpoints/ (dyngrasp.rngnet.detector's
#: SHIPPED_CHECKPOINTS, repeated here so that this module does not import torch; tests/test_latency.py compares them)
_SHIPPED_FILES = {"rngnet_panda.pt": "panda", "rngnet_panda_fast64.pt": "panda-fast-64",
                  "rngnet_panda_kd.pt": "panda-kd"}
_DEFAULT_CHECKPOINT = "panda-kd"  # the detector's DEFAULT_CHECKPOINT (tests/test_latency.py compares them)
_EPS = 1e-6  # fraction of a control step: a time this close to a step counts as that step (float rounding)


class MissingReferenceError(ValueError):
    """``compute="auto"`` for a configuration without a reference time (or without a detector to look up)."""


# ---------------------------------------------------------------------- reference table
def _checkpoint_name(value: Any) -> str:
    """The shipped name of a checkpoint (``panda``, ...) given as that name or as the path of a shipped file
    (``.../rngnet/checkpoints/rngnet_panda_kd.pt``); any other path stays as given (and has no reference)."""
    if value is None:
        return _DEFAULT_CHECKPOINT
    s = str(value)
    if s in _SHIPPED_FILES.values():
        return s
    p = PurePath(s)
    if p.name in _SHIPPED_FILES and p.parent.name == "checkpoints" and p.parent.parent.name == "rngnet":
        return _SHIPPED_FILES[p.name]
    return s


def reference_key(detector_resolved: Mapping[str, Any], detector: str = "rngnet") -> ReferenceKey:
    """The :data:`REFERENCE_COMPUTE_MS` key (detector, checkpoint, backend, patch size, centres) of a detector:
    ``detector_resolved`` is its ``resolved()`` dict (then ``detector`` names it) or a
    :func:`~dyngrasp.registry.resolved_config` record (``{"name", "options", "resolved"}``, which names it).
    Raises :class:`MissingReferenceError` when a field is missing or the backend is still ``auto``."""
    d: Mapping[str, Any] = detector_resolved
    if isinstance(d.get("resolved"), Mapping):
        detector = str(d.get("name", detector))
        d = d["resolved"]
    missing = [k for k in ("checkpoint", "backend", "patch_size", "num_centers") if k not in d]
    if missing:
        raise MissingReferenceError(f"cannot build a latency reference key: the detector's resolved() has no "
                                    f"{', '.join(missing)} (got {', '.join(d) or 'nothing'})")
    if d["backend"] == "auto":
        raise MissingReferenceError("the backend is 'auto': pass the detector's resolved() (the backend it chose)")
    return (detector, _checkpoint_name(d["checkpoint"]), str(d["backend"]), int(d["patch_size"]),
            int(d["num_centers"]))


def reference_compute_s(key: ReferenceKey, kernels: bool | None = None) -> float:
    """The reference compute time (s per detection) of ``key``, with the compiled CPU stages (``kernels`` True)
    or their NumPy references (False; None: as this process runs them, :data:`dyngrasp.kernels.ENABLED`).
    A key not in :data:`REFERENCE_COMPUTE_MS` raises :class:`MissingReferenceError` saying how to measure it."""
    key = tuple(key)  # type: ignore[assignment]
    if kernels is None:
        from . import kernels as _kernels

        kernels = _kernels.ENABLED
    try:
        on, off = REFERENCE_COMPUTE_MS[key]
    except KeyError:
        same = [k for k in REFERENCE_COMPUTE_MS if k[:2] == key[:2]]
        known = (f"known for {key[0]} {key[1]}: " + "; ".join(f"{k[2]} S={k[3]} {k[4]} centres" for k in same)
                 if same else "checkpoints with reference times: " + ", ".join(
                     sorted({f"{k[0]} {k[1]}" for k in REFERENCE_COMPUTE_MS})))
        raise MissingReferenceError(
            f"no reference compute time for (detector, checkpoint, backend, patch size, centres) = {key!r} in "
            f"dyngrasp.latency.REFERENCE_COMPUTE_MS ({known}). Measure it on the reference machine (2 cores, "
            f"2 threads) with `python benchmarks/rngnet_speed.py --checkpoint CHECKPOINT --backends BACKEND --sizes S "
            f"--repeats 16` (it times 48 centres) and pass compute=SECONDS, or use compute='measured' (this run's "
            f"wall clock: not deterministic)") from None
    return (on if kernels else off) / 1000.0


# ---------------------------------------------------------------------- options
@dataclass(frozen=True)
class LatencyOptions:
    """Options of :class:`LatencyModel` (seconds of sim time; the control step ``dt`` comes from the context)."""

    sensor_s: float = field(default=0.0, metadata={
        "range": (0.0, math.inf), "help": "s: capture to the detector (transport, exposure); not added to a delay the "
                                          "camera already applies"})
    compute: float | Literal["auto", "measured"] = field(default="auto", metadata={
        "range": (0.0, math.inf), "help": "s per detection, or auto (the detector's reference time on the 2-core "
                                          "machine, REFERENCE_COMPUTE_MS) or measured (this run's wall clock)"})

    def __post_init__(self) -> None:
        s = self.sensor_s
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not math.isfinite(s) or s < 0:
            raise ValueError(f"sensor_s must be a finite number of seconds >= 0, got {s!r}")
        object.__setattr__(self, "sensor_s", float(s))
        c = self.compute
        if isinstance(c, str):
            if c not in ("auto", "measured"):
                raise ValueError(f"compute must be 'auto', 'measured' or seconds >= 0, got {c!r}")
        elif isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c) or c < 0:
            raise ValueError(f"compute must be 'auto', 'measured' or a finite number of seconds >= 0, got {c!r}")
        else:
            object.__setattr__(self, "compute", float(c))


class Released(NamedTuple):
    """A detection whose result is available: ``result`` (what was passed to ``complete``), ``stamp`` (s, the
    capture time of its frame: update the tracker with it), ``release`` (s, the control step it became available
    at), ``compute_s`` (s charged) and ``measured_s`` (the wall-clock seconds passed to ``complete``, or None)."""

    result: Any
    stamp: float
    release: float
    compute_s: float
    measured_s: float | None


def _time(v: Any, what: str) -> float:
    try:
        t = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number of seconds, got {v!r}") from None
    if not math.isfinite(t):
        raise ValueError(f"{what} must be finite, got {v!r}")
    return t


# ---------------------------------------------------------------------- the model
class LatencyModel:
    """Charges sensor and compute latency in sim time, at control-step resolution, one detection at a time.

    ``dt`` (s): the control step; ``submit`` and ``ready`` are called at control steps (sim times ``now`` a whole
    number of steps apart). ``detector``: for ``compute="auto"``, the detector's ``resolved()`` dict, its
    ``resolved_config`` record or a ready :func:`reference_key` tuple. ``kernels``: which column of the reference
    table (None: as this process runs, :data:`dyngrasp.kernels.ENABLED`).

    Protocol, per frame the policy receives at step ``now``: ``submit(stamp, now)``; when it returns True, run the
    detector and call ``complete(result, wall_s)`` before the next ``submit``. The frame reaches the detector at
    ``arrival = max(now, stamp + sensor_s)``; it is skipped (``skipped`` += 1) when that is before the running
    detection ends. A started detection ends at ``arrival + compute`` and is released at the first control step at
    or after its end; ``ready(now)`` returns the released ones in order. Zero latency releases on the same step.
    """

    def __init__(self, options: LatencyOptions | None = None, *, dt: float,
                 detector: Mapping[str, Any] | tuple | None = None, kernels: bool | None = None,
                 **context: Any) -> None:
        """``context`` (the registry's seed, scene, ...) is accepted and unused: the model has no randomness."""
        self.options = options if options is not None else LatencyOptions()
        self.dt = _time(dt, "dt")
        if self.dt <= 0:
            raise ValueError(f"dt must be > 0 s (the control step), got {dt!r}")
        c = self.options.compute
        self.reference_key: ReferenceKey | None = None
        self.kernels: bool | None = None
        if c == "auto":
            if detector is None:
                raise MissingReferenceError("compute='auto' needs the detector (detector=its resolved() dict) to look "
                                            "up its reference time; or pass compute=SECONDS or compute='measured'")
            key = tuple(detector) if isinstance(detector, tuple) else reference_key(detector)
            if kernels is None:
                from . import kernels as _kernels

                kernels = _kernels.ENABLED
            self.kernels = bool(kernels)
            self._compute: float | None = reference_compute_s(key, self.kernels)  # type: ignore[arg-type]
            self.reference_key = key  # type: ignore[assignment]
            self.mode = "auto"
        elif c == "measured":
            self._compute = None
            self.mode = "measured"
        else:
            self._compute = float(c)
            self.mode = "fixed"
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """A new episode: nothing in flight or queued, counters at 0, the clock forgotten."""
        self._now: float | None = None
        self._last_stamp: float | None = None
        self._pending: tuple[float, float, float] | None = None  # (stamp, arrival, now) of a started detection
        self._busy_until = -math.inf
        self._queue: list[Released] = []
        self.started = 0
        self.skipped = 0
        self.completed = 0
        self._measured_sum = 0.0
        self._measured_max = 0.0

    @property
    def busy(self) -> bool:
        """Whether a detection is computing at the latest ``now`` given (or was started and not completed)."""
        if self._pending is not None:
            return True
        return self._now is not None and self._now < self._busy_until - _EPS * self.dt

    @property
    def busy_until(self) -> float:
        """Sim time (s) at which the latest detection ends (-inf before the first)."""
        return self._busy_until

    @property
    def compute_s(self) -> float | None:
        """Seconds charged per detection (None for ``measured``: each detection's own wall clock)."""
        return self._compute

    def _advance(self, now: Any) -> float:
        now = _time(now, "now")
        if self._now is not None and now < self._now - _EPS * self.dt:
            raise ValueError(f"now={now!r} s goes backwards (last call at {self._now!r} s)")
        self._now = max(now, self._now) if self._now is not None else now
        return now

    def _step_at_or_after(self, t: float, base: float) -> float:
        """The first control step (``base + k dt``, k >= 0) at or after sim time ``t``."""
        k = max(0, math.ceil((t - base) / self.dt - _EPS))
        return base + k * self.dt

    # ------------------------------------------------------------------ protocol
    def submit(self, stamp: float, now: float) -> bool:
        """Offer the frame captured at ``stamp`` (s), received at control step ``now`` (s); True: start its
        detection now (then call :meth:`complete`), False: skipped, the detector is busy when it arrives."""
        if self._pending is not None:
            raise RuntimeError(f"the detection started on the frame of {self._pending[0]!r} s was not completed: "
                               "call complete() before the next submit()")
        stamp = _time(stamp, "stamp")
        now = self._advance(now)
        if stamp > now + _EPS * self.dt:
            raise ValueError(f"frame stamp {stamp!r} s is after now={now!r} s (stamps are capture times)")
        if self._last_stamp is not None and stamp < self._last_stamp:
            raise ValueError(f"frame stamp {stamp!r} s goes backwards (last frame at {self._last_stamp!r} s)")
        self._last_stamp = stamp
        arrival = max(now, stamp + self.options.sensor_s)
        if arrival < self._busy_until - _EPS * self.dt:
            self.skipped += 1
            return False
        self._pending = (stamp, arrival, now)
        self.started += 1
        return True

    def complete(self, result: Any, compute_s: float | None = None) -> Released:
        """Finish the detection :meth:`submit` started: ``result`` is what :meth:`ready` hands back, ``compute_s``
        the wall-clock seconds it took (required for ``measured``, recorded otherwise). Returns its record (the
        release time is known now; the result is withheld until then)."""
        if self._pending is None:
            raise RuntimeError("complete() without a started detection: call submit() first (and only when it "
                               "returns True)")
        measured = None
        if compute_s is not None:
            measured = _time(compute_s, "compute_s")
            if measured < 0:
                raise ValueError(f"compute_s must be >= 0 s, got {compute_s!r}")
        if self._compute is not None:
            charged = self._compute
        elif measured is None:
            raise ValueError("compute='measured' needs the wall-clock seconds of the detection: complete(result, "
                             "compute_s)")
        else:
            charged = measured
            self._measured_sum += measured
            self._measured_max = max(self._measured_max, measured)
        stamp, arrival, base = self._pending
        end = arrival + charged
        rec = Released(result, stamp, self._step_at_or_after(end, base), charged, measured)
        self._pending = None
        self._busy_until = end
        self._queue.append(rec)
        self.completed += 1
        return rec

    def ready(self, now: float) -> list[Released]:
        """The detections released at or before control step ``now`` (s) and not yet returned, oldest first."""
        now = self._advance(now)
        due = now + _EPS * self.dt
        out = [r for r in self._queue if r.release <= due]
        self._queue = [r for r in self._queue if r.release > due]
        return out

    def pending(self) -> list[Released]:
        """Completed detections not yet released (their ``release`` is in the future)."""
        return list(self._queue)

    # ------------------------------------------------------------------ records
    def resolved(self) -> dict[str, Any]:
        """The latency used (for :func:`~dyngrasp.registry.resolved_config`): ``sensor_s``, ``compute_s`` per
        detection (s; for ``measured`` the mean so far, None before the first), ``mode`` (fixed, auto, measured),
        ``deterministic`` (False for measured: it is this run's wall clock), ``dt`` and, for auto, the reference
        key, kernel column and source."""
        out: dict[str, Any] = {"sensor_s": self.options.sensor_s, "compute_s": self._compute, "mode": self.mode,
                               "deterministic": self.mode != "measured", "dt": self.dt}
        if self.mode == "auto":
            out.update(reference_key=list(self.reference_key or ()), kernels="on" if self.kernels else "off",
                       reference=_REFERENCE_SOURCE)
        elif self.mode == "measured":
            n = self.completed
            out.update(compute_s=self._measured_sum / n if n else None, compute_max_s=self._measured_max if n else None,
                       detections=n, note="wall clock of this run's detections: not deterministic (depends on the "
                                          "machine and its load)")
        return out

    def stats(self) -> dict[str, int]:
        """Counters of this episode: detections ``started``, ``completed``, frames ``skipped`` (detector busy)."""
        return {"started": self.started, "completed": self.completed, "skipped": self.skipped}


# ---------------------------------------------------------------------- registry
LATENCIES: Registry[LatencyModel] = Registry("latency")
LATENCIES.register("sim-time", LatencyOptions, LatencyModel,
                   doc="sensor + compute latency charged in sim time at control-step resolution, one detection at "
                       "a time (frames arriving while busy are skipped)")
