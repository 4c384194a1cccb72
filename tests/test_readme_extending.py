"""The README's "Extending dyngrasp" snippets run as printed, and what they register is usable by name.

Each snippet runs in its own interpreter (followed by the checks below), so that its registrations do not leak
into the registries the other tests see (e.g. ``DETECTORS.names()`` in tests/test_registry.py)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MARKER = re.compile(r"<!-- readme-extending: (\w+) -->\n```python\n(.*?)```", re.S)


def snippets() -> dict[str, str]:
    """The marked Python blocks of README.md by name."""
    return {m.group(1): m.group(2) for m in MARKER.finditer((ROOT / "README.md").read_text())}


CHECKS = {
    "scene": """
import gymnasium as gym
from dyngrasp.objects import object_names

env = gym.make("FastConveyorGrasp-v0", obs_mode="state", task={"time_limit": 0.5})
obs, info = env.reset(seed=0)
cfg = env.unwrapped.cfg
assert cfg.scene.speed == 0.3 and cfg.objects == "novel", (cfg.scene.speed, cfg.objects)
novel = set(object_names("novel"))
assert info["objects"] and all(o["object"] in novel for o in info["objects"]), info["objects"]
obs, reward, terminated, truncated, info = env.step(env.action_space.sample() * 0)
assert obs["robot"].shape == (22,)
env.close()
# a gym.make kwarg still overrides the variant's default
env = gym.make("FastConveyorGrasp-v0", obs_mode="state", conveyor={"speed": 0.1, "motion": "stop_and_go"})
assert env.unwrapped.cfg.scene.speed == 0.1 and env.unwrapped.cfg.scene.motion == "stop_and_go"
env.close()
from dyngrasp.app.jobs import check_env_id
check_env_id("FastConveyorGrasp-v0")  # accepted by the benchmark runner
print("ok")
""",
    "detector": """
import numpy as np
from dyngrasp.detection.registry import DETECTORS, make_detector
from dyngrasp.geometry import RGBDFrame, intrinsics_from_fov
from dyngrasp.registry import OptionError

K = intrinsics_from_fov(64, 48, 50.0)
depth = np.full((48, 64), 0.6, np.float32)
depth[20:24, 30:36] = 0.5  # a box top 10 cm nearer than the table
depth[0, 0] = 0.0  # no reading
frame = RGBDFrame(np.zeros((48, 64, 3), np.uint8), depth, K, np.eye(4))
g = make_detector("my_detector", {"width": 0.05}).detect(frame)
assert len(g) == 1 and g.frame == "camera" and np.isclose(g.widths[0], 0.05)
assert np.isclose(g.translations[0, 2], 0.5) and np.allclose(g.rotations[0][:, 0], [0, 0, 1])
assert len(make_detector("my_detector").detect(RGBDFrame(frame.rgb, np.zeros_like(depth), K, np.eye(4)))) == 0
try:
    make_detector("my_detector", {"width": 0.5})
except OptionError as e:
    assert "width" in str(e)
else:
    raise AssertionError("width 0.5 m was accepted")
assert "my_detector" in DETECTORS.names(privileged=False)
print("ok")
""",
    "selector": """
import numpy as np
from scipy.spatial.transform import Rotation
from dyngrasp.panda import RobotState
from dyngrasp.selection import SELECTORS, SelectionInput
from dyngrasp.tracking import Track

R_DOWN = Rotation.from_euler("y", 90, degrees=True).as_matrix()  # approach -z


def trk(i, p, score, R=R_DOWN):
    return Track(i, np.asarray(p, float), np.zeros(3), np.eye(6) * 1e-4, R, 0.04, score, hits=5, misses=0, age=5,
                 confirmed=True, stamp=0.0, born=0.0, last_hit=0.0)


robot = RobotState(np.zeros(7), np.zeros(7), np.array([0.45, 0.0, 0.35]), np.array([1.0, 0.0, 0.0, 0.0]), 0.08)
tracks = [trk(0, (0.60, 0.15, 0.10), 0.9), trk(1, (0.45, 0.02, 0.10), 0.3),
          trk(2, (0.45, 0.0, 0.10), 0.99, Rotation.from_euler("x", 80, degrees=True).as_matrix() @ R_DOWN)]
inp = SelectionInput(tracks, robot, None, 0.0)
sel = SELECTORS.make("my_selector", {"max_tilt_deg": 30.0}).select(inp)
assert sel.choice == 1, sel  # the nearest of the feasible ones; track 2 is tilted too far
assert set(sel.scores) == {0, 1}
assert SELECTORS.make("best", {"max_tilt_deg": 30.0, "w_time": 0.0}).select(inp).choice == 0  # the best score
assert SELECTORS.make("my_selector").select(SelectionInput((), robot, None, 0.0)).choice is None
print("ok")
""",
}


def test_the_readme_has_the_three_snippets_before_the_status():
    text = (ROOT / "README.md").read_text()
    assert set(snippets()) == set(CHECKS)
    assert text.index("## Extending dyngrasp") < text.index("## Status")
    assert text.index("## RNGNet") < text.index("## Extending dyngrasp")


@pytest.mark.parametrize("name", sorted(CHECKS))
def test_readme_snippet_runs_and_registers(name):
    code = snippets()[name] + "\n" + CHECKS[name]
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.strip().splitlines()[-1] == "ok"
