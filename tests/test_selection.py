"""The Selector stage (dyngrasp.selection) on synthetic tracks: utility ranking, hysteresis and KEEP, the
reach / tilt / width / collision / support / intercept checks, the failed-grasp memory, the RL array and action
round trip, the registry and input errors."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dyngrasp.control import ControllerOptions, resolve_limits
from dyngrasp.panda import FINGERTIP_DROP, RobotState
from dyngrasp.registry import OptionError, resolved_config
from dyngrasp.selection import (
    FEATURES,
    KEEP,
    SELECTORS,
    GreedySelector,
    HysteresisSelector,
    Selection,
    SelectionInput,
    Selector,
    SelectorOptions,
    ee_targets,
    evaluate_tracks,
    intercept_time,
    predict_tracks,
)
from dyngrasp.tracking import Candidate, PassthroughTracker, Track

R_DOWN = Rotation.from_euler("y", 90, degrees=True).as_matrix()  # approach -z, closing +y
LIMITS = resolve_limits(ControllerOptions(), 0.6, 2.0)  # 0.6 m/s, 6.5 m/s^2
EE = np.array([0.45, 0.0, 0.35])
DT = 0.05


def tilted(deg: float, about: str = "y") -> np.ndarray:
    """R_DOWN tilted by ``deg`` about world ``about`` (x tilts the closing axis, y keeps it horizontal)."""
    return Rotation.from_euler(about, deg, degrees=True).as_matrix() @ R_DOWN


def trk(i: int, p, v=(0.0, 0.0, 0.0), R=R_DOWN, score=0.8, width=0.04, depth=0.02, confirmed=True) -> Track:
    return Track(i, np.asarray(p, float), np.asarray(v, float), np.eye(6) * 1e-4, np.asarray(R, float), width, score,
                 hits=5, misses=0, age=5, confirmed=confirmed, stamp=0.0, born=0.0, last_hit=0.0, depth=depth)


def robot(ee=EE) -> RobotState:
    return RobotState(np.zeros(7), np.zeros(7), np.asarray(ee, float), np.array([1.0, 0.0, 0.0, 0.0]), 0.08)


def inp(tracks, current=None, t=0.0, **kw) -> SelectionInput:
    return SelectionInput(tracks, robot(kw.pop("ee", EE)), current, t, **kw)


def best(**opts) -> HysteresisSelector:
    return SELECTORS.make("best", opts, limits=LIMITS)


def ev(tracks, **kw):
    opts = kw.pop("options", None)
    return {e.id: e for e in evaluate_tracks(inp(tracks, **kw), opts, limits=LIMITS)}


# ---------------------------------------------------------------------- ranking and hysteresis
def test_picks_the_highest_utility_feasible_track():
    tracks = [trk(0, (0.50, 0.05, 0.10), score=0.5), trk(1, (0.50, -0.05, 0.10), score=0.9, R=tilted(60)),
              trk(2, (0.45, 0.15, 0.10), score=0.7), trk(3, (0.40, -0.15, 0.10), score=0.6)]
    sel = best().select(inp(tracks))
    assert sel.choice == 2 and "first target" in sel.reason
    assert set(sel.scores) == {0, 2, 3} and set(sel.rejected) == {1} and "tilt" in sel.rejected[1]
    # the utility is score - w_time * intercept time: of two equal scores, the nearer wins
    near, far = trk(5, (0.45, 0.05, 0.10)), trk(6, (0.75, 0.0, 0.10))
    sel = best(w_time=0.5).select(inp([far, near]))
    assert sel.choice == 5 and sel.scores[5] > sel.scores[6]
    e = ev([near, far])
    assert 0 < e[5].intercept_time < e[6].intercept_time < 3.0
    assert e[6].utility == pytest.approx(0.8 - 0.1 * e[6].intercept_time)


def test_does_not_flip_between_near_equal_tracks():
    sel = best()  # margin 0.1, switch_time 0.3 s
    cur = sel.select(inp([trk(0, (0.5, 0.05, 0.1), score=0.8), trk(1, (0.5, -0.05, 0.1), score=0.75)])).choice
    assert cur == 0
    for k in range(1, 80):  # 4 s at 20 Hz; scores alternate by 0.08 < margin
        a, b = (0.76, 0.84) if k % 2 else (0.84, 0.76)
        s = sel.select(inp([trk(0, (0.5, 0.05, 0.1), score=a), trk(1, (0.5, -0.05, 0.1), score=b)], cur, k * DT))
        assert s.choice is KEEP, s.reason
        assert s.target(cur) == 0


def test_switches_when_another_is_clearly_better_for_long_enough():
    o = SelectorOptions(margin=0.1, switch_time=0.3)
    sel = HysteresisSelector(o, limits=LIMITS)
    A = lambda s: trk(0, (0.5, 0.05, 0.1), score=s)  # noqa: E731
    B = lambda s: trk(1, (0.5, -0.05, 0.1), score=s)  # noqa: E731
    assert sel.select(inp([A(0.6), B(0.5)])).choice == 0
    # B leads by 0.3 for 0.2 s, then drops back: no switch, and its timer restarts
    for k in range(1, 5):
        s = sel.select(inp([A(0.6), B(0.9)], 0, k * DT))
        assert s.choice is KEEP and "leads" in s.reason
    assert sel.select(inp([A(0.6), B(0.62)], 0, 5 * DT)).choice is KEEP
    t0 = 6 * DT
    choices = [sel.select(inp([A(0.6), B(0.9)], 0, t0 + k * DT)).choice for k in range(8)]
    assert choices[:6] == [KEEP] * 6 and choices[6] == 1  # switches after 0.3 s of a continuous lead
    # after the switch the new target is kept (A is no better than it)
    assert sel.select(inp([A(0.6), B(0.9)], 1, t0 + 8 * DT)).choice is KEEP
    # switch_time 0: at once
    now = HysteresisSelector(SelectorOptions(switch_time=0.0), limits=LIMITS)
    assert now.select(inp([A(0.6), B(0.9)], 0)).choice == 1


def test_keep_semantics():
    sel = best()
    A, B = trk(0, (0.5, 0.05, 0.1), score=0.7), trk(1, (0.5, -0.05, 0.1), score=0.75)
    s = sel.select(inp([A, B], current=0))
    assert s.choice is KEEP and s.target(0) == 0 and "keep 0" in s.reason
    # the current target lost: the best at once; it became infeasible: the best at once
    s = sel.select(inp([B], current=0, t=0.05))
    assert s.choice == 1 and "lost" in s.reason
    A_far = trk(0, (0.95, 0.0, 0.1), score=0.99)
    s = sel.select(inp([A_far, B], current=0, t=0.1))
    assert s.choice == 1 and "infeasible" in s.reason and "reach" in s.reason
    # nothing selectable
    s = sel.select(inp([A_far], current=0, t=0.15))
    assert s.choice is None and s.target(0) is None and "no feasible track" in s.reason
    assert sel.select(inp([], t=0.2)).choice is None
    # Selection checks its choice
    assert Selection(np.int64(3)).choice == 3
    with pytest.raises(TypeError):
        Selection(True)
    with pytest.raises(TypeError):
        Selection("keep")
    assert repr(KEEP) == "KEEP"


# ---------------------------------------------------------------------- feasibility
def test_rejects_unreachable_tilted_wide_and_unconfirmed_grasps():
    tracks = [trk(0, (0.5, 0.0, 0.1)), trk(1, (0.9, 0.0, 0.1)), trk(2, (0.1, 0.0, 0.1)),
              trk(3, (0.5, 0.1, 0.1), R=tilted(40, "x")), trk(4, (0.5, -0.1, 0.1), width=0.1),
              trk(5, (0.5, 0.2, 0.8)), trk(6, (0.4, 0.2, 0.1), confirmed=False), trk(7, (0.4, -0.2, 0.1), R=tilted(30))]
    e = ev(tracks)
    assert e[0].feasible and e[7].feasible and e[0].reason == ""
    assert "reach_max" in e[1].reason and "reach_min" in e[2].reason
    assert "tilt 40.0 deg" in e[3].reason and "max_width" in e[4].reason
    assert "max_height" in e[5].reason and "not confirmed" in e[6].reason
    assert e[7].tilt == pytest.approx(math.radians(30))
    # the EE target sits FINGERTIP_DROP behind the fingertips (position + depth * approach)
    assert e[0].ee_target == pytest.approx([0.5, 0.0, 0.1 - 0.02 + FINGERTIP_DROP])
    assert ee_targets(np.zeros(3), R_DOWN, 0.05)[0] == pytest.approx([0, 0, -0.05 + FINGERTIP_DROP])
    # the workspace box (grown by workspace_margin)
    sel = SELECTORS.make("best", {}, limits=LIMITS, workspace=((0.3, -0.3, 0.0), (0.7, 0.3, 0.5)))
    s = sel.select(inp([trk(0, (0.5, 0.0, 0.1)), trk(1, (0.5, 0.35, 0.1), score=0.9)]))
    assert s.choice == 0 and "outside the workspace" in s.rejected[1]


def test_rejects_grasps_in_collision_with_observed_obstacles():
    g = trk(0, (0.5, 0.0, 0.10))  # fingertips at z 0.08, hand body 0.126-0.218, corridor up to 0.318
    free = ev([g])[0]
    assert free.feasible and free.clearance == pytest.approx(0.2)  # no obstacles: the cap
    # a giver's hand above the object, in the approach corridor only
    hand = ((0.46, -0.04, 0.26), (0.54, 0.04, 0.30))
    e = ev([g], obstacles=[hand])[0]
    assert not e.feasible and "approach corridor" in e.reason and e.clearance < 0
    # ... reaching around the object where a finger goes
    beside = ((0.49, 0.045, 0.07), (0.51, 0.07, 0.11))
    e = ev([g], obstacles=[beside])[0]
    assert not e.feasible and e.reason.startswith("hand ")
    # ... between the fingers (the object's place, not the hand's): fine
    between = ((0.495, -0.02, 0.07), (0.505, 0.02, 0.11))
    assert ev([g], obstacles=[between])[0].feasible
    # a neighbour 5 cm beside the hand (world x; the hand is 6.3 cm thick there): clearance = that gap
    nb = ((0.5 + 0.0315 + 0.05, -0.05, 0.0), (0.7, 0.05, 0.2))
    e = ev([g], obstacles=[nb])[0]
    assert e.feasible and e.clearance == pytest.approx(0.05, abs=1e-9)
    close = ((0.5 + 0.0315 + 0.005, -0.05, 0.0), (0.7, 0.05, 0.2))
    assert "clearance 0.01 m" in ev([g], obstacles=[close])[0].reason
    # a soft penalty below soft_clearance, and a turned grasp (closing axis along x) collides with nb's twin
    mid = ((0.5 + 0.0315 + 0.02, -0.05, 0.0), (0.7, 0.05, 0.2))
    assert ev([g], obstacles=[mid])[0].utility < free.utility
    turned = trk(1, (0.5, 0.0, 0.10), R=Rotation.from_euler("z", 90, degrees=True).as_matrix() @ R_DOWN)
    assert not ev([turned], obstacles=[nb])[1].feasible
    # the selector picks the free grasp over a better-scored one under the giver's hand
    other = trk(2, (0.5, 0.25, 0.10), score=0.5)
    s = best().select(inp([trk(0, (0.5, 0.0, 0.10), score=0.9), other], obstacles=[hand]))
    assert s.choice == 2 and "corridor" in s.rejected[0]


def test_support_keeps_the_hand_body_above_the_table():
    flat = trk(0, (0.5, 0.0, 0.03))
    rolled = trk(1, (0.5, 0.2, 0.02), R=tilted(30, "x"))  # the 20.8 cm wide body swings down toward the table
    e = ev([flat, rolled], support_height=0.0)
    assert e[0].feasible and e[0].support_gap == pytest.approx(0.03 - 0.02 + 0.0462)  # tips + palm face
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    assert e[1].support_gap == pytest.approx(0.02 - 0.02 * c + 0.0462 * c - 0.104 * s)  # palm face's low corner
    assert not e[1].feasible and "above the support" in e[1].reason
    assert ev([rolled])[1].feasible and math.isinf(ev([rolled])[1].support_gap)  # no support given
    # fingertips 1 cm into the table: the controller's floor raises them, the body is still clear
    assert ev([trk(2, (0.5, 0.0, 0.01))], support_height=0.0)[2].feasible


def test_intercept_time_bound_and_horizon():
    V, A = LIMITS.velocity, LIMITS.acceleration
    d = np.array([0.01, 0.02, 0.3])  # the first two within the ramp (V^2 / 2A = 2.8 cm), the last cruising
    T = intercept_time(EE + np.c_[d, 0 * d, 0 * d], np.zeros((3, 3)), EE, speed=V, acceleration=A, horizon=3.0)
    expect = np.where(d <= V * V / (2 * A), np.sqrt(2 * d / A), d / V + V / (2 * A))
    assert T == pytest.approx(expect, abs=1e-6)
    assert intercept_time(EE[None], np.zeros((1, 3)), EE, speed=V, acceleration=A, horizon=1.0)[0] == 0.0
    # a target running away faster than the EE can move: none
    assert math.isinf(intercept_time(EE[None] + 0.1, [[0.7, 0, 0]], EE, speed=V, acceleration=A, horizon=3.0)[0])
    # coming toward the EE: sooner than when still; the EE already moving with the target: as if still
    tgt = EE[None] + [[0.3, 0, 0]]
    still = intercept_time(tgt, np.zeros((1, 3)), EE, speed=V, acceleration=A, horizon=3.0)[0]
    assert intercept_time(tgt, [[-0.2, 0, 0]], EE, speed=V, acceleration=A, horizon=3.0)[0] < still
    assert intercept_time(tgt, [[0.2, 0, 0]], EE, speed=V, acceleration=A, horizon=3.0,
                          ee_velocity=[0.2, 0, 0])[0] == pytest.approx(still, abs=1e-6)
    with pytest.raises(ValueError):
        intercept_time(tgt, np.zeros((1, 3)), EE, speed=0.0, acceleration=A, horizon=3.0)
    # a fast object leaving the reach is rejected; too fast to catch within the horizon, too
    leaving = trk(0, (0.7, 0.0, 0.1), v=(0.4, 0.0, 0.0))
    fleeing = trk(1, (0.7, 0.1, 0.1), v=(0.75, 0.0, 0.0))
    slow = trk(2, (0.6, -0.1, 0.1), v=(0.05, 0.0, 0.0))
    e = ev([leaving, fleeing, slow])
    assert "at the intercept: reach" in e[0].reason and "reach_max" in e[0].reason
    assert "no intercept within the horizon" in e[1].reason and math.isinf(e[1].intercept_time)
    assert e[2].feasible and e[2].intercept == pytest.approx(slow.position + slow.velocity * e[2].intercept_time)
    short = ev([slow], options=SelectorOptions(horizon=0.1))[2]
    assert not short.feasible and "horizon 0.1 s" in short.reason
    s = best().select(inp([leaving, fleeing, slow]))
    assert s.choice == 2 and set(s.rejected) == {0, 1}


# ---------------------------------------------------------------------- failed-grasp memory
def test_failed_grasp_memory_penalises_a_retry_of_the_same_spot():
    A, B = trk(0, (0.5, 0.05, 0.1), score=0.9), trk(1, (0.5, -0.1, 0.1), score=0.7)
    sel = best(fail_memory=5.0)
    assert sel.select(inp([A, B])).choice == 0
    sel.report_failure(A.position + [0.01, 0.0, 0.0], 1.0)  # the attempt failed 1 cm from A
    A2 = trk(2, A.position, score=0.9)  # the same spot, re-detected (a new track)
    s = sel.select(inp([A2, B], t=1.1))
    assert s.choice == 1 and s.scores[2] < s.scores[1]
    # forgotten after fail_memory
    assert best(fail_memory=5.0).select(inp([A2, B], t=7.0)).choice == 2
    sel.select(inp([A2, B], t=6.5))
    assert len(sel.memory) == 0 and sel.select(inp([A2, B], t=6.6)).choice == 2
    # a failure on a moving object: the remembered spot rides along with it
    belt = best()
    belt.report_failure((0.4, 0.0, 0.1), 0.0, velocity=(0.1, 0.0, 0.0))
    moved = trk(3, (0.5, 0.0, 0.1), v=(0.1, 0, 0), score=0.9)
    s = belt.select(inp([moved, trk(4, (0.5, 0.2, 0.1), score=0.8)], t=1.0))
    assert s.choice == 4
    greedy = SELECTORS.make("greedy", {}, limits=LIMITS)
    greedy.report_failure(A.position, 0.0)
    assert greedy.select(inp([A2, B], t=0.5)).choice == 1
    greedy.reset()
    assert greedy.select(inp([A2, B], t=0.0)).choice == 2
    with pytest.raises(ValueError):
        sel.report_failure((0.1, 0.2), 1.0)


# ---------------------------------------------------------------------- greedy
def test_greedy_is_sort_by_score_without_hysteresis():
    g = GreedySelector(limits=LIMITS)
    hand = ((0.46, -0.04, 0.26), (0.54, 0.04, 0.30))
    tracks = [trk(0, (0.5, 0.0, 0.1), score=0.9, width=0.1), trk(1, (0.5, 0.2, 0.1), score=0.8),
              trk(2, (0.9, 0.0, 0.1), score=0.99), trk(3, (0.5, -0.2, 0.1), score=0.95, R=tilted(50))]
    s = g.select(inp(tracks, obstacles=[hand]))  # too wide and under the hand: greedy does not care
    assert s.choice == 0 and set(s.rejected) == {2, 3}
    assert g.select(inp(tracks, current=0, t=0.05)).choice == 0  # an id, never KEEP
    A = lambda s: trk(0, (0.5, 0.05, 0.1), score=s)  # noqa: E731
    B = lambda s: trk(1, (0.5, -0.05, 0.1), score=s)  # noqa: E731
    picks = [g.select(inp([A(0.8 + 0.02 * (-1) ** k), B(0.8 - 0.02 * (-1) ** k)], 0, 0.1 + k * DT)).choice
             for k in range(4)]
    assert picks == [0, 1, 0, 1]  # flips every call (what "best" is there to prevent)
    assert g.select(inp([tracks[2]], t=1.0)).choice is None


# ---------------------------------------------------------------------- the RL interface
def test_to_array_shape_mask_and_features():
    tracks = [trk(4, (0.5, 0.0, 0.1), v=(0.05, 0, 0), score=0.7), trk(9, (0.95, 0.0, 0.1), score=0.9),
              trk(2, (0.5, 0.2, 0.1), score=0.6, R=tilted(20))]
    x = inp(tracks, current=4)
    feats, mask = x.to_array(5, limits=LIMITS)
    assert feats.shape == (5, len(FEATURES)) and feats.dtype == np.float32
    assert mask.shape == (6,) and mask.dtype == bool
    assert x.slot_ids(5) == (9, 4, 2)  # by score
    assert mask.tolist() == [False, True, True, False, False, True]  # 9 out of reach; empty slots; keep
    assert not feats[3:].any()
    col = {n: j for j, n in enumerate(FEATURES)}
    f4 = feats[1]
    assert f4[[col["dx"], col["dy"], col["dz"]]] == pytest.approx(
        [0.05, 0.0, 0.1 - 0.02 + FINGERTIP_DROP - EE[2]], abs=1e-6)
    assert f4[col["vx"]] == pytest.approx(0.05) and f4[col["is_current"]] == 1 and feats[0, col["is_current"]] == 0
    assert feats[2, col["tilt"]] == pytest.approx(math.radians(20), abs=1e-6)
    assert feats[2, col["width"]] == pytest.approx(0.04) and feats[2, col["score"]] == pytest.approx(0.6)
    assert 0 < f4[col["intercept_time"]] <= 3.0 and f4[col["clearance"]] == pytest.approx(0.2)
    # no current target: keep is masked; more tracks than slots: the current target keeps the last slot
    assert not inp(tracks).to_array(5, limits=LIMITS)[1][-1]
    assert inp(tracks, current=2).slot_ids(2) == (9, 2)
    assert inp(tracks, current=7).slot_ids(2) == (9, 4)  # a lost current target has no slot
    with pytest.raises(ValueError):
        x.to_array(0)


def test_from_action_round_trip_and_errors():
    tracks = [trk(4, (0.5, 0.0, 0.1), score=0.7), trk(9, (0.95, 0.0, 0.1), score=0.9),
              trk(2, (0.5, 0.2, 0.1), score=0.6)]
    x, k = inp(tracks, current=4), 4
    feats, mask = x.to_array(k, limits=LIMITS)
    for a in np.nonzero(mask)[0]:
        s = Selection.from_action(np.int64(a), x, k, mask)
        assert s.to_action(x, k) == a
        assert s.target(4) == (4 if a == k else x.slot_ids(k)[a])
    assert Selection.from_action(k, x, k).choice is KEEP
    assert Selection.from_action(np.array(2), x, k).choice == 2
    # a scripted selector's decision as an action (imitation)
    assert best().select(x).to_action(x, k) == k
    with pytest.raises(ValueError, match="outside"):
        Selection.from_action(k + 1, x, k)
    with pytest.raises(ValueError, match="masked"):
        Selection.from_action(0, x, k, mask)  # track 9 is out of reach
    with pytest.raises(ValueError, match="empty slot"):
        Selection.from_action(3, x, k)
    with pytest.raises(ValueError, match="keep"):
        Selection.from_action(k, inp(tracks), k)
    with pytest.raises(ValueError):
        Selection.from_action(1.5, x, k)
    with pytest.raises(ValueError):
        Selection(None).to_action(x, k)
    with pytest.raises(ValueError):
        Selection(77).to_action(x, k)


# ---------------------------------------------------------------------- registry, protocol, errors
def test_registry_and_protocol():
    assert set(SELECTORS.names()) == {"best", "score", "greedy", "rl"}
    for name in SELECTORS:
        s = SELECTORS.make(name, {"max_tilt_deg": 30.0}, limits=LIMITS, workspace=((0, -1, 0), (1, 1, 1)))
        assert isinstance(s, Selector) and s.options.max_tilt_deg == 30.0
        rc = resolved_config(name, s.options, s)
        assert rc["options"]["margin"] == 0.1 and rc["resolved"]["intercept_speed"] == pytest.approx(0.6)
    assert isinstance(SELECTORS.make("best"), HysteresisSelector)  # default limits
    with pytest.raises(OptionError, match="unknown selector 'bst'"):
        SELECTORS.make("bst")
    with pytest.raises(OptionError, match="unknown option 'marginn'"):
        SELECTORS.make("best", {"marginn": 0.1})
    with pytest.raises(OptionError, match=r"margin .* must be in"):
        SELECTORS.make("best", {"margin": -1.0})
    with pytest.raises(OptionError, match="must be float"):
        SELECTORS.make("best", {"horizon": "long"})
    with pytest.raises(OptionError, match="reach_min"):
        SELECTORS.make("greedy", {"reach_min": 0.9, "reach_max": 0.5})
    with pytest.raises(OptionError, match="max_width"):
        SELECTORS.make("best", {"max_width": 0.1})
    with pytest.raises(TypeError):
        SELECTORS.make("best", {}, dt=0.05)
    with pytest.raises(TypeError, match="Limits"):
        SELECTORS.make("best", {}, limits=(0.6, 6.5))
    with pytest.raises(ValueError, match="workspace"):
        SELECTORS.make("best", {}, workspace=((1, 1, 1), (0, 0, 0)))


def test_bad_inputs_raise_clear_errors():
    A = trk(0, (0.5, 0.0, 0.1))
    with pytest.raises(ValueError, match="twice"):
        inp([A, trk(0, (0.5, 0.1, 0.1))])
    with pytest.raises(TypeError, match="Track"):
        inp([{"id": 0}])
    with pytest.raises(TypeError, match="one Track"):
        inp(A)
    with pytest.raises(TypeError, match="RobotState"):
        SelectionInput([A], np.zeros(22), None, 0.0)
    with pytest.raises(ValueError, match="above hi"):
        inp([A], obstacles=[((0, 0, 1), (1, 1, 0))])
    with pytest.raises(ValueError, match="boxes"):
        inp([A], obstacles=[(0, 0, 1)])
    with pytest.raises(ValueError, match="finite"):
        inp([A], t=float("nan"))
    with pytest.raises(TypeError, match="current"):
        inp([A], current="0")
    with pytest.raises(ValueError, match="position"):
        inp([trk(1, (0.5, 0.0, float("inf")))])
    assert inp([A], obstacles=np.zeros((0, 2, 3))).obstacles.shape == (0, 2, 3)
    sel = best()
    sel.select(inp([A], t=1.0))
    with pytest.raises(ValueError, match="backwards"):
        sel.select(inp([A], t=0.5))
    sel.reset()
    assert sel.select(inp([A], t=0.5)).choice == 0
    with pytest.raises(TypeError, match="SelectionInput"):
        sel.select([A])


def test_predict_tracks_feeds_the_selector():
    tracker = PassthroughTracker()
    tracker.update([Candidate((0.5, 0.0, 0.1), R_DOWN, 0.04, 0.8, 0.0)], 0.0)
    tracks = predict_tracks(tracker, 0.1)
    assert len(tracks) == 1 and tracks[0].stamp == 0.1
    assert best().select(inp(tracks, t=0.1)).choice == tracks[0].id
