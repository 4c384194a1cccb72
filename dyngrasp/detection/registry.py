"""The detector registry: every grasp detector by name, with its options as a typed dataclass.

    from dyngrasp.detection.registry import DETECTORS, make_detector
    det = make_detector("rngnet", {"checkpoint": "panda-kd", "num_centers": 64}, seed=0)

Each detector is imported only when it is made (rngnet and cgn load torch). ``privileged`` detectors (the
oracle) need ground-truth object poses through ``set_scene``. ``threads`` = None leaves torch's thread count
as the caller pinned it (the composition root pins one count per worker, ``dyngrasp bench --threads``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from ..registry import OptionError, Registry, resolved_config

__all__ = ["DETECTORS", "make_detector", "detector_config", "OracleOptions", "RandomOptions", "HeuristicOptions",
           "RNGNetOptions", "CGNOptions", "OptionError"]

DETECTORS: Registry[Any] = Registry("detector")

_N = {"range": (1, 100_000)}


@dataclass(frozen=True)
class OracleOptions:
    """:class:`~dyngrasp.detection.oracle.OracleDetector`: ground-truth grasps, optionally degraded."""

    top_k: int | None = field(default=None, metadata={"range": (1, 100_000), "help": "keep the best K"})
    translation_noise: float = field(default=0.0, metadata={"range": (0.0, 1.0), "help": "m, std per coordinate"})
    rotation_noise_deg: float = field(default=0.0, metadata={"range": (0.0, 180.0), "help": "deg, std"})
    miss_rate: float = field(default=0.0, metadata={"range": (0.0, 1.0), "help": "each grasp dropped"})
    miss_object_rate: float = field(default=0.0, metadata={"range": (0.0, 1.0), "help": "each object dropped"})
    hand_check: bool = field(default=True, metadata={"help": "drop grasps whose Franka hand collides"})


@dataclass(frozen=True)
class RandomOptions:
    """:class:`~dyngrasp.detection.random_detector.RandomDetector`: random grasps on the observed points."""

    num_grasps: int = field(default=300, metadata={"range": (0, 100_000)})
    max_tilt_deg: float = field(default=60.0, metadata={"range": (0.0, 90.0)})
    max_offset: float = field(default=0.02, metadata={"range": (0.0, 0.5), "help": "m"})


@dataclass(frozen=True)
class HeuristicOptions:
    """:class:`~dyngrasp.detection.heuristic.HeuristicDetector`: antipodal and one-sided grasps on the cloud."""

    num_samples: int = field(default=1500, metadata=_N)
    voxel: float = field(default=0.004, metadata={"range": (0.0005, 0.05), "help": "m"})
    max_angle_deg: float = field(default=30.0, metadata={"range": (0.0, 90.0)})
    max_grasps: int = field(default=200, metadata=_N)
    plane_thresh: float = field(default=0.005, metadata={"range": (0.0, 0.1), "help": "m"})


@dataclass(frozen=True)
class RNGNetOptions:
    """:class:`~dyngrasp.rngnet.detector.RNGNetDetector` (see its docstring for each option)."""

    checkpoint: str | None = field(default=None, metadata={"help": "model.pt or panda | panda-kd | panda-fast-64"})
    num_centers: int = field(default=48, metadata={"range": (1, 4096), "help": "patches per frame"})
    patch_size: int | None = field(default=None, metadata={"range": (8, 512), "help": "S (None: the checkpoint's)"})
    center_mode: Literal["auto", "uniform", "fps", "heatmap"] = "auto"
    top_k: int = field(default=10, metadata={"range": (1, 1000), "help": "anchor cells per patch"})
    collision_check: bool = True
    nms: bool = True
    heatmap: str | None = field(default=None, metadata={"help": "center_mode=heatmap: heatmap.pt or panda"})
    backend: str = field(default="auto", metadata={"help": "auto | eager | channels-last | bf16 | torchscript | "
                                                           "torchscript-bf16 | onnx | onnx-int8"})
    max_grasps: int | None = field(default=300, metadata=_N)
    denoise: str | float = field(default="auto", metadata={"help": "auto | off | noise sigma (m)"})
    width_margin: float | None = field(default=None, metadata={"range": (0.0, 0.05), "help": "m"})
    grasp_depth: float | None = field(default=None, metadata={"range": (1e-4, 0.1), "help": "m"})
    threads: int | None = field(default=None, metadata={"range": (1, 256), "help": "torch threads (None: as pinned)"})


@dataclass(frozen=True)
class CGNOptions:
    """:class:`~dyngrasp.detection.cgn.CGNDetector` (Contact-GraspNet; the optional extra ``cgn``)."""

    num_points: int = field(default=20000, metadata=_N)
    width_mode: Literal["open", "predicted"] = "open"
    collision_check: bool = False
    max_grasps: int | None = field(default=None, metadata=_N)
    threads: int | None = field(default=None, metadata={"range": (1, 256), "help": "torch threads (None: as pinned)"})
    checkpoint: str | None = None


def _oracle(o: OracleOptions, seed: int = 0) -> Any:
    from .oracle import OracleDetector

    return OracleDetector(seed=seed, **asdict(o))


def _random(o: RandomOptions, seed: int = 0) -> Any:
    from .random_detector import RandomDetector

    return RandomDetector(seed=seed, **asdict(o))


def _heuristic(o: HeuristicOptions, seed: int = 0) -> Any:
    from .heuristic import HeuristicDetector

    return HeuristicDetector(seed=seed, **asdict(o))


def _rngnet(o: RNGNetOptions, seed: int = 0) -> Any:
    from ..rngnet.detector import RNGNetDetector

    return RNGNetDetector(seed=seed, **asdict(o))


def _cgn(o: CGNOptions, seed: int = 0) -> Any:
    from .cgn import CGNDetector

    return CGNDetector(seed=seed, **asdict(o))


DETECTORS.register("oracle", OracleOptions, _oracle, "ground-truth grasps (privileged)", privileged=True)
DETECTORS.register("random", RandomOptions, _random, "random grasps (chance level)")
DETECTORS.register("heuristic", HeuristicOptions, _heuristic, "geometric antipodal heuristic")
DETECTORS.register("rngnet", RNGNetOptions, _rngnet, "RNGNet (the seed paper's detector)")
DETECTORS.register("cgn", CGNOptions, _cgn, "Contact-GraspNet baseline (extra cgn)")


def make_detector(name: str, options: dict[str, Any] | Any | None = None, seed: int = 0) -> Any:
    """The detector ``name`` built from ``options`` (a mapping or its options dataclass). Unknown names, unknown
    options and bad values raise :class:`~dyngrasp.registry.OptionError` (a ``ValueError``)."""
    return DETECTORS.make(name, options, seed=seed)


def detector_config(name: str, detector: Any, options: dict[str, Any] | Any | None = None) -> dict[str, Any]:
    """The resolved configuration of a made detector (its options and what it chose), JSON-able."""
    return resolved_config(name, DETECTORS.options(name, options), detector)

