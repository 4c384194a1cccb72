"""Ground-truth grasps for the privileged expert: the target's dense object labels
(:func:`dyngrasp.labels.object_labels.object_labels`, the labels behind
:class:`dyngrasp.detection.oracle.OracleDetector`) posed at the object's world pose, filtered for what
the expert's top-down interceptor can execute and collision-checked against the scene, then ranked.

Filters (world frame, at the pose the plan is made for):

* reach: approach within ``max_tilt_deg`` of straight down (the expert's descent and wrist turn are
  built around a top-down hand; joint 7 then turns about the approach, and of a grasp and its twin
  turned by pi about the approach, one always fits the wrist's range, which the expert picks online);
  label width below the gripper's full opening (contact width at most ``max_width - 0.01``); and a
  tilt the arm can hold there: near the robot's base (within ``near_radius`` of it, horizontally) the
  approach must not lean away from the base (the wrist would have to fold back over the base: the arm
  stalls), far from it (beyond ``far_radius``) not toward it (``lean_tol``, the sine of the lean allowed);
* height: the closing line at least ``line_clearance`` above the support (table or belt);
* collision (:func:`dyngrasp.labels.scene_labels.collides`, the scene labels' voxel test, with the
  simulated Panda's finger sizes :data:`SIM_FINGERS`): the fingers, palm and closing region, *opened to
  the full* ``open_width`` *as the expert comes down*, against the other objects, the obstacles (e.g.
  the giver's hand) and the support half-space, at the grasp pose and at points of the descent back
  along the approach; a box of the Panda hand's body (much wider than the label gripper's palm)
  against everything, the target included; and the target's own surface against the open fingers
  over their whole descent (the labels test the finger pads along 9 lines at the grasp pose only).

On a support the labels' depths (1-4 cm behind the surface point) leave a flat object's grasps
higher than the fingers could go: each grasp also gets a deeper twin, moved along its approach
(at most ``deepen`` m) until its closing line is ``line_clearance`` above the support, kept when it
passes the same tests (a grasp low on the object pivots less when lifted).

The Panda's fingers close symmetrically, so each grasp is first centred on its two contacts along
the closing axis (the first touch of each finger pad, :func:`antipodal_arrays` at the full opening, as
the expert's own planner does) and scored again there: it must stay in force closure without the
fingers hitting the object, and its mu is the larger of the label's and the centred grasp's. The
checks above apply to the centred grasp.

Ranking: by cost = mu + ``w_side`` x (distance of the object's centre from the closing line, across
the fingers) + ``w_high`` x (height of the closing line above the centre) + ``w_tilt`` x tilt (rad) +
``w_along`` x (distance of the centre from the closing line along the approach); the label score is
1.1 - mu, so the friction it needs dominates and the rest break its many ties. The best
``rim_checked`` collision-free ones also pay ``w_rim`` x (change of the contact width 5 mm further and
5 mm less deep along the approach, and the difference between the width where the pads first touch
and the width on the closing line): a pinch on a rounded rim or a lying cylinder's upper half pivots
and squeezes out, and so does a part caught by the pads' edges while the closing line passes a
narrower one; a grasp on faces that stay put does not.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ..grasps import GraspSet
from ..grippers import PANDA, GripperSpec
from ..panda import MAX_OPENING
from .antipodal import MeshCaster, antipodal_arrays
from .object_labels import object_labels, view_rotations
from .scene_labels import OccupancyGrid, collides

__all__ = ["OracleGrasp", "OracleGraspPlanner", "HAND_BOX", "SIM_FINGERS"]

#: The Panda hand's body (``hand.obj`` bounds) in the grasp frame relative to the fingertip centre:
#: (approach lo, hi), (closing lo, hi), (height lo, hi), m. The fingers (5.4 cm) hold it 4.6 cm behind
#: the tips; 4 mm are kept off its front face so that surface voxels of a flat top under a deep
#: grasp do not count.
HAND_BOX = ((-0.138, -0.050), (-0.104, 0.104), (-0.032, 0.032))
#: The simulated Panda's fingers (``finger.obj``: 5.4 cm long, 2.1 cm high, 1.4 cm thick at the tip and
#: up to 2.6 cm at the base, which the hand box covers) for the collision tests; the labels keep PANDA.
SIM_FINGERS = GripperSpec(name="panda_sim", max_width=MAX_OPENING, finger_width=0.015, finger_length=0.055,
                          height=0.021, palm_depth=0.01)
_MEMO = 24


@dataclass
class OracleGrasp:
    """One executable grasp, in the object frame: ``centre`` = fingertip centre (on the closing line),
    ``rotation`` columns (approach, closing, height); mu, score = 1.1 - mu, label width, depth, the
    ranking cost and the tilt of the approach from straight down (rad) at planning time."""

    centre: np.ndarray
    rotation: np.ndarray
    mu: float
    score: float
    width: float
    depth: float
    cost: float
    tilt: float


@dataclass
class _Labels:
    points: np.ndarray  # (P, 3)
    rot: np.ndarray  # (V, A, 3, 3) candidate rotations (object frame)
    approach: np.ndarray  # (V, 3)
    depths: np.ndarray  # (D,)
    pidx: np.ndarray
    vidx: np.ndarray
    aidx: np.ndarray
    didx: np.ndarray
    mu: np.ndarray
    width: np.ndarray


def _box_surface(ranges, spacing: float) -> np.ndarray:
    axes = [np.linspace(lo, hi, max(int(np.ceil((hi - lo) / spacing)) + 1, 2)) for lo, hi in ranges]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    ii = np.stack(np.meshgrid(*[np.arange(len(a)) for a in axes], indexing="ij"), -1).reshape(-1, 3)
    on = ((ii == 0) | (ii == np.array([len(a) - 1 for a in axes]))).any(1)
    return g[on]


class OracleGraspPlanner:
    """Ranked, executable ground-truth grasps of one object in a scene (see the module docstring)."""

    def __init__(self, gripper: GripperSpec = PANDA, max_tilt_deg: float = 20.0, open_width: float = MAX_OPENING,
                 line_clearance: float = 0.010, tip_clearance: float = 0.005, voxel: float = 0.004,
                 max_checked: int = 3000, descent: tuple[float, ...] = (0.03, 0.06, 0.10),
                 w_side: float = 8.0, w_high: float = 1.5, w_tilt: float = 0.3, w_along: float = 0.0,
                 w_rim: float = 10.0, rim_checked: int = 300, near_radius: float = 0.42, far_radius: float = 0.62,
                 lean_tol: float = 0.03, w_avoid: float = 1.0, avoid_dist: float = 0.015, avoid_deg: float = 30.0,
                 deepen: float = 0.009, cache_dir=None) -> None:
        if not 0.0 <= max_tilt_deg <= 90.0:
            raise ValueError(f"max_tilt_deg must be in [0, 90], got {max_tilt_deg}")
        self.gripper = gripper
        self.fingers = SIM_FINGERS
        self.cos_tilt = float(np.cos(np.deg2rad(max_tilt_deg)))
        self.open_width = float(min(open_width, gripper.max_width))
        self.line_clearance, self.tip_clearance = float(line_clearance), float(tip_clearance)
        self.voxel, self.max_checked, self.descent = float(voxel), int(max_checked), tuple(descent)
        self.w_side, self.w_high, self.w_tilt, self.w_along = w_side, w_high, w_tilt, w_along
        self.w_rim, self.rim_checked = w_rim, int(rim_checked)
        self.near_radius, self.far_radius, self.lean_tol = near_radius, far_radius, lean_tol
        self.deepen = float(deepen)
        self.w_avoid, self.avoid_dist, self.avoid_cos = w_avoid, avoid_dist, float(np.cos(np.deg2rad(avoid_deg)))
        self.cache_dir = cache_dir
        self._memo: OrderedDict[str, _Labels] = OrderedDict()
        self._hand = _box_surface(HAND_BOX, 0.008)
        self.last_counts: dict[str, int] = {}

    # ------------------------------------------------------------------ labels
    def labels(self, obj) -> _Labels:
        """The object's labels (cached on disk by :func:`object_labels`, kept in memory here)."""
        key = getattr(obj, "name", str(obj))
        lab = self._memo.get(key)
        if lab is not None:
            self._memo.move_to_end(key)
            return lab
        ol = object_labels(obj, self.gripper, self.cache_dir)
        keep = np.nonzero(ol.widths.astype(float) < self.gripper.max_width - 1e-4)[0]  # not clipped at full opening
        rot = view_rotations(ol.views, ol.angles)
        lab = _Labels(np.asarray(ol.points, float), rot, rot[:, 0, :, 0].copy(), np.asarray(ol.depths, float),
                      ol.point_idx[keep].astype(np.int64), ol.view_idx[keep].astype(np.int64),
                      ol.angle_idx[keep].astype(np.int64), ol.depth_idx[keep].astype(np.int64),
                      ol.mu[keep].astype(float), ol.widths[keep].astype(float))
        self._memo[key] = lab
        while len(self._memo) > _MEMO:
            self._memo.popitem(last=False)
        return lab

    # ------------------------------------------------------------------ planning
    def plan(self, obj, T_world_obj: np.ndarray, others: list[tuple[MeshCaster, np.ndarray]],
             own: MeshCaster, support_z: float | None, top: int = 1,
             avoid: list[OracleGrasp] | None = None) -> list[OracleGrasp]:
        """The ``top`` best collision-free, reachable grasps of ``obj`` (CatalogueObject or name) at
        ``T_world_obj``, best first (empty when there is none). ``own``: the object's caster (its
        simulated shape); ``others``: (caster, T_world) of the other objects and obstacles;
        ``support_z``: height of the support plane (m), None = nothing below. ``avoid``: grasps that
        failed on this object: candidates within ``avoid_dist`` of one's centre with a closing axis
        within ``avoid_deg`` of its pay ``w_avoid`` each (a retry tries something else)."""
        T = np.asarray(T_world_obj, float)
        Ro, po = T[:3, :3], T[:3, 3]
        lab = self.labels(obj)
        counts = {"labels": len(lab.mu)}
        # reach: approach within the cone around straight down
        a_w = lab.approach @ Ro.T  # approach per view (world)
        ok_v = -a_w[:, 2] >= self.cos_tilt
        r = float(np.linalg.norm(po[:2]))
        if r > 1e-6:  # the robot's base is at the world origin
            lean = a_w[:, :2] @ (po[:2] / r)  # > 0: the approach leans away from the base
            if r < self.near_radius:
                ok_v &= lean <= self.lean_tol
            elif r > self.far_radius:
                ok_v &= lean >= -self.lean_tol
        sel = np.nonzero(ok_v[lab.vidx])[0]
        counts["cone"] = len(sel)
        if len(sel) == 0:
            self.last_counts = counts
            return []
        v, a, d = lab.vidx[sel], lab.aidx[sel], lab.didx[sel]
        R_o = lab.rot[v, a]  # (n, 3, 3) object frame
        x_o = R_o[:, :, 0]
        c_o = lab.points[lab.pidx[sel]] + lab.depths[d][:, None] * x_o
        c_w = c_o @ Ro.T + po
        depth_c = lab.depths[d]  # fingertip depth behind the grasp point (m)
        if support_z is not None:
            ok = c_w[:, 2] >= support_z + self.line_clearance
            sel, R_o, c_o, c_w, d, x_o, depth_c = sel[ok], R_o[ok], c_o[ok], c_w[ok], d[ok], x_o[ok], depth_c[ok]
            if self.deepen > 0 and len(sel):  # deeper twins, down to the clearance
                drop = -(x_o @ Ro.T)[:, 2]  # closing-line descent per metre along the approach
                extra = np.minimum((c_w[:, 2] - support_z - self.line_clearance) / np.maximum(drop, 1e-6),
                                   self.deepen)
                deep = np.nonzero(extra > 0.002)[0]
                c_o = np.concatenate([c_o, c_o[deep] + extra[deep, None] * x_o[deep]])
                depth_c = np.concatenate([depth_c, depth_c[deep] + extra[deep]])
                sel, d = np.concatenate([sel, sel[deep]]), np.concatenate([d, d[deep]])
                R_o, x_o = np.concatenate([R_o, R_o[deep]]), np.concatenate([x_o, x_o[deep]])
                c_w = c_o @ Ro.T + po
        counts["height"] = len(sel)
        if len(sel) == 0:
            self.last_counts = counts
            return []
        R_w = np.einsum("ij,njk->nik", Ro, R_o)
        x_w, z_w = R_w[:, :, 0], R_w[:, :, 2]
        rel = po - c_w  # centre relative to the closing line's midpoint
        side = np.abs(np.einsum("ij,ij->i", rel, z_w))
        along = np.abs(np.einsum("ij,ij->i", rel, x_w))
        tilt = np.arccos(np.clip(-x_w[:, 2], -1.0, 1.0))
        mu = lab.mu[sel]
        cost = (mu + self.w_side * side + self.w_high * np.maximum(c_w[:, 2] - po[2], 0.0) + self.w_tilt * tilt
                + self.w_along * along)
        for f in avoid or []:
            near = np.linalg.norm(c_o - f.centre, axis=1) < self.avoid_dist
            cost += self.w_avoid * (near & (np.abs(R_o[:, :, 1] @ f.rotation[:, 1]) > self.avoid_cos))
        order = np.argsort(cost, kind="stable")[: self.max_checked]
        # the fingers close symmetrically: centre each grasp on its contacts (open hand) and score it again
        n = len(order)
        x_s, y_s, z_s = x_o[order], R_o[order, :, 1], R_o[order, :, 2]
        wide = np.full(n, self.open_width)
        res = antipodal_arrays(own, c_o[order], x_s, y_s, wide, self.gripper, height_axis=z_s)
        shift = np.where(res.valid, np.einsum("ij,ij->i", res.contacts.mean(axis=1) - c_o[order], y_s), 0.0)
        c_s = c_o[order] + shift[:, None] * y_s
        res2 = antipodal_arrays(own, c_s, x_s, y_s, wide, self.gripper, height_axis=z_s)
        keep = ((res2.mu > 0) & ~res2.collision & (res2.contact_width > 0.004)
                & (res2.contact_width <= self.gripper.max_width - 0.008))
        counts["centred"] = int(keep.sum())
        pad_w = np.zeros(len(c_o))
        pad_w[order] = res2.contact_width
        mu_c = np.maximum(mu[order], res2.mu)
        cost = cost.copy()
        cost[order] += mu_c - mu[order]
        mu = mu.copy()
        mu[order] = mu_c
        c_o = c_o.copy()
        c_o[order] = c_s
        order = order[keep][np.argsort(cost[order[keep]], kind="stable")]
        c_w = c_o @ Ro.T + po
        depth = depth_c[order]
        t_w = c_w[order] - depth[:, None] * x_w[order]  # grasp point (graspnet convention: tips at t + depth x)
        g = GraspSet(t_w, R_w[order], np.full(len(order), self.open_width), depth, 1.1 - mu[order], 0, "world")
        hit = self._collides(g, own, T, others, support_z)
        free = order[~hit]
        counts["collision_free"] = len(free)
        free = free[: 4 * self.rim_checked]
        free = free[~self._own_hits(own, c_o[free], R_o[free])]
        counts["own_clear"] = len(free)
        self.last_counts = counts
        if len(free) == 0:
            return []
        # stability: contact width (central line) here and 5 mm either way along the approach
        free = free[: self.rim_checked]
        cw0 = antipodal_arrays(own, c_o[free], x_o[free], R_o[free, :, 1], np.full(len(free), self.open_width),
                               self.gripper, pads=False).contact_width
        rim = np.abs(pad_w[free] - cw0)
        for dz in (-0.005, 0.005):
            r = antipodal_arrays(own, c_o[free] + dz * x_o[free], x_o[free], R_o[free, :, 1],
                                 np.full(len(free), self.open_width), self.gripper, pads=False)
            rim += np.where(r.valid, np.abs(r.contact_width - cw0), 0.02)
        final = cost[free] + self.w_rim * rim
        out = []
        for j in np.argsort(final, kind="stable")[:top]:
            k = free[j]
            out.append(OracleGrasp(c_o[k].copy(), R_o[k].copy(), float(mu[k]), float(1.1 - mu[k]),
                                   float(lab.width[sel[k]]), float(depth_c[k]), float(final[j]),
                                   float(tilt[k])))
        return out

    def _own_points(self, own: MeshCaster) -> np.ndarray:
        P = getattr(own, "_oracle_points", None)
        if P is None:  # 3 mm-spaced surface samples, kept on the caster
            import trimesh

            pts, _ = trimesh.sample.sample_surface(own.mesh, 6000, seed=0)
            vox = np.unique(np.floor(pts / 0.003).astype(np.int64), axis=0, return_index=True)[1]
            P = own._oracle_points = np.asarray(pts[vox], dtype=float)
        return P

    def _own_hits(self, own: MeshCaster, c: np.ndarray, R: np.ndarray, margin: float = 0.002,
                  chunk: int = 256) -> np.ndarray:
        """(n,) bool: a surface point of the object (object frame) lies where an open finger passes on
        its way in: from the tips back over the finger's length plus the descent, across the finger's
        thickness (``margin`` wider each side) and height."""
        P = self._own_points(own)
        f = self.fingers
        half = self.open_width / 2
        back = f.finger_length + (max(self.descent) if self.descent else 0.0)
        out = np.zeros(len(c), dtype=bool)
        for s in range(0, len(c), chunk):
            local = np.einsum("npk,nkj->npj", P[None] - c[s:s + chunk, None], R[s:s + chunk])
            ay = np.abs(local[..., 1])
            inside = ((local[..., 0] > -back) & (local[..., 0] < margin)
                      & (np.abs(local[..., 2]) < f.height / 2 + margin)
                      & (ay > half - margin) & (ay < half + f.finger_width + margin))
            out[s:s + chunk] = inside.any(axis=1)
        return out

    def _collides(self, g: GraspSet, own: MeshCaster, T_own: np.ndarray,
                  others: list[tuple[MeshCaster, np.ndarray]], support_z: float | None) -> np.ndarray:
        grid = OccupancyGrid([(own, T_own)] + list(others), pitch=self.voxel)
        own_bits = np.ones(len(g), dtype=np.uint64)  # bit 0: the target
        table = None if support_z is None else support_z + self.tip_clearance
        hit = collides(g, own_bits, grid, self.fingers, table, self.voxel, True)
        for s in self.descent:  # on the way down: the open fingers further back along the approach
            todo = np.nonzero(~hit)[0]
            if len(todo) == 0:
                break
            gs = g[todo]
            gs.translations = gs.translations - s * gs.approaches
            hit[todo] |= collides(gs, own_bits[todo], grid, self.fingers, table, self.voxel, True)
        todo = np.nonzero(~hit)[0]
        if len(todo):  # the hand's body, against everything (the target too) and the support
            c = g.translations[todo] + g.depths[todo, None] * g.approaches[todo]
            pts = c[:, None, :] + np.einsum("nij,pj->npi", g.rotations[todo], self._hand)
            bad = grid.lookup(pts).any(axis=1)
            if support_z is not None:
                bad |= (pts[..., 2] < support_z + self.tip_clearance).any(axis=1)
            hit[todo] |= bad
        return hit
