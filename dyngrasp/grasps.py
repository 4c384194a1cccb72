"""``GraspSet``: N parallel-jaw grasps as arrays, with format conversions and NMS.

Gripper frame as in graspnetAPI: x = approach, y = closing, z = finger height; the
grasp point ``t`` is ``depth`` behind the fingertips (fingertips at t + depth * x).
Lengths in metres, angles in radians. ``frame`` names the frame the grasps are in
(``camera`` = OpenCV camera frame, ``world``, ``object``).

RNGNet's form (x, y, z, theta, gamma, beta, width) uses, in the camera frame,
R = R0(theta) Rz(gamma) Ry(beta) with R0's columns approach (0, 0, 1), closing
(-cos theta, sin theta, 0), height (-sin theta, -cos theta, 0). The gripper is
symmetric under (theta + pi, -gamma, -beta); theta is returned in [-pi/2, pi/2).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from . import kernels

__all__ = ["GraspSet", "rngnet_rotation", "rngnet_angles", "grasp_nms", "DEFAULT_HEIGHT"]

DEFAULT_HEIGHT = 0.02
_C = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # R0(0)


def rngnet_rotation(theta, gamma, beta) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of RNGNet angles: R0(theta) Rz(gamma) Ry(beta)."""
    theta, gamma, beta = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (theta, gamma, beta))
    # R0(theta) = C Rx(-theta): an intrinsic X-Z-Y sequence after C
    m = Rotation.from_euler("XZY", np.stack([-theta, gamma, beta], axis=1)).as_matrix()
    return _C @ m


def rngnet_angles(rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RNGNet angles (theta in [-pi/2, pi/2), gamma, beta), each (N,), of rotation matrices (N, 3, 3)."""
    rotations = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
    if len(rotations) == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    ang = Rotation.from_matrix(np.einsum("ij,njk->nik", _C.T, rotations)).as_euler("XZY")
    return _wrap_theta(-ang[:, 0], ang[:, 1], ang[:, 2])


def _wrap_theta(theta, gamma, beta):
    theta = np.asarray(theta, dtype=float).copy()
    gamma = np.asarray(gamma, dtype=float).copy()
    beta = np.asarray(beta, dtype=float).copy()
    for _ in range(2):
        hi = theta >= np.pi / 2
        lo = theta < -np.pi / 2
        flip = hi | lo
        theta[hi] -= np.pi
        theta[lo] += np.pi
        gamma[flip] *= -1.0
        beta[flip] *= -1.0
    return theta, gamma, beta


@dataclass
class GraspSet:
    """N grasps. translations (N, 3), rotations (N, 3, 3), widths/depths/heights/scores (N,),
    object_ids (N,) int (-1 = unknown), all in ``frame``."""

    translations: np.ndarray
    rotations: np.ndarray
    widths: np.ndarray
    depths: np.ndarray
    scores: np.ndarray
    object_ids: np.ndarray = None  # type: ignore[assignment]
    frame: str = "camera"
    heights: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self.translations = np.asarray(self.translations, dtype=float).reshape(-1, 3)
        n = len(self.translations)
        self.rotations = np.asarray(self.rotations, dtype=float).reshape(n, 3, 3)
        self.widths = np.asarray(self.widths, dtype=float).reshape(n)
        self.depths = np.broadcast_to(np.asarray(self.depths, dtype=float), (n,)).copy()
        self.scores = np.asarray(self.scores, dtype=float).reshape(n)
        ids = -1 if self.object_ids is None else self.object_ids
        self.object_ids = np.broadcast_to(np.asarray(ids, dtype=np.int64), (n,)).copy()
        h = DEFAULT_HEIGHT if self.heights is None else self.heights
        self.heights = np.broadcast_to(np.asarray(h, dtype=float), (n,)).copy()
        for name in ("translations", "rotations", "widths", "depths", "scores", "heights"):
            if not np.isfinite(getattr(self, name)).all():
                raise ValueError(f"GraspSet.{name} contains NaN or inf")
        if (self.widths < 0).any():
            raise ValueError("GraspSet.widths must be >= 0")
        if n:
            err = np.abs(np.einsum("nij,nkj->nik", self.rotations, self.rotations) - np.eye(3)).max()
            if err > 1e-4 or (np.linalg.det(self.rotations) < 0).any():
                raise ValueError(f"GraspSet.rotations must be proper rotations (orthonormality error {err:.2g})")

    # ------------------------------------------------------------------ basics
    @classmethod
    def empty(cls, frame: str = "camera") -> GraspSet:
        return cls(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), np.zeros(0), np.zeros(0), frame=frame)

    def __len__(self) -> int:
        return len(self.translations)

    def __getitem__(self, idx) -> GraspSet:
        if not (isinstance(idx, np.ndarray) and idx.ndim):
            idx = np.atleast_1d(np.arange(len(self))[idx])
        # a subset of checked grasps needs no new checks (the rotation test is most of a construction's cost)
        sub = object.__new__(GraspSet)
        for name in ("translations", "rotations", "widths", "depths", "scores", "object_ids", "heights"):
            setattr(sub, name, getattr(self, name)[idx])
        sub.frame = self.frame
        return sub

    @staticmethod
    def concatenate(sets: list[GraspSet], frame: str | None = None) -> GraspSet:
        sets = [s for s in sets if s is not None]
        if not sets:
            return GraspSet.empty(frame or "camera")
        frames = {s.frame for s in sets}
        if len(frames) > 1:
            raise ValueError(f"cannot concatenate grasps in different frames: {sorted(frames)}")
        cat = np.concatenate
        return GraspSet(cat([s.translations for s in sets]), cat([s.rotations for s in sets]),
                        cat([s.widths for s in sets]), cat([s.depths for s in sets]), cat([s.scores for s in sets]),
                        cat([s.object_ids for s in sets]), sets[0].frame, cat([s.heights for s in sets]))

    def sorted(self, descending: bool = True) -> GraspSet:
        """By score (stable)."""
        order = np.argsort(-self.scores if descending else self.scores, kind="stable")
        return self[order]

    @property
    def approaches(self) -> np.ndarray:
        return self.rotations[:, :, 0]

    @property
    def closing_axes(self) -> np.ndarray:
        return self.rotations[:, :, 1]

    def poses(self) -> np.ndarray:
        """4x4 gripper poses (N, 4, 4) in ``frame``."""
        T = np.tile(np.eye(4), (len(self), 1, 1))
        T[:, :3, :3] = self.rotations
        T[:, :3, 3] = self.translations
        return T

    def transformed(self, T: np.ndarray, frame: str) -> GraspSet:
        """The same grasps expressed in another frame: ``T`` maps points of ``self.frame`` into ``frame``."""
        T = np.asarray(T, dtype=float)
        R, p = T[:3, :3], T[:3, 3]
        return GraspSet(self.translations @ R.T + p, np.einsum("ij,njk->nik", R, self.rotations), self.widths,
                        self.depths, self.scores, self.object_ids, frame, self.heights)

    # ------------------------------------------------------------------ formats
    def to_graspnet(self) -> np.ndarray:
        """graspnetAPI rows (N, 17): score, width, height, depth, R (row-major 9), t (3), object_id."""
        n = len(self)
        return np.concatenate([
            self.scores[:, None], self.widths[:, None], self.heights[:, None], self.depths[:, None],
            self.rotations.reshape(n, 9), self.translations, self.object_ids[:, None].astype(float),
        ], axis=1)

    @classmethod
    def from_graspnet(cls, rows: np.ndarray, frame: str = "camera") -> GraspSet:
        rows = np.asarray(rows, dtype=float).reshape(-1, 17)
        return cls(rows[:, 13:16], rows[:, 4:13].reshape(-1, 3, 3), rows[:, 1], rows[:, 3], rows[:, 0],
                   rows[:, 16].astype(np.int64), frame, rows[:, 2])

    def to_rngnet(self) -> np.ndarray:
        """RNGNet rows (N, 7): x, y, z, theta in [-pi/2, pi/2), gamma, beta, width (camera frame)."""
        theta, gamma, beta = rngnet_angles(self.rotations)
        return np.concatenate([self.translations, theta[:, None], gamma[:, None], beta[:, None],
                               self.widths[:, None]], axis=1)

    @classmethod
    def from_rngnet(cls, rows: np.ndarray, scores=None, depth: float = 0.02, object_ids=None,
                    frame: str = "camera") -> GraspSet:
        rows = np.asarray(rows, dtype=float).reshape(-1, 7)
        scores = np.ones(len(rows)) if scores is None else scores
        R = rngnet_rotation(rows[:, 3], rows[:, 4], rows[:, 5]) if len(rows) else np.zeros((0, 3, 3))
        return cls(rows[:, :3], R, rows[:, 6], depth, scores, object_ids, frame)

    # ------------------------------------------------------------------ NMS
    def nms(self, translation_thresh: float = 0.03, rotation_thresh: float = np.deg2rad(30.0),
            symmetric: bool = False) -> GraspSet:
        """Greedy grasp NMS in descending score order (graspnetAPI's rule: a grasp is
        suppressed when it is within ``translation_thresh`` metres AND ``rotation_thresh``
        radians of a kept one). ``symmetric=True`` also treats the 180-degree twin as close."""
        return self[grasp_nms(self.translations, self.rotations, self.scores, translation_thresh,
                              rotation_thresh, symmetric)]


def grasp_nms(t: np.ndarray, R: np.ndarray, scores: np.ndarray, translation_thresh: float = 0.03,
              rotation_thresh: float = np.deg2rad(30.0), symmetric: bool = False) -> np.ndarray:
    """Indices kept by greedy grasp NMS, in descending score order.

    The pairwise closeness is computed in blocks (the rotation test trace(R_i^T R_j) is a dot product of the
    flattened matrices, so a block is one matrix product), then the greedy pass only reads boolean rows."""
    t = np.asarray(t, dtype=float).reshape(-1, 3)
    n = len(t)
    order = np.argsort(-np.asarray(scores, dtype=float), kind="stable")
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if kernels.ENABLED:
        return kernels.nms_kernel(t, R, order, translation_thresh, rotation_thresh, symmetric)
    t, Rf = t[order], np.asarray(R, dtype=float).reshape(n, 9)[order]
    cos_thr = np.cos(rotation_thresh)
    flip = np.diag([1.0, -1.0, -1.0])  # 180 degrees about the approach axis
    Rflip = (Rf.reshape(n, 3, 3) @ flip).reshape(n, 9) if symmetric else None
    alive = np.ones(n, dtype=bool)
    keep = []
    block = 256
    for b0 in range(0, n, block):
        b1 = min(n, b0 + block)
        rows = np.arange(b0, b1)
        # closeness of block rows to every later grasp (columns >= b0)
        d2 = sum((t[b0:b1, k, None] - t[None, b0:, k]) ** 2 for k in range(3))
        close = np.sqrt(d2) < translation_thresh
        rot = ((Rf[b0:b1] @ Rf[b0:].T) - 1.0) / 2.0 > cos_thr
        if symmetric:
            rot |= ((Rflip[b0:b1] @ Rf[b0:].T) - 1.0) / 2.0 > cos_thr
        close &= rot
        for i in rows:
            if not alive[i]:
                continue
            keep.append(order[i])
            sup = close[i - b0]
            sup[: i - b0 + 1] = False  # only later grasps are suppressed
            alive[b0:] &= ~sup
    return np.asarray(keep, dtype=np.int64)
