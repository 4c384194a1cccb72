"""The options of each policy as a typed dataclass (``dyngrasp bench --policy-arg NAME=VALUE``).

Kept apart from the policies themselves so that the registry (:mod:`policies`) can list and check options
without importing a policy's dependencies. Values are checked by :func:`dyngrasp.registry.parse_options`
against each field's type and its ``range`` / ``choices`` metadata.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from dyngrasp.panda import MAX_OPENING

__all__ = ["ExpertOptions", "ClosedLoopOptions", "PREGRASP_HEIGHT"]

PREGRASP_HEIGHT = 0.10  # m: the pre-grasp lies this far back along the approach from the grasp


@dataclass(frozen=True)
class ExpertOptions:
    """:class:`~policies.expert.ExpertPolicy`. grasp_source: ``oracle`` (the ground-truth labels' executable
    grasps; meets every scene's target over 50 episodes) or ``planner`` (the earlier top-down planner);
    max_tilt_deg: the largest tilt of an oracle grasp's approach from straight down."""

    grasp_source: Literal["oracle", "planner"] = "oracle"
    max_tilt_deg: float = field(default=20.0, metadata={"range": (0.0, 60.0), "help": "deg"})


@dataclass(frozen=True)
class ClosedLoopOptions:
    """:class:`~policies.closed_loop.ClosedLoopPolicy` (its module docstring says what each option does).
    detector: a non-privileged name of :data:`dyngrasp.detection.registry.DETECTORS`; detector_options: its
    options; num_centers: rngnet's patches per frame (a short form of ``detector_options``)."""

    detector: str = "rngnet"
    detect_every: int = field(default=4, metadata={"range": (1, 100), "help": "control steps between detections"})
    num_centers: int | None = field(default=None, metadata={"range": (1, 4096)})
    detector_options: dict[str, Any] | None = None
    mask: Literal["auto", "foreground", "workspace"] = "auto"
    max_tilt_deg: float = field(default=35.0, metadata={"range": (0.0, 60.0), "help": "deg"})
    max_width: float = field(default=MAX_OPENING, metadata={"range": (0.01, MAX_OPENING), "help": "m"})
    fg_height: float = field(default=0.008, metadata={"range": (0.0, 0.05), "help": "m"})
    workspace_margin: float = field(default=0.03, metadata={"range": (0.0, 0.2), "help": "m"})
    max_height: float = field(default=0.3, metadata={"range": (0.05, 0.6), "help": "m"})
    track_radius: float = field(default=0.08, metadata={"range": (0.03, 0.3), "help": "m"})
    assoc_dist: float = field(default=0.04, metadata={"range": (0.005, 0.2), "help": "m"})
    lock_dist: float = field(default=0.04, metadata={"range": (0.0, PREGRASP_HEIGHT), "help": "m"})
    extra_depth: float = field(default=0.01, metadata={"range": (0.0, 0.04), "help": "m"})
    feedforward: bool | Literal["auto"] = "auto"
    empty_width: float = field(default=0.004, metadata={"range": (0.0, 0.02), "help": "m"})
