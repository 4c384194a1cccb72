"""The privileged expert's oracle grasp source and the policy options (one reset clutter scene)."""

import gymnasium as gym
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import envs  # noqa: F401 - registers the envs
from dyngrasp.app.bench import BenchError, parse_policy_options
from dyngrasp.app.cli import main
from dyngrasp.grasps import GraspSet
from dyngrasp.labels.antipodal import MeshCaster
from dyngrasp.labels.oracle_grasps import SIM_FINGERS
from dyngrasp.labels.scene_labels import OccupancyGrid, collides
from dyngrasp.objects import get_object
from policies import POLICIES, make_policy


@pytest.fixture(scope="module")
def clutter():
    env = gym.make("ClutterGrasp-v0", obs_mode="state")
    obs, info = env.reset(seed=0)
    yield env, obs, info
    env.close()


def _pose(o: dict) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rotation.from_quat(o["quaternion"]).as_matrix(), o["position"]
    return T


def test_oracle_picks_reachable_collision_free_grasp(clutter):
    env, obs, info = clutter
    pol = make_policy("expert", env, options={"grasp_source": "oracle"})
    pol.reset(obs, info)
    a = pol.act(obs, info)
    assert a.shape == (7,) and np.isfinite(a).all()
    assert pol.plan_stats.get("oracle") == 1 and pol.grasp_R_obj is not None
    objects = {o["name"]: o for o in info["objects"]}
    o = objects[pol.target]
    T = _pose(o)
    R_ee = T[:3, :3] @ pol.grasp_R_obj  # EE target: z = approach, y = closing
    approach, closing = R_ee[:, 2], R_ee[:, 1]
    # reachable: within the cone around straight down, fingertips above the table
    assert np.degrees(np.arccos(-approach[2])) <= POLICIES.options("expert").max_tilt_deg + 1e-6
    tips = T[:3, :3] @ pol.grasp_offset + T[:3, 3] + 0.006 * approach
    assert tips[2] > 0.009
    # collision-free: the open fingers at the grasp, in a fresh grid of every object, miss the others and the table
    casters = [MeshCaster(get_object(o["object"]).mesh())] + [
        MeshCaster(get_object(x["object"]).mesh()) for n, x in objects.items() if n != pol.target]
    poses = [T] + [_pose(x) for n, x in objects.items() if n != pol.target]
    grid = OccupancyGrid(list(zip(casters, poses, strict=True)), pitch=0.004)
    depth = 0.02
    R_g = np.stack([approach, closing, np.cross(approach, closing)], axis=1)
    g = GraspSet(tips[None] - depth * approach, R_g[None], [0.08], [depth], [1.0], 0, "world")
    assert not collides(g, np.ones(1, dtype=np.uint64), grid, SIM_FINGERS, table_z=0.0)[0]
    # the grasp is on the object: the closing line through the fingertips meets it on both sides
    c_obj = np.linalg.inv(T[:3, :3]) @ (tips - T[:3, 3])
    y_obj = np.linalg.inv(T[:3, :3]) @ closing
    hits = [casters[0].cast_front((c_obj - s * 0.04 * y_obj)[None], (s * y_obj)[None])[0][0] for s in (1, -1)]
    assert all(np.isfinite(h) and h < 0.04 for h in hits)


def test_planner_source_still_plans_top_down(clutter):
    env, obs, info = clutter
    pol = make_policy("expert", env, options={"grasp_source": "planner"})
    pol.reset(obs, info)
    pol.act(obs, info)
    assert pol.target is not None and pol.grasp_R_obj is None and not pol.plan_stats


def test_unknown_options_raise(clutter):
    env = clutter[0]
    with pytest.raises(ValueError, match=r"unknown option 'bogus' for policy 'expert'; valid options: grasp_source"):
        make_policy("expert", env, options={"bogus": 1})
    with pytest.raises(ValueError, match=r"grasp_source of policy 'expert' must be one of 'oracle', 'planner'"):
        make_policy("expert", env, options={"grasp_source": "magic"})
    with pytest.raises(ValueError, match=r"max_tilt_deg of policy 'expert' must be float"):
        make_policy("expert", env, options={"max_tilt_deg": "steep"})
    with pytest.raises(ValueError, match=r"max_tilt_deg of policy 'expert' must be in \[0.0, 60.0\], got 75"):
        make_policy("expert", env, options={"max_tilt_deg": 75})
    with pytest.raises(ValueError, match=r"for policy 'idle'; valid options: none"):
        make_policy("idle", env, options={"grasp_source": "oracle"})
    assert parse_policy_options(["grasp_source=planner", "max_tilt_deg=15"]) == {
        "grasp_source": "planner", "max_tilt_deg": 15}
    for bad in (["grasp_source"], ["a.b=1"], ["x="], ["x=1", "x=2"]):
        with pytest.raises(BenchError):
            parse_policy_options(bad)


def test_cli_rejects_unknown_policy_option(capsys):
    rc = main(["bench", "--env", "ConveyorGrasp-v0", "--policy", "expert", "--episodes", "1", "--set",
               "obs_mode=state", "--no-progress", "--policy-arg", "speed=fast"])
    assert rc == 2
    assert "unknown option 'speed' for policy 'expert'" in capsys.readouterr().err
