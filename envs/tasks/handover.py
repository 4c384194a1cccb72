"""HandoverGrasp: a giver hand brings an object along a human-like trajectory."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..movers import GiverHand
from ..robot import FINGER_LINKS
from .base import Task

__all__ = ["HandoverTask"]


def _uniform_box(rng: np.random.Generator, region) -> np.ndarray:
    x0, x1, y0, y1, z0, z1 = region
    return np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(z0, z1)])


class HandoverTask(Task):
    scene = "handover"

    def load_scene(self, rng: np.random.Generator) -> None:
        c = self.cfg.scene
        obj = self.sample_objects(rng, 1)[0]
        start, goal = _uniform_box(rng, c.start_region), _uniform_box(rng, c.handover_region)
        reach_time = rng.uniform(*c.reach_time)
        # the giver presents the object with its narrow side across world y (where the robot's
        # fingers can reach it past the palm), give or take 20 degrees
        yaw = (np.pi / 2 if obj.extents[0] < obj.extents[1] else 0.0) + rng.uniform(-0.35, 0.35)
        quat = Rotation.from_euler("z", yaw).as_quat()
        ext = np.asarray(obj.extents)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * ext / 2
        world = Rotation.from_quat(quat).apply(corners)
        half_x = float(np.abs(world[:, 0]).max())
        self.hand = GiverHand(self.sim, start, goal, reach_time, c.motion, c.tremor_amplitude, c.tremor_hz,
                              c.drift_speed, c.move_speed, c.retreat_speed, rng, half_x)
        for part in self.hand.parts:
            self.renderer.add_body(part)
            self.obstacles.append(part)
        self.spawn("object_0", obj, start, quat)
        self.hand.attach("object_0", quat)
        self._release_timer = 0.0
        self.released = False

    def before_substep(self, t: float, dt: float) -> None:
        self.hand.update(t)

    def update_scene(self, t: float, dt: float) -> None:
        name = "object_0"
        if self.hand.holding:
            touching = all(self._contacts.get((link, name), 0.0) > 0.0 for link in FINGER_LINKS)
            both = self.robot.gripper_closed and touching
            self._release_timer = self._release_timer + dt if both else 0.0
            if self._release_timer >= self.cfg.scene.release_time - 1e-6:
                self.hand.release(t)
                self.released = True
        p, _ = self.sim.get_pose(name)
        mon = self.monitors[name]
        if self.released and not mon.held and p[2] < 0.05 and not self.flags["success"]:
            self.flags["knocked_off"] = True
