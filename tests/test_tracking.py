"""The grasp tracker (dyngrasp.tracking) on synthetic detections: one track through stop-and-go, jaw flips,
outliers and dropouts; prediction; Hungarian association; birth/death rules; errors; the registry."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dyngrasp.grasps import GraspSet
from dyngrasp.registry import OptionError, resolved_config
from dyngrasp.tracking import (
    TRACKERS,
    Candidate,
    GraspTracker,
    KalmanGraspTracker,
    PassthroughTracker,
    TrackerOptions,
    candidates_from_grasps,
    jaw_twin,
    symmetric_angle,
)

NOISE = 0.003
R_DOWN = Rotation.from_euler("y", 90, degrees=True).as_matrix()  # approach -z
R_TILT = Rotation.from_euler("xyz", [20, 70, -35], degrees=True).as_matrix()


def _cand(p, t, R=R_DOWN, score=0.9, width=0.04):
    return Candidate(np.asarray(p, dtype=float), R, width, score, t)


def _tracker(**kw):
    return KalmanGraspTracker(TrackerOptions(measurement_noise=NOISE, **kw))


def _stop_and_go(t):
    """0.15 m/s along x for 1 s, stopped for 1 s, then 0.15 m/s again: position, velocity."""
    v = 0.15
    x = v * min(t, 1.0) + v * max(0.0, t - 2.0)
    moving = t < 1.0 or t >= 2.0
    return np.array([0.4 + x, 0.0, 0.1]), np.array([v if moving else 0.0, 0.0, 0.0])


@pytest.mark.parametrize("hz", [10.0, 20.0])
def test_stop_and_go_keeps_one_track_and_its_velocity_converges(hz):
    rng = np.random.default_rng(0)
    tr = _tracker()
    ids, moving_err, stopped_speed = set(), [], []
    for t in np.arange(0.0, 3.5, 1.0 / hz):
        p, v = _stop_and_go(t)
        tracks = tr.update([_cand(p + rng.normal(0, NOISE, 3), t)], t)
        ids |= {x.id for x in tr.tracks(confirmed_only=False)}
        if t > 0.3:
            assert len(tracks) == 1
        if not tracks:
            continue
        settled = t - max(x for x in (0.0, 1.0, 2.0) if x <= t) > 0.4  # s since the last change
        if settled and (t < 1.0 or t >= 2.0):
            moving_err.append(np.linalg.norm(tracks[0].velocity - v))
        elif settled:
            stopped_speed.append(np.linalg.norm(tracks[0].velocity))
    assert ids == {0}
    assert max(moving_err) < 0.05 and np.sqrt(np.mean(np.square(moving_err))) < 0.03  # m/s
    assert max(stopped_speed) < 0.01


def test_jaw_flip_is_the_same_grasp():
    rng = np.random.default_rng(1)
    tr = _tracker()
    for k in range(30):
        t = k / 15
        R = R_TILT if k % 2 == 0 else jaw_twin(R_TILT)  # the detector reports either twin
        R = Rotation.from_rotvec(rng.normal(0, np.deg2rad(2.0), 3)).as_matrix() @ R
        tracks = tr.update([_cand([0.5, 0.1 * t, 0.2] + rng.normal(0, NOISE, 3), t, R)], t)
    assert [x.id for x in tr.tracks(confirmed_only=False)] == [0]
    rot = tracks[0].rotation
    assert np.allclose(rot.T @ rot, np.eye(3), atol=1e-9) and np.linalg.det(rot) > 0
    # smoothing stayed on one twin (a naive average of R and its twin would be 90 degrees off)
    assert np.degrees(symmetric_angle(rot, R_TILT)) < 3.0
    assert np.degrees(symmetric_angle(R_TILT, jaw_twin(R_TILT))) < 1e-4


@pytest.mark.parametrize("with_true_detection", [False, True])
def test_outlier_does_not_move_the_track_and_its_tentative_track_dies(with_true_detection):
    rng = np.random.default_rng(2)
    tr = _tracker()
    truth = lambda t: np.array([0.5, -0.2 + 0.1 * t, 0.1])  # noqa: E731
    for k in range(20):
        t = k / 15
        tr.update([_cand(truth(t) + rng.normal(0, NOISE, 3), t)], t)
    before = tr.predict(0, 20 / 15).position
    t = 20 / 15
    cands = [_cand(truth(t) + np.array([0.0, 0.0, 0.2]), t, score=0.99)]
    if with_true_detection:
        cands.append(_cand(truth(t) + rng.normal(0, NOISE, 3), t))
    tracks = tr.update(cands, t)
    assert [x.id for x in tracks] == [0]
    assert np.linalg.norm(tracks[0].position - before) < 0.006
    tentative = [x for x in tr.tracks(confirmed_only=False) if not x.confirmed]
    assert len(tentative) == 1 and np.linalg.norm(tentative[0].position - cands[0].position) < 1e-9
    for k in range(21, 25):
        t = k / 15
        tracks = tr.update([_cand(truth(t) + rng.normal(0, NOISE, 3), t)], t)
    assert [x.id for x in tr.tracks(confirmed_only=False)] == [0]
    assert np.linalg.norm(tracks[0].position - truth(t)) < 0.006


def test_survives_dropouts_and_reacquires_with_the_same_id():
    rng = np.random.default_rng(3)
    tr = _tracker()
    v = np.array([0.0, 0.15, 0.0])
    truth = lambda t: np.array([0.5, -0.3, 0.1]) + v * t  # noqa: E731
    for k in range(45):
        t = k / 15
        dropout = 20 <= k < 28  # 8 frames (0.53 s) without a detection
        tracks = tr.update([] if dropout else [_cand(truth(t) + rng.normal(0, NOISE, 3), t)], t)
        assert [x.id for x in tracks] == ([0] if k >= 2 else [])  # confirmed at the third hit
        if dropout:
            assert tracks[0].misses == k - 19
            assert np.linalg.norm(tracks[0].position - truth(t)) < 0.03  # coasting on its velocity
    assert tracks[0].misses == 0 and tracks[0].hits == 45 - 8
    assert np.linalg.norm(tracks[0].position - truth(t)) < 0.006


def test_predict_extrapolates_with_the_velocity_and_changes_nothing():
    rng = np.random.default_rng(4)
    tr = _tracker()
    v = np.array([0.1, 0.05, 0.0])
    truth = lambda t: np.array([0.4, -0.2, 0.15]) + v * t  # noqa: E731
    for k in range(31):
        t = k / 15
        tracks = tr.update([_cand(truth(t) + rng.normal(0, NOISE, 3), t)], t)
    snapshot = tracks[0]
    p, vel, rot = tr.predict(snapshot.id, t + 0.3)
    assert np.linalg.norm(p - truth(t + 0.3)) < 0.01
    assert np.linalg.norm(vel - v) < 0.03
    assert np.allclose(rot, snapshot.rotation)
    assert np.allclose(tr.predict(snapshot.id, t).position, snapshot.position)
    after = tr.tracks()[0]
    assert np.array_equal(after.state, snapshot.state) and after.stamp == snapshot.stamp
    with pytest.raises(KeyError, match="no live track with id 7"):
        tr.predict(7, t)


def test_two_objects_crossing_keep_their_ids():
    rng = np.random.default_rng(5)
    tr = _tracker()
    va, vb = np.array([0.15, 0.0, 0.0]), np.array([-0.15, 0.0, 0.0])
    a0, b0 = np.array([0.3, 0.0, 0.1]), np.array([0.6, 0.012, 0.1])  # lines 12 mm apart, crossing at t = 1 s
    for k in range(31):
        t = k / 15
        pa, pb = a0 + va * t, b0 + vb * t
        cands = [_cand(pa + rng.normal(0, NOISE, 3), t), _cand(pb + rng.normal(0, NOISE, 3), t)]
        tracks = tr.update(cands[:: 1 if k % 2 else -1], t)  # the order of the candidates carries nothing
        if k == 5:
            ida = min(tracks, key=lambda x: np.linalg.norm(x.position - pa)).id
    by_id = {x.id: x for x in tracks}
    assert len(tr.tracks(confirmed_only=False)) == 2
    assert np.linalg.norm(by_id[ida].position - pa) < 0.01
    assert np.linalg.norm(by_id[1 - ida].position - pb) < 0.01
    assert by_id[ida].velocity[0] > 0.1 and by_id[1 - ida].velocity[0] < -0.1


def test_association_is_hungarian_not_greedy():
    tr = KalmanGraspTracker(TrackerOptions(measurement_noise=0.005))
    a, b = np.array([0.5, 0.0, 0.1]), np.array([0.52, 0.0, 0.1])
    for k in range(15):
        tr.update([_cand(a, k / 15), _cand(b, k / 15)], k / 15)
    ids = {int(np.argmin([np.linalg.norm(x.position - p) for p in (a, b)])): x.id for x in tr.tracks()}
    t = 1.0
    # the closest pair is (track a, candidate at +6 mm): greedy takes it and leaves track b without a candidate;
    # the optimal assignment gives each track the candidate on its side
    cands = [_cand(a + [-0.015, 0, 0], t), _cand(a + [0.006, 0, 0], t)]
    tracks = {x.id: x for x in tr.update(cands, t)}
    assert len(tr.tracks(confirmed_only=False)) == 2
    assert all(x.misses == 0 for x in tracks.values())
    assert tracks[ids[0]].position[0] < a[0] and tracks[ids[1]].position[0] < b[0]


def test_birth_confirmation_and_death_rules():
    o = dict(confirm_hits=3, confirm_window=0.5, max_misses=4)
    tr = _tracker(**o)
    p = np.array([0.5, 0.0, 0.1])
    assert tr.update([_cand(p, 0.0)], 0.0) == []
    assert tr.update([_cand(p, 0.1)], 0.1) == []
    assert [x.id for x in tr.update([_cand(p, 0.2)], 0.2)] == [0]  # third hit within 0.5 s
    for k in range(3):
        assert len(tr.update([], 0.3 + 0.1 * k)) == 1
    assert tr.update([], 0.6) == []  # the fourth consecutive miss kills it
    # a tentative track dies at its first miss; too slow a confirmation dies with the window
    tr.reset()
    tr.update([_cand(p, 0.0)], 0.0)
    tr.update([], 0.1)
    assert tr.tracks(confirmed_only=False) == []
    tr.reset()
    for k in range(3):
        tr.update([_cand(p, 0.3 * k)], 0.3 * k)
    assert tr.tracks(confirmed_only=False) == []
    # the covariance bound
    tr = _tracker(max_position_std=0.01, max_misses=1000)
    for k in range(5):
        tr.update([_cand(p, 0.1 * k)], 0.1 * k)
    t = 0.4
    while tr.tracks():
        t += 0.1
        tr.update([], t)
        assert t < 3.0
    assert t > 0.5


def test_duplicates_merge_and_distinct_grasps_on_one_object_are_separate_tracks():
    tr = _tracker()
    p = np.array([0.5, 0.0, 0.1])
    side = Rotation.from_euler("x", 90, degrees=True).as_matrix() @ R_DOWN  # another grasp, 90 degrees about x
    for k in range(6):
        t = k / 15
        cands = [_cand(p, t), _cand(p + [0.004, 0, 0], t, score=0.5), _cand(p, t, jaw_twin(R_DOWN), score=0.4),
                 _cand(p + [0, 0.03, 0], t), _cand(p, t, side)]
        tracks = tr.update(cands, t)
    assert len(tr.tracks(confirmed_only=False)) == 3 and len(tracks) == 3


def test_variable_dt_and_an_equal_stamp():
    rng = np.random.default_rng(6)
    tr = _tracker()
    t, v, est = 0.0, np.array([0.0, 0.1, 0.0]), []
    while t < 3.0:
        tracks = tr.update([_cand(v * t + rng.normal(0, NOISE, 3), t)], t)
        if t > 1.5:
            est.append(tracks[0].velocity)
        last = t
        t += rng.uniform(0.03, 0.12)  # 8 to 33 Hz
    assert np.linalg.norm(np.mean(est, axis=0) - v) < 0.01
    assert max(np.linalg.norm(e - v) for e in est) < 0.05
    # a second update at the same stamp (dt = 0) predicts nothing; it counts a miss
    x = tr.tracks()[0]
    tr.update([], last)
    y = tr.tracks()[0]
    assert np.array_equal(y.state, x.state) and y.misses == 1


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="position"):
        _cand([0.1, np.nan, 0.2], 0.0)
    with pytest.raises(ValueError, match="rotation"):
        _cand([0.1, 0.0, 0.2], 0.0, R=2 * np.eye(3))
    with pytest.raises(ValueError, match="rotation"):
        _cand([0.1, 0.0, 0.2], 0.0, R=np.diag([1.0, 1.0, -1.0]))  # a reflection
    with pytest.raises(ValueError, match="width"):
        _cand([0.1, 0.0, 0.2], 0.0, width=-0.01)
    tr = _tracker()
    tr.update([_cand([0.1, 0.0, 0.2], 1.0)], 1.0)
    with pytest.raises(ValueError, match="goes backwards"):
        tr.update([], 0.5)
    with pytest.raises(ValueError, match="differs from the update stamp"):
        tr.update([_cand([0.1, 0.0, 0.2], 1.0)], 1.1)
    with pytest.raises(ValueError, match="finite"):
        tr.update([], float("nan"))
    with pytest.raises(TypeError, match="Candidate"):
        tr.update([np.zeros(3)], 2.0)
    with pytest.raises(ValueError, match="goes backwards"):
        p = TRACKERS.make("none")
        p.update([], 1.0)
        p.update([], 0.0)


def test_candidates_from_grasps():
    R = Rotation.random(3, random_state=np.random.default_rng(7)).as_matrix()
    g = GraspSet(np.arange(9.0).reshape(3, 3) / 10, R, [0.02, 0.03, 0.04], 0.02, [0.9, 0.8, 0.7], [1, 2, 3], "world")
    cs = candidates_from_grasps(g, 2.5)
    assert len(cs) == 3 and all(c.stamp == 2.5 for c in cs)
    assert np.allclose(cs[1].position, g.translations[1]) and np.allclose(cs[2].rotation, R[2])
    assert cs[0].width == 0.02 and cs[2].score == 0.7 and cs[1].object_id == 2
    with pytest.raises(ValueError, match="world-frame"):
        candidates_from_grasps(GraspSet(g.translations, R, g.widths, 0.02, g.scores, frame="camera"), 0.0)


def test_registry_and_passthrough():
    assert {"kalman", "none"} <= set(TRACKERS)
    k = TRACKERS.make("kalman", {"gate_probability": 0.99, "models": ["cv", "hold"]}, seed=3)
    assert isinstance(k, KalmanGraspTracker) and isinstance(k, GraspTracker)
    assert k.options.models == ("cv", "hold")
    assert resolved_config("kalman", k.options, k)["resolved"]["gate_mahalanobis2"] == pytest.approx(11.345, 1e-3)
    with pytest.raises(OptionError, match="unknown tracker 'kalmann'.*kalman, none"):
        TRACKERS.make("kalmann")
    with pytest.raises(OptionError, match=r"gate_probability .* must be in"):
        TRACKERS.options("kalman", {"gate_probability": 1.5})
    with pytest.raises(OptionError, match="unknown option 'gate'"):
        TRACKERS.options("kalman", {"gate": 0.9})
    with pytest.raises(OptionError, match="models"):
        TRACKERS.options("kalman", {"models": ["cv", "bogus"]})
    with pytest.raises(OptionError, match="at least one"):
        TRACKERS.options("kalman", {"models": []})
    p = TRACKERS.make("none")
    assert isinstance(p, PassthroughTracker) and isinstance(p, GraspTracker)
    c = [_cand([0.1, 0.0, 0.2], 0.0), _cand([0.3, 0.0, 0.2], 0.0, score=0.5)]
    out = p.update(c, 0.0)
    assert len(out) == 2 and all(np.array_equal(x.velocity, np.zeros(3)) for x in out)
    assert np.allclose(p.predict(out[1].id, 5.0).position, [0.3, 0.0, 0.2])
    assert len(p.update(c[:1], 0.1)) == 1 and p.update([], 0.2) == []
