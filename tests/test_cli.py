"""The benchmark runner and the ``dyngrasp`` command (short state-only episodes)."""

import json
import subprocess
import sys

import pytest

from dyngrasp.app.bench import BenchError, parse_overrides, parse_values, run_episodes
from dyngrasp.app.cli import main

FAST = ["--set", "obs_mode=state", "--set", "task.time_limit=1.0", "--no-progress"]
FAST_OV = {"obs_mode": "state", "task": {"time_limit": 1.0}}
RESULT_KEYS = {"env", "policy", "episodes", "seed", "success_rate", "ci95", "time_to_grasp_s", "failures",
               "config", "policy_config", "per_episode", "run"}


def test_parse_overrides():
    got = parse_overrides(["conveyor.speed=0.1", "camera.width=320", "objects=novel",
                           "camera.eye=[1, 0, 0.5]", "robot.dls_damping=1e-3", "task.reward_mode=dense"])
    assert got == {"conveyor": {"speed": 0.1}, "camera": {"width": 320, "eye": [1, 0, 0.5]},
                   "objects": "novel", "robot": {"dls_damping": 1e-3}, "task": {"reward_mode": "dense"}}
    assert isinstance(got["camera"]["width"], int)
    assert parse_overrides([]) == {}


@pytest.mark.parametrize("bad", ["nonsense", "=1", "a..b=1", "speed=", "x=[1,", "a=1 a.b=2"])
def test_parse_overrides_rejects(bad):
    with pytest.raises(BenchError):
        parse_overrides(bad.split(" "))
    with pytest.raises(ValueError, match="nonsense"):
        parse_overrides(["nonsense"])


def test_parse_values():
    assert parse_values("0.02,0.05,0.1") == [0.02, 0.05, 0.1]
    assert parse_values("constant, curved") == ["constant", "curved"]
    assert parse_values("[[0.4, 1.6], [0.2, 2.0]]") == [[0.4, 1.6], [0.2, 2.0]]


def test_bench_json_and_report(tmp_path, capsys):
    out = tmp_path / "sub" / "r.json"
    rc = main(["bench", "--env", "ConveyorGrasp-v0", "--policy", "idle", "--episodes", "2", "--seed", "3",
               "--out", str(out), *FAST])
    assert rc == 0
    text = capsys.readouterr().out
    assert "success" in text and "0/2" in text and "timeout" in text
    res = json.loads(out.read_text())
    assert RESULT_KEYS <= set(res)
    assert res["env"] == "ConveyorGrasp-v0" and res["policy"] == "idle" and res["episodes"] == 2
    assert res["config"]["obs_mode"] == "state" and res["config"]["task"]["time_limit"] == 1.0
    assert [e["seed"] for e in res["per_episode"]] == [3, 4]
    assert res["failures"] == {"timeout": 2}
    ep = res["per_episode"][0]
    assert {"seed", "success", "failure", "time", "steps"} <= set(ep)
    assert ep["time"] == pytest.approx(1.0) and ep["steps"] == 20


def test_bench_deterministic_clutter():
    a = run_episodes("ClutterGrasp-v0", "random", 2, 11, FAST_OV, video=None, progress=False)
    b = run_episodes("ClutterGrasp-v0", "random", 2, 11, FAST_OV, video=None, progress=False)
    assert a["per_episode"] == b["per_episode"]
    ep = a["per_episode"][0]
    assert {"attempts", "successful_attempts", "num_objects", "remaining", "knocked_off_count"} <= set(ep)
    assert 6 <= ep["num_objects"] <= 12
    assert "attempt_success_rate" in a and "clearance_rate" in a
    # an episode depends only on its own seed (env and policy are reseeded per episode)
    c = run_episodes("ClutterGrasp-v0", "random", 1, 12, FAST_OV, video=None, progress=False)
    assert c["per_episode"][0] == a["per_episode"][1]


def test_video_does_not_change_results(tmp_path):
    ov = {"obs_mode": "state", "task": {"time_limit": 0.5}}
    a = run_episodes("HandoverGrasp-v0", "random", 1, 5, ov, video=None, progress=False)
    path = tmp_path / "v" / "ep.mp4"
    b = run_episodes("HandoverGrasp-v0", "random", 1, 5, ov, video=str(path), progress=False)
    assert a["per_episode"] == b["per_episode"]
    assert path.stat().st_size > 0


def test_sweep_writes_plot_and_rows(tmp_path, capsys):
    png, js = tmp_path / "p" / "s.png", tmp_path / "s.json"
    rc = main(["sweep", "--env", "ConveyorGrasp-v0", "--policy", "idle", "--param", "conveyor.speed",
               "--values", "0.02,0.1", "--episodes", "1", "--plot", str(png), "--out", str(js), *FAST])
    assert rc == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = json.loads(js.read_text())["rows"]
    assert [r["value"] for r in rows] == [0.02, 0.1]
    assert [r["config"]["scene"]["speed"] for r in rows] == [0.02, 0.1]
    assert "conveyor.speed" in capsys.readouterr().out


def test_user_errors_exit_2(capsys):
    assert main(["bench", "--env", "NoSuchEnv-v0", "--policy", "idle", *FAST]) == 2
    err = capsys.readouterr().err
    assert "NoSuchEnv-v0" in err and "ConveyorGrasp-v0" in err and "ClutterGrasp-v0" in err
    assert main(["bench", "--env", "ConveyorGrasp-v0", "--set", "nonsense"]) == 2
    assert "nonsense" in capsys.readouterr().err
    assert main(["bench", "--env", "ConveyorGrasp-v0", "--policy", "bogus", *FAST]) == 2
    assert "idle" in capsys.readouterr().err
    assert main(["bench", "--env", "ConveyorGrasp-v0", "--set", "conveyor.nokey=1", *FAST]) == 2
    assert "nokey" in capsys.readouterr().err


def test_a_broken_object_folder_exits_2(tmp_path, capsys):
    """``--set objects=FOLDER`` with a broken mesh: one line naming the file, exit 2, before any episode runs."""
    (tmp_path / "good.obj").write_text("v 0 0 0\nv 0.05 0 0\nv 0 0.04 0\nv 0 0 0.03\nf 1 3 2\nf 1 2 4\nf 1 4 3\n"
                                       "f 2 3 4\n")
    (tmp_path / "broken.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99\n")
    assert main(["bench", "--env", "ConveyorGrasp-v0", "--policy", "idle", "--set", f"objects={tmp_path}",
                 *FAST]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0]
    assert err[0].startswith(f"dyngrasp: error: {tmp_path / 'broken.obj'}: faces index missing vertices")
    assert main(["bench", "--env", "ConveyorGrasp-v0", "--policy", "idle", "--set",
                 f"objects={tmp_path / 'nope'}", *FAST]) == 2
    assert "nope' does not exist" in capsys.readouterr().err
    (tmp_path / "broken.obj").unlink()
    assert main(["bench", "--env", "ConveyorGrasp-v0", "--policy", "idle", "--episodes", "1", "--set",
                 f"objects={tmp_path}", *FAST]) == 0  # the good one alone runs


def test_module_entry_point_and_lazy_imports():
    code = ("import sys, dyngrasp.app.cli, dyngrasp.app.bench, dyngrasp.evaluation; "
            "bad = [m for m in ('pybullet', 'envs', 'policies', 'matplotlib') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
    p = subprocess.run([sys.executable, "-m", "dyngrasp", "bench", "--env", "Bad-v0", "--no-progress"],
                       capture_output=True, text=True)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and "ConveyorGrasp-v0" in p.stderr
