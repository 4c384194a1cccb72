"""Benchmark runner: roll a policy out in a scene for N seeded episodes and summarise.

Episode ``i`` uses ``env.reset(seed=seed + i)`` (and, for policies with a ``seed``
method such as ``random``, ``policy.seed(seed + i)``), so an episode's outcome depends
only on its own seed. The simulator (``envs``) and the policies are imported lazily,
inside the functions that need them.
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import re
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import yaml

from .evaluation.stats import summarize

__all__ = [
    "BenchError",
    "run_episodes",
    "run_sweep",
    "plot_sweep",
    "parse_overrides",
    "parse_policy_options",
    "parse_value",
    "parse_values",
    "merge_overrides",
    "MAX_VIDEO_FRAMES",
]

MAX_VIDEO_FRAMES = 600
CLUTTER_KEYS = ("attempts", "successful_attempts", "num_objects", "remaining", "knocked_off_count")
_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")
_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")


class BenchError(ValueError):
    """A user error in a benchmark request (unknown env or policy, bad override, bad value)."""


# ---------------------------------------------------------------------- overrides
def parse_value(text: str) -> Any:
    """A command-line value as YAML (``0.1`` -> float, ``[1, 2]`` -> list, ``novel`` -> str).

    Numbers in exponent form without a dot (``1e-3``), which YAML 1.1 reads as strings,
    become floats.
    """
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise BenchError(f"cannot parse value {text!r} as YAML: {str(e).splitlines()[0]}") from None
    if isinstance(value, str) and _NUMBER.fullmatch(value.strip()):
        value = float(value)
    return value


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``["conveyor.speed=0.1", "objects=novel"]`` -> ``{"conveyor": {"speed": 0.1}, "objects": "novel"}``.

    Each item is ``KEY=VALUE`` with a dotted key; the value is parsed as YAML
    (:func:`parse_value`). Raises :class:`BenchError` for a malformed item or a key
    given twice.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not _KEY.fullmatch(key):
            raise BenchError(
                f"bad override {item!r}: expected KEY=VALUE with a dotted key, e.g. conveyor.speed=0.1"
            )
        if not text.strip():
            raise BenchError(f"bad override {item!r}: no value after '='")
        value = parse_value(text)
        parts = key.split(".")
        d = out
        for i, p in enumerate(parts[:-1]):
            nxt = d.setdefault(p, {})
            if not isinstance(nxt, dict):
                prefix = ".".join(parts[: i + 1])
                raise BenchError(f"bad override {item!r}: {prefix} was already set to a value")
            d = nxt
        if parts[-1] in d:
            raise BenchError(f"bad override {item!r}: {key} is set more than once")
        d[parts[-1]] = value
    return out


def parse_policy_options(items: Sequence[str]) -> dict[str, Any]:
    """``["grasp_source=planner", "max_tilt_deg=15"]`` -> ``{"grasp_source": "planner", "max_tilt_deg": 15}``.

    Each item is ``NAME=VALUE`` (a plain name, a YAML value, :func:`parse_value`). Raises
    :class:`BenchError` for a malformed item or a name given twice; which names a policy takes
    is checked by :func:`policies.make_policy`."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key):
            raise BenchError(f"bad policy option {item!r}: expected NAME=VALUE, e.g. grasp_source=planner")
        if not text.strip():
            raise BenchError(f"bad policy option {item!r}: no value after '='")
        if key in out:
            raise BenchError(f"bad policy option {item!r}: {key} is set more than once")
        out[key] = parse_value(text)
    return out


def merge_overrides(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Deep merge of two nested override dicts (``over`` wins); the inputs are not modified."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge_overrides(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def parse_values(text: str) -> list[Any]:
    """Sweep values: ``"0.02,0.05,0.1"`` or a YAML list (``"[[0.4, 1.6], [0.2, 2.0]]"``)."""
    text = text.strip()
    if text.startswith("["):
        values = parse_value(text)
        if not isinstance(values, list):
            raise BenchError(f"cannot parse values {text!r} as a list")
    else:
        values = [parse_value(v) for v in text.split(",") if v.strip()]
    if not values:
        raise BenchError("no values given")
    return values


def _dotted(param: str, value: Any) -> dict[str, Any]:
    if not _KEY.fullmatch(param):
        raise BenchError(f"bad parameter name {param!r}: expected a dotted key such as conveyor.speed")
    d: dict[str, Any] = {}
    cur = d
    parts = param.split(".")
    for p in parts[:-1]:
        cur = cur.setdefault(p, {})
    cur[parts[-1]] = value
    return d


# ---------------------------------------------------------------------- environment
@contextlib.contextmanager
def _stdout_to_stderr() -> Iterator[None]:
    """Send C-level prints (PyBullet's banner) to stderr so that stdout stays readable."""
    try:
        fd = sys.stdout.fileno()
        err = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        os.dup2(err, fd)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, fd)
        os.close(saved)


def make_env(env_id: str, overrides: dict[str, Any] | None = None, render_mode: str | None = None) -> Any:
    """``gym.make(env_id, render_mode=..., **overrides)``.

    Unknown ids and bad configuration raise :class:`BenchError`.
    """
    import gymnasium as gym

    import envs

    if env_id not in envs.ENV_IDS:
        raise BenchError(f"unknown env {env_id!r}; valid envs: {', '.join(envs.ENV_IDS)}")
    if overrides and "render_mode" in overrides:
        raise BenchError("render_mode cannot be overridden here (use --video for rgb_array frames)")
    try:
        with _stdout_to_stderr():
            return gym.make(env_id, render_mode=render_mode, **(overrides or {}))
    except envs.ConfigError as e:
        raise BenchError(f"bad configuration for {env_id}: {e}") from None


def _make_policy(name: str, env: Any, seed: int, options: dict[str, Any] | None = None) -> Any:
    import policies

    try:
        return policies.make_policy(name, env, seed=seed, options=options)
    except ValueError as e:
        raise BenchError(str(e)) from None


def _plain(v: Any) -> Any:
    """numpy scalars -> Python scalars."""
    return v.item() if hasattr(v, "item") and getattr(v, "ndim", 1) == 0 else v


def _episode_record(env: Any, seed: int, info: dict, steps: int, ret: float) -> dict[str, Any]:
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


class _VideoWriter:
    """Frames of ``env.render()`` into a video file (mp4 through imageio-ffmpeg), at most ``limit`` frames."""

    def __init__(self, path: str, fps: float, limit: int = MAX_VIDEO_FRAMES) -> None:
        import imageio.v2 as imageio

        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.path, self.limit, self.frames = path, limit, 0
        if Path(path).suffix.lower() in (".mp4", ".mov", ".mkv", ".avi"):
            self.writer = imageio.get_writer(path, fps=fps, macro_block_size=8, quality=7)
        else:
            self.writer = imageio.get_writer(path, fps=fps)

    @property
    def full(self) -> bool:
        return self.frames >= self.limit

    def add(self, frame: Any) -> None:
        if frame is not None and not self.full:
            self.writer.append_data(frame)
            self.frames += 1

    def close(self) -> None:
        self.writer.close()


# ---------------------------------------------------------------------- runs
def run_episodes(
    env_id: str,
    policy_name: str,
    episodes: int,
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
    video: str | None = None,
    progress: bool = True,
    policy_options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run ``episodes`` episodes of ``policy_name`` in ``env_id`` and summarise them.

    Episode ``i`` is reset with ``seed + i`` and stepped until terminated or truncated.
    ``overrides`` are nested ``gym.make`` kwargs. With ``video``, the env renders
    ``rgb_array`` frames (read-only, so results do not change) of the first episodes,
    up to :data:`MAX_VIDEO_FRAMES`, into that file at the control rate. ``policy_options`` go to
    :func:`policies.make_policy` (e.g. ``{"grasp_source": "planner"}`` for the expert).

    Returns a JSON-able dict: ``env``, ``policy``, ``policy_options``, ``episodes``, ``seed``, ``overrides``,
    the statistics of :func:`dyngrasp.evaluation.summarize` (``success_rate``, ``ci95``,
    ``time_to_grasp_s``, ``failures``, clutter stats), ``config`` (resolved env config),
    ``per_episode`` (seed, success, failure, time s, steps, return, clutter counts),
    ``video`` and ``wall_time_s``.
    """
    if episodes < 1:
        raise BenchError(f"episodes must be >= 1, got {episodes}")
    from tqdm import tqdm

    overrides = dict(overrides or {})
    t0 = time.perf_counter()
    env = make_env(env_id, overrides, render_mode="rgb_array" if video else None)
    writer: _VideoWriter | None = None
    per_episode: list[dict[str, Any]] = []
    try:
        policy = _make_policy(policy_name, env, seed, policy_options)
        cfg = env.unwrapped.cfg
        max_steps = 10 * int(math.ceil(cfg.task.time_limit * cfg.sim.control_hz)) + 100
        if video:
            writer = _VideoWriter(video, fps=env.unwrapped.metadata.get("render_fps", cfg.sim.control_hz))
        bar = tqdm(range(episodes), desc=f"{env_id} {policy_name}", unit="ep", disable=not progress,
                   dynamic_ncols=True, file=sys.stderr)
        wins = 0
        for i in bar:
            ep_seed = seed + i
            if hasattr(policy, "seed"):
                policy.seed(ep_seed)
            obs, info = env.reset(seed=ep_seed)
            policy.reset(obs, info)
            if writer is not None and not writer.full:
                writer.add(env.render())
            steps, ret = 0, 0.0
            while True:
                obs, reward, terminated, truncated, info = env.step(policy.act(obs, info))
                steps += 1
                ret += float(reward)
                if writer is not None and not writer.full:
                    writer.add(env.render())
                if terminated or truncated:
                    break
                if steps >= max_steps:
                    raise RuntimeError(f"{env_id} episode (seed {ep_seed}) did not end in {max_steps} steps")
            rec = _episode_record(env, ep_seed, info, steps, ret)
            per_episode.append(rec)
            wins += rec["success"]
            bar.set_postfix_str(f"success {wins}/{i + 1} = {100.0 * wins / (i + 1):.0f} %")
        bar.close()
        config = cfg.to_dict()
    finally:
        if writer is not None:
            writer.close()
        env.close()
    result: dict[str, Any] = {
        "env": env_id,
        "policy": policy_name,
        "policy_options": dict(policy_options or {}),
        "episodes": episodes,
        "seed": seed,
        "overrides": overrides,
    }
    stats = summarize(per_episode)
    stats.pop("episodes")
    result.update(stats)
    result.update(config=config, per_episode=per_episode, video=video, wall_time_s=time.perf_counter() - t0)
    return result


def run_sweep(
    env_id: str,
    policy: str,
    param: str,
    values: Sequence[Any],
    episodes: int,
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
    progress: bool = True,
    policy_options: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """One :func:`run_episodes` per value of the dotted config key ``param`` (same seeds for every value).

    Returns one row per value: ``{"param", "value", **result}``.
    """
    rows = []
    for v in values:
        ov = merge_overrides(overrides or {}, _dotted(param, v))
        res = run_episodes(env_id, policy, episodes, seed, ov, video=None, progress=progress,
                           policy_options=policy_options)
        rows.append({"param": param, "value": v, **res})
    return rows


def plot_sweep(rows: Sequence[dict[str, Any]], param: str, path: str) -> str:
    """Write a PNG of success rate (%) with 95 % Wilson error bars against ``param``; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    values = [r["value"] for r in rows]
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
    x = [float(v) for v in values] if numeric else list(range(len(values)))
    y = [100.0 * (r["success_rate"] or 0.0) for r in rows]
    lo = [yi - 100.0 * r["ci95"][0] for yi, r in zip(y, rows, strict=True)]
    hi = [100.0 * r["ci95"][1] - yi for yi, r in zip(y, rows, strict=True)]
    fig, ax = plt.subplots(figsize=(6.0, 4.0), dpi=120)
    try:
        ax.errorbar(x, y, yerr=[lo, hi], fmt="o-", capsize=4, lw=1.5)
        if not numeric:
            ax.set_xticks(x, [str(v) for v in values])
        ax.set_xlabel(param)
        ax.set_ylabel("success rate (%)")
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
        if rows:
            r0 = rows[0]
            title = f"{r0['env']} · {r0['policy']} · {r0['episodes']} episodes/value (95 % Wilson)"
            ax.set_title(title, fontsize=9)
        fig.tight_layout()
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    finally:
        plt.close(fig)
    return str(path)
