"""Episodes as jobs: the same records on every executor and in any order, streaming, resume after a kill, and
a worker that dies."""

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dyngrasp.app.jobs import EpisodeJob, run_episode
from dyngrasp.executors import ExecutorError, WorkerDied, read_stream, run_jobs

EXPERT = {"obs_mode": "state", "task": {"time_limit": 3.0}}
# the RGB-D closed loop with the fastest shipped checkpoint, on short episodes
LOOP_OPTIONS = {"detector": "rngnet", "detector_options": {"checkpoint": "panda-kd"}}
LOOP = {"task": {"time_limit": 2.0}}


def _jobs(env_id, policy, overrides, seeds, options=None):
    return [EpisodeJob(env_id, s, policy, options or {}, overrides) for s in seeds]


def _records(results):
    return {r["record"]["seed"]: r["record"] for r in results}


def _key(job):
    return str(job.seed)


@pytest.mark.parametrize("env_id, policy, overrides, options", [
    ("ConveyorGrasp-v0", "expert", EXPERT, None),
    ("ConveyorGrasp-v0", "closed_loop", LOOP, LOOP_OPTIONS),
])
def test_records_identical_on_every_executor_and_order(env_id, policy, overrides, options):
    seeds = [0, 1, 2]
    jobs = _jobs(env_id, policy, overrides, seeds, options)
    serial, info = run_jobs(run_episode, jobs, key=_key)
    assert info.ran == 3 and [r["record"]["seed"] for r in serial] == seeds
    shuffled = list(jobs)
    random.Random(3).shuffle(shuffled)
    shuffled = [shuffled[-1]] + shuffled[:-1] if shuffled == jobs else shuffled
    again, _ = run_jobs(run_episode, shuffled, key=_key)
    procs, pinfo = run_jobs(run_episode, list(reversed(jobs)), key=_key, executor="process", workers=2)
    ray_res, rinfo = run_jobs(run_episode, jobs, key=_key, executor="ray", workers=2)
    want = _records(serial)
    assert _records(again) == want
    assert _records(procs) == want
    assert _records(ray_res) == want
    assert pinfo.workers == rinfo.workers == 2 and rinfo.startup_s > 0
    configs = [r["policy_config"] for r in serial + procs + ray_res]
    assert all(c == configs[0] for c in configs)
    if policy == "closed_loop":
        det = configs[0]["resolved"]["detector"]["resolved"]
        assert det["backend"] in ("onnx-int8", "onnx", "channels-last") and len(det["checkpoint_sha256"]) == 64
        assert det["torch_threads"] == 1


def _square(x):
    return {"x": x, "y": x * x}


def _die_once(arg):
    marker, x = arg
    if x == 2 and not Path(marker).exists():
        Path(marker).write_text("died")
        os._exit(3)  # a crash: no exception, the process is gone
    return {"x": x}


def _always_die(x):
    if x == 1:
        os._exit(3)
    return {"x": x}


def _fails(x):
    if x == 2:
        raise ValueError("bad job 2")
    return {"x": x}


def test_stream_resume_and_torn_line(tmp_path):
    stream = tmp_path / "s.jsonl"
    header = {"run": "squares"}
    res, info = run_jobs(_square, [1, 2, 3], key=str, stream=stream, header=header)
    assert [r["y"] for r in res] == [1, 4, 9] and info.ran == 3
    lines = stream.read_text().splitlines()
    assert json.loads(lines[0]) == {"header": header} and len(lines) == 4
    # a kill while the 3rd record was being written leaves a torn line: it is dropped and that job runs again
    stream.write_text("\n".join(lines[:3]) + "\n" + lines[3][:10])
    res2, info2 = run_jobs(_square, [1, 2, 3, 4], key=str, stream=stream, header=header, resume=True)
    assert res2 == res + [{"x": 4, "y": 16}] and info2.resumed == 2 and info2.ran == 2
    assert len(read_stream(stream, header)) == 4
    with pytest.raises(ExecutorError, match="another run configuration"):
        run_jobs(_square, [1], key=str, stream=stream, header={"run": "cubes"}, resume=True)


def test_process_worker_death_is_retried_once_then_named(tmp_path):
    marker = str(tmp_path / "died")
    res, info = run_jobs(_die_once, [(marker, x) for x in range(4)], key=lambda a: str(a[1]), executor="process",
                         workers=2, stream=tmp_path / "d.jsonl")
    assert [r["x"] for r in res] == [0, 1, 2, 3] and "2" in info.retried
    stream = tmp_path / "a.jsonl"
    with pytest.raises(WorkerDied, match="job 1"):
        run_jobs(_always_die, [0, 1, 2, 3], key=str, executor="process", workers=1, stream=stream)
    assert "0" in read_stream(stream)  # what finished before the deaths is kept
    with pytest.raises(ValueError, match="bad job 2"):
        run_jobs(_fails, [1, 2, 3], key=str, executor="process", workers=2)


def test_bad_requests():
    with pytest.raises(ExecutorError, match="unknown executor 'threads'"):
        run_jobs(_square, [1], key=str, executor="threads")
    with pytest.raises(ExecutorError, match="--address applies to --executor ray"):
        run_jobs(_square, [1], key=str, executor="process", address="ray://x:1")
    with pytest.raises(ExecutorError, match="unique"):
        run_jobs(_square, [1, 1], key=str)


def _final(path):
    d = json.loads(Path(path).read_text())
    d.pop("run")
    return d


def test_resume_after_kill_gives_the_same_json(tmp_path):
    """A bench run killed halfway and resumed writes the JSON an uninterrupted run writes (but for ``run``)."""
    args = ["-m", "dyngrasp", "bench", "--env", "ConveyorGrasp-v0", "--policy", "expert", "--episodes", "6",
            "--set", "obs_mode=state", "--set", "task.time_limit=3.0", "--no-progress"]
    full = tmp_path / "full.json"
    subprocess.run([sys.executable, *args, "--out", str(full)], check=True, capture_output=True)
    part = tmp_path / "part.json"
    p = subprocess.Popen([sys.executable, *args, "--out", str(part)], stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    stream = part.with_suffix(".jsonl")
    t0 = time.time()
    while time.time() - t0 < 120:
        if stream.exists() and len(stream.read_text().splitlines()) >= 4:  # header + 3 episodes
            break
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert not part.exists()
    done = len(read_stream(stream))
    assert 3 <= done < 6
    out = subprocess.run([sys.executable, *args, "--out", str(part), "--resume"], check=True, capture_output=True,
                         text=True)
    assert f"{done} resumed from the stream" in out.stdout
    assert _final(part) == _final(full)
