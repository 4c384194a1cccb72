"""ClutterGrasp: clutter clearance. 6-12 objects are dropped in a 50 x 50 cm workspace;
a grasped object is removed once lifted and held; the episode ends when the
workspace is clear or after ``max_attempts`` grasp attempts."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .base import Task

__all__ = ["ClutterTask"]



class ClutterTask(Task):
    scene = "clutter"
    settle_time = 1.0  # s at most; objects usually rest sooner

    def load_scene(self, rng: np.random.Generator) -> None:
        c = self.cfg.scene
        n = int(rng.integers(c.min_objects, c.max_objects + 1))
        half = c.workspace / 2 - 0.06
        for i, obj in enumerate(self.sample_objects(rng, n)):
            x = c.centre[0] + rng.uniform(-half, half)
            y = c.centre[1] + rng.uniform(-half, half)
            quat = Rotation.random(random_state=rng).as_quat()
            self.spawn(f"object_{i}", obj, [x, y, 0.06 + 0.04 * i], quat)
        self.num_objects = n
        self.attempts = 0
        self.successes = 0
        self.knocked = 0
        self._in_attempt = False
        self._was_closed = False

    def update_scene(self, t: float, dt: float) -> None:
        c = self.cfg.scene
        closed = self.robot.gripper_closed
        if closed and not self._was_closed and self.attempts < c.max_attempts:
            self.attempts += 1
            self._in_attempt = True
        if not closed and self._was_closed:
            self._in_attempt = False  # the gripper opened: the attempt is over (failed if nothing was removed)
        self._was_closed = closed
        for name in list(self.monitors):
            mon = self.monitors[name]
            p, _ = self.sim.get_pose(name)
            outside = max(abs(p[0] - c.centre[0]), abs(p[1] - c.centre[1])) > c.workspace / 2 + 0.15
            if mon.succeeded:
                self.successes += int(self._in_attempt)
                self._in_attempt = False
                self.remove_object(name)
            elif mon.dropped:
                mon.dropped = False  # a dropped object stays in play; the attempt failed
                mon.was_lifted = False
                mon.pick_z = None
            elif (p[2] < -0.05 or outside) and not mon.held:
                self.knocked += 1
                self.remove_object(name)
        self.flags["success"] = not self.objects and self.knocked == 0
        if not self.objects and self.knocked > 0:
            self.flags["knocked_off"] = True
        if self.attempts >= c.max_attempts and not self._in_attempt and self.objects:
            self.flags["missed"] = True

    def evaluate(self) -> dict:
        out = super().evaluate()
        out.update(attempts=self.attempts, successful_attempts=self.successes, num_objects=self.num_objects,
                   remaining=len(self.objects), knocked_off_count=self.knocked)
        return out
