"""Privileged perception tiers: ground-truth grasp candidates from the true object poses (simulator-free).

    from dyngrasp.privileged import OraclePerceiver, NoiseOptions
    oracle = OraclePerceiver(support_height=0.06, noise=NoiseOptions(position_std=0.005), seed=0)
    p = oracle.perceive(info["objects"], info["obstacles"], stamp)   # p.candidates: world-frame Candidates

The *oracle* tier of the closed loop: each object's executable ground-truth grasps
(:class:`dyngrasp.labels.oracle_grasps.OracleGraspPlanner`: its dense labels, filtered for the Panda's top-down
reach and collision-checked, with the hand opened fully, against the other objects, the obstacle boxes and the
support) planned in the object frame and posed at the object's current true pose every frame. A plan is kept while
its object turns less than :data:`REPLAN_TURN` from the pose it was made at and the scene keeps its objects (clutter
removes grasped ones: everything is planned again). The *noisy oracle* degrades those candidates
(:class:`NoiseOptions`): Gaussian position and rotation noise, missed detections and false positives; its sensor
latency is charged by the closed loop's latency model.

Inputs are the env's privileged ``info`` entries (plain dicts: ``info["objects"]`` with ``name``, ``object`` (the
catalogue name), ``position`` (3,) m, ``quaternion`` (x, y, z, w), and ``info["obstacles"]`` with ``lo`` / ``hi``
(3,) m), so this runs offline on recorded ground truth. Units: metres, seconds, radians unless a name says
degrees; world frame, z up. Candidates use graspnetAPI's gripper frame (x = approach, y = closing, z = height)
with ``depth = 0``: the position is the fingertips' centre on the closing line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from .grippers import PANDA
from .tracking import Candidate

__all__ = ["NoiseOptions", "OraclePerceiver", "OraclePerception", "REPLAN_TURN"]

REPLAN_TURN = 0.25  # rad: an object's grasps are planned again when it turns this much from its planned pose
_NEAR = 0.4  # m: other objects and obstacles farther than this from an object do not affect its grasps


@dataclass(frozen=True)
class NoiseOptions:
    """The noisy oracle's degradation (all zero: the exact oracle). ``position_std``: m, per axis;
    ``rotation_std_deg``: deg, about a uniformly random axis; ``miss_rate``: each candidate is dropped with this
    probability per frame; ``false_positive_rate``: mean number of spurious candidates per frame (Poisson), placed
    uniformly in the workspace box with a random top-down-ish rotation and a score drawn uniformly in [0, 1]."""

    position_std: float = field(default=0.0, metadata={"range": (0.0, 1.0), "help": "m, per axis"})
    rotation_std_deg: float = field(default=0.0, metadata={"range": (0.0, 180.0), "help": "deg"})
    miss_rate: float = field(default=0.0, metadata={"range": (0.0, 1.0), "help": "per candidate and frame"})
    false_positive_rate: float = field(default=0.0, metadata={"range": (0.0, 100.0), "help": "mean per frame"})

    def __post_init__(self) -> None:
        for name in ("position_std", "rotation_std_deg", "miss_rate", "false_positive_rate"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"noisy_oracle {name} must be a finite number >= 0, got {v!r}")
        if self.miss_rate > 1:
            raise ValueError(f"noisy_oracle miss_rate must be in [0, 1], got {self.miss_rate!r}")

    @property
    def any(self) -> bool:
        return any((self.position_std, self.rotation_std_deg, self.miss_rate, self.false_positive_rate))


@dataclass(frozen=True)
class OraclePerception:
    """One frame of the oracle: ``candidates`` (world, stamped), ``stamp`` (s) and ``planned`` (objects whose
    grasps were planned in this call)."""

    candidates: list[Candidate]
    stamp: float
    planned: int = 0


@dataclass
class _Plan:
    grasps: list[Any]  # OracleGrasp, object frame
    q: Rotation  # the object's orientation at planning time
    object_id: int
    T: np.ndarray  # the object's latest pose (4x4, world)


def _pose(o: dict) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.asarray(o["quaternion"], float)).as_matrix()
    T[:3, 3] = np.asarray(o["position"], float)
    return T


class OraclePerceiver:
    """Ground-truth grasp candidates (see the module docstring). ``support_height``: the table or belt top (m;
    None: nothing below, the handover); ``max_tilt_deg``: the largest approach tilt from straight down;
    ``top``: grasps kept per object; ``noise``: the noisy tier's degradation; ``workspace``: the box (lo, hi) false
    positives are drawn in; ``seed``: the noise generator's seed (:meth:`reset` re-seeds it)."""

    def __init__(self, support_height: float | None, *, max_tilt_deg: float = 20.0, top: int = 3,
                 noise: NoiseOptions | None = None, workspace: Any = None, seed: int | None = 0) -> None:
        from .labels.oracle_grasps import OracleGraspPlanner

        if top < 1:
            raise ValueError(f"top must be >= 1 grasp per object, got {top}")
        self.support_height = None if support_height is None else float(support_height)
        self.planner = OracleGraspPlanner(PANDA, max_tilt_deg=float(max_tilt_deg))
        self.top = int(top)
        self.noise = noise if noise is not None else NoiseOptions()
        self.workspace = None if workspace is None else (np.asarray(workspace[0], float),
                                                         np.asarray(workspace[1], float))
        if self.noise.false_positive_rate > 0 and self.workspace is None:
            raise ValueError("false positives need the workspace box to be drawn in")
        self._casters: dict[str, Any] = {}
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """A new episode: forget the plans and the failures, re-seed the noise."""
        self.rng = np.random.default_rng(seed)
        self._plans: dict[str, _Plan] = {}
        self._names: frozenset[str] = frozenset()
        self._ids: dict[str, int] = {}
        self.failed: dict[str, list[Any]] = {}

    # ------------------------------------------------------------------ planning
    def _caster(self, name: str) -> Any:
        from .labels.antipodal import MeshCaster
        from .objects import get_object

        if name not in self._casters:
            self._casters[name] = MeshCaster(get_object(name).mesh())
        return self._casters[name]

    def _box_caster(self, ext: np.ndarray) -> Any:
        import trimesh

        from .labels.antipodal import MeshCaster

        key = f"__box_{np.round(ext, 4).tolist()}"
        if key not in self._casters:
            self._casters[key] = MeshCaster(trimesh.creation.box(extents=ext), name="obstacle")
        return self._casters[key]

    def _plan(self, o: dict, objects: list[dict], obstacles: list[dict]) -> _Plan:
        from .objects import get_object

        p0 = np.asarray(o["position"], float)
        others = []
        for x in objects:
            if x["name"] != o["name"] and np.linalg.norm(np.asarray(x["position"], float) - p0) <= _NEAR:
                others.append((self._caster(x["object"]), _pose(x)))
        for b in obstacles:
            lo, hi = np.asarray(b["lo"], float), np.asarray(b["hi"], float)
            if np.linalg.norm(np.clip(p0, lo, hi) - p0) > _NEAR:
                continue
            T = np.eye(4)
            T[:3, 3] = (lo + hi) / 2
            others.append((self._box_caster(hi - lo), T))
        found = self.planner.plan(get_object(o["object"]), _pose(o), others, self._caster(o["object"]),
                                  self.support_height, top=self.top, avoid=self.failed.get(o["name"]))
        if o["name"] not in self._ids:
            self._ids[o["name"]] = len(self._ids)
        return _Plan(list(found), Rotation.from_quat(np.asarray(o["quaternion"], float)), self._ids[o["name"]],
                     _pose(o))

    def name_of(self, object_id: int) -> str | None:
        """The name of the object a candidate's ``object_id`` refers to (None: unknown, e.g. a false positive)."""
        return next((name for name, i in self._ids.items() if i == object_id), None)

    def report_failure(self, object_name: str | None, position: np.ndarray) -> None:
        """A grasp near ``position`` (world, m) on ``object_name`` failed: its next plan avoids that grasp."""
        if object_name is None or object_name not in self._plans:
            return
        plan = self._plans.pop(object_name)
        if not plan.grasps:
            return
        # the planned grasp nearest the failed position (at the object's latest pose); the next plan avoids it
        T = plan.T
        d = [np.linalg.norm(T[:3, :3] @ g.centre + T[:3, 3] - np.asarray(position, float)) for g in plan.grasps]
        self.failed.setdefault(object_name, []).append(plan.grasps[int(np.argmin(d))])

    def object_at(self, position: np.ndarray, objects: list[dict]) -> str | None:
        """The name of the object whose centre is nearest ``position`` (world, m), or None."""
        if not objects:
            return None
        p = np.asarray(position, float)
        d = [np.linalg.norm(np.asarray(o["position"], float) - p) for o in objects]
        return objects[int(np.argmin(d))]["name"]

    # ------------------------------------------------------------------ frames
    def perceive(self, objects: list[dict], obstacles: list[dict], stamp: float) -> OraclePerception:
        """World-frame candidates of every object's planned grasps at its pose in ``objects`` (the state at the
        frame's capture time ``stamp``, s), degraded by the noise options."""
        names = frozenset(o["name"] for o in objects)
        if names != self._names:  # objects left (or came): every collision environment changed
            self._plans = {}
            self._names = names
        planned = 0
        cands: list[Candidate] = []
        for o in objects:
            q = Rotation.from_quat(np.asarray(o["quaternion"], float))
            plan = self._plans.get(o["name"])
            if plan is None or (q * plan.q.inv()).magnitude() > REPLAN_TURN:
                plan = self._plans[o["name"]] = self._plan(o, objects, obstacles)
                planned += 1
            T = plan.T = _pose(o)
            for g in plan.grasps:
                cands.append(Candidate(T[:3, :3] @ g.centre + T[:3, 3], T[:3, :3] @ g.rotation, float(g.width),
                                       float(g.score), float(stamp), 0.0, plan.object_id))
        if self.noise.any:
            cands = self._degrade(cands, float(stamp))
        return OraclePerception(cands, float(stamp), planned)

    def _degrade(self, cands: list[Candidate], stamp: float) -> list[Candidate]:
        n, rng = self.noise, self.rng
        out = []
        for c in cands:
            if n.miss_rate > 0 and rng.random() < n.miss_rate:
                continue
            p, R = c.position, c.rotation
            if n.position_std > 0:
                p = p + rng.normal(0.0, n.position_std, 3)
            if n.rotation_std_deg > 0:
                axis = rng.normal(size=3)
                axis /= max(np.linalg.norm(axis), 1e-12)
                R = Rotation.from_rotvec(axis * np.deg2rad(rng.normal(0.0, n.rotation_std_deg))).as_matrix() @ R
            out.append(Candidate(p, R, c.width, c.score, stamp, c.depth, c.object_id))
        if n.false_positive_rate > 0:
            lo, hi = self.workspace
            for _ in range(int(rng.poisson(n.false_positive_rate))):
                p = lo + rng.random(3) * (hi - lo)
                tilt = Rotation.from_rotvec(np.r_[rng.normal(0.0, 0.2, 2), 0.0])
                yaw = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi))
                # approach (x) straight down, closing (y) horizontal, then a small random tilt
                R0 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
                R = (tilt * yaw).as_matrix() @ R0
                out.append(Candidate(p, R, float(rng.uniform(0.02, 0.07)), float(rng.random()), stamp, 0.0, -1))
        return out
