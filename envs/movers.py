"""What moves the objects: a conveyor belt, driven platforms on a curved path, and a
giver hand. None of them teleports objects: the belt is a slab on a driven prismatic
joint that carries objects by friction; platforms and the hand follow their
trajectories through force-limited constraints. Times s, distances m, speeds m/s.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .sim import Sim

__all__ = ["SpeedProfile", "Belt", "ArcPlatforms", "GiverHand", "min_jerk"]

HOLD_FORCE = 20.0  # N: how firmly the giver holds the object (compliant, like a hand; 5x the heaviest weight)


class SpeedProfile:
    """Belt speed v(t) for the motion families; random parts drawn at construction."""

    def __init__(self, motion: str, speed: float, rng: np.random.Generator, go_time: float = 3.0,
                 stop_time: float = 1.5, vary_range: tuple[float, float] = (0.4, 1.6), ramp: float = 0.4) -> None:
        self.motion, self.speed = motion, speed
        self.go_time, self.stop_time, self.ramp = go_time, stop_time, ramp
        self.lo, self.hi = vary_range
        # smooth random profile: three sinusoids with random phases and periods 4-12 s
        self._freqs = rng.uniform(1 / 12, 1 / 4, 3)
        self._phases = rng.uniform(0, 2 * np.pi, 3)

    def __call__(self, t: float) -> float:
        v = self.speed
        if self.motion == "stop_and_go":
            period = self.go_time + self.stop_time
            tau = t % period
            if tau < self.go_time:
                # cosine ramps at both ends of the moving phase
                r = min(1.0, tau / self.ramp, (self.go_time - tau) / self.ramp)
                return v * 0.5 * (1 - np.cos(np.pi * max(r, 0.0)))
            return 0.0
        if self.motion == "varying":
            s = np.sum(np.sin(2 * np.pi * self._freqs * t + self._phases)) / 3.0  # in [-1, 1]
            return v * (self.lo + (self.hi - self.lo) * 0.5 * (s + 1.0))
        return v


class Belt:
    """A straight belt along world +y: a static frame plus a moving slab on a prismatic joint."""

    def __init__(self, sim: Sim, x: float, width: float, height: float, travel: float,
                 profile: SpeedProfile) -> None:
        self.sim, self.profile = sim, profile
        self.surface_z = height
        view = 2.4  # m of belt in the scene
        self.half_length = view / 2 + travel
        thick = 0.02
        sim.create_box("belt_frame", [width / 2 + 0.03, view / 2, (height - thick) / 2],
                       [x, 0.0, (height - thick) / 2], rgba=(0.35, 0.36, 0.4, 1.0))
        # the slab's collision box is long enough to cover the whole run; only its visible part is rendered
        sim.create_prismatic_slab("belt", [width / 2, self.half_length, thick / 2],
                                  [x, 0.0, height - thick / 2], axis=[0, 1, 0], rgba=(0.12, 0.12, 0.13, 1.0),
                                  friction=0.9)
        self.view_half = (width / 2, view / 2, thick / 2)
        self.view_centre = (x, 0.0, height - thick / 2)

    def update(self, t: float) -> None:
        v = self.profile(t)
        if v != getattr(self, "_v", None):  # the motor keeps its target: only send changes
            self._v = v
            self.sim.velocity_control("belt", [0], [v], [5000.0])


def min_jerk(p0: np.ndarray, p1: np.ndarray, tau: float) -> np.ndarray:
    """Minimum-jerk interpolation from p0 to p1 at normalised time tau in [0, 1]."""
    s = np.clip(tau, 0.0, 1.0)
    return p0 + (p1 - p0) * (10 * s**3 - 15 * s**4 + 6 * s**5)


class ArcPlatforms:
    """One driven platform per object on an arc around the robot base (the curved family)."""

    def __init__(self, sim: Sim, radius: float, height: float, angles: list[float], profile: SpeedProfile) -> None:
        self.sim, self.radius, self.height, self.profile = sim, radius, height, profile
        self.angles0 = list(angles)
        self._dist = 0.0
        self.keys = []
        self.surface_z = height
        for i, a in enumerate(angles):
            name = f"platform_{i}"
            pos, quat = self._pose(a)
            sim.create_box(name, [0.07, 0.07, 0.01], pos, quat, mass=1.0, rgba=(0.15, 0.15, 0.17, 1.0), friction=0.9)
            sim.create_fixed_constraint(name, name, pos, quat, max_force=800.0)
            self.keys.append(name)

    def _pose(self, angle: float):
        pos = [self.radius * np.cos(angle), self.radius * np.sin(angle), self.height - 0.01]
        return pos, Rotation.from_euler("z", angle).as_quat().tolist()

    def angle_of(self, i: int) -> float:
        return self.angles0[i] + self._dist / self.radius

    def update(self, t: float, dt: float) -> None:
        self._dist += self.profile(t) * dt
        for i, key in enumerate(self.keys):
            pos, quat = self._pose(self.angle_of(i))
            self.sim.move_constraint(key, pos, quat, 800.0)


class GiverHand:
    """A simulated giver hand: a palm plate and forearm on the object's +x side, holding it
    (through a force-limited constraint) so that its top and sides face the robot.

    Trajectory: a minimum-jerk reach from ``start`` to ``goal`` over ``reach_time``,
    then either hold (tremor of ``tremor_amplitude`` at ``tremor_hz`` plus a slow drift)
    or keep moving on a slow closed curve (``move_speed``). After :meth:`release`
    the hand withdraws along +x at ``retreat_speed``.
    """

    PALM = (0.012, 0.045, 0.035)  # half extents, m; the palm's top is 2 cm above the object's centre
    FOREARM = (0.12, 0.03, 0.025)

    def __init__(self, sim: Sim, start, goal, reach_time: float, motion: str, tremor_amplitude: float,
                 tremor_hz: float, drift_speed: float, move_speed: float, retreat_speed: float,
                 rng: np.random.Generator, object_half_x: float) -> None:
        self.sim = sim
        self.start, self.goal = np.asarray(start, float), np.asarray(goal, float)
        self.reach_time, self.motion = reach_time, motion
        self.tremor_amplitude, self.tremor_hz = tremor_amplitude, tremor_hz
        self.move_speed, self.retreat_speed = move_speed, retreat_speed
        self._tremor_phase = rng.uniform(0, 2 * np.pi, 3)
        d = rng.normal(size=3)
        d[2] *= 0.3
        self._drift = drift_speed * d / max(np.linalg.norm(d), 1e-9)
        self._loop_phase = rng.uniform(0, 2 * np.pi)
        self.released_at: float | None = None
        self._release_pos: np.ndarray | None = None
        # body: the ledge is the base; the palm is welded on its +x side.
        # The hand frame is at the held object's centre.
        self._palm_offset = np.array([object_half_x + self.PALM[0] + 0.012, 0.0, 0.02 - self.PALM[2]])
        self._forearm_offset = self._palm_offset + np.array([self.PALM[0] + self.FOREARM[0], 0.0, -0.03])
        sim.create_box("hand_palm", self.PALM, self.start + self._palm_offset, mass=0.3, rgba=(0.85, 0.68, 0.55, 1.0))
        sim.create_box("hand_forearm", self.FOREARM, self.start + self._forearm_offset, mass=0.5,
                       rgba=(0.8, 0.62, 0.5, 1.0))
        for part in ("hand_palm", "hand_forearm"):
            sim.create_fixed_constraint(part, part, self.start + self._offset(part), max_force=2000.0)
        sim.disable_collision("hand_palm", "hand_forearm")
        self.parts = ("hand_palm", "hand_forearm")
        self.object_key: str | None = None
        self._object_quat = (0.0, 0.0, 0.0, 1.0)

    def attach(self, object_name: str, quat) -> None:
        """Hold ``object_name`` (already placed at ``start``): a force-limited constraint moves it with the hand."""
        self.object_key = f"held_{object_name}"
        self._object_quat = tuple(quat)
        for part in self.parts:
            self.sim.disable_collision(part, object_name)
        self.sim.create_fixed_constraint(self.object_key, object_name, self.start, self._object_quat,
                                         max_force=HOLD_FORCE)

    def _offset(self, part: str) -> np.ndarray:
        return self._palm_offset if part == "hand_palm" else self._forearm_offset

    def position(self, t: float) -> np.ndarray:
        """Where the held object's centre is at time t (world, m)."""
        if self.released_at is not None:
            back = self.retreat_speed * (t - self.released_at)
            return self._release_pos + np.array([back, 0.0, -0.3 * back])
        if t <= self.reach_time:
            return min_jerk(self.start, self.goal, t / self.reach_time)
        th = t - self.reach_time
        if self.motion == "reach_move":
            amp = 0.08
            w = self.move_speed / amp
            ph = self._loop_phase
            # a slow Lissajous loop that starts at the goal with zero offset
            offs = np.array([0.5 * amp * np.sin(0.7 * w * th), amp * np.sin(w * th + ph) - amp * np.sin(ph),
                             0.3 * amp * np.sin(0.5 * w * th)])
            ramp = min(1.0, th / 1.0)
            return self.goal + ramp * offs
        tremor = self.tremor_amplitude * np.sin(2 * np.pi * self.tremor_hz * th + self._tremor_phase)
        ramp = min(1.0, th / 0.5)
        return self.goal + ramp * tremor + self._drift * th

    def update(self, t: float) -> None:
        p = self.position(t)
        for part in self.parts:
            self.sim.move_constraint(part, p + self._offset(part), (0, 0, 0, 1), 2000.0)
        if self.object_key is not None and self.released_at is None:
            self.sim.move_constraint(self.object_key, p, self._object_quat, HOLD_FORCE)

    @property
    def holding(self) -> bool:
        return self.released_at is None

    def release(self, t: float) -> None:
        """Let go of the object and withdraw."""
        if self.released_at is None:
            self._release_pos = self.position(t)
            self.released_at = t
            if self.object_key is not None:
                self.sim.remove_constraint(self.object_key)
