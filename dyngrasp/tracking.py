"""GraspTracker: world-frame grasp candidates in, persistent grasp tracks out (simulator-free).

    from dyngrasp.tracking import TRACKERS, candidates_from_grasps
    tracker = TRACKERS.make("kalman", {"measurement_noise": 0.003})
    tracks = tracker.update(candidates_from_grasps(grasps_world, stamp), stamp)   # confirmed tracks
    position, velocity, rotation = tracker.predict(tracks[0].id, now)             # latency compensation

Units: metres, seconds, radians unless an option says degrees; everything in the world frame (z up). A grasp
follows graspnetAPI's gripper frame (x = approach, y = closing axis, z = finger height). The parallel jaw is
symmetric under a 180-degree turn about the approach axis: rotation R and its twin R @ diag(1, -1, -1) are the
same grasp, so before comparing or smoothing, a candidate's rotation is replaced by whichever twin is nearer the
track's.

``KalmanGraspTracker`` (registered ``"kalman"``) runs one filter per track on the 6-D state (position,
velocity); rotation, width and score are smoothed beside it. ``PassthroughTracker`` (``"none"``) keeps no
state: it is the unfiltered loop of the ablation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Literal, NamedTuple, Protocol, runtime_checkable

import numpy as np
from filterpy.kalman import IMMEstimator, KalmanFilter
from scipy.optimize import linear_sum_assignment
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from .grasps import GraspSet
from .registry import NoOptions, Registry

__all__ = ["Candidate", "candidates_from_grasps", "Track", "Prediction", "GraspTracker", "TrackerOptions",
           "KalmanGraspTracker", "PassthroughTracker", "TRACKERS", "jaw_twin", "symmetric_angle"]

_FLIP = np.array([1.0, -1.0, -1.0])  # column signs of the 180-degree twin about the approach axis (x)
_ROT_TOL = 1e-4


# ---------------------------------------------------------------------- rotations
def jaw_twin(rotation: np.ndarray) -> np.ndarray:
    """The same parallel-jaw grasp turned 180 degrees about its approach axis (columns y and z negated)."""
    return np.asarray(rotation, dtype=float) * _FLIP


def symmetric_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (rad, in [0, pi/2] for the jaw's axis) between rotations ``a`` and ``b`` or ``b``'s twin."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    c = max(float(np.sum(a * b)), float(np.sum(a * b * _FLIP)))  # trace(a^T b), trace(a^T twin(b))
    return math.acos(min(1.0, max(-1.0, (c - 1.0) / 2.0)))


def _check_rotation(r: np.ndarray, what: str) -> None:
    if r.shape != (3, 3) or not np.isfinite(r).all():
        raise ValueError(f"{what} must be a finite 3x3 rotation matrix, got shape {r.shape}")
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    if err > _ROT_TOL or np.linalg.det(r) < 0:
        raise ValueError(f"{what} is not a proper rotation matrix (orthonormality error {err:.2g}, "
                         f"det {np.linalg.det(r):.3g})")


# ---------------------------------------------------------------------- data
@dataclass(frozen=True, eq=False)
class Candidate:
    """One world-frame grasp detection: ``position`` (3,) m, ``rotation`` (3, 3) gripper frame, ``width`` m,
    ``score``, ``stamp`` s (the capture time of the frame it came from), ``depth`` m (fingertips at
    position + depth * approach) and ``object_id`` (-1 = unknown). Checked on construction (``ValueError``)."""

    position: np.ndarray
    rotation: np.ndarray
    width: float
    score: float
    stamp: float
    depth: float = 0.02
    object_id: int = -1

    def __post_init__(self) -> None:
        p = np.asarray(self.position, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ValueError(f"Candidate.position must be 3 finite numbers (m), got {self.position!r}")
        r = np.asarray(self.rotation, dtype=float)
        _check_rotation(r, "Candidate.rotation")
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "rotation", r)
        for name in ("width", "score", "stamp", "depth"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise ValueError(f"Candidate.{name} must be finite, got {v}")
            object.__setattr__(self, name, v)
        if self.width < 0:
            raise ValueError(f"Candidate.width must be >= 0 m, got {self.width}")
        object.__setattr__(self, "object_id", int(self.object_id))


def candidates_from_grasps(grasps: GraspSet, stamp: float) -> list[Candidate]:
    """One :class:`Candidate` per grasp of a world-frame ``grasps`` captured at ``stamp`` (s); a GraspSet in
    another frame raises ``ValueError`` (transform it first: ``grasps.transformed(T_world_cam, "world")``)."""
    if grasps.frame != "world":
        raise ValueError(f"candidates_from_grasps needs world-frame grasps, got frame {grasps.frame!r}")
    return [Candidate(grasps.translations[i], grasps.rotations[i], float(grasps.widths[i]), float(grasps.scores[i]),
                      float(stamp), float(grasps.depths[i]), int(grasps.object_ids[i])) for i in range(len(grasps))]


@dataclass(eq=False)
class Track:
    """A tracked grasp (world frame). ``position`` m and ``velocity`` m/s: the filter's estimate at ``stamp``
    (the time of the last ``update``; a predicted state after a miss), ``covariance`` (6, 6) of (position,
    velocity) in m and m/s; ``rotation`` (3, 3), ``width`` m, ``score``: smoothed; ``hits``: associated
    detections, ``misses``: consecutive updates without one, ``age``: updates since birth; ``born`` and
    ``last_hit``: stamps (s); ``moving``: probability of the moving models (all but ``hold``)."""

    id: int
    position: np.ndarray
    velocity: np.ndarray
    covariance: np.ndarray
    rotation: np.ndarray
    width: float
    score: float
    hits: int
    misses: int
    age: int
    confirmed: bool
    stamp: float
    born: float
    last_hit: float
    depth: float = 0.02
    object_id: int = -1
    moving: float = 1.0

    @property
    def state(self) -> np.ndarray:
        """(6,): position (m) then velocity (m/s)."""
        return np.concatenate([self.position, self.velocity])

    def copy(self) -> Track:
        return replace(self, position=self.position.copy(), velocity=self.velocity.copy(),
                       covariance=self.covariance.copy(), rotation=self.rotation.copy())


class Prediction(NamedTuple):
    """A track's pose extrapolated to a time: ``position`` (3,) m, ``velocity`` (3,) m/s, ``rotation`` (3, 3)."""

    position: np.ndarray
    velocity: np.ndarray
    rotation: np.ndarray


@runtime_checkable
class GraspTracker(Protocol):
    """World-frame grasp candidates of successive frames -> persistent tracks."""

    def update(self, candidates: list[Candidate], t: float) -> list[Track]:
        """Fold in the candidates of the frame captured at ``t`` (s); returns the confirmed tracks."""
        ...

    def predict(self, track_id: int, t: float) -> Prediction:
        """The track's (position, velocity, rotation) extrapolated to time ``t`` (s), without changing it."""
        ...

    def tracks(self, confirmed_only: bool = True) -> list[Track]:
        """Copies of the live tracks (only the confirmed ones by default)."""
        ...

    def reset(self) -> None:
        """Forget every track and the time (a new episode); ids restart at 0."""
        ...


# ---------------------------------------------------------------------- options
@dataclass(frozen=True)
class TrackerOptions:
    """Options of :class:`KalmanGraspTracker` (units in each field's help)."""

    models: tuple[Literal["cv", "maneuver", "hold"], ...] = field(default=("cv", "maneuver", "hold"), metadata={
        "help": "motion models: cv (smooth constant velocity), maneuver (constant velocity, high noise: starts, "
                "reaches), hold (stationary); two or more are mixed by an IMM, one is a plain Kalman filter"})
    accel_noise: float = field(default=0.05, metadata={
        "range": (1e-4, 100.0), "help": "m/s^2: white acceleration of the cv model, as its std over 1 s "
                                        "(spectral density accel_noise^2 x 1 s, m^2/s^3)"})
    maneuver_accel_noise: float = field(default=2.0, metadata={
        "range": (1e-4, 100.0), "help": "m/s^2: the same for the maneuver model"})
    hold_noise: float = field(default=0.005, metadata={
        "range": (0.0, 1.0), "help": "m/sqrt(s): position random walk of the stationary model (tremor, sway)"})
    hold_velocity_std: float = field(default=0.02, metadata={
        "range": (1e-6, 1.0), "help": "m/s: velocity std of the stationary model (its velocity mean is 0)"})
    mode_hold_time: float = field(default=1.0, metadata={
        "range": (0.01, 1e4), "help": "s: mean time between switches of the motion model (imm)"})
    measurement_noise: float = field(default=0.005, metadata={
        "range": (1e-5, 1.0), "help": "m: std of a detection's position per axis"})
    initial_velocity_std: float = field(default=0.25, metadata={
        "range": (1e-4, 10.0), "help": "m/s: velocity std of a new track (its velocity starts at 0)"})
    gate_probability: float = field(default=0.997, metadata={
        "range": (0.5, 0.9999999), "help": "chi-square (3 dof) gate on the position innovation"})
    max_angle_deg: float = field(default=45.0, metadata={
        "range": (0.0, 180.0), "help": "deg: angle gate (symmetric under the jaw's 180-degree twin)"})
    angle_weight: float = field(default=0.1, metadata={
        "range": (0.0, 1e3), "help": "association cost per degree, added to the squared Mahalanobis distance"})
    merge_distance: float = field(default=0.01, metadata={
        "range": (0.0, 1.0), "help": "m: an unassociated candidate this close to a track starts no new one"})
    merge_angle_deg: float = field(default=20.0, metadata={
        "range": (0.0, 180.0), "help": "deg: ... and within this angle of it"})
    confirm_hits: int = field(default=3, metadata={
        "range": (1, 1000), "help": "hits (the birth detection counts) that confirm a track"})
    confirm_window: float = field(default=0.5, metadata={
        "range": (0.0, 1e4), "help": "s: a tentative track must be confirmed this soon after its birth"})
    max_misses: int = field(default=10, metadata={
        "range": (1, 100_000), "help": "consecutive updates without a hit that kill a confirmed track"})
    max_position_std: float = field(default=0.15, metadata={
        "range": (1e-4, 100.0), "help": "m: a track dies when sqrt(trace(P_position) / 3) exceeds it"})
    rotation_gain: float = field(default=0.5, metadata={
        "range": (0.0, 1.0), "help": "SLERP step from the track's rotation toward an associated candidate's"})
    width_gain: float = field(default=0.5, metadata={"range": (0.0, 1.0), "help": "exponential smoothing"})
    score_gain: float = field(default=0.5, metadata={"range": (0.0, 1.0), "help": "exponential smoothing"})

    def __post_init__(self) -> None:
        if not self.models:
            raise ValueError("models must name at least one motion model (cv, maneuver, hold)")
        if len(set(self.models)) != len(self.models):
            raise ValueError(f"models must not repeat a model, got {self.models}")


# ---------------------------------------------------------------------- motion models
def _cv_matrices(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Constant velocity over ``dt`` s with continuous white acceleration of density ``q`` (m^2/s^3)."""
    i3 = np.eye(3)
    f = np.block([[i3, dt * i3], [np.zeros((3, 3)), i3]])
    qm = q * np.block([[dt ** 3 / 3 * i3, dt ** 2 / 2 * i3], [dt ** 2 / 2 * i3, dt * i3]])
    return f, qm


def _hold_matrices(dt: float, pos_noise: float, vel_std: float) -> tuple[np.ndarray, np.ndarray]:
    """Stationary: position kept (random walk ``pos_noise`` m/sqrt(s)), velocity reset to N(0, vel_std^2)."""
    i3 = np.eye(3)
    f = np.block([[i3, np.zeros((3, 3))], [np.zeros((3, 6))]])
    qm = np.block([[pos_noise ** 2 * dt * i3, np.zeros((3, 3))], [np.zeros((3, 3)), vel_std ** 2 * i3]])
    return f, qm


class _Motion:
    """The filter of one track: a filterpy ``KalmanFilter`` (one model) or an ``IMMEstimator`` over one
    ``KalmanFilter`` per model. ``x`` (6,), ``P`` (6, 6): the combined estimate at the last step."""

    def __init__(self, z: np.ndarray, o: TrackerOptions) -> None:
        self.o = o
        r = o.measurement_noise ** 2
        p0 = np.diag([r] * 3 + [o.initial_velocity_std ** 2] * 3)
        self.filters = []
        for _ in o.models:
            kf = KalmanFilter(dim_x=6, dim_z=3)
            kf.x = np.concatenate([z, np.zeros(3)])
            kf.P = p0.copy()
            kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
            kf.R = r * np.eye(3)
            self.filters.append(kf)
        n = len(self.filters)
        self.imm = IMMEstimator(self.filters, np.full(n, 1.0 / n), np.eye(n)) if n > 1 else None
        self.x, self.P = self.filters[0].x.copy(), p0.copy()

    @property
    def mu(self) -> np.ndarray:
        """Mode probabilities, one per entry of ``options.models``."""
        return self.imm.mu if self.imm is not None else np.ones(1)

    def _models(self, dt: float) -> list[tuple[np.ndarray, np.ndarray]]:
        o = self.o
        table = {"cv": lambda: _cv_matrices(dt, o.accel_noise ** 2),
                 "maneuver": lambda: _cv_matrices(dt, o.maneuver_accel_noise ** 2),
                 "hold": lambda: _hold_matrices(dt, o.hold_noise, o.hold_velocity_std)}
        return [table[m]() for m in o.models]

    def _switch(self, dt: float) -> np.ndarray:
        n = len(self.filters)
        p = 1.0 - math.exp(-dt / self.o.mode_hold_time)
        return (1.0 - p) * np.eye(n) + p / (n - 1) * (1.0 - np.eye(n))

    def predict(self, dt: float) -> None:
        """Advance to the prior ``dt`` s later (dt = 0: nothing); the mode probabilities become the predicted ones
        (so a miss leaves a consistent prior and the next step mixes from them)."""
        if dt <= 0.0:
            return
        for kf, (f, q) in zip(self.filters, self._models(dt)):
            kf.F, kf.Q = f, q
        if self.imm is None:
            self.filters[0].predict()
            self.x, self.P = self.filters[0].x.copy(), self.filters[0].P.copy()
            return
        imm = self.imm
        imm.M = self._switch(dt)
        # mixing weights from the current mode probabilities and this step's switch matrix (filterpy computes
        # them in update() with the matrix of the previous step, which is wrong for a variable dt or a miss)
        imm.cbar = imm.mu @ imm.M
        imm.omega = imm.M * imm.mu[:, None] / imm.cbar[None, :]
        imm.predict()
        imm.mu = imm.cbar.copy()
        self.x, self.P = self._combine()

    def _combine(self) -> tuple[np.ndarray, np.ndarray]:
        mu = self.imm.mu
        x = sum(m * kf.x for m, kf in zip(mu, self.filters))
        P = sum(m * (kf.P + np.outer(kf.x - x, kf.x - x)) for m, kf in zip(mu, self.filters))
        return np.asarray(x, dtype=float).copy(), np.asarray(P, dtype=float).copy()

    def update(self, z: np.ndarray) -> None:
        if self.imm is None:
            self.filters[0].update(z)
            self.x, self.P = self.filters[0].x.copy(), self.filters[0].P.copy()
            return
        self.imm.update(z)
        self.x, self.P = self.imm.x.copy(), self.imm.P.copy()

    def extrapolate(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Mean (position, velocity) ``dt`` s ahead under the current mode probabilities (no switching over the
        horizon: each model extrapolates its own estimate); changes nothing."""
        if dt == 0.0:
            return self.x[:3].copy(), self.x[3:].copy()
        if dt < 0.0:  # backwards: the combined estimate at constant velocity
            return self.x[:3] + dt * self.x[3:], self.x[3:].copy()
        x = sum(m * (f @ kf.x) for m, kf, (f, _) in zip(self.mu, self.filters, self._models(dt)))
        return x[:3].copy(), x[3:].copy()


# ---------------------------------------------------------------------- the Kalman tracker
@dataclass(eq=False)
class _Live:
    track: Track
    motion: _Motion


class KalmanGraspTracker:
    """Per-track Kalman filtering of world-frame grasp candidates, with gating, Hungarian association and
    explicit birth/death rules.

    Motion models (``options.models``): by default a filterpy ``IMMEstimator`` mixes three 6-D (position,
    velocity) ``KalmanFilter`` models: ``cv``, constant velocity with a small white acceleration (``accel_noise``
    0.05 m/s^2 over 1 s: a smooth velocity, ~2 cm/s per axis with 3 mm detections at 15 Hz); ``maneuver``, the
    same with 2.0 m/s^2 (starts, stops, a hand's reach: it accepts a velocity step within a few frames); and
    ``hold``, stationary: velocity reset to 0 (std ``hold_velocity_std`` 0.02 m/s), position random walk
    ``hold_noise`` 0.005 m/sqrt(s) (tremor, sway). Why an IMM and why three: one constant-velocity filter either
    lags a stop or a start (low noise) or reports a jittery velocity (high noise); the stationary model gives a
    velocity of ~0 during a conveyor stop or a handover hold, and the maneuver model is the bridge between
    holding and moving (a cv + hold pair alone loses stop-and-go tracks at the restart; see
    ``benchmarks/tracker_accuracy.py``, which also runs ``models=("cv",)`` and ``("cv", "hold")``). Models
    switch with mean sojourn ``mode_hold_time`` (1 s); the switch matrix, F and Q are rebuilt from the time since
    the last update (variable frame rate), and a miss leaves the predicted state and mode probabilities.
    Detections: position noise ``measurement_noise`` per axis (default 5 mm).

    Orientation, width and score are carried beside the filter: on a hit the candidate's rotation is first
    replaced by its 180-degree jaw twin if that is nearer the track's, then the track's rotation SLERPs toward
    it by ``rotation_gain``; width and score are smoothed exponentially.

    Association (each ``update``): every track is predicted to ``t``; a (track, candidate) pair is gated in when
    the squared Mahalanobis distance of the position innovation (S = H P H^T + R, P the IMM's combined prior
    covariance: a model of small probability does not widen the gate) is below the chi-square
    quantile of ``gate_probability`` (3 dof) and the symmetric angle between rotations is at most
    ``max_angle_deg``; cost = Mahalanobis^2 + ``angle_weight`` x angle (deg). The assignment is solved with the
    Hungarian method (``scipy.optimize.linear_sum_assignment``) over gated pairs only (most pairs first, then
    least cost), confirmed tracks first, then tentative tracks with the candidates left.

    Birth and death:
    - an unassociated candidate starts a tentative track (position = detection, velocity 0 with std
      ``initial_velocity_std``), unless it lies within ``merge_distance`` and ``merge_angle_deg`` of a live
      track (a duplicate detection of that grasp); births go in descending score with the same rule among
      themselves; several grasps on one object are separate tracks;
    - a tentative track is confirmed at ``confirm_hits`` hits (its birth counts) within ``confirm_window`` s of
      its birth; it dies at its first miss, or when the window passes unconfirmed;
    - a confirmed track dies after ``max_misses`` consecutive updates without a hit, or when its position
      uncertainty sqrt(trace(P_pos) / 3) exceeds ``max_position_std``.

    ``update(candidates, t)``: ``t`` is the capture time of the candidates' frame (every candidate's stamp must
    equal it); an empty list still advances the tracks (misses). Stamps must not go backwards. ``predict(id, t)``
    extrapolates each model from its own estimate under the current mode probabilities (no switching over the
    horizon), for the latency between capture and command. Deterministic.

    Known limits: an object slower than a few measurement sigmas per second (e.g. 2 cm/s with 3 mm detections)
    is hard to tell from a held one frame by frame, so its reported speed is shrunk toward 0 (by up to half at
    2 cm/s; 5 cm/s and faster are unaffected at 15-30 Hz). An object that moves from its first frame can leave a
    short-lived tentative duplicate while the young track's mode probabilities settle (the track keeps its id).
    """

    def __init__(self, options: TrackerOptions | None = None, **context: Any) -> None:
        """``options`` (defaults when None); ``context`` (the registry's seed, scene, ...) is accepted and
        unused: the tracker has no randomness."""
        self.options = options if options is not None else TrackerOptions()
        self._gate = float(chi2.ppf(self.options.gate_probability, 3))
        self.reset()

    def reset(self) -> None:
        self._live: list[_Live] = []
        self._t: float | None = None
        self._next_id = 0

    def resolved(self) -> dict[str, Any]:
        """What the options resolve to (for :func:`~dyngrasp.registry.resolved_config`)."""
        return {"models": list(self.options.models), "gate_mahalanobis2": self._gate}

    # ------------------------------------------------------------------ queries
    def tracks(self, confirmed_only: bool = True) -> list[Track]:
        return [lv.track.copy() for lv in self._live if lv.track.confirmed or not confirmed_only]

    def predict(self, track_id: int, t: float) -> Prediction:
        lv = self._find(track_id)
        t = _check_time(t, "t")
        p, v = lv.motion.extrapolate(t - lv.track.stamp)
        return Prediction(p, v, lv.track.rotation.copy())

    def _find(self, track_id: int) -> _Live:
        for lv in self._live:
            if lv.track.id == track_id:
                return lv
        raise KeyError(f"no live track with id {track_id}; live ids: {[lv.track.id for lv in self._live]}")

    # ------------------------------------------------------------------ update
    def update(self, candidates: list[Candidate], t: float) -> list[Track]:
        o = self.options
        t = _check_time(t, "update stamp t")
        if self._t is not None and t < self._t:
            raise ValueError(f"update stamp t={t!r} s goes backwards (last update at {self._t!r} s)")
        cands = list(candidates)
        for c in cands:
            if not isinstance(c, Candidate):
                raise TypeError(f"candidates must be Candidate objects, got {type(c).__name__}")
            if abs(c.stamp - t) > 1e-6:
                raise ValueError(f"candidate stamp {c.stamp!r} s differs from the update stamp t={t!r} s "
                                 "(update with each frame's capture time; use predict() for later times)")
        self._t = t

        for lv in self._live:
            lv.motion.predict(t - lv.track.stamp)
            lv.track.stamp = t
        free = list(range(len(cands)))
        hit: dict[int, int] = {}  # index in self._live -> candidate index
        for confirmed in (True, False):
            rows = [i for i, lv in enumerate(self._live) if lv.track.confirmed == confirmed]
            pairs = self._associate([self._live[i] for i in rows], [cands[j] for j in free])
            for r, c in pairs:
                hit[rows[r]] = free[c]
            taken = {free[c] for _, c in pairs}
            free = [j for j in free if j not in taken]

        survivors = []
        for i, lv in enumerate(self._live):
            tr = lv.track
            tr.age += 1
            if i in hit:
                self._hit(lv, cands[hit[i]])
            else:
                tr.misses += 1
            self._refresh(lv)
            if not tr.confirmed and tr.hits >= o.confirm_hits and t - tr.born <= o.confirm_window:
                tr.confirmed = True
            if self._alive(tr):
                survivors.append(lv)
        self._live = survivors

        for j in sorted(free, key=lambda j: -cands[j].score):
            c = cands[j]
            if any(self._near(lv.track, c) for lv in self._live):
                continue
            self._live.append(self._birth(c, t))
        return self.tracks()

    def _alive(self, tr: Track) -> bool:
        o = self.options
        if not tr.confirmed:
            return tr.misses == 0 and tr.stamp - tr.born <= o.confirm_window
        if tr.misses >= o.max_misses:
            return False
        return math.sqrt(float(np.trace(tr.covariance[:3, :3])) / 3.0) <= o.max_position_std

    def _near(self, tr: Track, c: Candidate) -> bool:
        o = self.options
        return (float(np.linalg.norm(tr.position - c.position)) <= o.merge_distance
                and math.degrees(symmetric_angle(tr.rotation, c.rotation)) <= o.merge_angle_deg)

    def _associate(self, live: list[_Live], cands: list[Candidate]) -> list[tuple[int, int]]:
        """Hungarian assignment over gated (track, candidate) pairs; returns (track index, candidate index)."""
        if not live or not cands:
            return []
        o = self.options
        z = np.stack([c.position for c in cands])                     # (C, 3)
        rc = np.stack([c.rotation for c in cands])                    # (C, 3, 3)
        rt = np.stack([lv.track.rotation for lv in live])             # (T, 3, 3)
        tr_ = np.maximum(np.einsum("tij,cij->tc", rt, rc), np.einsum("tij,cij,j->tc", rt, rc, _FLIP))
        ang = np.degrees(np.arccos(np.clip((tr_ - 1.0) / 2.0, -1.0, 1.0)))
        d2 = np.empty((len(live), len(cands)))
        r = o.measurement_noise ** 2 * np.eye(3)
        for k, lv in enumerate(live):
            s = lv.motion.P[:3, :3] + r
            y = z - lv.motion.x[:3]
            d2[k] = np.einsum("ci,ij,cj->c", y, np.linalg.inv(s), y)
        gated = (d2 <= self._gate) & (ang <= o.max_angle_deg)
        if not gated.any():
            return []
        cost = d2 + o.angle_weight * ang
        # pairs outside the gate cost more than any set of gated pairs: the most gated pairs, then the least cost
        big = 1.0 + float(cost[gated].sum()) * 2.0
        rows, cols = linear_sum_assignment(np.where(gated, cost, big))
        return [(int(a), int(b)) for a, b in zip(rows, cols) if gated[a, b]]

    def _hit(self, lv: _Live, c: Candidate) -> None:
        o, tr = self.options, lv.track
        lv.motion.update(c.position)
        r = c.rotation if np.sum(tr.rotation * c.rotation) >= np.sum(tr.rotation * c.rotation * _FLIP) \
            else jaw_twin(c.rotation)
        step = Rotation.from_matrix(tr.rotation.T @ r).as_rotvec() * o.rotation_gain
        tr.rotation = tr.rotation @ Rotation.from_rotvec(step).as_matrix()
        tr.width += o.width_gain * (c.width - tr.width)
        tr.score += o.score_gain * (c.score - tr.score)
        tr.depth, tr.object_id = c.depth, c.object_id
        tr.hits += 1
        tr.misses = 0
        tr.last_hit = c.stamp

    @staticmethod
    def _refresh(lv: _Live) -> None:
        tr, m = lv.track, lv.motion
        tr.position, tr.velocity, tr.covariance = m.x[:3].copy(), m.x[3:].copy(), m.P.copy()
        tr.moving = _moving(m)

    def _birth(self, c: Candidate, t: float) -> _Live:
        m = _Motion(c.position, self.options)
        tr = Track(self._next_id, c.position.copy(), np.zeros(3), m.P.copy(), c.rotation.copy(), c.width, c.score,
                   hits=1, misses=0, age=0, confirmed=self.options.confirm_hits <= 1, stamp=t, born=t, last_hit=t,
                   depth=c.depth, object_id=c.object_id, moving=_moving(m))
        self._next_id += 1
        return _Live(tr, m)


def _moving(m: _Motion) -> float:
    """Probability of the moving models (all but ``hold``)."""
    return float(sum(p for name, p in zip(m.o.models, m.mu) if name != "hold"))


def _check_time(t: Any, what: str) -> float:
    try:
        t = float(t)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number of seconds, got {t!r}") from None
    if not math.isfinite(t):
        raise ValueError(f"{what} must be finite, got {t!r}")
    return t


# ---------------------------------------------------------------------- the unfiltered ablation
class PassthroughTracker:
    """No filtering (the paper's unfiltered loop, for the ablation): each ``update`` returns one confirmed track
    per candidate of that frame, at the detection with zero velocity; ids are fresh every frame (nothing is
    associated over time). ``predict`` returns the detection unchanged."""

    def __init__(self, options: Any = None, **context: Any) -> None:
        self.options = options if options is not None else NoOptions()
        self.reset()

    def reset(self) -> None:
        self._latest: list[Track] = []
        self._t: float | None = None
        self._next_id = 0

    def update(self, candidates: list[Candidate], t: float) -> list[Track]:
        t = _check_time(t, "update stamp t")
        if self._t is not None and t < self._t:
            raise ValueError(f"update stamp t={t!r} s goes backwards (last update at {self._t!r} s)")
        self._t = t
        out = []
        for c in candidates:
            if not isinstance(c, Candidate):
                raise TypeError(f"candidates must be Candidate objects, got {type(c).__name__}")
            cov = np.zeros((6, 6))
            out.append(Track(self._next_id, c.position.copy(), np.zeros(3), cov, c.rotation.copy(), c.width, c.score,
                             hits=1, misses=0, age=0, confirmed=True, stamp=t, born=t, last_hit=c.stamp,
                             depth=c.depth, object_id=c.object_id, moving=0.0))
            self._next_id += 1
        self._latest = out
        return self.tracks()

    def tracks(self, confirmed_only: bool = True) -> list[Track]:
        return [tr.copy() for tr in self._latest]

    def predict(self, track_id: int, t: float) -> Prediction:
        _check_time(t, "t")
        for tr in self._latest:
            if tr.id == track_id:
                return Prediction(tr.position.copy(), np.zeros(3), tr.rotation.copy())
        raise KeyError(f"no track with id {track_id} in the latest frame; ids: {[tr.id for tr in self._latest]}")


# ---------------------------------------------------------------------- registry
TRACKERS: Registry[GraspTracker] = Registry("tracker")
TRACKERS.register("kalman", TrackerOptions, KalmanGraspTracker,
                  doc="per-track Kalman/IMM filter, chi-square + angle gating, Hungarian association")
TRACKERS.register("none", NoOptions, PassthroughTracker, doc="no filtering: the latest frame's candidates")
