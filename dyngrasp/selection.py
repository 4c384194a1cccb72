"""Selector: which confirmed grasp track the controller should go for (simulator-free).

    from dyngrasp.selection import SELECTORS, SelectionInput, predict_tracks
    selector = SELECTORS.make("best", {"margin": 0.1}, limits=controller.limits, workspace=(lo, hi))
    inp = SelectionInput(predict_tracks(tracker, now), RobotState.from_obs(obs["robot"]), current, now,
                         obstacles=[(hand_lo, hand_hi)], support_height=support_z)
    sel = selector.select(inp)                  # sel.choice: a track id, KEEP or None; sel.reason, sel.scores
    current = sel.target(current)               # the id to control toward (None: nothing selectable)
    ...
    selector.report_failure(grasp_position, t)  # a grasp closed on nothing: retries near it are penalised

Units: metres, seconds, radians unless an option says degrees; everything in the world frame (z up, the robot
base at the origin). Tracks are :class:`dyngrasp.tracking.Track` s in graspnetAPI's gripper frame (x = approach,
y = closing axis, z = finger height; the fingertips at ``position + depth * x``), their pose and velocity
predicted to the decision time ``t`` (:func:`predict_tracks`). A grasp's *EE target* is where the Panda's
``panda_grasptarget`` goes: :data:`~dyngrasp.panda.FINGERTIP_DROP` behind the closing line (the fingertips)
along the approach, ``position + (depth - FINGERTIP_DROP) * x`` (as ``policies.servo.grasp_to_ee``).

Checks (:func:`evaluate_tracks`; a track that fails one is *infeasible*, with the reasons in
:attr:`TrackEvaluation.reason`):

* **Confirmed**: unconfirmed tracks are never selected.
* **Gripper**: ``width <= max_width`` (m, at most :data:`~dyngrasp.panda.MAX_OPENING`); approach within
  ``max_tilt_deg`` of straight down (the angle between x and world -z).
* **Reach**: the EE target's horizontal distance from the base's z axis in [``reach_min``, ``reach_max``] (m)
  and its height in [``min_height``, ``max_height``] (m); with a ``workspace`` box (the selector's context) the
  grasp point inside it, grown by ``workspace_margin`` (m) on every side.
* **Collision** with the observed obstacles (axis-aligned boxes (lo, hi), world; the target object itself must
  not be one of them) and the support: the open hand is four boxes in the grasp frame, sized from
  :mod:`dyngrasp.panda_hand` (the two fingers, :data:`~dyngrasp.panda_hand.PANDA_FINGER`, opened to
  ``hand_opening``, and the two blocks of the hand body, :data:`~dyngrasp.panda_hand.PANDA_HAND`, 2 x
  :data:`~dyngrasp.panda_hand.PANDA_HAND_HALF_WIDTH` wide); the approach corridor is the same boxes swept back
  along the approach by ``pregrasp_distance`` (m). Each box keeps ``clearance`` (m) from every obstacle box:
  the separation is the largest gap along the 15 separating axes of the two boxes (SAT), a lower bound of
  their Euclidean distance (exact when a face separates them, so the test errs on the safe side), negative
  when they overlap. With a ``support_height`` the hand body's boxes and their corridor stay
  ``support_clearance`` above it (the fingertips' floor over the support is the controller's job). The
  obstacles are a snapshot at ``t`` tested against the grasp at ``t``: a giver's hand or a neighbour moves with
  the object, so their relative placement is what counts.
* **Intercept** (:func:`intercept_time`): the earliest time ``T`` (s) at which the EE, starting at rest (or with
  ``SelectionInput.ee_velocity``) and accelerating at the limit ``A`` up to the speed ``V`` (``limits``: the
  controller's :class:`~dyngrasp.control.Limits` ``acceleration`` and ``velocity``) could be at the EE target
  while the target moves with its velocity: the first root of ``s(T) = |q0 + (v - u) T - p0|`` with ``s(T) = A
  T^2 / 2`` for ``T <= V / A``, ``V T - V^2 / (2 A)`` after. It ignores jerk, rotation and the velocity match at
  the end, so it is a lower bound of what the controller needs; it ranks grasps by how soon they can be had.
  Infeasible when ``T > horizon`` (s) or when the grasp at the intercept (position + velocity x T) leaves the
  reach or the workspace (a fast object on its way out).

Utility of a feasible track: ``score - w_time * T - fail_penalty * (failures remembered within fail_radius)
- w_clearance * max(0, soft_clearance - clearance)``.

:class:`HysteresisSelector` (``"best"``) takes the highest-utility feasible track when it has no target (or the
target was lost or became infeasible); otherwise it keeps the current target (:data:`KEEP`) and switches only to
a track that has beaten the current one's utility by more than ``margin`` for at least ``switch_time`` s without
a break (each challenger has its own timer), so near-equal grasps whose scores alternate never make it flip.
:class:`GreedySelector` (``"greedy"``): the seed paper's Algorithm 1, "sort by score": the highest score minus
the failure penalty, every call, among the tracks that pass only the gripper tilt and reach checks; no
hysteresis, no intercept, width or collision test (the ablation).

``"score"`` is the same selector as ``"best"`` (the name the RL comparison uses); ``"rl"`` is the learnt one
(:mod:`dyngrasp.selection_rl`, its options :class:`RLSelectorOptions`, loaded on first use). For a learnt selector
(a Stable-Baselines3 policy over ``Discrete(K + 1)``, K candidates + "keep", with an action mask)
:meth:`Selection.from_action` / :meth:`Selection.to_action` map actions to selections and back;
:meth:`SelectionInput.to_array` gives the raw candidate array (layout: :data:`FEATURES`, raw scores), while the
``rl`` selector observes through :class:`dyngrasp.selection_rl.SelectionObserver` (ranks and score gaps, which
transfer between detectors).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from .control import ControllerOptions, Limits, resolve_limits
from .panda import FINGERTIP_DROP, MAX_OPENING, RobotState
from .panda_hand import PANDA_FINGER, PANDA_HAND, PANDA_HAND_HALF_WIDTH
from .registry import Registry
from .tracking import GraspTracker, Track
from .validation import finite_vector, workspace_box

__all__ = ["KEEP", "Keep", "Selector", "SelectionInput", "Selection", "SelectorOptions", "TrackEvaluation",
           "FailureMemory", "HysteresisSelector", "GreedySelector", "SELECTORS", "FEATURES", "evaluate_tracks",
           "intercept_time", "predict_tracks", "ee_targets", "DEFAULT_VMAX", "RLSelectorOptions"]

#: m/s: the envs' default ``robot.max_linear_speed``, the speed cap of the default limits (no ``limits`` given)
DEFAULT_VMAX = 0.85
_DEFAULT_WMAX = 2.0  # rad/s, the envs' default robot.max_angular_speed
_EPS = 1e-9


class Keep(enum.Enum):
    """The type of :data:`KEEP`."""

    KEEP = "keep"

    def __repr__(self) -> str:
        return "KEEP"


#: A selection that keeps the current target.
KEEP = Keep.KEEP

#: Columns of :meth:`SelectionInput.to_array`'s features (K, F), float32, world frame:
#: ``dx, dy, dz``: the grasp's EE target minus the EE position (m); ``vx, vy, vz``: the track's velocity (m/s);
#: ``tilt``: the approach's angle from straight down (rad); ``width`` (m); ``score`` (the tracker's smoothed
#: detector score); ``intercept_time``: :func:`intercept_time` (s; ``horizon`` when there is none within it);
#: ``clearance``: the hand's and its corridor's separation from the nearest obstacle (m, capped at
#: ``clearance_cap``; negative: overlap); ``is_current``: 1 for the current target; ``near_failures``: the
#: remembered failures within ``fail_radius`` (with a ``memory``; else 0).
FEATURES = ("dx", "dy", "dz", "vx", "vy", "vz", "tilt", "width", "score", "intercept_time", "clearance",
            "is_current", "near_failures")


# ---------------------------------------------------------------------- options
def _f(default: float, lo: float, hi: float, help: str) -> Any:
    return field(default=default, metadata={"range": (lo, hi), "help": help})


@dataclass(frozen=True)
class SelectorOptions:
    """Options of the ``"best"`` and ``"greedy"`` selectors (see the module docstring; ``greedy`` reads only the
    reach, height, tilt and failure options)."""

    reach_min: float = _f(0.22, 0.0, 2.0, "m: nearest horizontal distance of a grasp's EE target from the base's "
                          "z axis")
    reach_max: float = _f(0.80, 0.05, 2.0, "m: farthest horizontal distance of the EE target from the base's z axis")
    min_height: float = _f(-0.2, -1.0, 3.0, "m: lowest EE target height (world z; over a support the controller "
                           "raises a target to its floor, so this is the arm's limit, not the table's)")
    max_height: float = _f(0.6, -1.0, 3.0, "m: highest EE target height (world z)")
    max_tilt_deg: float = _f(35.0, 0.0, 180.0, "deg: largest angle of the approach from straight down")
    max_width: float = _f(MAX_OPENING, 0.0, MAX_OPENING, "m: widest grasp (the hand opens to 0.08 m)")
    w_time: float = _f(0.1, 0.0, 100.0, "1/s: utility lost per second of time to intercept")
    horizon: float = _f(3.0, 0.01, 60.0, "s: a grasp the EE cannot intercept within this is infeasible")
    margin: float = _f(0.1, 0.0, 100.0, "utility by which a track must beat the current target to take over")
    switch_time: float = _f(0.3, 0.0, 60.0, "s: ... without a break for at least this long (best only)")
    clearance: float = _f(0.01, 0.0, 0.5, "m: least separation of the open hand and its corridor from any obstacle")
    pregrasp_distance: float = _f(0.10, 0.0, 1.0, "m: length of the approach corridor back along the approach "
                                  "(the policies' PREGRASP_HEIGHT)")
    hand_opening: float = _f(MAX_OPENING, 0.0, MAX_OPENING, "m: finger opening of the open hand's boxes")
    support_clearance: float = _f(0.0, -0.1, 0.5, "m: the hand body and its corridor stay this far above the "
                                  "support height")
    soft_clearance: float = _f(0.03, 0.0, 1.0, "m: a feasible grasp closer than this to an obstacle loses utility")
    w_clearance: float = _f(2.0, 0.0, 1e4, "1/m: utility lost per metre of clearance below soft_clearance")
    fail_radius: float = _f(0.03, 0.0, 1.0, "m: tracks this close to a remembered failure are penalised")
    fail_penalty: float = _f(1.0, 0.0, 100.0, "utility lost per remembered failure within fail_radius")
    fail_memory: float = _f(10.0, 0.0, 1e5, "s: how long a failure is remembered")
    workspace_margin: float = _f(0.02, 0.0, 1.0, "m: the workspace box is grown by this on every side")
    clearance_cap: float = _f(0.2, 0.001, 10.0, "m: the reported clearance is capped at this (no obstacles: the cap)")

    def __post_init__(self) -> None:
        if not self.reach_min < self.reach_max:
            raise ValueError(f"reach_min ({self.reach_min} m) must be < reach_max ({self.reach_max} m)")
        if not self.min_height < self.max_height:
            raise ValueError(f"min_height ({self.min_height} m) must be < max_height ({self.max_height} m)")


# ---------------------------------------------------------------------- checks of inputs
def _time(t: Any, what: str) -> float:
    try:
        v = float(t)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number of seconds, got {t!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{what} must be finite, got {t!r}")
    return v


def _track_id(x: Any, what: str) -> int:
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)):
        raise TypeError(f"{what} must be an int track id, got {x!r}")
    return int(x)


def _boxes(obstacles: Any) -> np.ndarray:
    """Obstacles as an (M, 2, 3) array of (lo, hi) corners; accepts pairs or an (M, 2, 3) array."""
    if obstacles is None:
        return np.zeros((0, 2, 3))
    try:
        a = np.asarray([np.asarray(b, dtype=float) for b in obstacles], dtype=float)
    except (TypeError, ValueError):
        raise ValueError("obstacles must be a list of (lo, hi) axis-aligned boxes, each corner 3 numbers (m)") \
            from None
    if a.size == 0:
        return np.zeros((0, 2, 3))
    if a.ndim != 3 or a.shape[1:] != (2, 3):
        raise ValueError(f"obstacles must be a list of (lo, hi) boxes of (3,) corners, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("obstacle corners must be finite")
    bad = np.nonzero((a[:, 0] > a[:, 1]).any(axis=1))[0]
    if len(bad):
        raise ValueError(f"obstacle {int(bad[0])} has lo {a[bad[0], 0].tolist()} above hi {a[bad[0], 1].tolist()}")
    return a


def _limits(limits: Any) -> tuple[float, float]:
    """(speed m/s, acceleration m/s^2) of the intercept bound from a :class:`Limits` (or None: the
    controller's defaults with the envs' 0.6 m/s cap)."""
    if limits is None:
        limits = resolve_limits(ControllerOptions(), DEFAULT_VMAX, _DEFAULT_WMAX)
    if not isinstance(limits, Limits):
        raise TypeError(f"limits must be a dyngrasp.control.Limits (controller.limits), got {type(limits).__name__}")
    return float(limits.velocity), float(limits.acceleration)


# ---------------------------------------------------------------------- input / output
@dataclass(frozen=True, eq=False)
class SelectionInput:
    """What a selector decides on, at time ``t`` (s).

    ``tracks``: the candidate tracks (:class:`~dyngrasp.tracking.Track`, world frame), their position, velocity
    and rotation predicted to ``t`` (:func:`predict_tracks`); ids unique. ``robot``: the
    :class:`~dyngrasp.panda.RobotState` at ``t``. ``current``: the id of the current target (None: no target).
    ``obstacles``: observed axis-aligned boxes (lo, hi) in the world (m; a giver's hand, neighbour objects; not
    the target object), stored as an (M, 2, 3) array. ``support_height``: the table or belt top (m; None:
    nothing below). ``ee_velocity``: the EE's velocity (m/s; None: at rest), for the intercept bound. Checked on
    construction (``TypeError`` / ``ValueError``)."""

    tracks: tuple[Track, ...]
    robot: RobotState
    current: int | None
    t: float
    obstacles: Sequence[tuple[np.ndarray, np.ndarray]] | np.ndarray = ()
    support_height: float | None = None
    ee_velocity: np.ndarray | None = None

    def __post_init__(self) -> None:
        if isinstance(self.tracks, Track):
            raise TypeError("tracks must be a sequence of Track objects, got one Track")
        try:
            tracks = tuple(self.tracks)
        except TypeError:
            raise TypeError(f"tracks must be a sequence of Track objects, got {type(self.tracks).__name__}") from None
        seen: set[int] = set()
        for tr in tracks:
            if not isinstance(tr, Track):
                raise TypeError(f"tracks must be Track objects, got {type(tr).__name__}")
            if tr.id in seen:
                raise ValueError(f"track id {tr.id} appears twice in tracks")
            seen.add(tr.id)
            finite_vector(tr.position, 3, f"track {tr.id} position")
            finite_vector(tr.velocity, 3, f"track {tr.id} velocity")
            r = np.asarray(tr.rotation, dtype=float)
            if r.shape != (3, 3) or not np.isfinite(r).all():
                raise ValueError(f"track {tr.id} rotation must be a finite 3x3 matrix, got shape {r.shape}")
            for name in ("width", "score", "depth"):
                if not math.isfinite(float(getattr(tr, name))):
                    raise ValueError(f"track {tr.id} {name} must be finite, got {getattr(tr, name)!r}")
        object.__setattr__(self, "tracks", tracks)
        if not isinstance(self.robot, RobotState):
            raise TypeError(f"robot must be a RobotState (RobotState.from_obs(obs['robot'])), got "
                            f"{type(self.robot).__name__}")
        finite_vector(self.robot.ee_position, 3, "robot.ee_position")
        if self.current is not None:
            object.__setattr__(self, "current", _track_id(self.current, "current"))
        object.__setattr__(self, "t", _time(self.t, "t"))
        object.__setattr__(self, "obstacles", _boxes(self.obstacles))
        if self.support_height is not None:
            object.__setattr__(self, "support_height", _time(self.support_height, "support_height (m)"))
        if self.ee_velocity is not None:
            object.__setattr__(self, "ee_velocity", finite_vector(self.ee_velocity, 3, "ee_velocity"))

    def track(self, track_id: int) -> Track | None:
        """The track with this id, or None."""
        for tr in self.tracks:
            if tr.id == track_id:
                return tr
        return None

    @property
    def has_current(self) -> bool:
        """Whether the current target is among the tracks."""
        return self.current is not None and self.track(self.current) is not None

    def slot_ids(self, k: int) -> tuple[int, ...]:
        """Track ids in the K slots of :meth:`to_array` (at most ``k``): by score, highest first (ties: lower id
        first); when the current target is among the tracks but not in the first ``k``, it takes the last slot.
        Independent of the selector's options, so :meth:`Selection.from_action` needs only (input, k)."""
        k = _k(k)
        order = sorted(self.tracks, key=lambda tr: (-float(tr.score), tr.id))
        ids = [tr.id for tr in order[:k]]
        if self.has_current and self.current not in ids:
            ids[-1] = self.current
        return tuple(ids)

    def to_array(self, k: int, options: SelectorOptions | None = None, *, limits: Limits | None = None,
                 workspace: Any = None, memory: FailureMemory | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The fixed-size observation of a learnt selector: features (k, F) float32 (columns :data:`FEATURES`,
        rows in :meth:`slot_ids` order, empty rows zero) and the action mask (k + 1,) bool of ``Discrete(k + 1)``:
        slot j valid when it holds a feasible track (:func:`evaluate_tracks` with these options, limits,
        workspace and failure memory), the last ("keep") valid when the current target is present and feasible.
        A mask with nothing valid means nothing is selectable (:class:`Selection` None)."""
        k = _k(k)
        o = options if options is not None else SelectorOptions()
        ids = self.slot_ids(k)
        evs = {e.id: e for e in evaluate_tracks(self, o, limits=limits, workspace=workspace, memory=memory)}
        feats = np.zeros((k, len(FEATURES)), dtype=np.float32)
        mask = np.zeros(k + 1, dtype=bool)
        p0 = np.asarray(self.robot.ee_position, dtype=float)
        for j, i in enumerate(ids):
            e, tr = evs[i], self.track(i)
            it = e.intercept_time if math.isfinite(e.intercept_time) else o.horizon
            feats[j] = np.concatenate([e.ee_target - p0, tr.velocity, [e.tilt, tr.width, tr.score,
                                       min(it, o.horizon), e.clearance, float(i == self.current),
                                       e.near_failures]])
            mask[j] = e.feasible
        if self.has_current:
            mask[k] = evs[self.current].feasible
        return feats, mask


def _k(k: Any) -> int:
    if isinstance(k, (bool, np.bool_)) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"k (the number of candidate slots) must be an int >= 1, got {k!r}")
    return int(k)


@dataclass(frozen=True)
class Selection:
    """A selector's decision. ``choice``: a track id (target that track; it may be the current one), :data:`KEEP`
    (keep the current target) or None (nothing selectable: no feasible track); ``reason``: why, for logs;
    ``scores``: the utility of each feasible track by id; ``rejected``: the reasons of each infeasible one."""

    choice: int | Literal[Keep.KEEP] | None
    reason: str = ""
    scores: dict[int, float] = field(default_factory=dict)
    rejected: dict[int, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.choice is not None and self.choice is not KEEP:
            object.__setattr__(self, "choice", _track_id(self.choice, "Selection.choice (an id, KEEP or None)"))

    def target(self, current: int | None) -> int | None:
        """The id to control toward given the ``current`` target: the choice, ``current`` for :data:`KEEP`."""
        return current if self.choice is KEEP else self.choice

    @classmethod
    def from_action(cls, action: Any, input: SelectionInput, k: int, mask: np.ndarray | None = None) -> Selection:
        """The selection of a ``Discrete(k + 1)`` action over ``input.to_array(k)``: ``k`` is :data:`KEEP`, j < k
        the track in slot j (:meth:`SelectionInput.slot_ids`). An action out of range, on an empty slot, "keep"
        without a current target, or masked out by ``mask`` (the (k + 1,) mask of ``to_array``) raises
        ``ValueError``."""
        k = _k(k)
        a = np.asarray(action)
        if a.size != 1 or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"action must be one integer in [0, {k}], got {action!r}")
        a = int(a.reshape(()))
        if not 0 <= a <= k:
            raise ValueError(f"action {a} is outside [0, {k}] (K = {k} candidate slots + keep)")
        if mask is not None:
            m = np.asarray(mask, dtype=bool)
            if m.shape != (k + 1,):
                raise ValueError(f"mask must have shape ({k + 1},), got {m.shape}")
            if not m[a]:
                raise ValueError(f"action {a} is masked out (valid actions: {np.nonzero(m)[0].tolist()})")
        if a == k:
            if not input.has_current:
                raise ValueError(f"action {a} (keep) but the current target {input.current} is not among the tracks")
            return cls(KEEP, "policy: keep")
        ids = input.slot_ids(k)
        if a >= len(ids):
            raise ValueError(f"action {a} selects an empty slot (only {len(ids)} tracks)")
        return cls(ids[a], f"policy: slot {a}")

    def to_action(self, input: SelectionInput, k: int) -> int:
        """The ``Discrete(k + 1)`` action of this selection (the inverse of :meth:`from_action`; e.g. to imitate
        a scripted selector): :data:`KEEP` -> ``k``, an id -> its slot. None, or an id not in the slots, raises
        ``ValueError``."""
        k = _k(k)
        if self.choice is KEEP:
            return k
        if self.choice is None:
            raise ValueError("a selection of nothing (None) has no action")
        ids = input.slot_ids(k)
        if self.choice not in ids:
            raise ValueError(f"track {self.choice} is not in the {k} slots {list(ids)}")
        return ids.index(self.choice)


@dataclass(frozen=True, eq=False)
class TrackEvaluation:
    """The checks of one track (see the module docstring). ``ee_target`` (3,) m; ``tilt`` rad; ``intercept_time``
    s (inf: none within the horizon); ``intercept`` (3,) m: the grasp point at the intercept (its position now when
    there is none); ``clearance`` m (capped; negative: overlap); ``support_gap`` m: the hand body's lowest corner
    above the support (inf without one); ``near_failures``: remembered failures within ``fail_radius``;
    ``penalty``: utility lost to time, failures and clearance; ``utility``; ``feasible`` and ``reason`` (the
    failed checks, "; "-joined; "" when feasible)."""

    id: int
    ee_target: np.ndarray
    tilt: float
    intercept_time: float
    intercept: np.ndarray
    clearance: float
    support_gap: float
    near_failures: int
    penalty: float
    utility: float
    feasible: bool
    reason: str


# ---------------------------------------------------------------------- failure memory
class FailureMemory:
    """Recent failed grasps (world): ``report(position, t, velocity=None)`` remembers the grasp point of a failed
    attempt at ``t`` (s); with a ``velocity`` (m/s: the object's, e.g. a belt's) the remembered spot moves with
    it. ``count(positions, t)`` counts, per position, the failures at most ``memory`` s old within ``radius`` m."""

    def __init__(self, radius: float, memory: float) -> None:
        self.radius, self.memory = float(radius), float(memory)
        self._items: list[tuple[np.ndarray, np.ndarray, float]] = []

    def __len__(self) -> int:
        return len(self._items)

    def clear(self) -> None:
        self._items.clear()

    def report(self, position: Any, t: Any, velocity: Any = None) -> None:
        p = finite_vector(position, 3, "failure position").copy()
        v = np.zeros(3) if velocity is None else finite_vector(velocity, 3, "failure velocity").copy()
        self._items.append((p, v, _time(t, "failure time t")))

    def forget(self, t: float) -> None:
        """Drop the failures more than ``memory`` s older than ``t``."""
        self._items = [it for it in self._items if t - it[2] <= self.memory]

    def count(self, positions: np.ndarray, t: float) -> np.ndarray:
        positions = np.asarray(positions, dtype=float).reshape(-1, 3)
        n = np.zeros(len(positions), dtype=int)
        for p, v, tf in self._items:
            if t - tf <= self.memory:
                spot = p + v * (t - tf)
                n += np.linalg.norm(positions - spot, axis=1) < self.radius
        return n


# ---------------------------------------------------------------------- geometry
def ee_targets(positions: np.ndarray, rotations: np.ndarray, depths: np.ndarray) -> np.ndarray:
    """EE targets (N, 3) of grasps (N, 3) / (N, 3, 3) / (N,): ``FINGERTIP_DROP`` behind the fingertips along the
    approach, ``position + (depth - FINGERTIP_DROP) * x``."""
    x = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)[:, :, 0]
    d = np.asarray(depths, dtype=float).reshape(-1, 1)
    return np.asarray(positions, dtype=float).reshape(-1, 3) + (d - FINGERTIP_DROP) * x


def _reach_distance(T: np.ndarray, speed: float, accel: float) -> np.ndarray:
    """Farthest distance (m) covered from rest in ``T`` s at acceleration ``accel`` up to ``speed``."""
    tc = speed / accel
    return np.where(T <= tc, 0.5 * accel * T * T, speed * T - 0.5 * speed * tc)


def intercept_time(targets: np.ndarray, velocities: np.ndarray, ee: np.ndarray, *, speed: float,
                   acceleration: float, horizon: float, ee_velocity: np.ndarray | None = None,
                   steps: int = 96) -> np.ndarray:
    """Earliest times (N,) s at which the EE at ``ee`` (3,) m could be at targets (N, 3) m moving with velocities
    (N, 3) m/s: the first root within ``horizon`` s of ``s(T) = |target + (v - u) T - ee|``, ``s`` the distance
    from rest at ``acceleration`` (m/s^2) up to ``speed`` (m/s), ``u`` the EE's velocity (the target seen from
    the EE's drifting frame; the speed limit is not shifted by it). inf where there is none. Found on a grid of
    ``steps`` intervals and refined by bisection (a root inside the first interval that crosses back is missed
    only when the grid step is coarser than that crossing)."""
    speed, acceleration, horizon = (_time(x, n) for x, n in ((speed, "speed"), (acceleration, "acceleration"),
                                                              (horizon, "horizon")))
    if speed <= 0 or acceleration <= 0 or horizon <= 0:
        raise ValueError(f"speed, acceleration and horizon must be > 0, got {speed}, {acceleration}, {horizon}")
    q = np.asarray(targets, dtype=float).reshape(-1, 3) - finite_vector(ee, 3, "ee")
    w = np.asarray(velocities, dtype=float).reshape(-1, 3)
    if ee_velocity is not None:
        w = w - finite_vector(ee_velocity, 3, "ee_velocity")
    n = len(q)
    out = np.full(n, np.inf)
    if n == 0:
        return out

    def gap(T: np.ndarray) -> np.ndarray:  # (n, m) or (n,): reachable minus needed distance
        return _reach_distance(T, speed, acceleration) - np.linalg.norm(q[:, None] + w[:, None] * T[..., None],
                                                                        axis=-1)

    grid = np.linspace(0.0, horizon, steps + 1)
    g = gap(np.broadcast_to(grid, (n, steps + 1)))
    hit = g >= -_EPS
    ok = hit.any(axis=1)
    first = np.argmax(hit, axis=1)
    out[ok & (first == 0)] = 0.0
    todo = np.nonzero(ok & (first > 0))[0]
    if len(todo):
        lo, hi = grid[first[todo] - 1], grid[first[todo]]
        sub_q, sub_w = q[todo], w[todo]
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            gm = _reach_distance(mid, speed, acceleration) - np.linalg.norm(sub_q + sub_w * mid[:, None], axis=1)
            lo, hi = np.where(gm >= 0, lo, mid), np.where(gm >= 0, mid, hi)
        out[todo] = hi
    return out


def _hand_boxes(depths: np.ndarray, opening: float, back: float) -> tuple[np.ndarray, np.ndarray]:
    """Local centres (N, 4, 3) and half extents (4, 3) of the open hand's boxes in the grasp frame (x =
    approach, origin at the grasp point, fingertips at x = depth), each grown back along -x by ``back`` m (the
    approach corridor): the fingers (+y, -y), then the hand body's two blocks."""
    L, H, T = PANDA_FINGER
    w = min(opening, MAX_OPENING) / 2.0
    # (x from, x to) relative to the fingertips, (y lo, y hi), height
    spec = [((-L, 0.0), (w, w + T), H), ((-L, 0.0), (-w - T, -w), H)]
    spec += [((-hi, -lo), (-PANDA_HAND_HALF_WIDTH, PANDA_HAND_HALF_WIDTH), h) for lo, hi, h in PANDA_HAND]
    d = np.asarray(depths, dtype=float).reshape(-1)
    centres = np.zeros((len(d), len(spec), 3))
    half = np.zeros((len(spec), 3))
    for i, ((x0, x1), (y0, y1), h) in enumerate(spec):
        x0 -= back
        centres[:, i] = np.stack([d + (x0 + x1) / 2, np.full_like(d, (y0 + y1) / 2), np.zeros_like(d)], axis=1)
        half[i] = ((x1 - x0) / 2, (y1 - y0) / 2, h / 2)
    return centres, half


def _separation(centres: np.ndarray, half: np.ndarray, rotations: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """SAT separation (N, P, M) m between oriented boxes (world centres (N, P, 3), half extents (P, 3), axes the
    columns of rotations (N, 3, 3)) and axis-aligned boxes (M, 2, 3): the largest gap along the 15 candidate
    separating axes, a lower bound of the distance (negative: they overlap)."""
    R = rotations
    n = len(R)
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    cross = np.cross(R.transpose(0, 2, 1)[:, :, None, :], eye[:, None, :, :]).reshape(n, 9, 3)
    axes = np.concatenate([R.transpose(0, 2, 1), eye, cross], axis=1)  # (N, 15, 3) rows
    norm = np.linalg.norm(axes, axis=2)
    valid = norm > 1e-6
    axes = axes / np.where(valid, norm, 1.0)[..., None]
    c_b = (boxes[:, 0] + boxes[:, 1]) / 2  # (M, 3)
    h_b = (boxes[:, 1] - boxes[:, 0]) / 2
    ra = np.einsum("pi,nai->npa", half, np.abs(np.einsum("naj,nji->nai", axes, R)))  # (N, P, 15)
    rb = np.einsum("mj,naj->nma", h_b, np.abs(axes))  # (N, M, 15)
    d = c_b[None, None] - centres[:, :, None]  # (N, P, M, 3)
    proj = np.abs(np.einsum("npmj,naj->npma", d, axes))  # (N, P, M, 15)
    gap = proj - ra[:, :, None] - rb[:, None]
    gap = np.where(valid[:, None, None], gap, -np.inf)
    return gap.max(axis=-1)


def predict_tracks(tracker: GraspTracker, t: float) -> list[Track]:
    """Copies of the tracker's confirmed tracks with position, velocity and rotation predicted to ``t`` (s)
    (``tracker.predict``) and ``stamp = t``: the ``tracks`` of a :class:`SelectionInput` at ``t``."""
    out = []
    for tr in tracker.tracks():
        p, v, r = tracker.predict(tr.id, t)
        out.append(replace(tr, position=np.asarray(p, float), velocity=np.asarray(v, float),
                           rotation=np.asarray(r, float), stamp=float(t)))
    return out


# ---------------------------------------------------------------------- evaluation
def evaluate_tracks(inp: SelectionInput, options: SelectorOptions | None = None, *, limits: Limits | None = None,
                    workspace: Any = None, memory: FailureMemory | None = None,
                    checks: Literal["all", "greedy"] = "all") -> tuple[TrackEvaluation, ...]:
    """The checks and utility of every track of ``inp`` (in its order; see the module docstring). ``limits``: the
    controller's (None: ``ControllerOptions()`` defaults capped at :data:`DEFAULT_VMAX`); ``workspace``: (lo,
    hi) corners (m) or None; ``memory``: failures to penalise. ``checks="greedy"``: only the confirmation, tilt,
    reach and height checks decide feasibility, and the utility is ``score - fail_penalty * failures`` (the
    intercept time and clearance are still computed for the logs)."""
    if not isinstance(inp, SelectionInput):
        raise TypeError(f"inp must be a SelectionInput, got {type(inp).__name__}")
    if checks not in ("all", "greedy"):
        raise ValueError(f"checks must be 'all' or 'greedy', got {checks!r}")
    o = options if options is not None else SelectorOptions()
    if not isinstance(o, SelectorOptions):
        raise TypeError(f"options must be SelectorOptions, got {type(o).__name__}")
    speed, accel = _limits(limits)
    ws = (None if workspace is None else workspace_box(workspace))
    n = len(inp.tracks)
    if n == 0:
        return ()
    full = checks == "all"
    P = np.stack([np.asarray(tr.position, float) for tr in inp.tracks])
    V = np.stack([np.asarray(tr.velocity, float) for tr in inp.tracks])
    R = np.stack([np.asarray(tr.rotation, float) for tr in inp.tracks])
    D = np.array([float(tr.depth) for tr in inp.tracks])
    W = np.array([float(tr.width) for tr in inp.tracks])
    S = np.array([float(tr.score) for tr in inp.tracks])
    ee = ee_targets(P, R, D)
    tilt = np.arccos(np.clip(-R[:, 2, 0], -1.0, 1.0))
    reasons: list[list[str]] = [[] for _ in range(n)]

    def flag(bad: np.ndarray, text: Any, suffix: Any = None) -> None:
        for i in np.nonzero(bad)[0]:
            reasons[i].append(text(i) + (suffix(i) if suffix is not None else ""))

    def place(q: np.ndarray, grasp: np.ndarray, rows: np.ndarray, when: str, suffix: Any = None) -> None:
        """Reach and height of the EE targets ``q`` and the workspace of the grasp points, on ``rows``."""
        r = np.linalg.norm(q[:, :2], axis=1)
        flag(rows & (r < o.reach_min), lambda i: f"{when}reach {r[i]:.3f} m < reach_min {o.reach_min} m", suffix)
        flag(rows & (r > o.reach_max), lambda i: f"{when}reach {r[i]:.3f} m > reach_max {o.reach_max} m", suffix)
        flag(rows & (q[:, 2] < o.min_height),
             lambda i: f"{when}EE height {q[i, 2]:.3f} m < min_height {o.min_height} m", suffix)
        flag(rows & (q[:, 2] > o.max_height),
             lambda i: f"{when}EE height {q[i, 2]:.3f} m > max_height {o.max_height} m", suffix)
        if full and ws is not None:
            m = o.workspace_margin
            out = ((grasp < ws[0] - m) | (grasp > ws[1] + m)).any(axis=1)
            flag(rows & out, lambda i: f"{when}grasp {np.round(grasp[i], 3).tolist()} outside the workspace", suffix)

    flag(np.array([not tr.confirmed for tr in inp.tracks]), lambda i: "not confirmed")
    if full:
        flag(W > o.max_width, lambda i: f"width {W[i]:.3f} m > max_width {o.max_width} m")
    max_tilt = math.radians(o.max_tilt_deg)
    flag(tilt > max_tilt + 1e-9, lambda i: f"tilt {math.degrees(tilt[i]):.1f} deg > max_tilt_deg {o.max_tilt_deg}")
    place(ee, P, np.ones(n, dtype=bool), "")
    placed = np.array([not r for r in reasons])  # every check so far passed: test the intercept's place too

    # collisions: the open hand and its corridor against the obstacles and the support
    centres_l, half = _hand_boxes(D, o.hand_opening, 0.0)
    swept_l, swept_half = _hand_boxes(D, o.hand_opening, o.pregrasp_distance)
    to_world = lambda c: np.einsum("nij,npj->npi", R, c) + P[:, None]  # noqa: E731
    centres, swept = to_world(centres_l), to_world(swept_l)
    boxes = inp.obstacles
    if len(boxes):
        sep_hand = _separation(centres, half, R, boxes).min(axis=(1, 2))
        sep_all = _separation(swept, swept_half, R, boxes)  # (N, P, M)
        sep = sep_all.min(axis=(1, 2))
        clearance = np.minimum(sep, o.clearance_cap)
    else:
        sep_hand = sep = np.full(n, np.inf)
        clearance = np.full(n, o.clearance_cap)
    if inp.support_height is not None:
        body = swept[:, 2:]  # the hand body's two blocks, corridor included
        low = body[..., 2] - np.einsum("pi,ni->np", swept_half[2:], np.abs(R[:, 2, :]))
        support_gap = low.min(axis=1) - inp.support_height
    else:
        support_gap = np.full(n, np.inf)
    if full:
        def hit(i: int) -> str:
            m = int(np.unravel_index(np.argmin(sep_all[i]), sep_all[i].shape)[1])
            part, gap = ("hand", sep_hand[i]) if sep_hand[i] < o.clearance else ("approach corridor", sep[i])
            return f"{part} {gap:.4f} m from obstacle {m} (clearance {o.clearance} m)"
        flag(sep < o.clearance, hit)
        flag(support_gap < o.support_clearance, lambda i: f"hand body {support_gap[i]:.3f} m above the support "
             f"(support_clearance {o.support_clearance} m)")

    # intercept
    T = intercept_time(ee, V, inp.robot.ee_position, speed=speed, acceleration=accel, horizon=o.horizon,
                       ee_velocity=inp.ee_velocity)
    finite = np.isfinite(T)
    Tz = np.where(finite, T, 0.0)
    P_int, ee_int = P + V * Tz[:, None], ee + V * Tz[:, None]
    if full:
        flag(~finite, lambda i: f"no intercept within the horizon {o.horizon} s")
        place(ee_int, P_int, finite & placed, "at the intercept: ", lambda i: f" (in {T[i]:.2f} s)")

    # utility
    fails = memory.count(P, inp.t) if memory is not None else np.zeros(n, dtype=int)
    penalty = o.fail_penalty * fails
    if full:
        penalty = penalty + o.w_time * Tz + o.w_clearance * np.maximum(0.0, o.soft_clearance - clearance)
    utility = S - penalty
    return tuple(TrackEvaluation(tr.id, ee[i], float(tilt[i]), float(T[i]), P_int[i], float(clearance[i]),
                                 float(support_gap[i]), int(fails[i]), float(penalty[i]), float(utility[i]),
                                 not reasons[i], "; ".join(reasons[i])) for i, tr in enumerate(inp.tracks))


# ---------------------------------------------------------------------- selectors
@runtime_checkable
class Selector(Protocol):
    """Confirmed tracks at a decision time -> the target track (:class:`Selection`)."""

    options: Any

    def select(self, inp: SelectionInput) -> Selection:
        """The decision at ``inp.t`` (s): an id, :data:`KEEP` or None, with the reason and per-track scores."""
        ...

    def report_failure(self, position: np.ndarray, t: float, velocity: np.ndarray | None = None) -> None:
        """A grasp at ``position`` (3,) m (the grasp point, world) failed at ``t`` (s); with ``velocity`` (m/s) the
        failed spot moves with the object. Tracks near it are penalised for ``fail_memory`` s."""
        ...

    def reset(self) -> None:
        """Forget the failures, the hysteresis timers and the time (a new episode)."""
        ...

    def resolved(self) -> dict[str, Any]:
        """What the selector resolved (its intercept limits), for :func:`dyngrasp.registry.resolved_config`."""
        ...


class _Base:
    def __init__(self, options: SelectorOptions | None = None, *, limits: Limits | None = None,
                 workspace: Any = None) -> None:
        o = options if options is not None else SelectorOptions()
        if not isinstance(o, SelectorOptions):
            raise TypeError(f"options must be SelectorOptions, got {type(o).__name__}")
        self.options = o
        self.limits = limits if limits is not None else resolve_limits(ControllerOptions(), DEFAULT_VMAX,
                                                                       _DEFAULT_WMAX)
        self.speed, self.acceleration = _limits(self.limits)
        self.workspace = (None if workspace is None else workspace_box(workspace))
        self.memory = FailureMemory(o.fail_radius, o.fail_memory)
        self.reset()

    def reset(self) -> None:
        self.memory.clear()
        self._t: float | None = None

    def report_failure(self, position: np.ndarray, t: float, velocity: np.ndarray | None = None) -> None:
        self.memory.report(position, t, velocity)

    def resolved(self) -> dict[str, Any]:
        ws = None if self.workspace is None else [self.workspace[0].tolist(), self.workspace[1].tolist()]
        return {"intercept_speed": self.speed, "intercept_acceleration": self.acceleration, "workspace": ws}

    def _start(self, inp: SelectionInput) -> None:
        if not isinstance(inp, SelectionInput):
            raise TypeError(f"select needs a SelectionInput, got {type(inp).__name__}")
        if self._t is not None and inp.t < self._t:
            raise ValueError(f"selection time t={inp.t!r} s goes backwards (last call at {self._t!r} s)")
        self._t = inp.t
        self.memory.forget(inp.t)

    def _evaluate(self, inp: SelectionInput, checks: Literal["all", "greedy"]) -> tuple[TrackEvaluation, ...]:
        return evaluate_tracks(inp, self.options, limits=self.limits, workspace=self.workspace, memory=self.memory,
                               checks=checks)


def _logs(evs: Sequence[TrackEvaluation]) -> tuple[dict[int, float], dict[int, str]]:
    return {e.id: e.utility for e in evs if e.feasible}, {e.id: e.reason for e in evs if not e.feasible}


def _best(evs: Sequence[TrackEvaluation]) -> TrackEvaluation:
    return max(evs, key=lambda e: (e.utility, -e.id))


class HysteresisSelector(_Base):
    """The default (``"best"``): the highest-utility feasible track, with hysteresis (module docstring). Context:
    ``limits`` (the controller's :class:`~dyngrasp.control.Limits`, for the intercept bound) and ``workspace``
    ((lo, hi), m)."""

    def reset(self) -> None:
        super().reset()
        self._leads: dict[int, float] = {}  # challenger id -> since when (s) it beats the current by the margin
        self._leads_for: int | None = None  # the current target those timers are against

    def select(self, inp: SelectionInput) -> Selection:
        self._start(inp)
        o = self.options
        evs = self._evaluate(inp, "all")
        scores, rejected = _logs(evs)
        feasible = [e for e in evs if e.feasible]
        cur = next((e for e in evs if e.id == inp.current), None) if inp.current is not None else None
        if inp.current != self._leads_for:
            self._leads, self._leads_for = {}, inp.current
        if not feasible:
            self._leads = {}
            why = "no tracks" if not evs else "no feasible track"
            if cur is not None:
                why += f" (current target {cur.id}: {cur.reason})"
            return Selection(None, why, scores, rejected)
        best = _best(feasible)
        if inp.current is None:
            return self._switch(best, f"first target: track {best.id}, utility {best.utility:.3f}", scores, rejected)
        if cur is None:
            return self._switch(best, f"current target {inp.current} lost; track {best.id}, utility "
                                f"{best.utility:.3f}", scores, rejected)
        if not cur.feasible:
            return self._switch(best, f"current target {cur.id} infeasible ({cur.reason}); track {best.id}, "
                                f"utility {best.utility:.3f}", scores, rejected)
        leaders = [e for e in feasible if e.id != cur.id and e.utility > cur.utility + o.margin]
        self._leads = {e.id: self._leads.get(e.id, inp.t) for e in leaders}
        ready = [e for e in leaders if inp.t - self._leads[e.id] >= o.switch_time - 1e-9]
        if ready:
            new = _best(ready)
            return self._switch(new, f"track {new.id} beat current target {cur.id} by "
                                f"{new.utility - cur.utility:.3f} (> margin {o.margin}) for "
                                f"{inp.t - self._leads[new.id]:.2f} s", scores, rejected)
        if leaders:
            lead = _best(leaders)
            return Selection(KEEP, f"keep {cur.id}: track {lead.id} leads by {lead.utility - cur.utility:.3f} for "
                             f"{inp.t - self._leads[lead.id]:.2f} s (< switch_time {o.switch_time} s)", scores,
                             rejected)
        return Selection(KEEP, f"keep {cur.id}: utility {cur.utility:.3f}, best other within the margin {o.margin}",
                         scores, rejected)

    def peek(self, inp: SelectionInput) -> Selection:
        """What :meth:`select` would return at ``inp``, leaving the hysteresis timers and the clock as they were
        (a teacher's action for behaviour cloning)."""
        saved = (dict(self._leads), self._leads_for, self._t)
        try:
            return self.select(inp)
        finally:
            self._leads, self._leads_for, self._t = saved

    def _switch(self, e: TrackEvaluation, reason: str, scores: dict[int, float], rejected: dict[int, str]
                ) -> Selection:
        self._leads, self._leads_for = {}, e.id
        return Selection(e.id, reason, scores, rejected)


class GreedySelector(_Base):
    """``"greedy"``: the seed paper's Algorithm 1, "sort by score": every call the highest ``score -
    fail_penalty * failures`` among the confirmed tracks within ``max_tilt_deg`` and the reach and height range;
    no hysteresis, no intercept, width or collision check (the ablation). It returns an id, never :data:`KEEP`
    (the current target's id when it is still the best)."""

    def select(self, inp: SelectionInput) -> Selection:
        self._start(inp)
        evs = self._evaluate(inp, "greedy")
        scores, rejected = _logs(evs)
        feasible = [e for e in evs if e.feasible]
        if not feasible:
            return Selection(None, "no tracks" if not evs else "no track within the reach and tilt", scores,
                             rejected)
        best = _best(feasible)
        what = " (the current target)" if best.id == inp.current else ""
        return Selection(best.id, f"highest score: track {best.id}{what}, {best.utility:.3f}", scores, rejected)


@dataclass(frozen=True)
class RLSelectorOptions(SelectorOptions):
    """``rl``: the feasibility checks of :class:`~dyngrasp.selection.SelectorOptions` (its utility weights are
    unused) and ``path``: the SB3 zip (``default``: the shipped
    :data:`dyngrasp.selection_rl.DEFAULT_MODEL`); ``k``: candidate slots
    (the model's); ``decision_interval`` (s); ``deterministic``: the policy's most likely action (else sampled)."""

    path: str = field(default="default", metadata={"help": "SB3 zip of a MaskablePPO selector, or 'default'"})
    k: int = field(default=8, metadata={"range": (1, 64), "help": "candidate slots"})
    decision_interval: float = field(default=0.25, metadata={"range": (0.0, 10.0), "help": "s between decisions"})
    deterministic: bool = True


# ---------------------------------------------------------------------- registry
#: Selectors by name; ``SELECTORS.make(name, options, limits=controller.limits, workspace=(lo, hi))``.
SELECTORS: Registry[Selector] = Registry("selector")
SELECTORS.register("best", SelectorOptions, HysteresisSelector,
                   doc="highest utility (score - time to intercept - penalties) among feasible tracks, hysteresis")
SELECTORS.register("score", SelectorOptions, HysteresisSelector,
                   doc="the same as best: the best-score (utility) selector, the baseline of the learnt one")
SELECTORS.register("greedy", SelectorOptions, GreedySelector,
                   doc="highest score each call within reach and tilt (Algorithm 1's sort by score; ablation)")
SELECTORS.register("rl", RLSelectorOptions, "dyngrasp.selection_rl:RLSelector",
                   doc="a MaskablePPO policy over the candidate slots (dyngrasp train-selector); path=ZIP")
