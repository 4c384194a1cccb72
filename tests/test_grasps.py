"""GraspSet conversions, frames, symmetry and NMS."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dyngrasp.grasps import GraspSet, rngnet_rotation
from dyngrasp.grippers import PANDA, GripperSpec


def _random_set(n=50, seed=0, frame="camera"):
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=rng).as_matrix()
    return GraspSet(rng.uniform(-1, 1, (n, 3)), R, rng.uniform(0, 0.08, n), rng.choice([0.01, 0.02, 0.03, 0.04], n),
                    rng.uniform(0, 1, n), rng.integers(-1, 5, n), frame)


def test_graspnet_round_trip():
    g = _random_set()
    rows = g.to_graspnet()
    assert rows.shape == (50, 17)
    h = GraspSet.from_graspnet(rows)
    for a in ("translations", "rotations", "widths", "depths", "scores", "object_ids", "heights"):
        assert np.allclose(getattr(g, a), getattr(h, a))


def test_rngnet_round_trip_and_range():
    rng = np.random.default_rng(1)
    n = 200
    rows = np.stack([*rng.uniform(-1, 1, (3, n)), rng.uniform(-np.pi / 2, np.pi / 2, n),
                     rng.uniform(-1.2, 1.2, n), rng.uniform(-1.2, 1.2, n), rng.uniform(0.01, 0.08, n)], 1)
    g = GraspSet.from_rngnet(rows)
    back = g.to_rngnet()
    assert np.allclose(back, rows, atol=1e-9)
    assert (back[:, 3] >= -np.pi / 2).all() and (back[:, 3] < np.pi / 2).all()


def test_rngnet_base_rotation_columns():
    th = 0.3
    R = rngnet_rotation(th, 0.0, 0.0)[0]
    assert np.allclose(R[:, 0], [0, 0, 1])
    assert np.allclose(R[:, 1], [-np.cos(th), np.sin(th), 0])
    assert np.allclose(R[:, 2], [-np.sin(th), -np.cos(th), 0])


def test_symmetry_twin_is_the_same_gripper():
    th, ga, be = 1.2, 0.4, -0.3
    R1 = rngnet_rotation(th, ga, be)[0]
    R2 = rngnet_rotation(th + np.pi, -ga, -be)[0]
    # same approach, closing axis flipped: a 180-degree turn about the approach axis
    assert np.allclose(R1[:, 0], R2[:, 0])
    assert np.allclose(R1[:, 1], -R2[:, 1])
    # wrapping theta out of range gives back the canonical form
    g = GraspSet.from_rngnet(np.array([[0, 0, 0.5, th + np.pi - 2 * np.pi, -ga, -be, 0.05]]))
    assert np.allclose(g.to_rngnet()[0, 3:6], [th, ga, be])


def test_frame_change_round_trip():
    g = _random_set(frame="camera")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.3, -0.2, 1.0]).as_matrix()
    T[:3, 3] = [0.5, -0.1, 0.7]
    w = g.transformed(T, "world")
    assert w.frame == "world"
    back = w.transformed(np.linalg.inv(T), "camera")
    assert np.allclose(back.translations, g.translations) and np.allclose(back.rotations, g.rotations)
    with pytest.raises(ValueError, match="different frames"):
        GraspSet.concatenate([g, w])


def test_nms_rules():
    R0 = np.eye(3)
    R_small = Rotation.from_euler("x", 20, degrees=True).as_matrix()
    R_big = Rotation.from_euler("x", 40, degrees=True).as_matrix()
    t = np.array([[0, 0, 0], [0.01, 0, 0], [0.01, 0, 0], [0.05, 0, 0]], float)
    g = GraspSet(t, np.stack([R0, R_small, R_big, R0]), np.full(4, 0.05), 0.02, [0.9, 0.8, 0.7, 0.6])
    kept = g.nms()
    # #1 is close in both translation and rotation -> suppressed; #2 differs by 40 deg; #3 is 5 cm away
    assert np.allclose(kept.scores, [0.9, 0.7, 0.6])
    flipped = GraspSet(t[:2], np.stack([R0, R0 @ np.diag([1.0, -1, -1])]), np.full(2, 0.05), 0.02, [0.9, 0.8])
    assert len(flipped.nms()) == 2 and len(flipped.nms(symmetric=True)) == 1
    assert len(GraspSet.empty().nms()) == 0


def test_validation():
    with pytest.raises(ValueError, match="NaN"):
        GraspSet([[np.nan, 0, 0]], np.eye(3)[None], [0.05], 0.02, [1.0])
    with pytest.raises(ValueError, match="proper rotations"):
        GraspSet([[0, 0, 0]], (2 * np.eye(3))[None], [0.05], 0.02, [1.0])


def test_gripper_spec():
    big = PANDA.scaled(2.0)
    assert big.max_width == pytest.approx(0.16) and big.w_ref == pytest.approx(0.12)
    assert big.key() != PANDA.key()
    with pytest.raises(ValueError):
        GripperSpec("bad", max_width=-1)
