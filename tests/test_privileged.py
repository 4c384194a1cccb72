"""Privileged perception (the oracle tiers): NoiseOptions' checks; OraclePerceiver's world-frame, stamped,
top-down candidates of a real catalogue object; plans cached in the object frame (translation and small turns
reuse them, a turn past REPLAN_TURN or a change of the object set replans); the noisy oracle's position and
rotation noise (seeded, reproducible), misses and false positives. Offline: no simulator. The object's labels
are built (about 5 s) and cached on disk the first time; planning one object then takes about 1 s."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dyngrasp.objects import get_object, object_names
from dyngrasp.privileged import REPLAN_TURN, NoiseOptions, OraclePerceiver

NAME = "proc_box_00"  # a procedural box (novel split): a small primitive whose labels build quickly
CENTRE = np.array([0.5, 0.0, 0.1])
Q0 = np.array([0.0, 0.0, 0.0, 1.0])
EXT = np.asarray(get_object(NAME).extents)
SUPPORT = float(CENTRE[2] - EXT[2] / 2 - 1e-3)  # the table top just below the box's bottom face
WORKSPACE = (np.array([0.3, -0.2, 0.05]), np.array([0.7, 0.2, 0.3]))
COS_TILT = math.cos(math.radians(20.0))


def _obj(position=CENTRE, quaternion=Q0, name="obj0"):
    return {"name": name, "object": NAME, "position": np.asarray(position, float),
            "quaternion": np.asarray(quaternion, float)}


def _rz_quat(angle: float) -> np.ndarray:
    return Rotation.from_euler("z", angle).as_quat()


def _is_rotation(R: np.ndarray) -> bool:
    return bool(np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0.999999)


@pytest.fixture(scope="module")
def exact():
    """The exact oracle's first frame of the box at CENTRE (one plan, shared)."""
    oracle = OraclePerceiver(SUPPORT)
    return oracle.perceive([_obj()], [], 1.5)


def test_the_object_is_a_small_box_of_the_catalogue():
    assert NAME in object_names("novel") and NAME not in object_names("seen")
    obj = get_object(NAME)
    assert obj.kind == "box" and np.allclose(obj.extents, obj.dims)
    assert EXT.max() < 0.08  # fits the Panda's 8 cm opening whatever the grasp


# ---------------------------------------------------------------------- NoiseOptions
@pytest.mark.parametrize("kwargs, match", [
    ({"position_std": -0.001}, "position_std must be a finite number >= 0"),
    ({"rotation_std_deg": -1.0}, "rotation_std_deg must be a finite number >= 0"),
    ({"miss_rate": -0.1}, "miss_rate must be a finite number >= 0"),
    ({"false_positive_rate": -2}, "false_positive_rate must be a finite number >= 0"),
    ({"miss_rate": 1.01}, r"miss_rate must be in \[0, 1\]"),
    ({"position_std": float("nan")}, "position_std must be a finite number >= 0"),
    ({"rotation_std_deg": float("inf")}, "rotation_std_deg must be a finite number >= 0"),
    ({"position_std": True}, "position_std must be a finite number >= 0"),
    ({"false_positive_rate": "5"}, "false_positive_rate must be a finite number >= 0"),
])
def test_bad_noise_options_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        NoiseOptions(**kwargs)


def test_noise_options_defaults_are_the_exact_oracle():
    assert not NoiseOptions().any
    assert NoiseOptions(miss_rate=1.0).any and NoiseOptions(false_positive_rate=0.5).any
    assert NoiseOptions(position_std=0, rotation_std_deg=0, miss_rate=0, false_positive_rate=0) == NoiseOptions()


def test_bad_perceiver_arguments_raise():
    with pytest.raises(ValueError, match="top must be >= 1"):
        OraclePerceiver(SUPPORT, top=0)
    with pytest.raises(ValueError, match="false positives need the workspace box"):
        OraclePerceiver(SUPPORT, noise=NoiseOptions(false_positive_rate=1.0))


# ---------------------------------------------------------------------- the exact oracle
def test_candidates_are_stamped_world_frame_top_down_grasps_on_the_object(exact):
    assert exact.stamp == 1.5 and exact.planned == 1
    assert 1 <= len(exact.candidates) <= 3  # top=3 grasps per object
    lo, hi = CENTRE - EXT / 2, CENTRE + EXT / 2
    for c in exact.candidates:
        assert c.stamp == 1.5 and c.depth == 0.0 and c.object_id == 0
        assert _is_rotation(c.rotation)
        assert -c.rotation[2, 0] >= COS_TILT - 1e-9  # approach (column 0) within 20 deg of straight down
        # world frame: the fingertip centre lies inside the box (x, y) and above the support
        assert (c.position[:2] > lo[:2] - 1e-6).all() and (c.position[:2] < hi[:2] + 1e-6).all()
        assert SUPPORT < c.position[2] <= hi[2] + 1e-6
        assert 0.0 < c.width <= 0.08 and 0.0 < c.score <= 1.1


def test_a_translated_object_moves_its_candidates_without_replanning(exact):
    oracle = OraclePerceiver(SUPPORT)
    first = oracle.perceive([_obj()], [], 1.0)
    assert first.planned == 1 and len(first.candidates) == len(exact.candidates)
    shift = np.array([0.05, 0.02, 0.0])
    moved = oracle.perceive([_obj(CENTRE + shift)], [], 1.05)
    assert moved.planned == 0 and moved.stamp == 1.05
    assert len(moved.candidates) == len(first.candidates)
    for a, b in zip(first.candidates, moved.candidates, strict=True):
        np.testing.assert_allclose(b.position - a.position, shift, atol=1e-12)
        np.testing.assert_allclose(b.rotation, a.rotation, atol=1e-12)
        assert b.stamp == 1.05 and (b.width, b.score, b.object_id) == (a.width, a.score, a.object_id)
    # the plan does not depend on the order of the calls: the exact oracle planned the same grasps
    for a, b in zip(first.candidates, exact.candidates, strict=True):
        np.testing.assert_allclose(a.position, b.position, atol=1e-12)


def test_a_small_turn_reuses_the_plan_in_the_object_frame():
    oracle = OraclePerceiver(SUPPORT)
    first = oracle.perceive([_obj()], [], 0.0)
    a = 0.5 * REPLAN_TURN
    turned = oracle.perceive([_obj(quaternion=_rz_quat(a))], [], 0.05)
    assert turned.planned == 0
    Rz = Rotation.from_euler("z", a).as_matrix()
    for c0, c1 in zip(first.candidates, turned.candidates, strict=True):
        np.testing.assert_allclose(c1.position, CENTRE + Rz @ (c0.position - CENTRE), atol=1e-12)
        np.testing.assert_allclose(c1.rotation, Rz @ c0.rotation, atol=1e-12)


def test_a_turn_past_replan_turn_replans():
    oracle = OraclePerceiver(SUPPORT)
    assert oracle.perceive([_obj()], [], 0.0).planned == 1
    turned = oracle.perceive([_obj(quaternion=_rz_quat(REPLAN_TURN + 0.15))], [], 0.05)
    assert turned.planned == 1 and len(turned.candidates) >= 1
    for c in turned.candidates:
        assert -c.rotation[2, 0] >= COS_TILT - 1e-9 and c.stamp == 0.05
    # the new plan is kept from the new pose on
    assert oracle.perceive([_obj(CENTRE + [0.01, 0.0, 0.0], _rz_quat(REPLAN_TURN + 0.15))], [], 0.1).planned == 0


def test_removing_an_object_replans_the_rest():
    oracle = OraclePerceiver(SUPPORT)
    two = [_obj(), _obj(CENTRE + [0.0, 0.15, 0.0], name="obj1")]
    p = oracle.perceive(two, [], 0.0)
    assert p.planned == 2
    assert {c.object_id for c in p.candidates} == {0, 1}
    assert oracle.perceive(two, [], 0.05).planned == 0  # same objects, same poses: the plans are kept
    p = oracle.perceive(two[:1], [], 0.1)  # obj1 was grasped and removed
    assert p.planned == 1 and {c.object_id for c in p.candidates} == {0}
    assert oracle.perceive(two[:1], [], 0.15).planned == 0


# ---------------------------------------------------------------------- the noisy oracle
def _frames(oracle, n, objects=None):
    objects = [_obj()] if objects is None else objects
    return [oracle.perceive(objects, [], 0.05 * k) for k in range(n)]


def test_position_noise_has_the_asked_std_and_is_seeded(exact):
    std = 0.01
    oracle = OraclePerceiver(SUPPORT, noise=NoiseOptions(position_std=std), seed=3)
    frames = _frames(oracle, 300)
    truth = np.array([c.position for c in exact.candidates])
    err = np.array([[c.position for c in f.candidates] for f in frames]) - truth  # (frames, candidates, 3)
    err = err.reshape(-1, 3)
    assert len(err) == 300 * len(truth)
    assert np.all(np.abs(err.std(axis=0) - std) < 0.1 * std)  # ~0.01 per axis (>= 300 samples each)
    assert np.all(np.abs(err.mean(axis=0)) < 0.2 * std)
    assert abs(np.corrcoef(err[:, 0], err[:, 1])[0, 1]) < 0.15  # independent axes
    for f in frames:  # only the position is degraded
        for c, t in zip(f.candidates, exact.candidates, strict=True):
            np.testing.assert_allclose(c.rotation, t.rotation, atol=1e-12)
            assert (c.width, c.score, c.object_id) == (t.width, t.score, t.object_id)
        assert all(c.stamp == f.stamp for c in f.candidates)
    # reset(seed) replays the same noise; another seed does not
    oracle.reset(3)
    again = _frames(oracle, 300)
    for f, g in zip(frames, again, strict=True):
        for a, b in zip(f.candidates, g.candidates, strict=True):
            np.testing.assert_array_equal(a.position, b.position)
    oracle.reset(4)
    other = _frames(oracle, 2)
    assert not np.allclose(other[0].candidates[0].position, frames[0].candidates[0].position)


def test_rotation_noise_keeps_proper_rotations_of_the_asked_size(exact):
    std_deg = 5.0
    oracle = OraclePerceiver(SUPPORT, noise=NoiseOptions(rotation_std_deg=std_deg), seed=0)
    angles = []
    for f in _frames(oracle, 200):
        for c, t in zip(f.candidates, exact.candidates, strict=True):
            assert _is_rotation(c.rotation)
            np.testing.assert_array_equal(c.position, t.position)
            angles.append(Rotation.from_matrix(c.rotation @ t.rotation.T).magnitude())
    # |N(0, s)| has mean s sqrt(2 / pi)
    assert np.degrees(np.mean(angles)) == pytest.approx(std_deg * math.sqrt(2 / math.pi), rel=0.1)


def test_miss_rate_drops_candidates(exact):
    none = OraclePerceiver(SUPPORT, noise=NoiseOptions(miss_rate=1.0))
    frames = _frames(none, 5)
    assert frames[0].planned == 1 and all(f.candidates == [] for f in frames)
    half = OraclePerceiver(SUPPORT, noise=NoiseOptions(miss_rate=0.5), seed=1)
    kept = sum(len(f.candidates) for f in _frames(half, 200)) / (200 * len(exact.candidates))
    assert kept == pytest.approx(0.5, abs=0.07)


def test_false_positives_are_proper_spurious_grasps_inside_the_workspace(exact):
    rate = 5.0
    oracle = OraclePerceiver(SUPPORT, noise=NoiseOptions(false_positive_rate=rate), workspace=WORKSPACE, seed=2)
    frames = _frames(oracle, 60)
    lo, hi = WORKSPACE
    counts = []
    for f in frames:
        real = [c for c in f.candidates if c.object_id != -1]
        fake = [c for c in f.candidates if c.object_id == -1]
        assert len(real) == len(exact.candidates)  # the true ones all stay (no misses, no noise)
        counts.append(len(fake))
        for c in fake:
            assert (c.position >= lo).all() and (c.position <= hi).all()
            assert _is_rotation(c.rotation)
            assert -c.rotation[2, 0] > 0.5  # top-down-ish: a small random tilt from straight down
            assert abs(c.rotation[2, 1]) < 0.8  # the closing axis close to horizontal
            assert 0.02 <= c.width <= 0.07 and 0.0 <= c.score <= 1.0 and c.stamp == f.stamp
    assert sum(counts) > 0 and np.mean(counts) == pytest.approx(rate, rel=0.25)  # Poisson(5) per frame
    assert len(set(counts)) > 1
