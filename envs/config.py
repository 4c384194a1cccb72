"""Typed configuration of the scenes.

The dataclasses below give every setting a type; their values come from one place,
``configs/<scene>.yaml``. ``gym.make`` kwargs are plain (JSON-serialisable) data that
are deep-merged over the YAML and validated strictly: an unknown key raises an error
that names the valid ones.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import typing
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import yaml

from dyngrasp.sensor_model import SENSORS

__all__ = [
    "SimConfig",
    "RobotConfig",
    "CameraConfig",
    "TaskConfig",
    "ConveyorConfig",
    "HandoverConfig",
    "ClutterConfig",
    "EnvConfig",
    "load_config",
    "config_dir",
    "ConfigError",
    "DEPTH_LAYOUTS",
    "MAX_BELT_SPEED",
]


DEPTH_LAYOUTS = ("hw", "hw1")
MAX_BELT_SPEED = 1.0  # m/s


class ConfigError(ValueError):
    """A configuration value or key is not valid."""


@dataclass
class SimConfig:
    """Physics: rates in Hz, solver iterations per physics step."""

    physics_hz: float
    control_hz: float
    solver_iterations: int
    gravity: float

    def validate(self) -> None:
        _positive(self, "physics_hz", "control_hz", "solver_iterations")
        if self.physics_hz < self.control_hz:
            raise ConfigError("sim.physics_hz must be >= sim.control_hz")
        ratio = self.physics_hz / self.control_hz
        if abs(ratio - round(ratio)) > 1e-6:
            raise ConfigError(f"sim.physics_hz / sim.control_hz must be an integer, got {ratio:.4f}")


@dataclass
class RobotConfig:
    """Panda arm and gripper. Speeds: m/s, rad/s; force: N; joint angles: rad."""

    control_mode: str
    max_linear_speed: float
    max_angular_speed: float
    joint_speed_fraction: float
    dls_damping: float
    gripper_force: float
    gripper_speed: float
    finger_friction: float
    home: tuple[float, ...]

    def validate(self) -> None:
        _choice(self, "control_mode", ("ee_twist", "joint_velocity"))
        _positive(self, "max_linear_speed", "max_angular_speed", "joint_speed_fraction", "dls_damping")
        _positive(self, "gripper_force", "gripper_speed", "finger_friction")
        if self.joint_speed_fraction > 1.0:
            raise ConfigError("robot.joint_speed_fraction must be <= 1 (a fraction of the URDF limits)")
        if len(self.home) != 7:
            raise ConfigError(f"robot.home must hold 7 joint angles, got {len(self.home)}")


@dataclass
class CameraConfig:
    """RGB-D sensor. Pose as eye/target points (world, m) for the fixed mount; for
    the wrist mount, ``wrist_offset`` (m) and ``wrist_pitch_deg`` place it on the hand.
    ``frame_every`` control steps between frames; ``latency_steps`` control steps
    between capture and delivery; ``depth_noise`` is the std of Gaussian depth noise (m).

    Depth pipeline, in this order: render (exact depth) -> ``sensor`` (``ideal``: unchanged;
    ``stereo``: :func:`dyngrasp.sensor_model.stereo_depth`, which needs the exact depth to find
    occlusion shadows and edges) -> ``depth_noise`` -> ``dropout``, all drawn from the env's
    seeded RNG. ``depth_layout``: ``hw`` gives depth as (H, W), ``hw1`` as (H, W, 1)."""

    mount: str
    width: int
    height: int
    fov_y_deg: float
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    wrist_offset: tuple[float, float, float]
    wrist_pitch_deg: float
    near: float
    far: float
    renderer: str
    depth_noise: float
    dropout: float
    latency_steps: int
    frame_every: int
    sensor: str
    depth_layout: str

    def validate(self) -> None:
        _choice(self, "mount", ("fixed", "wrist"))
        _choice(self, "renderer", ("auto", "raycast", "tiny"))
        _choice(self, "sensor", SENSORS)
        _choice(self, "depth_layout", DEPTH_LAYOUTS)
        _positive(self, "width", "height", "fov_y_deg", "near", "far", "frame_every")
        if self.far <= self.near:
            raise ConfigError("camera.far must exceed camera.near")
        if self.depth_noise < 0 or not 0 <= self.dropout < 1 or self.latency_steps < 0:
            raise ConfigError("camera.depth_noise >= 0, 0 <= camera.dropout < 1, camera.latency_steps >= 0")


@dataclass
class TaskConfig:
    """Rules common to every scene: time limit (s), lift height (m) and hold time (s) for success."""

    time_limit: float
    lift_height: float
    hold_time: float
    reward_mode: str

    def validate(self) -> None:
        _positive(self, "time_limit", "lift_height", "hold_time")
        _choice(self, "reward_mode", ("sparse", "dense"))


@dataclass
class ConveyorConfig:
    """Belt along world +y in front of the robot. Speed m/s; distances m; yaw rad.

    motion: ``constant``; ``stop_and_go`` (moves ``go_time`` s, stops ``stop_time`` s);
    ``varying`` (speed follows a smooth random profile between ``vary_range`` x speed);
    ``curved`` (each object rides its own driven platform along an arc of ``curve_radius``
    around the robot base, since a belt cannot curve).
    """

    speed: float
    motion: str
    num_objects: int
    spacing: float
    lateral_range: float
    belt_x: float
    belt_width: float
    belt_height: float
    start_y: float
    reach_y: float
    go_time: float
    stop_time: float
    vary_range: tuple[float, float]
    curve_radius: float

    def validate(self) -> None:
        if not 0 < self.speed <= MAX_BELT_SPEED:
            raise ConfigError(f"conveyor.speed must be in (0, {MAX_BELT_SPEED}] m/s, got {self.speed}")
        _choice(self, "motion", ("constant", "stop_and_go", "varying", "curved"))
        _positive(self, "num_objects", "spacing", "belt_width", "belt_height", "go_time", "curve_radius")
        if self.stop_time < 0 or self.lateral_range < 0:
            raise ConfigError("conveyor.stop_time and conveyor.lateral_range must be >= 0")
        if not 0 < self.vary_range[0] <= self.vary_range[1]:
            raise ConfigError("conveyor.vary_range must be (low, high) with 0 < low <= high")


@dataclass
class HandoverConfig:
    """Giver hand. motion: ``reach_hold`` (minimum-jerk reach, then hold with tremor and
    drift) or ``reach_move`` (reach, then keep moving slowly). Times s, distances m, speeds m/s."""

    motion: str
    reach_time: tuple[float, float]
    start_region: tuple[float, float, float, float, float, float]
    handover_region: tuple[float, float, float, float, float, float]
    tremor_amplitude: float
    tremor_hz: float
    drift_speed: float
    move_speed: float
    release_time: float
    retreat_speed: float

    def validate(self) -> None:
        _choice(self, "motion", ("reach_hold", "reach_move"))
        _positive(self, "release_time", "tremor_hz", "retreat_speed")
        if not 0 < self.reach_time[0] <= self.reach_time[1]:
            raise ConfigError("handover.reach_time must be (low, high) seconds with 0 < low <= high")
        if self.tremor_amplitude < 0 or self.drift_speed < 0 or self.move_speed < 0:
            raise ConfigError("handover tremor_amplitude, drift_speed and move_speed must be >= 0")


@dataclass
class ClutterConfig:
    """Objects dropped in a square workspace of side ``workspace`` (m) centred at ``centre``."""

    min_objects: int
    max_objects: int
    workspace: float
    centre: tuple[float, float]
    max_attempts: int
    spawn: str = "stack"  # stack | drop (see envs/tasks/clutter.py)

    def validate(self) -> None:
        _positive(self, "min_objects", "max_objects", "workspace", "max_attempts")
        if self.spawn not in ("stack", "drop"):
            raise ConfigError(f"clutter.spawn must be 'stack' or 'drop', got {self.spawn!r}")
        if self.min_objects > self.max_objects:
            raise ConfigError("clutter.min_objects must be <= clutter.max_objects")


@dataclass
class EnvConfig:
    """Everything one scene needs; ``scene`` holds the scene-specific section."""

    obs_mode: str
    objects: str
    sim: SimConfig
    robot: RobotConfig
    camera: CameraConfig
    task: TaskConfig
    scene: Any

    def validate(self) -> None:
        _choice(self, "obs_mode", ("rgbd", "state"))
        for f in (self.sim, self.robot, self.camera, self.task, self.scene):
            f.validate()

    def to_dict(self) -> dict:
        """Plain-data view (JSON-serialisable)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))


SCENE_SECTIONS = {"conveyor": ConveyorConfig, "handover": HandoverConfig, "clutter": ClutterConfig}


def _positive(cfg: Any, *names: str) -> None:
    section = type(cfg).__name__.replace("Config", "").lower()
    for n in names:
        v = getattr(cfg, n)
        if not v > 0:
            raise ConfigError(f"{section}.{n} must be positive, got {v!r}")


def _choice(cfg: Any, name: str, options: tuple[str, ...]) -> None:
    v = getattr(cfg, name)
    if v not in options:
        section = type(cfg).__name__.replace("Config", "").lower()
        raise ConfigError(f"{section}.{name}={v!r} is not one of {', '.join(options)}")


def config_dir() -> Path:
    """Folder of the YAML defaults: the source checkout's ``configs/``, else the installed copy."""
    here = Path(__file__).resolve().parent.parent / "configs"
    if here.is_dir():
        return here
    installed = Path(sys.prefix) / "share" / "dyngrasp" / "configs"
    if installed.is_dir():
        return installed
    raise FileNotFoundError(f"cannot find the dyngrasp configs folder (looked in {here} and {installed})")


def _coerce(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return _from_dict(tp, value, where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {value!r}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, where) for v in value)
        if len(value) != len(args):
            raise ConfigError(f"{where} must have {len(args)} entries, got {len(value)}")
        return tuple(_coerce(a, v, where) for a, v in zip(args, value))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        if value != value:
            raise ConfigError(f"{where} is NaN")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return int(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    return value


def _from_dict(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ConfigError(f"unknown key(s) {', '.join(map(repr, unknown))} in {where}; valid keys: {', '.join(names)}")
    missing = [n for n in names if n not in data]
    if missing:
        raise ConfigError(f"{where} is missing {', '.join(missing)}")
    return cls(**{n: _coerce(hints[n], data[n], f"{where}.{n}") for n in names})


def _deep_merge(base: dict, over: dict, where: str) -> dict:
    out = dict(base)
    for k, v in over.items():
        if k not in base:
            raise ConfigError(f"unknown key {k!r} in {where}; valid keys: {', '.join(sorted(base))}")
        if isinstance(base[k], dict):
            if not isinstance(v, dict):
                raise ConfigError(f"{where}.{k} must be a mapping, got {v!r}")
            out[k] = _deep_merge(base[k], v, f"{where}.{k}")
        else:
            out[k] = v
    return out


def _check_plain(value: Any, where: str) -> None:
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where} must be plain JSON-serialisable data ({e})") from None


def load_config(scene: str, overrides: dict | None = None) -> EnvConfig:
    """Defaults from ``configs/<scene>.yaml`` deep-merged with ``overrides`` (the env kwargs), validated."""
    path = config_dir() / f"{scene}.yaml"
    raw = yaml.safe_load(path.read_text())
    overrides = dict(overrides or {})
    _check_plain(overrides, f"{scene} env kwargs")
    merged = _deep_merge(raw, overrides, f"{scene} env kwargs")
    section = SCENE_SECTIONS[scene]
    data = {k: v for k, v in merged.items() if k != scene}
    data["scene"] = _from_dict(section, merged[scene], scene)
    cfg = EnvConfig(
        obs_mode=_coerce(str, data["obs_mode"], "obs_mode"),
        objects=_coerce(str, data["objects"], "objects"),
        sim=_from_dict(SimConfig, data["sim"], "sim"),
        robot=_from_dict(RobotConfig, data["robot"], "robot"),
        camera=_from_dict(CameraConfig, data["camera"], "camera"),
        task=_from_dict(TaskConfig, data["task"], "task"),
        scene=data["scene"],
    )
    cfg.validate()
    return cfg
