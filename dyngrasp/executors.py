"""Run independent jobs on a ``serial``, ``process`` or ``ray`` executor behind one map, streaming each result to a
JSONL file as it finishes and resuming from it.

    results = run_jobs(run_episode, jobs, key=lambda j: str(j.seed), executor="process", workers=2,
                       stream="out/run.jsonl", resume=True)

- Results come back in the order of ``jobs``, whatever order the workers finish in.
- ``stream``: one JSON line ``{"key": ..., "result": ...}`` per finished job, flushed at once, so a killed run
  loses nothing finished. With ``resume``, the jobs whose key is in the file are not run again; their stored
  results are returned. A torn last line (the run was killed while writing it) is dropped.
- A worker process that dies (a crash, the OOM killer) is replaced and its job retried once; a second death
  raises :class:`WorkerDied` naming the job. An exception raised by the job itself is a bug or a user error:
  it is raised at once (after the results already finished are on disk), not retried.
- ``ray``: ``address`` joins an existing cluster; without it a local one is started with ``workers`` CPUs
  (its start-up time is returned in :class:`RunInfo`). Needs the extra ``ray`` (``pip install dyngrasp[ray]``).

Nothing here knows what a job is: jobs and results are picklable; results are JSON-able.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

__all__ = ["EXECUTORS", "Executor", "RunInfo", "WorkerDied", "ExecutorError", "run_jobs", "read_stream"]

EXECUTORS = ("serial", "process", "ray")
Executor = Literal["serial", "process", "ray"]


class ExecutorError(RuntimeError):
    """A bad executor request (unknown executor, ray not installed, a stream of another run)."""


class WorkerDied(RuntimeError):
    """A worker died twice running the same job."""


@dataclass
class RunInfo:
    """How a run went: the executor, its workers, jobs run now and taken from the stream, seconds spent
    starting the executor (Ray's cluster, the process pool) and running the jobs after that."""

    executor: str
    workers: int
    address: str | None = None
    ran: int = 0
    resumed: int = 0
    retried: list[str] = field(default_factory=list)
    startup_s: float = 0.0
    run_s: float = 0.0


# ---------------------------------------------------------------------- the stream
def read_stream(path: str | Path, header: dict[str, Any] | None = None) -> dict[str, Any]:
    """The results stored in a JSONL stream, by key. A torn last line is dropped (and cut off the file, so that
    appends start on a fresh line). With ``header``, the file's first line must hold the same header (the
    configuration of the run), else :class:`ExecutorError`: results of another run are never mixed in."""
    p = Path(path)
    if not p.exists():
        return {}
    raw = p.read_bytes()
    lines = raw.split(b"\n")
    good: list[dict[str, Any]] = []
    keep = 0
    for i, line in enumerate(lines):
        if not line.strip():
            keep += len(line) + (1 if i < len(lines) - 1 else 0)
            continue
        try:
            good.append(json.loads(line))
        except json.JSONDecodeError:
            if i == len(lines) - 1 or all(not x.strip() for x in lines[i + 1:]):
                break  # torn last line: a kill while writing
            raise ExecutorError(f"{p}: line {i + 1} is not JSON; not a dyngrasp stream?") from None
        keep += len(line) + 1
    if keep < len(raw):
        with open(p, "r+b") as f:
            f.truncate(keep)
    out: dict[str, Any] = {}
    for row in good:
        if "header" in row:
            if header is not None and row["header"] != header:
                raise ExecutorError(f"{p} holds results of another run configuration; use a new file or drop "
                                    f"--resume (stored: {json.dumps(row['header'])[:300]})")
            continue
        out[str(row["key"])] = row["result"]
    return out


class _Stream:
    def __init__(self, path: str | Path | None, header: dict[str, Any] | None, fresh: bool) -> None:
        self.f = None
        if path is None:
            return
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        if fresh or not p.exists() or p.stat().st_size == 0:
            self.f = open(p, "w")
            if header is not None:
                self._write({"header": header})
        else:
            self.f = open(p, "a")

    def _write(self, row: dict[str, Any]) -> None:
        self.f.write(json.dumps(row, sort_keys=True) + "\n")
        self.f.flush()
        os.fsync(self.f.fileno())

    def add(self, key: str, result: Any) -> None:
        if self.f is not None:
            self._write({"key": key, "result": result})

    def close(self) -> None:
        if self.f is not None:
            self.f.close()


# ---------------------------------------------------------------------- executors
def _warm(module: str) -> int:
    """Import ``module`` in a worker (the job function's), so that start-up is timed apart from the jobs."""
    import importlib

    importlib.import_module(module)
    return os.getpid()


def _serial(fn: Callable[[Any], Any], todo: list[tuple[str, Any]], done: Callable[[str, Any], None],
            info: RunInfo) -> None:
    for k, job in todo:
        done(k, fn(job))


def _process(fn: Callable[[Any], Any], todo: list[tuple[str, Any]], done: Callable[[str, Any], None],
             info: RunInfo, initializer: Callable[[], None] | None) -> None:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = mp.get_context("spawn")  # no fork after PyBullet/torch threads started in the parent
    deaths: dict[str, int] = {}
    queue = list(reversed(todo))  # pop() takes the next job
    while queue:
        t0 = time.perf_counter()
        pool = ProcessPoolExecutor(max_workers=info.workers, mp_context=ctx, initializer=initializer)
        wait([pool.submit(_warm, fn.__module__) for _ in range(info.workers)])
        info.startup_s += time.perf_counter() - t0
        live: dict[Any, tuple[str, Any]] = {}
        suspects: list[tuple[str, Any]] = []
        try:
            while queue or live:
                while queue and len(live) < info.workers:  # at most one job in flight per worker
                    k, job = queue.pop()
                    live[pool.submit(fn, job)] = (k, job)
                finished, _ = wait(list(live), return_when=FIRST_COMPLETED)
                for fut in finished:
                    k, job = live.pop(fut)
                    try:
                        res = fut.result()
                    except BrokenProcessPool:
                        suspects.append((k, job))
                        continue
                    done(k, res)
                if suspects:
                    suspects.extend(live.values())  # the pool is gone: whatever else was in flight goes back too
                    break
        finally:
            pool.shutdown(wait=not suspects, cancel_futures=True)
        if suspects:
            for k, _ in suspects:  # every job in flight when the worker died is suspect; each may die once
                deaths[k] = deaths.get(k, 0) + 1
                if deaths[k] > 1:
                    raise WorkerDied(f"a worker died twice while running job {k} (retried once); the results "
                                     "finished so far are kept")
            info.retried.extend(k for k, _ in suspects)
            queue.extend(reversed(suspects))


def _ray(fn: Callable[[Any], Any], todo: list[tuple[str, Any]], done: Callable[[str, Any], None],
         info: RunInfo, initializer: Callable[[], None] | None) -> None:
    try:
        import ray
    except ImportError:
        raise ExecutorError("--executor ray needs Ray: pip install 'dyngrasp[ray]'") from None
    t0 = time.perf_counter()
    started_here = not ray.is_initialized()
    if started_here:
        kw: dict[str, Any] = {"address": info.address} if info.address else {
            "num_cpus": info.workers, "include_dashboard": False}
        ray.init(log_to_driver=False, configure_logging=False, **kw)

    def _run(job: Any) -> Any:
        if initializer is not None:
            initializer()
        return fn(job)

    remote = ray.remote(num_cpus=1, max_retries=1)(_run)
    ray.get([ray.remote(num_cpus=1)(_warm).remote(fn.__module__) for _ in range(info.workers)])
    info.startup_s += time.perf_counter() - t0
    try:
        refs = {remote.remote(job): k for k, job in todo}
        live = list(refs)
        while live:
            ready, live = ray.wait(live, num_returns=1)
            for ref in ready:
                k = refs[ref]
                try:
                    res = ray.get(ref)
                except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError) as e:
                    raise WorkerDied(f"a Ray worker died twice while running job {k} (retried once); the results "
                                     f"finished so far are kept: {type(e).__name__}") from None
                except ray.exceptions.RayTaskError as e:
                    raise e.as_instanceof_cause() from None
                done(k, res)
    finally:
        if started_here:
            ray.shutdown()


def run_jobs(fn: Callable[[Any], Any], jobs: Sequence[Any], *, key: Callable[[Any], str],
             executor: Executor = "serial", workers: int = 1, address: str | None = None,
             stream: str | Path | None = None, header: dict[str, Any] | None = None, resume: bool = False,
             initializer: Callable[[], None] | None = None,
             on_result: Callable[[Any, Any], None] | None = None) -> tuple[list[Any], RunInfo]:
    """``[fn(job) for job in jobs]`` on ``executor`` with ``workers`` workers (see the module docstring).

    ``fn`` and ``initializer`` must be importable module-level functions for ``process`` and ``ray``.
    ``key(job)`` names a job in the stream (unique). ``header``: the run's configuration, written as the
    stream's first line and checked on ``resume``. ``on_result(job, result)`` is called in the main process as
    each job finishes (progress bars). Returns the results in job order and a :class:`RunInfo`."""
    if executor not in EXECUTORS:
        raise ExecutorError(f"unknown executor {executor!r}; valid executors: {', '.join(EXECUTORS)}")
    if workers < 1:
        raise ExecutorError(f"workers must be >= 1, got {workers}")
    if address is not None and executor != "ray":
        raise ExecutorError("--address applies to --executor ray only")
    if resume and stream is None:
        raise ExecutorError("resume needs a stream file")
    keys = [str(key(j)) for j in jobs]
    if len(set(keys)) != len(keys):
        raise ExecutorError("job keys must be unique")
    info = RunInfo(executor, 1 if executor == "serial" else workers, address)
    stored = read_stream(stream, header) if (resume and stream is not None) else {}
    results: dict[str, Any] = {k: stored[k] for k in keys if k in stored}
    info.resumed = len(results)
    by_key = dict(zip(keys, jobs))
    todo = [(k, j) for k, j in zip(keys, jobs) if k not in results]
    out = _Stream(stream, header, fresh=not resume)

    def done(k: str, res: Any) -> None:
        results[k] = res
        out.add(k, res)
        info.ran += 1
        if on_result is not None:
            on_result(by_key[k], res)

    if on_result is not None:
        for k in list(results):
            on_result(by_key[k], results[k])
    t0 = time.perf_counter()
    try:
        if todo and executor == "serial":
            if initializer is not None:
                initializer()
            _serial(fn, todo, done, info)
        elif todo:
            (_process if executor == "process" else _ray)(fn, todo, done, info, initializer)
    finally:
        out.close()
    info.run_s = time.perf_counter() - t0 - info.startup_s
    return [results[k] for k in keys], info

