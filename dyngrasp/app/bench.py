"""Benchmark runner: roll a policy out in a scene for N seeded episodes, on any executor, and summarise.

Episode ``i`` is the job of seed ``seed + i`` (:class:`dyngrasp.app.jobs.EpisodeJob`): ``env.reset(seed=seed + i)``
and, for policies with a ``seed`` method such as ``random``, ``policy.seed(seed + i)``, so an episode's record
depends only on its own job, whichever executor runs it and in whatever order (but with a closed loop whose
latency is ``measured``: it charges the wall clock of its detections in sim time, and the result says
``"deterministic": false``).

``--latency auto|measured|SECONDS`` (:func:`parse_latency`, :func:`with_latency`) sets the ``latency`` option of
the policies that take one (:func:`latency_policies`).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import re
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import yaml

from ..evaluation.stats import summarize
from ..executors import EXECUTORS, ExecutorError, WorkerDied, run_jobs
from ..registry import OptionError
from .jobs import EpisodeJob, JobError, check_env_id, check_objects, compute_summary, run_episode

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
    "RunOptions",
    "run_on",
    "same_across_workers",
    "add_executor_args",
    "run_options_from_args",
    "parse_latency",
    "latency_policies",
    "with_latency",
    "summarize_tracking",
    "pool_compute_ms",
    "LATENCY_MODES",
]

_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")
_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")
#: the named values of ``--latency`` (besides a number of seconds >= 0)
LATENCY_MODES = ("auto", "measured")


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


def parse_policy_options(items: Sequence[str], what: str = "policy option",
                         example: str = "grasp_source=planner") -> dict[str, Any]:
    """``["grasp_source=planner", "max_tilt_deg=15"]`` -> ``{"grasp_source": "planner", "max_tilt_deg": 15}``.

    Each item is ``NAME=VALUE`` (a plain name, a YAML value, :func:`parse_value`). Raises :class:`BenchError`
    (naming ``what``) for a malformed item or a name given twice; which names a policy or detector takes is
    checked by its registry (:data:`policies.POLICIES`, :data:`dyngrasp.detection.registry.DETECTORS`)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key):
            raise BenchError(f"bad {what} {item!r}: expected NAME=VALUE, e.g. {example}")
        if not text.strip():
            raise BenchError(f"bad {what} {item!r}: no value after '='")
        if key in out:
            raise BenchError(f"bad {what} {item!r}: {key} is set more than once")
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


# ---------------------------------------------------------------------- latency
def parse_latency(text: str) -> str | float:
    """``--latency``: ``"auto"`` or ``"measured"`` (returned as such) or seconds of sim time >= 0 (a float).
    Anything else raises :class:`BenchError`."""
    t = str(text).strip()
    if t.lower() in LATENCY_MODES:
        return t.lower()
    try:
        v = float(t)
    except ValueError:
        raise BenchError(f"--latency must be auto, measured or seconds >= 0 (e.g. 0.05), got {text!r}") from None
    if not math.isfinite(v) or v < 0.0:
        raise BenchError(f"--latency must be auto, measured or a finite number of seconds >= 0, got {text!r}")
    return v


def _takes_latency(policy_name: str) -> bool:
    import policies

    return "latency" in {f.name for f in dataclasses.fields(policies.POLICIES.entry(policy_name).options)}


def latency_policies() -> tuple[str, ...]:
    """The registered policies whose options have a ``latency`` field (those ``--latency`` applies to)."""
    import policies

    return tuple(n for n in policies.POLICIES if _takes_latency(n))


def with_latency(policy_name: str, policy_options: dict[str, Any] | None,
                 latency: str | float | None) -> dict[str, Any]:
    """``policy_options`` with ``latency`` (from :func:`parse_latency`; None: unchanged) set. Raises
    :class:`BenchError` for an unknown policy, a policy without a ``latency`` option (naming those that have one)
    and a ``latency`` policy option that says otherwise. The input is not modified."""
    out = dict(policy_options or {})
    if latency is None:
        return out
    try:
        takes = _takes_latency(policy_name)
    except OptionError as e:
        raise BenchError(str(e)) from None
    if not takes:
        names = latency_policies()
        raise BenchError(f"--latency does not apply to policy {policy_name!r}; it applies to "
                         f"{', '.join(names) if names else 'no registered policy'}")
    if "latency" in out and not _same_latency(out["latency"], latency):
        raise BenchError(f"--latency {latency!r} conflicts with --policy-arg latency={out['latency']!r}; give one")
    out["latency"] = latency
    return out


def _same_latency(a: Any, b: Any) -> bool:
    num = (int, float)
    if isinstance(a, num) and isinstance(b, num) and not isinstance(a, bool) and not isinstance(b, bool):
        return float(a) == float(b)
    return isinstance(a, str) and isinstance(b, str) and a.strip().lower() == b.strip().lower()


# ---------------------------------------------------------------------- summaries
def _median(xs: list[Any]) -> float | None:
    ys = [float(x) for x in xs if x is not None]
    return float(statistics.median(ys)) if ys else None


def summarize_tracking(records: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """Over the episodes whose record has ``tracking`` (:class:`dyngrasp.app.track_eval.TrackingEval`):
    medians of ``position_rmse_m`` (m) and ``velocity_rmse_mps`` (m/s) and of ``first_confirmed_s`` (sim s) over
    the episodes that have them, the mean ``target_switches`` per episode, ``episodes`` (with a tracking section)
    and ``confirmed`` (episodes with a confirmed target). None when no record has one."""
    tr = [r["tracking"] for r in records if isinstance(r.get("tracking"), dict)]
    if not tr:
        return None
    return {
        "position_rmse_m": _median([t.get("position_rmse_m") for t in tr]),
        "velocity_rmse_mps": _median([t.get("velocity_rmse_mps") for t in tr]),
        "first_confirmed_s": _median([t.get("first_confirmed_s") for t in tr]),
        "target_switches": float(statistics.fmean(float(t.get("target_switches", 0)) for t in tr)),
        "episodes": len(tr),
        "confirmed": sum(t.get("first_confirmed_s") is not None for t in tr),
    }


def pool_compute_ms(timings: Sequence[dict[str, Any] | None]) -> dict[str, dict[str, Any]] | None:
    """Per stage p50 / p95 (ms of wall clock) and count over all control cycles of all episodes, pooled from
    each episode's raw ``timing["stage_ms"]`` (:func:`dyngrasp.app.jobs.run_episode`). None without any."""
    pooled: dict[str, list[float]] = {}
    for t in timings:
        if not t:
            continue
        for stage, xs in (t.get("stage_ms") or {}).items():
            pooled.setdefault(stage, []).extend(xs)
    return compute_summary(pooled) if pooled else None


# ---------------------------------------------------------------------- runs
@dataclass(frozen=True)
class RunOptions:
    """Where the episodes run (:mod:`dyngrasp.executors`): ``executor``, ``workers``, a Ray cluster ``address``,
    torch ``threads`` per worker, the JSONL ``stream`` the records go to as they finish, and ``resume`` (skip
    the seeds already in the stream)."""

    executor: str = "serial"
    workers: int = 1
    address: str | None = None
    threads: int = 1
    stream: str | None = None
    resume: bool = False


def add_executor_args(p: argparse.ArgumentParser, positive_int: Callable[[str], int]) -> None:
    """``--executor``, ``--workers``, ``--address``, ``--threads`` and ``--resume`` (bench, sweep, eval-ap)."""
    p.add_argument("--executor", default="serial", choices=list(EXECUTORS),
                   help="where the jobs run: serial (this process, default), process (a pool of worker processes) "
                        "or ray (a local Ray cluster, or the one at --address; pip install 'dyngrasp[ray]')")
    p.add_argument("--workers", type=positive_int, default=1, help="worker processes (process, ray; default 1)")
    p.add_argument("--address", default=None, help="ray: join the cluster at this address (default: start one)")
    p.add_argument("--threads", type=positive_int, default=1,
                   help="torch threads per worker (default 1); pinned so that records do not depend on it")
    p.add_argument("--resume", action="store_true",
                   help="skip the jobs already in the stream next to --out (OUT.jsonl) and keep their records")


def run_options_from_args(args: argparse.Namespace) -> RunOptions:
    """The :class:`RunOptions` of parsed ``add_executor_args`` flags; the stream is OUT.jsonl beside ``--out``."""
    out = getattr(args, "out", None)
    if args.resume and not out:
        raise BenchError("--resume needs --out: the records stream to OUT.jsonl as jobs finish")
    stream = str(Path(out).with_suffix(".jsonl")) if out else None
    return RunOptions(args.executor, args.workers, args.address, args.threads, stream, args.resume)


def _check_request(env_id: str, policy_name: str, policy_options: dict[str, Any] | None,
                   overrides: dict[str, Any] | None = None) -> None:
    """Unknown envs, policies and policy options, and an ``objects`` override that is neither a split nor a
    loadable folder (:func:`~dyngrasp.app.jobs.check_objects`), fail here, before any worker starts."""
    import policies

    try:
        check_env_id(env_id)
        policies.POLICIES.options(policy_name, policy_options)
        check_objects(overrides)
    except (JobError, OptionError) as e:
        raise BenchError(str(e)) from None


def run_on(run: RunOptions, fn: Callable[[Any], Any], jobs: Sequence[Any], key: Callable[[Any], str],
           header: dict[str, Any], on_result: Callable[[Any, Any], None] | None = None) -> tuple[list[Any], Any]:
    """:func:`dyngrasp.executors.run_jobs` on the executor of ``run``, its errors (a bad job, a bad executor
    request, a worker that died twice) as :class:`BenchError`."""
    try:
        return run_jobs(fn, jobs, key=key, executor=run.executor, workers=run.workers, address=run.address,
                        stream=run.stream, header=header, resume=run.resume, on_result=on_result)
    except (JobError, ExecutorError, WorkerDied) as e:
        raise BenchError(str(e)) from None


def same_across_workers(items: list[Any], what: str) -> Any:
    """The one value all workers reported for ``what``; workers that resolved it differently are an error."""
    first = items[0]
    for x in items[1:]:
        if x != first:
            raise BenchError(f"workers resolved the {what} differently ({json.dumps(first)[:200]} vs "
                             f"{json.dumps(x)[:200]}); pin it (e.g. the detector backend) or install the same "
                             "packages on every node")
    return first


def run_episodes(
    env_id: str,
    policy_name: str,
    episodes: int,
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
    video: str | None = None,
    progress: bool = True,
    policy_options: dict[str, Any] | None = None,
    run: RunOptions | None = None,
) -> dict[str, Any]:
    """Run ``episodes`` episodes of ``policy_name`` in ``env_id`` and summarise them.

    Episode ``i`` is the job ``EpisodeJob(env_id, seed + i, ...)`` (:func:`dyngrasp.app.jobs.run_episode`);
    ``overrides`` are nested ``gym.make`` kwargs, ``policy_options`` the policy's options. ``run`` says where the
    jobs run (:class:`RunOptions`); the records do not depend on it. With ``video``, the first episode's
    ``rgb_array`` frames go to that file.

    Returns a JSON-able dict: ``env``, ``policy``, ``policy_options``, ``episodes``, ``seed``, ``overrides``,
    the statistics of :func:`dyngrasp.evaluation.summarize` (``success_rate``, ``ci95``, ``time_to_grasp_s``,
    ``failures``, clutter stats), ``config`` (resolved env config), ``policy_config`` (the policy's resolved
    configuration: options, detector backend and checkpoint hash, threads), ``per_episode`` (seed, success,
    failure, time s, steps, return, clutter counts), ``video`` and ``run`` (executor, workers, wall time,
    start-up time, episodes run and resumed), ``privileged`` (the policy reads ground truth), and when the policy
    has them: ``latency`` (its resolved latency model), ``deterministic: False`` (a measured latency: the records
    follow this machine's wall clock), ``tracking`` (:func:`summarize_tracking`), ``compute_ms``
    (:func:`pool_compute_ms`) and ``per_episode_timing`` (seed, per-episode ``compute_ms``). ``run``,
    ``compute_ms`` and ``per_episode_timing`` depend on where and when it ran; the rest does not.
    """
    if episodes < 1:
        raise BenchError(f"episodes must be >= 1, got {episodes}")
    from tqdm import tqdm

    run = run or RunOptions()
    overrides = dict(overrides or {})
    policy_options = dict(policy_options or {})
    _check_request(env_id, policy_name, policy_options, overrides)
    t0 = time.perf_counter()
    jobs = [EpisodeJob(env_id, seed + i, policy_name, policy_options, overrides, run.threads,
                       video if (video and i == 0) else None, render=bool(video)) for i in range(episodes)]
    header = {"env": env_id, "policy": policy_name, "policy_options": policy_options, "overrides": overrides,
              "threads": run.threads}
    bar = tqdm(total=episodes, desc=f"{env_id} {policy_name}", unit="ep", disable=not progress,
               dynamic_ncols=True, file=sys.stderr)
    count = {"done": 0, "wins": 0}

    def tick(job: EpisodeJob, res: dict[str, Any]) -> None:
        count["done"] += 1
        count["wins"] += res["record"]["success"]
        bar.update(1)
        bar.set_postfix_str(f"success {count['wins']}/{count['done']} = {100.0 * count['wins'] / count['done']:.0f} %")

    try:
        results, info = run_on(run, run_episode, jobs, lambda j: str(j.seed), header, tick)
    finally:
        bar.close()
    per_episode = [r["record"] for r in results]
    timings = [r.get("timing") for r in results]
    result: dict[str, Any] = {
        "env": env_id,
        "policy": policy_name,
        "policy_options": policy_options,
        "episodes": episodes,
        "seed": seed,
        "overrides": overrides,
    }
    stats = summarize(per_episode)
    stats.pop("episodes")
    result.update(stats)
    result.update(config=same_across_workers([r["env_config"] for r in results], "env configuration"),
                  policy_config=same_across_workers([r["policy_config"] for r in results], "policy configuration"),
                  per_episode=per_episode, video=video)
    result.update(_policy_facts(policy_name, result["policy_config"]))
    tracking = summarize_tracking(per_episode)
    if tracking is not None:
        result["tracking"] = tracking
    compute_ms = pool_compute_ms(timings)
    if compute_ms is not None:
        result["compute_ms"] = compute_ms
        result["per_episode_timing"] = [{"seed": r["record"]["seed"], "compute_ms": r["timing"].get("compute_ms", {})}
                                        for r in results if r.get("timing")]
    result["run"] = {**asdict(info), "wall_time_s": time.perf_counter() - t0}
    return result


def _policy_facts(policy_name: str, policy_config: dict[str, Any]) -> dict[str, Any]:
    """``privileged`` (the registry says so, as for ``expert``, or the policy's ``resolved()`` does), its
    resolved ``latency`` when it has one and ``deterministic: False`` for a measured latency."""
    import policies

    resolved = policy_config.get("resolved")
    resolved = resolved if isinstance(resolved, dict) else {}
    out: dict[str, Any] = {"privileged": bool(policies.POLICIES.entry(policy_name).meta.get("privileged", False))
                           or bool(resolved.get("privileged", False))}
    latency = resolved.get("latency")
    if isinstance(latency, dict):
        out["latency"] = latency
        if latency.get("mode") == "measured" or latency.get("deterministic") is False:
            out["deterministic"] = False
    return out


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
    run: RunOptions | None = None,
) -> list[dict[str, Any]]:
    """One :func:`run_episodes` per value of the dotted config key ``param`` (same seeds for every value).
    With a ``run.stream`` (``OUT.jsonl``), value ``i`` streams to its own file, ``OUT.<i>.jsonl``.

    Returns one row per value: ``{"param", "value", **result}``.
    """
    run = run or RunOptions()
    rows = []
    for i, v in enumerate(values):
        ov = merge_overrides(overrides or {}, _dotted(param, v))
        r = replace(run, stream=str(Path(run.stream).with_suffix(f".{i}.jsonl"))) if run.stream else run
        res = run_episodes(env_id, policy, episodes, seed, ov, video=None, progress=progress,
                           policy_options=policy_options, run=r)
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
