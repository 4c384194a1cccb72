"""Free-floating Panda hand trials (envs.gripper_trial): a box grasped across its faces is picked,
a grasp beside it is not, a grasp whose finger lands on a neighbour is a collision, and trials are
deterministic."""

from __future__ import annotations

import numpy as np
import pytest

from dyngrasp.objects import get_object
from envs.gripper_trial import TIP_OFFSET, GripperTrial, TrialConfig, hand_pose

BOX = "proc_box_00"  # 5.3 x 3.8 x 5.8 cm, 58 g
# top-down grasp closing across the 3.8 cm faces: approach -z, closing +y, height +x
R_TOP = np.stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], axis=1)


@pytest.fixture(scope="module")
def trial():
    with GripperTrial() as t:
        yield t


def _box_scene(x: float = 0.5):
    o = get_object(BOX)
    h = o.dims[2]
    T = np.eye(4)
    T[:3, 3] = [x, 0.0, h / 2 + 1e-4]
    return o, T, h


def test_hand_pose_puts_fingertips_on_grasp_point():
    t = np.array([0.1, 0.2, 0.3])
    T = hand_pose(t, R_TOP, 0.02)
    assert np.allclose(T[:3, 3] + TIP_OFFSET * T[:3, 2], t + 0.02 * R_TOP[:, 0])
    assert np.allclose(T[:3, 1], R_TOP[:, 1]) and np.isclose(np.linalg.det(T[:3, :3]), 1.0)


def test_box_grasped_across_faces_succeeds(trial):
    o, T, h = _box_scene()
    t = T[:3, 3] + [0.0, 0.0, h / 2]  # grasp point on the top face, fingertips 2 cm below it
    r = trial.run([(o, T)], 0, t, R_TOP, 0.06, 0.02)
    assert r.success, r
    assert r.reason == "success" and r.rise > 0.09 and r.lifted
    assert max(r.approach_force.values()) < 20.0  # nothing but light brushes on the way
    assert all(d is not None and -0.03 < d < 0.005 for d in r.contact_depth)  # on the pads, near the tips
    assert abs(r.width - o.dims[1]) < 0.004  # the fingers stop on the faces
    # closing across the 5.3 cm faces (hand turned 90 degrees about the approach) works as well
    R90 = np.stack([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], axis=1)
    assert trial.run([(o, T)], 0, t, R90, 0.075, 0.02).success
    # deterministic: the same trial gives the same result
    r2 = trial.run([(o, T)], 0, t, R_TOP, 0.06, 0.02)
    assert r2.to_dict() == r.to_dict()


def test_grasp_beside_object_fails(trial):
    o, T, h = _box_scene()
    t = T[:3, 3] + [0.10, 0.0, h / 2]  # 10 cm beside the box
    r = trial.run([(o, T)], 0, t, R_TOP, 0.06, 0.02)
    assert not r.success
    assert r.reason == "missed" and r.width < 0.005 and abs(r.rise) < 0.01


def test_finger_landing_on_neighbour_is_a_collision(trial):
    o, T, h = _box_scene()
    T2 = T.copy()
    T2[1, 3] = 0.055  # a second box beside it: the +y finger comes down on its top
    t = T[:3, 3] + [0.0, 0.0, h / 2]
    r = trial.run([(o, T), (o, T2)], 0, t, R_TOP, 0.06, 0.02)
    assert not r.success and r.reason == "collision"
    assert r.approach_force["other"] > 20.0 and "other" in r.touched
    # without the 20 N rule the trial reports whatever the pushing hand achieved, never "collision"
    with GripperTrial(TrialConfig(approach_force_limit=None)) as free:
        r2 = free.run([(o, T), (o, T2)], 0, t, R_TOP, 0.06, 0.02)
    assert r2.reason != "collision" and r2.success == r2.lifted
    assert r2.approach_force == r.approach_force  # the rule only judges, the physics is the same


def test_at_pose_trial_needs_a_free_spawn():
    """approach_distance = 0: the open hand appears at the grasp pose. A clean grasp is picked with no
    approach contact; a hand placed with a finger inside a neighbour fails as collision by its spawn overlap,
    and with the overlap limit off the same physics is reported whatever it achieved."""
    o, T, h = _box_scene()
    t = T[:3, 3] + [0.0, 0.0, h / 2]
    with GripperTrial(TrialConfig(approach_distance=0.0)) as at:
        r = at.run([(o, T)], 0, t, R_TOP, 0.06, 0.02)
        assert r.success and max(r.spawn_penetration.values()) < 1e-3 and r.approach_force["target"] == 0.0
        T2 = T.copy()
        T2[1, 3] = 0.05  # a second box from y = +0.031: the +y finger (from y = +0.03 outward) is inside it
        r2 = at.run([(o, T), (o, T2)], 0, t, R_TOP, 0.06, 0.02)
        assert r2.reason == "collision" and r2.spawn_penetration["other"] > 0.002, r2
    with GripperTrial(TrialConfig(approach_distance=0.0, spawn_penetration_limit=None)) as free:
        r3 = free.run([(o, T), (o, T2)], 0, t, R_TOP, 0.06, 0.02)
    assert r3.reason != "collision" and r3.spawn_penetration == r2.spawn_penetration
    with pytest.raises(ValueError, match="approach_distance"):
        GripperTrial(TrialConfig(approach_distance=-0.1))


def test_panda_collision_model_agrees_with_the_trial():
    """panda_box_test (the evaluator's Panda box collision model) calls the neighbour grasp a collision and the
    clean one not; graspnetAPI's small gripper misses the neighbour under the hand body."""
    from dyngrasp.evaluation.protocols import gripper_box_test
    from dyngrasp.evaluation.scene_models import model_points
    from dyngrasp.geometry import transform_points
    from dyngrasp.panda_hand import panda_box_test

    o, T, h = _box_scene()
    t = (T[:3, 3] + [0.0, 0.0, h / 2])[None]
    pts = transform_points(T, model_points(BOX))
    args = (t, R_TOP[None], np.array([0.06]), np.array([0.02]))
    assert not panda_box_test(pts, *args)[0]
    T2 = T.copy()
    T2[1, 3] = 0.055
    both = np.concatenate([pts, transform_points(T2, model_points(BOX))])
    assert panda_box_test(both, *args)[0]
    # a neighbour 8 cm away sits under the 20.8 cm wide hand body, not under the evaluation gripper's palm
    T3 = T.copy()
    T3[1, 3] = 0.08
    T3[2, 3] += 0.045  # raised: its bottom is above the fingertips' reach, its top under the hand
    far = np.concatenate([pts, transform_points(T3, model_points(BOX))])
    assert panda_box_test(far, *args)[0] and not gripper_box_test(far, *args)[0][0]
