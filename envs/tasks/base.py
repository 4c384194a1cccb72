"""What every scene shares: the table, the grasp monitor (success rule), contact
bookkeeping, collision failures and privileged ground truth for ``info``."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from dyngrasp.objects import CatalogueObject, catalogue, get_object, object_names

from ..config import EnvConfig
from ..render import RaycastRenderer
from ..robot import FINGER_LINKS, Panda
from ..sim import Sim

__all__ = ["Task", "GraspMonitor", "FAILURES", "COLLISION_FORCE"]

FAILURES = ("dropped", "knocked_off", "missed", "collision", "timeout")
COLLISION_FORCE = 1.0  # N: a robot contact with an obstacle above this is a collision
DROP_GRACE = 0.25  # s without both fingers on a lifted object before it counts as dropped


@dataclass
class GraspMonitor:
    """Applies the success rule to one object.

    Success: both fingers on the object (gripper closed) while it is at least
    ``lift_height`` above the height where it was picked, continuously for
    ``hold_time``. Dropped: it had been lifted by 2 cm, then lost the fingers for
    ``DROP_GRACE`` seconds.
    """

    lift_height: float
    hold_time: float
    pick_z: float | None = None
    hold_timer: float = 0.0
    lost_timer: float = 0.0
    was_lifted: bool = False
    succeeded: bool = False
    dropped: bool = False
    held: bool = False

    def update(self, dt: float, held: bool, z: float) -> None:
        self.held = held
        if self.succeeded or self.dropped:
            return
        if held:
            if self.pick_z is None:
                self.pick_z = z
            self.lost_timer = 0.0
            lift = z - self.pick_z
            self.was_lifted |= lift > 0.02
            self.hold_timer = self.hold_timer + dt if lift >= self.lift_height - 1e-6 else 0.0
            if self.hold_timer >= self.hold_time - 1e-6:
                self.succeeded = True
        else:
            self.hold_timer = 0.0
            if self.was_lifted:
                self.lost_timer += dt
                if self.lost_timer >= DROP_GRACE - 1e-6:
                    self.dropped = True
            else:
                self.pick_z = None


class Task(ABC):
    """Base of a scene's rules. Subclasses build the scene in :meth:`load_scene`."""

    scene = ""
    settle_time = 0.25  # s of physics before time 0 (objects settle; movers hold still)
    settle_hz: float | None = None  # physics rate of the settling (None: sim.physics_hz)

    def __init__(self, cfg: EnvConfig, sim: Sim, robot: Panda, renderer: RaycastRenderer) -> None:
        self.cfg, self.sim, self.robot, self.renderer = cfg, sim, robot, renderer
        self.objects: dict[str, CatalogueObject] = {}
        self.monitors: dict[str, GraspMonitor] = {}
        self.obstacles: list[str] = []
        self.flags: dict[str, bool] = {}
        self._pool: list[str] | list[CatalogueObject] = []

    # ------------------------------------------------------------------ building
    def object_pool(self) -> list:
        """Names (catalogue splits) or objects (user folders) to sample from."""
        if not self._pool:
            src = self.cfg.objects
            try:
                self._pool = object_names(src)
            except ValueError:
                self._pool = catalogue(src)
        return self._pool

    def set_object_pool(self, names: list[str]) -> None:
        """Draw objects from these catalogue names instead of ``cfg.objects`` (e.g. a training subset)."""
        for n in names:
            get_object(n)  # raises a clear error for an unknown name
        self._pool = list(names)

    def sample_objects(self, rng: np.random.Generator, n: int) -> list[CatalogueObject]:
        pool = self.object_pool()
        idx = rng.choice(len(pool), size=n, replace=len(pool) < n)
        return [get_object(pool[i]) if isinstance(pool[i], str) else pool[i] for i in idx]

    def build_table(self) -> None:
        self.sim.create_box("table", [0.9, 1.4, 0.02], [0.45, 0.0, -0.02], rgba=(0.62, 0.5, 0.38, 1.0), friction=0.6)
        self.sim.disable_collision("panda", "table", -1, -1)
        self.renderer.add_body("table", static=True)
        self.obstacles.append("table")

    def spawn(self, name: str, obj: CatalogueObject, position, quat) -> None:
        self.sim.create_object(name, obj, position, quat)
        self.renderer.add_body(name)
        self.objects[name] = obj
        self.monitors[name] = GraspMonitor(self.cfg.task.lift_height, self.cfg.task.hold_time)

    def remove_object(self, name: str) -> None:
        self.sim.remove_body(name)
        self.renderer.remove_body(name)
        self.objects.pop(name)
        self.monitors.pop(name)

    def load(self, rng: np.random.Generator) -> None:
        self.objects.clear()
        self.monitors.clear()
        self.obstacles = []
        self.flags = {f: False for f in FAILURES}
        self.flags["success"] = False
        self.build_table()
        self.load_scene(rng)

    @abstractmethod
    def load_scene(self, rng: np.random.Generator) -> None:
        """Spawn the scene's movers and objects (the table and robot exist already)."""

    def at_rest(self, speed: float) -> bool:
        """Every object moves slower than ``speed`` (m/s)."""
        return all(np.linalg.norm(self.sim.get_velocity(n)[0]) < speed for n in self.objects)

    # ------------------------------------------------------------------ stepping
    def before_substep(self, t: float, dt: float) -> None:  # noqa: B027 (optional hook)
        """Drive the movers (called before every physics step)."""

    def after_control_step(self, t: float, dt: float) -> None:
        """Update grasp monitors and failure flags after one control step."""
        contacts = self.sim.contact_summary(self.robot.name)
        closed = self.robot.gripper_closed
        for name, mon in self.monitors.items():
            held = closed and all(contacts.get((link, name), 0.0) > 0.0 for link in FINGER_LINKS)
            z = self.sim.get_pose(name)[0][2]
            mon.update(dt, held, z)
        for (link, body), force in contacts.items():
            if body in self.obstacles and link >= 0 and force > COLLISION_FORCE:
                self.flags["collision"] = True
        self._contacts = contacts
        self.update_scene(t, dt)
        if any(m.dropped for m in self.monitors.values()):
            self.flags["dropped"] = True
        if any(m.succeeded for m in self.monitors.values()):
            self.flags["success"] = True
        if t >= self.cfg.task.time_limit - 1e-9 and not self.flags["success"]:
            self.flags["timeout"] = True

    def update_scene(self, t: float, dt: float) -> None:  # noqa: B027 (optional hook)
        """Scene-specific rules after the common ones."""

    # ------------------------------------------------------------------ results
    def evaluate(self) -> dict:
        """Success and failure flags (bools) plus ``failure``, the name of the first failure or ''."""
        out = {k: bool(v) for k, v in self.flags.items()}
        out["failure"] = next((f for f in FAILURES if self.flags.get(f)), "") if not out["success"] else ""
        return out

    def terminal(self) -> bool:
        """The episode ends (terminated) on success or any failure but the timeout."""
        return self.flags["success"] or any(self.flags[f] for f in FAILURES if f != "timeout")

    def objects_info(self) -> list[dict]:
        """Privileged ground truth of the objects in play (world frame)."""
        out = []
        for name, obj in self.objects.items():
            p, q = self.sim.get_pose(name)
            v, w = self.sim.get_velocity(name)
            out.append({
                "name": name, "object": obj.name, "position": p, "quaternion": q, "linear_velocity": v,
                "angular_velocity": w, "extents": np.asarray(obj.extents), "held": self.monitors[name].held,
            })
        return out

    def obstacles_info(self, max_size: float = 0.6) -> list[dict]:
        """Privileged axis-aligned boxes (world, m) of the scene's obstacles that are not the support: each
        ``{"name", "lo", "hi"}``. Bodies larger than ``max_size`` m on an axis (the table, the belt) are the
        support plane, which the scene description already gives; bodies that are gone are left out."""
        out = []
        for name in self.obstacles:
            try:
                lo, hi = self.sim.aabb(name)
            except Exception:  # noqa: BLE001 - pybullet raises a bare error for a removed body
                continue
            ext = hi - lo
            if (ext > max_size).any() or (ext < 1e-3).any():
                continue
            out.append({"name": name, "lo": np.asarray(lo, float), "hi": np.asarray(hi, float)})
        return out

    def dense_reward(self) -> float:
        """Shaped reward in [-1, 1] per step; see the env docstrings."""
        ee, _ = self.robot.ee_pose()
        if not self.objects:
            return 0.0
        d = min(np.linalg.norm(self.sim.get_pose(n)[0] - ee) for n in self.objects)
        r = -0.5 * min(d, 1.0)
        best = 0.0
        for name, mon in self.monitors.items():
            if mon.held and mon.pick_z is not None:
                z = self.sim.get_pose(name)[0][2]
                best = max(best, 0.25 + 0.25 * min(1.0, (z - mon.pick_z) / self.cfg.task.lift_height))
        return float(r + best)
