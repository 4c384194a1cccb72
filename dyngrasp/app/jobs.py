"""Episodes as jobs: an :class:`EpisodeJob` names everything an episode depends on (scene, configuration, policy,
seed, compute threads), and :func:`run_episode` runs it anywhere (this process, a worker process, a Ray worker)
and returns its record.

An episode's record depends only on its job: the env is reset with the job's seed, a seeded policy is reseeded
with it, torch's thread count is pinned to the job's ``threads``, and nothing reads the wall clock (but a
closed loop with ``latency="measured"``, which charges its detections' wall-clock time in sim time: such a run
is not deterministic). Each worker keeps the env and policy of its last job specification and reuses them for
the next job with the same one (env resets are deterministic), so a worker builds them once per run.

A policy with a ``target_estimate()`` method (the closed loop) also gets its target track scored against the
ground truth (:class:`dyngrasp.app.track_eval.TrackingEval`, the record's ``tracking``); one with
``diagnostics()`` gives its per-stage compute times and counters. Those times are wall clock: they go into the
result's ``timing`` section, never into the ``record``, which stays the same on every executor.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .io import stdout_to_stderr
from .track_eval import TrackingEval

__all__ = ["EpisodeJob", "run_episode", "make_env", "check_env_id", "check_objects", "JobError", "MAX_VIDEO_FRAMES",
           "CLUTTER_KEYS", "pin_threads",
           "compute_summary", "STAGES"]

MAX_VIDEO_FRAMES = 600
CLUTTER_KEYS = ("attempts", "successful_attempts", "num_objects", "remaining", "knocked_off_count")
#: the stages of a policy's ``diagnostics()["stage_ms"]``, in the order they are reported
STAGES = ("detect", "track", "select", "control", "cycle", "detect_cycle")


class JobError(ValueError):
    """A bad job: unknown env, policy or option, or a bad configuration override."""


@dataclass(frozen=True)
class EpisodeJob:
    """One episode: ``gym.make(env_id, **overrides)``, ``reset(seed=seed)``, ``policy`` with ``policy_options``
    until the episode ends. ``threads``: torch's thread count in the worker. ``video``: write the episode's
    ``rgb_array`` frames (at most :data:`MAX_VIDEO_FRAMES`) to this file; rendering does not change the
    episode. ``render``: make the env with ``render_mode="rgb_array"`` (set on every job of a run that records
    a video, so that the worker builds one env and policy for all of them, not one for the video's job)."""

    env_id: str
    seed: int
    policy: str = "expert"
    policy_options: dict[str, Any] = field(default_factory=dict)
    overrides: dict[str, Any] = field(default_factory=dict)
    threads: int = 1
    video: str | None = None
    render: bool = False

    def __post_init__(self) -> None:
        if self.video and not self.render:
            raise ValueError("an EpisodeJob with a video needs render=True")

    def spec(self) -> str:
        """What the worker's env and policy depend on (everything but the seed and the video), as text."""
        d = asdict(self)
        d.pop("seed")
        d.pop("video")
        return json.dumps(d, sort_keys=True, default=str)


def pin_threads(n: int) -> None:
    """Pin torch's intra-op thread count (and so ONNX Runtime's, which follows it) for this process."""
    import torch

    if torch.get_num_threads() != n:
        torch.set_num_threads(n)


def check_env_id(env_id: str) -> None:
    """Raise :class:`JobError` naming the valid ids when ``env_id`` is not a dyngrasp scene."""
    import envs

    if env_id not in envs.ENV_IDS:
        raise JobError(f"unknown env {env_id!r}; valid envs: {', '.join(envs.ENV_IDS)}")


def check_objects(overrides: dict[str, Any] | None) -> None:
    """Raise :class:`JobError` when the ``objects`` override is neither a catalogue split nor a folder the
    catalogue can load (a missing or empty folder, a broken mesh: the message names the file). Loads the folder's
    meshes once, in this process, so that a bad one fails before any worker starts."""
    src = (overrides or {}).get("objects")
    if not isinstance(src, str):
        return  # the default, or a non-string the env's configuration check refuses
    from ..objects import SPLITS, catalogue

    if src in SPLITS:
        return
    try:
        catalogue(src)
    except (ValueError, OSError) as e:
        raise JobError(str(e).strip("'\"")) from None


def make_env(env_id: str, overrides: dict[str, Any] | None = None, render_mode: str | None = None) -> Any:
    """``gym.make(env_id, render_mode=..., **overrides)``; unknown ids and bad configuration raise
    :class:`JobError`."""
    import gymnasium as gym

    import envs

    check_env_id(env_id)
    if overrides and "render_mode" in overrides:
        raise JobError("render_mode cannot be overridden here (use --video for rgb_array frames)")
    try:
        with stdout_to_stderr():
            return gym.make(env_id, render_mode=render_mode, **(overrides or {}))
    except envs.ConfigError as e:
        raise JobError(f"bad configuration for {env_id}: {e}") from None


class _Worker:
    """The env and policy of the last job specification this process ran."""

    spec: str | None = None
    env: Any = None
    policy: Any = None
    policy_config: dict[str, Any] = {}

    @classmethod
    def get(cls, job: EpisodeJob) -> tuple[Any, Any, dict[str, Any]]:
        spec = job.spec()
        if spec != cls.spec:
            cls.close()
            import policies
            from dyngrasp.registry import OptionError, resolved_config

            pin_threads(job.threads)
            env = make_env(job.env_id, job.overrides, render_mode="rgb_array" if job.render else None)
            try:
                opts = policies.POLICIES.options(job.policy, job.policy_options)
                policy = policies.make_policy(job.policy, env, seed=job.seed, options=opts)
            except OptionError as e:
                env.close()
                raise JobError(str(e)) from None
            pin_threads(job.threads)  # a detector may have set its own count
            cls.spec, cls.env, cls.policy = spec, env, policy
            cls.policy_config = {**resolved_config(job.policy, opts, policy), "threads": job.threads}
        return cls.env, cls.policy, cls.policy_config

    @classmethod
    def close(cls) -> None:
        if cls.env is not None:
            cls.env.close()
        cls.spec, cls.env, cls.policy, cls.policy_config = None, None, None, {}


def _plain(v: Any) -> Any:
    """numpy scalars -> Python scalars."""
    return v.item() if hasattr(v, "item") and getattr(v, "ndim", 1) == 0 else v


def episode_record(seed: int, info: dict, steps: int, ret: float) -> dict[str, Any]:
    """The record of an ended episode: seed, success, failure, sim time (s), steps, return and, in clutter,
    the attempt counts (:data:`CLUTTER_KEYS`)."""
    rec: dict[str, Any] = {
        "seed": int(seed),
        "success": bool(info.get("success", False)),
        "failure": str(info.get("failure", "") or ""),
        "time": float(info.get("time", math.nan)),
        "steps": int(steps),
        "return": float(ret),
    }
    if "attempts" in info:
        for k in CLUTTER_KEYS:
            v = info.get(k)
            if isinstance(_plain(v), (int, float)) and not isinstance(v, bool):
                rec[k] = int(_plain(v))
    return rec


class _Video:
    def __init__(self, path: str, fps: float) -> None:
        import imageio.v2 as imageio

        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.frames = 0
        if Path(path).suffix.lower() in (".mp4", ".mov", ".mkv", ".avi"):
            self.writer = imageio.get_writer(path, fps=fps, macro_block_size=8, quality=7)
        else:
            self.writer = imageio.get_writer(path, fps=fps)

    def add(self, frame: Any) -> None:
        if frame is not None and self.frames < MAX_VIDEO_FRAMES:
            self.writer.append_data(frame)
            self.frames += 1


def _percentile(xs: list[float], q: float) -> float:
    """The ``q``-th percentile (0..100) of non-empty ``xs``, linear between order statistics (NumPy's default)."""
    ys = sorted(xs)
    pos = (len(ys) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(ys) - 1)
    return ys[lo] + (ys[hi] - ys[lo]) * (pos - lo)


def compute_summary(stage_ms: Any) -> dict[str, dict[str, Any]]:
    """``{stage: {"p50", "p95", "count"}}`` of per-cycle wall-clock times (ms) by stage (a mapping of lists); the
    stages of :data:`STAGES` first, then any others; a stage without samples gets None percentiles."""
    out: dict[str, dict[str, Any]] = {}
    if not isinstance(stage_ms, dict):
        return out
    for name in [*[k for k in STAGES if k in stage_ms], *sorted(k for k in stage_ms if k not in STAGES)]:
        xs = [float(x) for x in (stage_ms[name] or ()) if x is not None and math.isfinite(float(x))]
        out[str(name)] = ({"p50": _percentile(xs, 50.0), "p95": _percentile(xs, 95.0), "count": len(xs)} if xs
                          else {"p50": None, "p95": None, "count": 0})
    return out


def _timing(diag: Any) -> tuple[dict[str, Any], dict[str, int]]:
    """The ``timing`` section of a policy's ``diagnostics()`` (``compute_ms`` summary and the raw ``stage_ms``,
    ms rounded to 1 us, for exact pooled percentiles across episodes) and its counters."""
    if not isinstance(diag, dict):
        return {}, {}
    raw = diag.get("stage_ms") or {}
    stage_ms = {str(k): [round(float(x), 3) for x in (v or ()) if x is not None and math.isfinite(float(x))]
                for k, v in (raw.items() if isinstance(raw, dict) else ())}
    counts = {str(k): int(_plain(v)) for k, v in (diag.get("counts") or {}).items()
              if isinstance(_plain(v), (int, float)) and not isinstance(v, bool)}
    return {"compute_ms": compute_summary(stage_ms), "stage_ms": stage_ms}, counts


def run_episode(job: EpisodeJob) -> dict[str, Any]:
    """Run one episode; returns ``{"record": episode_record(...), "env_config": the resolved env config,
    "policy_config": the policy's resolved configuration}`` (all JSON-able).

    With a policy that has ``target_estimate()``, the record also holds ``tracking``
    (:meth:`TrackingEval.summary`: each estimate, made from the observation at sim time t, is scored against the
    info at t, i.e. the info before the step). With one that has ``diagnostics()``, the record holds its
    ``policy_counts`` and the result a ``timing`` section: ``compute_ms`` (per stage p50, p95 in ms of wall
    clock and the number of cycles) and ``stage_ms`` (the raw per-cycle times, ms). ``timing`` depends on the
    machine: it is kept out of the record."""
    env, policy, policy_config = _Worker.get(job)
    u = env.unwrapped
    cfg = u.cfg
    max_steps = 10 * int(math.ceil(cfg.task.time_limit * cfg.sim.control_hz)) + 100
    if hasattr(policy, "seed"):
        policy.seed(job.seed)
    obs, info = env.reset(seed=job.seed)
    policy.reset(obs, info)
    estimate = getattr(policy, "target_estimate", None)
    tracking = TrackingEval() if callable(estimate) else None
    video = _Video(job.video, u.metadata.get("render_fps", cfg.sim.control_hz)) if job.video else None
    try:
        if video is not None:
            video.add(env.render())
        steps, ret = 0, 0.0
        while True:
            action = policy.act(obs, info)
            if tracking is not None:
                tracking.add(info, estimate())  # the info of the observation the action was computed from
            obs, reward, terminated, truncated, info = env.step(action)
            steps += 1
            ret += float(reward)
            if video is not None:
                video.add(env.render())
            if terminated or truncated:
                break
            if steps >= max_steps:
                raise RuntimeError(f"{job.env_id} episode (seed {job.seed}) did not end in {max_steps} steps")
    finally:
        if video is not None:
            video.writer.close()
    record = episode_record(job.seed, info, steps, ret)
    out: dict[str, Any] = {"record": record, "env_config": cfg.to_dict(), "policy_config": policy_config}
    if tracking is not None:
        record["tracking"] = tracking.summary()
    diagnostics = getattr(policy, "diagnostics", None)
    if callable(diagnostics):
        timing, counts = _timing(diagnostics())
        record["policy_counts"] = counts
        out["timing"] = timing
    return out
