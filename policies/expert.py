"""Privileged expert: reads object poses, velocities and meshes from ``info`` and the
catalogue, and intercepts with a top-down grasp (pre-grasp above the predicted pose,
descend while tracking, close, lift, hold). It proves the scenes are solvable and is
the tier-0 baseline perception-based systems are compared against.

Works with ``robot.control_mode="ee_twist"`` (the default).
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from dyngrasp.objects import CatalogueObject, catalogue, get_object

__all__ = ["ExpertPolicy"]

MAX_GRASP_WIDTH = 0.072  # m: the Panda opens 0.08 m; keep a margin for the fingers' approach
PREGRASP_HEIGHT = 0.10  # m above the grasp point
LIFT_HEIGHT = 0.16  # m above the pick point (success needs 0.10)
LIFT_SPEED = 0.2  # m/s, top lifting speed
LIFT_ACCEL = 0.8  # m/s^2, lifting speed ramp
DESCEND_SPEED = 0.25  # m/s, top descending speed (slows to 3 cm/s at the grasp height)
FINGER_CLEARANCE = 0.02  # m: grasp point above any support surface (fingertips reach ~1.1 cm lower)
FINGERTIP_DROP = 0.011  # m: the fingertips reach this far below the grasp point
PAD_HALF_WIDTH = 0.009  # m: half the finger pad's width (across the closing direction)
PAD_HALF_HEIGHT = 0.01  # m: the pad reaches this far above the grasp point


class ExpertPolicy:
    """Scripted interceptor. ``act(obs, info) -> action`` for the 7-D ``ee_twist`` action."""

    def __init__(self, env) -> None:
        u = env.unwrapped
        if u.cfg.robot.control_mode != "ee_twist":
            raise ValueError("the expert drives robot.control_mode='ee_twist'")
        self.env = u
        self.vmax = u.cfg.robot.max_linear_speed
        self.wmax = u.cfg.robot.max_angular_speed
        self.dt = u.control_dt
        self.scene = u.scene
        self._user_objects: dict[str, CatalogueObject] = {}
        if u.cfg.objects not in ("seen", "similar", "novel", "all"):
            self._user_objects = {o.name: o for o in catalogue(u.cfg.objects)}
        self._surfaces: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.reset(None, {})

    # ------------------------------------------------------------------ API
    def reset(self, obs, info) -> None:
        self.phase = "approach"
        self.target: str | None = None
        self.grasp_yaw_obj = 0.0  # closing direction, in the object frame (rad)
        self.grasp_dz = 0.0  # grasp point height relative to the object centre (m)
        self.timer = 0.0
        self.pick_z = 0.0
        self.failures: dict[str, int] = {}
        self.home_z = 0.45
        self.v_est = np.zeros(3)  # smoothed velocity of the target's carrier (m/s)
        self.close_origin = np.zeros(3)
        self.close_v = np.zeros(3)
        self.close_yaw = 0.0
        self.lift_xy = np.zeros(2)
        self.p_est = np.zeros(3)  # smoothed position of the target (m)
        self.i_err = np.zeros(2)  # integral of the xy tracking error while descending (m s)
        self.width_hist: list[float] = []
        self.grasp_score = 0.0

    def act(self, obs: dict, info: dict) -> np.ndarray:
        robot = obs["robot"]
        ee = robot[14:17].astype(float)
        R_ee = Rotation.from_quat(robot[17:21])
        width = float(robot[21])
        objects = {o["name"]: o for o in info.get("objects", [])}
        self.timer += self.dt

        if self.target is not None and self.target not in objects:  # removed (clutter success) or gone
            self._start_over()
        if self.target is None:
            self.target = self._choose(objects, ee)
            if self.target is None:
                return self._servo(ee, R_ee, np.array([0.45, 0.0, self.home_z]), None, np.zeros(3), close=False)
            self._plan_grasp(objects[self.target], objects)
            self.v_est = np.asarray(objects[self.target]["linear_velocity"], float)

        o = objects[self.target]
        p, v = np.asarray(o["position"]), np.asarray(o["linear_velocity"])
        q = Rotation.from_quat(o["quaternion"])
        grasp = p + np.array([0.0, 0.0, self.grasp_dz])
        yaw = q.as_euler("zyx")[0] + self.grasp_yaw_obj
        if self.phase == "approach" and self.timer <= self.dt:
            self.p_est = p.copy()
        # smoothed pose of the target: averages out the giver's tremor, keeps up with a belt
        self.p_est = 0.75 * (self.p_est + self.v_est * self.dt) + 0.25 * p
        if self.phase in ("approach", "descend"):
            # smoothed carrier velocity; frozen once the fingers may touch the object, so that the
            # tracking never feeds the object's own reaction to the fingers back into the arm
            self.v_est = 0.85 * self.v_est + 0.15 * v

        if self.phase == "approach":
            lead = min(1.5, np.linalg.norm(grasp[:2] - ee[:2]) / (0.6 * self.vmax) + 0.3)
            tgt = grasp + self.v_est * lead + np.array([0, 0, PREGRASP_HEIGHT])
            slow = self.scene != "handover" or np.linalg.norm(self.v_est) < 0.12  # the reach is over
            near = np.linalg.norm(tgt[:2] - ee[:2]) < 0.03 and abs(tgt[2] - ee[2]) < 0.05
            if near and slow and self._yaw_ok(R_ee, yaw):
                self.phase, self.timer = "descend", 0.0
                self.i_err = np.zeros(2)
            return self._servo(ee, R_ee, tgt, yaw, self.v_est, close=False)
        if self.phase == "descend":
            # come down along the predicted path through a funnel: the farther off in xy, the higher
            grasp = self.p_est + np.array([0.0, 0.0, self.grasp_dz])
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
                    return self._fail()
                self.phase, self.timer, self.pick_z = "lift", 0.0, ee[2]
                self.lift_xy = ee[:2].copy()
            return self._servo(ee, R_ee, tgt, self.close_yaw, self.close_v, close=True)
        # lift and hold: straight up with a gentle speed ramp, stop, keep the gripper closed
        if width < 0.004 or (self.timer > 5.0 and self.scene == "clutter"):
            return self._fail()
        vz_max = min(LIFT_SPEED, LIFT_ACCEL * self.timer + 0.02)
        carry = self.close_v * max(0.0, 1.0 - self.timer / 0.3)  # fade the carrier motion out
        self.lift_xy = self.lift_xy + carry[:2] * self.dt
        tgt = np.array([self.lift_xy[0], self.lift_xy[1], self.pick_z + LIFT_HEIGHT])
        v_cmd = 4.0 * (tgt - ee) + np.array([carry[0], carry[1], 0.0])
        v_cmd[2] = float(np.clip(v_cmd[2], -vz_max, vz_max))
        return self._twist(R_ee, v_cmd, self.close_yaw, close=True)

    # ------------------------------------------------------------------ planning
    def _start_over(self) -> None:
        self.target, self.phase, self.timer = None, "approach", 0.0

    def _fail(self) -> np.ndarray:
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
            if self.failures.get(name, 0) >= 2:
                continue
            p = np.asarray(o["position"])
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

    def _surface(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Points and outward normals sampled on the object's convex hull (cached per object)."""
        if name not in self._surfaces:
            hull = self._catalogue_object(name).mesh().convex_hull
            pts, faces = trimesh.sample.sample_surface_even(hull, 1500, seed=0)
            self._surfaces[name] = (np.asarray(pts), np.asarray(hull.face_normals[faces]))
        return self._surfaces[name]

    def _plan_grasp(self, o: dict, objects: dict) -> None:
        """Pick the closing direction (object frame) and height of a top-down grasp.

        Candidates (closing yaw, height) are scored on the convex hull under the finger pads:
        flat, antipodal contact patches on both sides, a narrow opening, no neighbour in the way.
        """
        R = Rotation.from_quat(o["quaternion"])
        pts, normals = self._surface(o["object"])
        pts, normals = R.apply(pts), R.apply(normals)  # world-aligned, centred at the object
        zmax = pts[:, 2].max()
        z_low = self._support_z(o) - o["position"][2] + FINGER_CLEARANCE
        heights = sorted({float(np.clip(zmax - h, z_low, zmax - 0.004)) for h in (0.012, 0.02, 0.03, 0.04)})
        others = [np.asarray(x["position"]) for n, x in objects.items() if n != o["name"]]
        yaws = np.deg2rad(np.arange(0, 180, 7.5))
        if self.scene == "handover":  # fingers across world y, past the giver's palm on the +x side
            yaws = np.deg2rad(np.arange(72, 110, 4))
        best, best_score = (float(yaws[0]), heights[-1]), -np.inf
        for th in yaws:
            d = np.array([np.cos(th), np.sin(th), 0.0])
            side = np.array([-d[1], d[0], 0.0])
            proj, perp = pts @ d, np.abs(pts @ side)
            strip = perp < PAD_HALF_WIDTH
            for dz in heights:
                # everything the fingers sweep past on the way down must fit in the opening
                swept = strip & (pts[:, 2] > dz - FINGERTIP_DROP)
                if swept.sum() < 6:
                    continue
                w = proj[swept].max() - proj[swept].min()
                if w > MAX_GRASP_WIDTH:
                    continue
                pad = swept & (pts[:, 2] < dz + PAD_HALF_HEIGHT)
                hi, lo = proj[swept].max(), proj[swept].min()
                a_side = pad & (proj > hi - 0.003)
                b_side = pad & (proj < lo + 0.003)
                if a_side.sum() < 2 or b_side.sum() < 2:
                    continue
                qa = float(np.mean(normals[a_side] @ d))
                qb = float(np.mean(-(normals[b_side] @ d)))
                area = min(a_side.sum(), b_side.sum()) / max(swept.sum(), 1)
                score = min(qa, qb) + 0.5 * min(area, 0.3) - 2.0 * w + 0.5 * (zmax - dz)
                if others:  # fingers must not land on a neighbour
                    fingers = [o["position"] + d * (hi + 0.012), o["position"] + d * (lo - 0.012)]
                    if any(np.linalg.norm((f - q)[:2]) < 0.035 for f in fingers for q in others):
                        score -= 1.0
                if score > best_score:
                    best, best_score = (float(th), dz), score
        world_yaw_obj = R.as_euler("zyx")[0]
        self.grasp_yaw_obj = best[0] - world_yaw_obj
        self.grasp_dz = best[1]
        self.grasp_score = best_score
        self.phase, self.timer = "approach", 0.0

    def _support_z(self, o: dict) -> float:
        u = self.env
        if self.scene == "conveyor":
            return u.cfg.scene.belt_height
        if self.scene == "clutter":
            return 0.0
        # held from the side: nothing below the object, the fingertips may pass its bottom
        return o["position"][2] - 0.5 * float(o["extents"][2]) - FINGER_CLEARANCE + 0.008

    # ------------------------------------------------------------------ control
    def _yaw_ok(self, R_ee: Rotation, yaw: float) -> bool:
        err = self._rot_error(R_ee, yaw)
        return np.linalg.norm(err) < 0.15

    @staticmethod
    def _target_rotation(yaw: float, R_ee: Rotation) -> Rotation:
        # EE z axis points down; y (closing) along the yaw direction; pick yaw or yaw+pi, whichever is nearer
        best = None
        for y in (yaw, yaw + np.pi):
            zax = np.array([0.0, 0.0, -1.0])
            yax = np.array([np.cos(y), np.sin(y), 0.0])
            xax = np.cross(yax, zax)
            Rt = Rotation.from_matrix(np.stack([xax, yax, zax], axis=1))
            err = np.linalg.norm((Rt * R_ee.inv()).as_rotvec())
            if best is None or err < best[0]:
                best = (err, Rt)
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

