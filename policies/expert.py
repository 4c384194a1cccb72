"""Privileged expert: reads object poses, velocities and meshes from ``info`` and the
catalogue, and intercepts with a grasp from above (pre-grasp behind the predicted grasp pose,
descend while tracking, close, lift, hold). It proves the scenes are solvable and is
the tier-0 baseline perception-based systems are compared against.

Where the grasp comes from (``grasp_source``):

* ``"oracle"`` (default): the target's ground-truth grasps (its dense object labels, as the
  :class:`~dyngrasp.detection.oracle.OracleDetector` uses them) posed at its current pose, kept
  when the Panda can execute them (approach within ``max_tilt_deg`` of straight down, width, height
  above the support) and collision-free against the other objects, the obstacles and the support,
  ranked by 1.1 - mu with tie-breakers (:mod:`dyngrasp.labels.oracle_grasps`). A target without any is
  skipped for now; when no object has one, the planner below picks the grasp.
* ``"planner"``: a top-down grasp planned here with the same ray-cast force-closure model on the
  object's mesh (closing yaw x height x offset), with a rim and a neighbour penalty.

The grasp is stored in the object frame and re-posed at the predicted pose every step.
Works with ``robot.control_mode="ee_twist"`` (the default).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from dyngrasp.grippers import PANDA
from dyngrasp.labels.antipodal import MeshCaster, antipodal_arrays
from dyngrasp.objects import CatalogueObject, catalogue, get_object
from dyngrasp.panda import FINGERTIP_DROP, MAX_OPENING, WRIST_LIMIT, RobotState

from .options import ExpertOptions
from .servo import DESCEND_SPEED, LIFT_ACCEL, LIFT_HEIGHT, LIFT_SPEED, PREGRASP_HEIGHT, TIP_CLEARANCE

__all__ = ["ExpertPolicy"]

MAX_GRASP_WIDTH = 0.072  # m: 8 mm below MAX_OPENING, a margin for the fingers' approach
OPEN_WIDTH = MAX_OPENING  # m: the fingers come down fully open
PLAN_MUS = (0.2, 0.3, 0.4, 0.5, 0.6)  # friction the planner may rely on (the simulated pads give ~0.96)
REPLAN_TURN = 0.25  # rad: an oracle grasp is planned again when its object turns this much before closing
OBSTACLE_MAX_SIZE = 0.6  # m: obstacles larger than this (table, belt) are the support plane, not boxes


class ExpertPolicy:
    """Scripted interceptor. ``act(obs, info) -> action`` for the 7-D ``ee_twist`` action."""

    def __init__(self, env, options: ExpertOptions | None = None) -> None:
        u = env.unwrapped
        options = options or ExpertOptions()
        if u.cfg.robot.control_mode != "ee_twist":
            raise ValueError("the expert drives robot.control_mode='ee_twist'")
        grasp_source, max_tilt_deg = options.grasp_source, options.max_tilt_deg
        self.grasp_source = grasp_source
        self.oracle = None
        if grasp_source == "oracle":
            from dyngrasp.labels.oracle_grasps import OracleGraspPlanner

            self.oracle = OracleGraspPlanner(PANDA, max_tilt_deg=float(max_tilt_deg))
        self.env = u
        self.vmax = u.cfg.robot.max_linear_speed
        self.wmax = u.cfg.robot.max_angular_speed
        self.dt = u.control_dt
        self.scene = u.scene
        self._user_objects: dict[str, CatalogueObject] = {}
        if u.cfg.objects not in ("seen", "similar", "novel", "all"):
            self._user_objects = {o.name: o for o in catalogue(u.cfg.objects)}
        self._casters: dict[str, MeshCaster] = {}
        self.reset(None, {})

    # ------------------------------------------------------------------ API
    def reset(self, obs, info) -> None:
        self.phase = "approach"
        self.target: str | None = None
        self.grasp_yaw_obj = 0.0  # closing direction, in the object frame (rad)
        self.grasp_R_obj: np.ndarray | None = None  # oracle grasps: EE target rotation, object frame
        self.plan_q: Rotation | None = None  # the object's orientation when its oracle grasp was planned
        self.no_grasp: set[str] = set()  # objects without an oracle grasp (until the scene changes)
        self.oracle_unreachable: set[str] = set()  # objects whose oracle grasp the arm could not reach
        self.oracle_failed: dict[str, list] = {}  # per object, its oracle grasps that failed (retries avoid them)
        self.oracle_current = None  # the oracle grasp being executed
        self.twin: bool | None = None  # committed twin of the oracle grasp (from the descent on)
        self.R_lock: np.ndarray | None = None  # its world EE rotation, fixed from the descent on
        self.grasp_offset = np.zeros(3)  # EE target relative to the object centre, object frame (m)
        self.timer = 0.0
        self.pick_z = 0.0
        self.failures: dict[str, int] = {}
        self.fail_reasons: dict[str, int] = {}
        self.plan_stats: dict[str, int] = {}  # how grasps were picked: oracle, no_oracle_grasp, planner
        self.home_z = 0.45
        self.v_est = np.zeros(3)  # smoothed velocity of the target's carrier (m/s)
        self.close_origin = np.zeros(3)
        self.close_v = np.zeros(3)
        self.close_yaw = 0.0
        self.lift_xy = np.zeros(2)
        self.p_est = np.zeros(3)  # smoothed position of the target (m)
        self.i_err = np.zeros(2)  # integral of the xy tracking error while descending (m s)
        self.width_hist: list[float] = []
        self.togo_hist: list[float] = []
        self.grasp_score = 0.0
        self.near_time = 0.0
        self.q7 = 0.0

    def act(self, obs: dict, info: dict) -> np.ndarray:
        robot = RobotState.from_obs(obs["robot"])
        ee = robot.ee_position
        R_ee = Rotation.from_quat(robot.ee_quaternion)
        width = robot.width
        self.q7 = robot.wrist
        objects = {o["name"]: o for o in info.get("objects", [])}
        self.timer += self.dt

        if self.target is not None and self.target not in objects:  # removed (clutter success) or gone
            self._start_over()
            self.failures.clear()  # the scene changed: objects that failed before may be free now
            self.no_grasp.clear()
            self.oracle_unreachable.clear()
        if self.target is None:
            self.target = self._choose(objects, ee)
            if self.target is None and self.scene == "clutter" and self.failures:
                self.failures.clear()  # every object left has failed twice: try them all again
                self.no_grasp.clear()
                self.target = self._choose(objects, ee)
            if self.target is None:
                return self._servo(ee, R_ee, np.array([0.45, 0.0, self.home_z]), None, np.zeros(3), close=False)
            if self.oracle is not None and self.target in self.oracle_unreachable:
                self._plan_grasp(objects[self.target], objects)  # top-down: the arm reaches it
                self._count("planner")
            elif self.oracle is not None:
                first = self.target
                while self.target is not None and not self._oracle_grasp(objects[self.target], objects):
                    self.no_grasp.add(self.target)  # nothing executable on it now: try the next object
                    self._count("no_oracle_grasp")
                    self.target = self._choose(objects, ee)
                if self.target is None:  # no object has an oracle grasp: plan one on the first choice
                    self.target = first
                    self._plan_grasp(objects[self.target], objects)
                    self._count("planner")
                else:
                    self._count("oracle")
            else:
                self._plan_grasp(objects[self.target], objects)
            self.v_est = np.asarray(objects[self.target]["linear_velocity"], float)

        o = objects[self.target]
        p, v = np.asarray(o["position"]), np.asarray(o["linear_velocity"])
        q = Rotation.from_quat(o["quaternion"])
        if self.grasp_R_obj is not None and self.phase in ("approach", "descend") and self.plan_q is not None \
                and (q * self.plan_q.inv()).magnitude() > REPLAN_TURN:
            # the object turned (tipped over, rolled, was pushed) since the plan: its grasps moved with it
            if not self._oracle_grasp(o, objects):
                self.no_grasp.add(self.target)
                self._count("no_oracle_grasp")
                self._start_over()
                return self._servo(ee, R_ee, ee, None, np.zeros(3), close=False)
            self._count("replanned")
        grasp = p + q.apply(self.grasp_offset)
        grasp[2] = max(grasp[2], self._floor(o))  # never below the support, whatever the object did
        if self.grasp_R_obj is None:  # top-down: the closing yaw
            yaw = q.as_euler("zyx")[0] + self.grasp_yaw_obj
            approach = None
        else:  # oracle grasp: the full EE rotation (z = approach)
            yaw = q.as_matrix() @ self.grasp_R_obj if self.R_lock is None else self.R_lock
            approach = yaw[:, 2]
        if self.phase == "approach" and self.timer <= self.dt:
            self.p_est = p.copy()
        # smoothed pose of the target: averages out the giver's tremor, keeps up with a belt
        self.p_est = 0.75 * (self.p_est + self.v_est * self.dt) + 0.25 * p
        if self.phase in ("approach", "descend"):
            # smoothed carrier velocity; frozen once the fingers may touch the object, so that the
            # tracking never feeds the object's own reaction to the fingers back into the arm
            self.v_est = 0.85 * self.v_est + 0.15 * v

        if self.phase == "approach" and self.oracle is not None and self.scene == "clutter" and self.timer > 5.0:
            if approach is not None:
                self.oracle_unreachable.add(self.target)  # try it top-down next time
            return self._fail("unreachable")  # the arm cannot get into the pre-grasp pose
        if self.phase == "approach":
            lead = min(1.5, np.linalg.norm(grasp[:2] - ee[:2]) / (0.6 * self.vmax) + 0.3)
            back = np.array([0, 0, PREGRASP_HEIGHT]) if approach is None else -PREGRASP_HEIGHT * approach
            tgt = grasp + self.v_est * lead + back
            tgt[2] = max(tgt[2], grasp[2] + 0.5 * PREGRASP_HEIGHT)  # a falling object must not pull the hand down
            slow = self.scene != "handover" or np.linalg.norm(self.v_est) < 0.12  # the reach is over
            near = np.linalg.norm(tgt[:2] - ee[:2]) < 0.03 and abs(tgt[2] - ee[2]) < 0.05
            self.near_time = self.near_time + self.dt if near else 0.0
            if self.near_time > 2.0:  # in place but the wrist cannot turn to this yaw: try another grasp
                return self._fail("unreachable_yaw")
            if near and slow and self._yaw_ok(R_ee, yaw):
                self.phase, self.timer = "descend", 0.0
                self.i_err = np.zeros(2)
                if approach is not None:  # keep this twin of the grasp from here on (see _target_rotation)
                    self.twin = self._twin(yaw, R_ee)
                    # and this world orientation: an object nudged by the fingers must not tilt the hand
                    self.R_lock = yaw.copy()
            return self._servo(ee, R_ee, tgt, yaw, self.v_est, close=False)
        if self.phase == "descend" and approach is not None:
            if self.timer <= self.dt:
                self.togo_hist = []
            return self._descend_along(ee, R_ee, o, q, yaw, approach, width)
        if self.phase == "descend":
            # come down along the predicted path through a funnel: the farther off in xy, the higher
            grasp = self.p_est + q.apply(self.grasp_offset)
            grasp[2] = max(grasp[2], self._floor(o))
            tgt = grasp + self.v_est * 0.1
            xy_err = float(np.linalg.norm((grasp - ee)[:2]))
            z_goal = tgt[2] + float(np.clip(6.0 * (xy_err - 0.006), 0.0, PREGRASP_HEIGHT))
            dz = ee[2] - z_goal
            vz = -float(np.clip(3.0 * dz, 0.03, DESCEND_SPEED)) if dz > 0.002 else -5.0 * dz
            # the integral removes the lag behind a moving object that the arm's tracking leaves
            self.i_err = np.clip(self.i_err + (grasp - ee)[:2] * self.dt, -0.004, 0.004)
            v_cmd = 6.0 * (tgt - ee) + self.v_est
            v_cmd[:2] += 4.0 * self.i_err
            v_cmd[2] = vz + self.v_est[2]
            if (xy_err < 0.006 and abs(grasp[2] - ee[2]) < 0.003) or self.timer > 4.0:
                self.phase, self.timer = "close", 0.0
                self.close_origin, self.close_v = ee.copy(), self.v_est * np.array([1.0, 1.0, 0.0])
                self.close_origin[2] = grasp[2]
                self.close_yaw = yaw
                self.width_hist = [width]
            return self._twist(R_ee, v_cmd, yaw, close=False)
        if self.phase == "close":
            # keep moving with the carrier as it was before contact; wait for the fingers to settle
            tgt = self.close_origin + self.close_v * self.timer
            self.width_hist.append(width)
            settled = len(self.width_hist) > 4 and abs(self.width_hist[-1] - self.width_hist[-4]) < 0.0006
            if (self.timer > 0.3 and settled) or self.timer > 1.0:
                if width < 0.004:  # closed on nothing
                    return self._fail("closed_empty")
                self.phase, self.timer, self.pick_z = "lift", 0.0, ee[2]
                self.lift_xy = ee[:2].copy()
            return self._servo(ee, R_ee, tgt, self.close_yaw, self.close_v, close=True)
        # lift and hold: straight up with a gentle speed ramp, stop, keep the gripper closed
        if width < 0.004 or (self.timer > 5.0 and self.scene == "clutter"):
            return self._fail("slipped" if width < 0.004 else "no_success")
        vz_max = min(LIFT_SPEED, LIFT_ACCEL * self.timer + 0.02)
        carry = self.close_v * max(0.0, 1.0 - self.timer / 0.3)  # fade the carrier motion out
        self.lift_xy = self.lift_xy + carry[:2] * self.dt
        tgt = np.array([self.lift_xy[0], self.lift_xy[1], self.pick_z + LIFT_HEIGHT])
        v_cmd = 4.0 * (tgt - ee) + np.array([carry[0], carry[1], 0.0])
        v_cmd[2] = float(np.clip(v_cmd[2], -vz_max, vz_max))
        return self._twist(R_ee, v_cmd, self.close_yaw, close=True)

    # ------------------------------------------------------------------ planning
    def _descend_along(self, ee, R_ee, o, q, rot, a, width) -> np.ndarray:
        """The tracking descent for a grasp that approaches along ``a`` (unit, world): the top-down
        funnel with z replaced by the distance back along the approach."""
        grasp = self.p_est + q.apply(self.grasp_offset)
        grasp[2] = max(grasp[2], self._floor(o), self._corner_floor(o, rot))
        tgt = grasp + self.v_est * 0.1
        d = ee - grasp
        lat = d - np.dot(d, a) * a  # off the approach line through the grasp
        lat_err = float(np.linalg.norm(lat))
        back_goal = float(np.clip(6.0 * (lat_err - 0.006), 0.0, PREGRASP_HEIGHT))
        back = -float(np.dot(ee - tgt, a)) - back_goal  # still to go along the approach (m)
        togo = -float(np.dot(d, a))  # from the EE to the grasp along the approach (m)
        self.togo_hist.append(togo)
        n_s = int(round(1.0 / self.dt))
        if self.scene == "clutter" and len(self.togo_hist) > n_s and togo > 0.015 \
                and self.togo_hist[-n_s - 1] - togo < 0.005:
            self.oracle_unreachable.add(self.target)
            return self._fail("stalled")  # the arm cannot come down along this approach: open hand, no attempt
        va = float(np.clip(3.0 * back, 0.03, DESCEND_SPEED)) if back > 0.002 else 5.0 * back
        e = (grasp - ee) - np.dot(grasp - ee, a) * a
        self.i_err = np.clip(self.i_err + e[:2] * self.dt, -0.004, 0.004)
        v_cmd = 6.0 * (tgt - ee) + self.v_est
        v_cmd[:2] += 4.0 * self.i_err
        v_cmd = v_cmd - np.dot(v_cmd, a) * a + (va + float(np.dot(self.v_est, a))) * a
        if (lat_err < 0.006 and abs(float(np.dot(d, a))) < 0.003) or self.timer > 4.0:
            self.phase, self.timer = "close", 0.0
            self.close_origin, self.close_v = ee.copy(), self.v_est * np.array([1.0, 1.0, 0.0])
            self.close_origin = self.close_origin - float(np.dot(d, a)) * a  # onto the grasp along the approach
            self.close_yaw = rot
            self.width_hist = [width]
        return self._twist(R_ee, v_cmd, rot, close=False)

    def _corner_floor(self, o: dict, M: np.ndarray) -> float:
        """Lowest EE height (world, m) at which no corner of the open fingertips (EE rotation ``M``)
        comes within 4 mm of the support."""
        if self.scene == "handover":
            return -np.inf
        low = 0.007 * M[2, 2] - 0.0105 * abs(M[2, 0]) - 0.055 * abs(M[2, 1])  # tips 7 mm beyond the EE point
        return self._support_z(o) + 0.004 - low

    def _count(self, key: str) -> None:
        self.plan_stats[key] = self.plan_stats.get(key, 0) + 1

    def _start_over(self) -> None:
        self.target, self.phase, self.timer, self.near_time = None, "approach", 0.0, 0.0
        self.twin = self.R_lock = None

    def _fail(self, reason: str) -> np.ndarray:
        """Give up on this grasp (counted per object and per reason in ``fail_reasons``), open and back off."""
        self.fail_reasons[reason] = self.fail_reasons.get(reason, 0) + 1
        if self.target is not None and self.grasp_R_obj is not None and self.oracle_current is not None:
            self.oracle_failed.setdefault(self.target, []).append(self.oracle_current)
        if self.target is not None:
            self.failures[self.target] = self.failures.get(self.target, 0) + 1
        self._start_over()
        a = np.zeros(7)
        a[2] = 0.5  # open and back off upward
        a[6] = -1.0
        return a

    def _catalogue_object(self, name: str) -> CatalogueObject:
        return self._user_objects.get(name) or get_object(name)

    def _choose(self, objects: dict, ee: np.ndarray) -> str | None:
        best, best_score = None, -np.inf
        for name, o in objects.items():
            if self.failures.get(name, 0) >= 2 or name in self.no_grasp:
                continue
            p = np.asarray(o["position"])
            if self.scene != "handover" and np.linalg.norm(o["linear_velocity"]) > 0.4:
                continue  # falling or tumbling: wait until it rests
            if self.scene == "conveyor":
                if p[1] > 0.25 or p[2] < 0.03:  # too far downstream to catch, or fell off
                    continue
                score = p[1]  # the most downstream object first
            elif self.scene == "clutter":
                top = p[2] + 0.5 * float(np.max(o["extents"]))
                score = top - 0.2 * np.linalg.norm(p[:2] - ee[:2])
            else:
                score = 0.0
            if score > best_score:
                best, best_score = name, score
        return best

    def _caster(self, name: str) -> MeshCaster:
        """Ray caster on the object's mesh: the union of its convex pieces, which is the shape
        PyBullet simulates (one convex hull per OBJ group)."""
        if name not in self._casters:
            self._casters[name] = MeshCaster(self._catalogue_object(name).mesh())
        return self._casters[name]

    def _oracle_grasp(self, o: dict, objects: dict) -> bool:
        """Take the best oracle grasp of ``o`` (False when it has none): labels posed at its pose,
        checked against the other objects, the scene's obstacles and the support."""
        R = Rotation.from_quat(o["quaternion"])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R.as_matrix(), o["position"]
        p0 = np.asarray(o["position"], float)
        others = []
        for nm, x_ in objects.items():
            if nm == o["name"] or np.linalg.norm(np.asarray(x_["position"]) - p0) > 0.4:
                continue
            Tx = np.eye(4)
            Tx[:3, :3], Tx[:3, 3] = Rotation.from_quat(x_["quaternion"]).as_matrix(), x_["position"]
            others.append((self._caster(x_["object"]), Tx))
        others += self._obstacles(p0)
        support = None if self.scene == "handover" else self._support_z(o)
        found = self.oracle.plan(self._catalogue_object(o["object"]), T, others, self._caster(o["object"]), support,
                                 avoid=self.oracle_failed.get(o["name"]))
        if not found:
            return False
        g = self.oracle_current = found[0]
        x, y = g.rotation[:, 0], g.rotation[:, 1]
        self.grasp_R_obj = np.stack([np.cross(y, x), y, x], axis=1)  # EE axes: z = approach, y = closing
        # EE target (the grasp-target link sits FINGERTIP_DROP behind the closing line), object frame
        self.grasp_offset = g.centre - FINGERTIP_DROP * x
        self.grasp_score = g.score
        self.plan_q = R
        self.twin = self.R_lock = None
        self.phase, self.timer = "approach", 0.0
        return True

    def _obstacles(self, near: np.ndarray) -> list[tuple[MeshCaster, np.ndarray]]:
        """Boxes (AABBs) of the scene's obstacles within 0.4 m (e.g. the giver's palm and forearm);
        the table and the belt are the support plane instead."""
        u, out = self.env, []
        for name in getattr(u.task, "obstacles", []):
            try:
                lo, hi = u.sim.aabb(name)
            except Exception:  # noqa: BLE001 - a body that is gone
                continue
            ext = hi - lo
            if (ext > OBSTACLE_MAX_SIZE).any() or (ext < 1e-3).any() \
                    or np.linalg.norm(np.clip(near, lo, hi) - near) > 0.4:
                continue
            key = f"__box_{np.round(ext, 4).tolist()}"
            if key not in self._casters:
                import trimesh

                self._casters[key] = MeshCaster(trimesh.creation.box(extents=ext), name="obstacle")
            T = np.eye(4)
            T[:3, 3] = (lo + hi) / 2
            out.append((self._casters[key], T))
        return out

    def _plan_grasp(self, o: dict, objects: dict) -> None:
        """Pick a top-down grasp: closing direction, height and centre on the object.

        Candidates (closing yaw x fingertip height x sideways offset) are scored with the
        same ray-cast force-closure model as the grasp labels (:mod:`dyngrasp.labels.antipodal`)
        on the object's mesh; the fingers close symmetrically, so each candidate is re-centred
        on its two contacts and scored again. Lower friction needed, a grasp line near the
        object's centre, and no neighbour under the open fingers win.
        """
        R = Rotation.from_quat(o["quaternion"])
        caster = self._caster(o["object"])
        pts = R.apply(caster.mesh.vertices)  # world-aligned, centred at the object
        zmax = float(pts[:, 2].max())
        z_low = self._support_z(o) - o["position"][2] + TIP_CLEARANCE
        tips = sorted({float(np.clip(zmax - h, z_low, zmax - 0.004)) for h in (0.008, 0.015, 0.025, 0.035, 0.045)})
        yaws = np.deg2rad(np.arange(0, 180, 7.5))
        if self.scene == "handover":  # fingers across world y, past the giver's palm on the +x side
            yaws = np.deg2rad(np.arange(72, 110, 4))
        offsets = (0.0, -0.008, 0.008)
        th, tz, so = np.meshgrid(yaws, tips, offsets, indexing="ij")
        th, tz, so = th.ravel(), tz.ravel(), so.ravel()
        n = th.size
        y_w = np.stack([np.cos(th), np.sin(th), np.zeros(n)], 1)  # closing axis (world)
        side = np.stack([-np.sin(th), np.cos(th), np.zeros(n)], 1)
        x_w = np.tile([0.0, 0.0, -1.0], (n, 1))  # approach: straight down
        c_w = side * so[:, None] + np.stack([np.zeros(n), np.zeros(n), tz], 1)
        Rinv = R.inv()
        c, x, y = Rinv.apply(c_w), Rinv.apply(x_w), Rinv.apply(y_w)
        res = antipodal_arrays(caster, c, x, y, np.full(n, OPEN_WIDTH), PANDA, mus=PLAN_MUS, pad_gate=False)
        # the fingers close symmetrically: centre each candidate on its contacts and check again
        mid = res.contacts.mean(axis=1)
        shift = np.einsum("ij,ij->i", mid - c, y)
        shift = np.where(res.valid, shift, 0.0)
        c2 = c + y * shift[:, None]
        res2 = antipodal_arrays(caster, c2, x, y, np.full(n, OPEN_WIDTH), PANDA, mus=PLAN_MUS, pad_gate=False)
        ok = (res2.mu > 0) & ~res2.collision & (res2.contact_width < MAX_GRASP_WIDTH) & (res2.contact_width > 0.008)
        c2_w = R.apply(c2)
        line_off = np.abs(np.einsum("ij,ij->i", c2_w, side))  # distance of the grasp line from the centre (m)
        # a pinch on a rounded rim pivots and squeezes out: prefer faces that stay put 5 mm above and below
        rim = np.zeros(n)
        for dz in (-0.005, 0.005):
            r = antipodal_arrays(caster, c2 + x * dz, x, y, np.full(n, OPEN_WIDTH), PANDA, pads=False)
            rim += np.where(r.valid, np.abs(r.contact_width - res2.contact_width), 0.02)
        cost = res2.mu + 8.0 * line_off + 1.5 * np.maximum(c2_w[:, 2], 0.0) + 10.0 * rim
        others = [np.asarray(x_["position"]) for nm, x_ in objects.items() if nm != o["name"]]
        if others:  # the open fingers must not come down on a neighbour
            q = np.asarray(others) - np.asarray(o["position"])
            for sgn in (1.0, -1.0):
                f = c2_w + sgn * y_w * (OPEN_WIDTH / 2 + 0.006)
                d = np.linalg.norm(f[:, None, :2] - q[None, :, :2], axis=2).min(axis=1)
                cost += np.where(d < 0.035, 1.0, 0.0)
        cost = np.where(ok, cost, np.inf)
        if not np.isfinite(cost).any():  # nothing in force closure: take the narrowest valid opening
            cost = np.where(res2.valid & ~res2.collision, res2.contact_width * 10.0 + 5.0, np.inf)
        k = int(np.argmin(cost)) if np.isfinite(cost).any() else int(np.argmin(np.abs(so) + np.abs(tz)))
        self.grasp_yaw_obj = float(th[k]) - R.as_euler("zyx")[0]
        self.grasp_R_obj = None
        # EE target (the grasp-target link sits FINGERTIP_DROP above the closing line), object frame
        self.grasp_offset = Rinv.apply(c2_w[k] + np.array([0.0, 0.0, FINGERTIP_DROP]))
        self.grasp_score = float(-cost[k]) if np.isfinite(cost[k]) else -np.inf
        self.phase, self.timer = "approach", 0.0

    def _floor(self, o: dict) -> float:
        """Lowest EE target height (world, m): the fingertips stay above the support."""
        if self.scene == "handover":
            return -np.inf
        return self._support_z(o) + TIP_CLEARANCE + FINGERTIP_DROP

    def _support_z(self, o: dict) -> float:
        u = self.env
        if self.scene == "conveyor":
            return u.cfg.scene.belt_height
        if self.scene == "clutter":
            return 0.0
        # held from the side: nothing below the object, the fingertips may pass its bottom
        return o["position"][2] - 0.5 * float(o["extents"][2]) - 0.03

    # ------------------------------------------------------------------ control
    def _yaw_ok(self, R_ee: Rotation, yaw: float) -> bool:
        err = self._rot_error(R_ee, yaw)
        return np.linalg.norm(err) < 0.15

    def _target_rotation(self, yaw, R_ee: Rotation) -> Rotation:
        """EE z axis down, y (closing) along ``yaw``: of yaw and yaw + pi (the same grasp), the nearer one
        that keeps the wrist joint (whose axis is the EE z, here world -z) inside its range.
        ``yaw`` may also be a full EE rotation matrix (z = approach): of it and its twin turned by pi
        about the approach, the same choice."""
        best = None
        if isinstance(yaw, np.ndarray):
            if self.twin is not None:  # committed: turning to the other twin would swing a finger down
                return Rotation.from_matrix(yaw * np.array([-1.0, -1.0, 1.0]) if self.twin else yaw)
            return Rotation.from_matrix(yaw * np.array([-1.0, -1.0, 1.0]) if self._twin(yaw, R_ee) else yaw)
        for y in (yaw, yaw + np.pi):
            zax = np.array([0.0, 0.0, -1.0])
            yax = np.array([np.cos(y), np.sin(y), 0.0])
            xax = np.cross(yax, zax)
            Rt = Rotation.from_matrix(np.stack([xax, yax, zax], axis=1))
            rv = (Rt * R_ee.inv()).as_rotvec()
            q7_after = self.q7 - rv[2]  # turning the hand by +d about world z turns joint 7 by -d
            cost = np.linalg.norm(rv) + (10.0 if abs(q7_after) > WRIST_LIMIT else 0.0)
            if best is None or cost < best[0]:
                best = (cost, Rt)
        return best[1]

    def _twin(self, M: np.ndarray, R_ee: Rotation) -> bool:
        """Of the EE rotation ``M`` (z = approach) and its twin turned by pi about the approach, whether
        the twin is the nearer one that keeps the wrist joint inside its range."""
        best = None
        for flip in (False, True):
            Rt = Rotation.from_matrix(M * np.array([-1.0, -1.0, 1.0]) if flip else M)
            rv = (Rt * R_ee.inv()).as_rotvec()
            q7_after = self.q7 + float(np.dot(rv, M[:, 2]))  # joint 7 turns about the EE z
            cost = np.linalg.norm(rv) + (10.0 if abs(q7_after) > WRIST_LIMIT else 0.0)
            if best is None or cost < best[0]:
                best = (cost, flip)
        return best[1]

    def _rot_error(self, R_ee: Rotation, yaw: float | None) -> np.ndarray:
        if yaw is None:  # keep pointing down, any yaw
            z = R_ee.apply([0.0, 0.0, 1.0])
            axis = np.cross(z, [0.0, 0.0, -1.0])
            s = np.linalg.norm(axis)
            ang = np.arctan2(s, np.dot(z, [0.0, 0.0, -1.0]))
            return axis / s * ang if s > 1e-9 else np.zeros(3)
        Rt = self._target_rotation(yaw, R_ee)
        return (Rt * R_ee.inv()).as_rotvec()

    def _servo(self, ee, R_ee, target, yaw, feedforward, close: bool, kp: float = 5.0) -> np.ndarray:
        return self._twist(R_ee, kp * (target - ee) + feedforward, yaw, close)

    def _twist(self, R_ee: Rotation, v: np.ndarray, yaw: float | None, close: bool) -> np.ndarray:
        """Action for linear velocity ``v`` (m/s, capped) and a top-down orientation at ``yaw``."""
        v = np.array(v, dtype=float)
        n = np.linalg.norm(v)
        if n > self.vmax:
            v *= self.vmax / n
        w = 4.0 * self._rot_error(R_ee, yaw)
        nw = np.linalg.norm(w)
        if nw > self.wmax:
            w *= self.wmax / nw
        a = np.concatenate([v / self.vmax, w / self.wmax, [1.0 if close else -1.0]])
        return np.clip(a, -1.0, 1.0).astype(np.float32)

