"""ConveyorGrasp: a stream of objects rides a belt (or, on the curved path, driven
platforms) past the robot."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..movers import ArcPlatforms, Belt, SpeedProfile
from .base import Task

__all__ = ["ConveyorTask"]


class ConveyorTask(Task):
    scene = "conveyor"

    def load_scene(self, rng: np.random.Generator) -> None:
        c = self.cfg.scene
        profile = SpeedProfile(c.motion, c.speed, rng, c.go_time, c.stop_time, tuple(c.vary_range))
        objs = self.sample_objects(rng, c.num_objects)
        self.belt = self.platforms = None
        if c.motion == "curved":
            # start angle so the first object enters at start_y on the arc
            a0 = np.arcsin(np.clip(c.start_y / c.curve_radius, -0.99, 0.99))
            angles = [a0 - i * c.spacing / c.curve_radius for i in range(c.num_objects)]
            self.platforms = ArcPlatforms(self.sim, c.curve_radius, c.belt_height, angles, profile)
            for key in self.platforms.keys:
                self.renderer.add_body(key)
                self.obstacles.append(key)
            self.surface_z = self.platforms.surface_z
            for i, obj in enumerate(objs):
                a = angles[i]
                z = self.surface_z + obj.extents[2] / 2 + 0.002
                pos = [c.curve_radius * np.cos(a), c.curve_radius * np.sin(a), z]
                yaw = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi)).as_quat()
                self.spawn(f"object_{i}", obj, pos, yaw)
        else:
            travel = c.speed * c.vary_range[1] * self.cfg.task.time_limit + 0.5
            self.belt = Belt(self.sim, c.belt_x, c.belt_width, c.belt_height, travel, profile)
            # render the belt's visible part as a static box: the slab is uniform, so its image never changes
            self.sim.create_box("belt_view", self.belt.view_half, self.belt.view_centre, rgba=(0.12, 0.12, 0.13, 1.0),
                                collide=False)
            self.renderer.add_body("belt_view", static=True)
            self.renderer.add_body("belt_frame", static=True)
            self.obstacles += ["belt", "belt_frame"]
            self.sim.disable_collision("panda", "belt_frame", -1, -1)
            self.sim.disable_collision("belt", "belt_frame", 0, -1)  # the slab glides on its joint
            self.sim.disable_collision("belt", "table", 0, -1)
            self.surface_z = self.belt.surface_z
            for i, obj in enumerate(objs):
                y = c.start_y - i * c.spacing
                x = c.belt_x + rng.uniform(-c.lateral_range, c.lateral_range)
                yaw = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi)).as_quat()
                self.spawn(f"object_{i}", obj, [x, y, self.surface_z + obj.extents[2] / 2 + 0.002], yaw)

    def before_substep(self, t: float, dt: float) -> None:
        if self.belt is not None:
            self.belt.update(t)
        else:
            self.platforms.update(t, dt)

    def update_scene(self, t: float, dt: float) -> None:
        c = self.cfg.scene
        all_gone = True
        for name, mon in self.monitors.items():
            p, _ = self.sim.get_pose(name)
            engaged = mon.held or mon.was_lifted
            if p[2] < self.surface_z - 0.03 and not engaged:
                self.flags["knocked_off"] = True
            if p[1] <= c.reach_y or engaged:
                all_gone = False
        if all_gone and not self.flags["success"]:
            self.flags["missed"] = True
