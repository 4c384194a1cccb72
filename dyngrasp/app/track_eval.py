"""Evaluation of a policy's target tracking against the simulator's ground truth (the harness reads ``info``;
the policy never does).

:class:`TrackingEval` is fed once per control step with ``(info, estimate)``: ``info`` is the env's info dict at
the time of the observation the policy acted on (``info["time"]`` s; ``info["objects"]``: dicts with ``name``,
``position`` (3,) m, ``quaternion`` (x, y, z, w), ``linear_velocity`` (3,) m/s and ``angular_velocity`` (3,)
rad/s, all in the world frame, the position being the object frame's origin) and ``estimate`` is what
``policy.target_estimate()`` returned after acting on it: None (no target) or ``{"track_id": int, "t": float
(sim time s the estimate is predicted to), "position": (3,) world m, "velocity": (3,) world m/s, "confirmed":
bool}``.

Definition of the error:

- Each target track id is associated with the object whose ``position`` is nearest to the track's position at
  the track's first sample (the first one with at least one object in ``info``). The association is kept for
  the rest of the episode, also when the id comes back after another target.
- The grasp's true point is a fixed point ``r`` in that object's frame: the per-axis median, over that track's
  samples, of the track position expressed in the object frame, ``R^T (p_track - p_object)``. A constant offset
  of the detector (where on the object it grasps, a bias of its grasp centre) is therefore not counted: this
  measures the tracker's noise and lag, not the detector's bias.
- The true position of that point at a sample is ``p + R r``, its true velocity ``v + w x (R r)`` (``v``, ``w``:
  the object's linear and angular velocity).
- When an estimate's ``t`` differs from ``info["time"]``, the object's pose is carried to ``t`` at its current
  linear and angular velocity (exact for ``t == info["time"]``, which the policy contract promises).
- A track's samples end when its object is gone from ``info["objects"]`` (clutter removes grasped objects):
  that sample and all later ones of that track are not counted.

Per episode (:meth:`TrackingEval.summary`): ``position_rmse_m`` and ``velocity_rmse_mps`` (root mean square of
the error norms over all counted samples of all target tracks; None without any), ``first_confirmed_s`` (the
``info["time"]`` of the first estimate with ``confirmed`` True; None), ``target_switches`` (changes of
``track_id`` between consecutive non-None estimates: a re-acquisition after None counts only when its id differs
from the last one), ``samples`` (the counted samples) and ``tracks`` (distinct target track ids).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["TrackingEval", "quat_to_matrix"]


def quat_to_matrix(q: np.ndarray | Sequence[float]) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) in (x, y, z, w) order (normalised here)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def _rotvec_matrix(rv: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (rad, Rodrigues)."""
    angle = float(np.linalg.norm(rv))
    if angle < 1e-12:
        return np.eye(3)
    k = rv / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


def _vec3(v: Any, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be 3 finite numbers, got {v!r}")
    return a


class TrackingEval:
    """Accumulates one episode of ``(info, estimate)`` pairs and scores the target track against the ground
    truth (definition: this module's docstring). Call :meth:`add` every control step, :meth:`summary` at the
    end; :meth:`reset` starts a new episode."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget the episode."""
        self._assoc: dict[int, str] = {}          # track id -> the name of its object
        self._ended: set[int] = set()             # track ids whose object vanished
        # per counted sample: track id, object position, rotation (3, 3), linear and angular velocity, estimate
        self._rows: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]] = []
        self._last_id: int | None = None
        self._switches = 0
        self._first_confirmed: float | None = None

    def add(self, info: Mapping[str, Any], estimate: Mapping[str, Any] | None) -> None:
        """One control step: ``info`` at the observation's sim time, ``estimate`` the policy's target (or None).
        Raises ``ValueError`` for an estimate without a track id or a position of 3 finite numbers."""
        if estimate is None:
            return
        if "track_id" not in estimate or "position" not in estimate:
            raise ValueError(f"a target estimate needs track_id and position, got keys {sorted(estimate)}")
        tid = int(estimate["track_id"])
        if self._last_id is not None and tid != self._last_id:
            self._switches += 1
        self._last_id = tid
        now = float(info.get("time", math.nan))
        if self._first_confirmed is None and bool(estimate.get("confirmed", False)):
            self._first_confirmed = now
        if tid in self._ended:
            return
        p_est = _vec3(estimate["position"], "estimate position")
        v_raw = estimate.get("velocity")
        v_est = None if v_raw is None else _vec3(v_raw, "estimate velocity")
        objects = {str(o["name"]): o for o in info.get("objects", ())}
        if tid not in self._assoc:
            if not objects:
                return  # nothing to associate with yet: try again at the next sample
            name = min(objects, key=lambda n: float(np.linalg.norm(_vec3(objects[n]["position"], "object position")
                                                                   - p_est)))
            self._assoc[tid] = name
        obj = objects.get(self._assoc[tid])
        if obj is None:
            self._ended.add(tid)  # the object is gone (grasped and removed, fell off): this track's samples end
            return
        p = _vec3(obj["position"], "object position")
        rot = quat_to_matrix(np.asarray(obj["quaternion"], dtype=float))
        v = _vec3(obj.get("linear_velocity", (0.0, 0.0, 0.0)), "object linear velocity")
        w = _vec3(obj.get("angular_velocity", (0.0, 0.0, 0.0)), "object angular velocity")
        t_est = estimate.get("t")
        dt = (now if t_est is None else float(t_est)) - now
        if math.isfinite(dt) and dt != 0.0:  # carry the pose to the estimate's time at constant velocity
            p = p + v * dt
            rot = _rotvec_matrix(w * dt) @ rot
        self._rows.append((tid, p, rot, v, w, p_est, v_est))

    def summary(self) -> dict[str, Any]:
        """The episode's tracking metrics (keys in this module's docstring), JSON-able."""
        out: dict[str, Any] = {"position_rmse_m": None, "velocity_rmse_mps": None,
                               "first_confirmed_s": self._first_confirmed, "target_switches": self._switches,
                               "samples": len(self._rows), "tracks": len(self._assoc)}
        if not self._rows:
            return out
        ids = np.array([r[0] for r in self._rows])
        p = np.stack([r[1] for r in self._rows])
        rot = np.stack([r[2] for r in self._rows])
        v = np.stack([r[3] for r in self._rows])
        w = np.stack([r[4] for r in self._rows])
        p_est = np.stack([r[5] for r in self._rows])
        local = np.einsum("nji,nj->ni", rot, p_est - p)  # R^T (p_est - p): the estimate in the object frame
        r_world = np.empty_like(p)
        for tid in np.unique(ids):
            m = ids == tid
            r_local = np.median(local[m], axis=0)
            r_world[m] = np.einsum("nij,j->ni", rot[m], r_local)
        pos_err = np.linalg.norm(p_est - (p + r_world), axis=1)
        out["position_rmse_m"] = float(np.sqrt(np.mean(pos_err ** 2)))
        has_v = np.array([r[6] is not None for r in self._rows])
        if has_v.any():
            v_est = np.stack([r[6] for r in self._rows if r[6] is not None])
            v_true = v[has_v] + np.cross(w[has_v], r_world[has_v])
            vel_err = np.linalg.norm(v_est - v_true, axis=1)
            out["velocity_rmse_mps"] = float(np.sqrt(np.mean(vel_err ** 2)))
        return out
