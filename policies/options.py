"""The options of each policy as a typed dataclass (``dyngrasp bench --policy-arg NAME=VALUE``).

Kept apart from the policies themselves so that the registry (:mod:`policies`) can list and check options
without importing a policy's dependencies. Values are checked by :func:`dyngrasp.registry.parse_options`
against each field's type and its ``range`` / ``choices`` metadata.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from dyngrasp.panda import MAX_OPENING

__all__ = ["ExpertOptions", "ClosedLoopOptions", "PREGRASP_HEIGHT", "PRIVILEGED_TIERS"]

PREGRASP_HEIGHT = 0.10  # m: the pre-grasp lies this far back along the approach from the grasp


@dataclass(frozen=True)
class ExpertOptions:
    """:class:`~policies.expert.ExpertPolicy`. grasp_source: ``oracle`` (the ground-truth labels' executable
    grasps; meets every scene's target over 50 episodes) or ``planner`` (the earlier top-down planner);
    max_tilt_deg: the largest tilt of an oracle grasp's approach from straight down."""

    grasp_source: Literal["oracle", "planner"] = "oracle"
    max_tilt_deg: float = field(default=20.0, metadata={"range": (0.0, 60.0), "help": "deg"})


#: the closed loop's perception tiers that read ground truth from ``info`` (the others see only the observation)
PRIVILEGED_TIERS = ("oracle", "noisy_oracle")


def _f(default: Any, lo: float, hi: float, help: str) -> Any:
    return field(default=default, metadata={"range": (lo, hi), "help": help})


@dataclass(frozen=True)
class ClosedLoopOptions:
    """:class:`~policies.closed_loop.ClosedLoopPolicy` (its module docstring says what each option does).

    detector: the perception tier: ``oracle`` / ``noisy_oracle`` (privileged: ground truth from ``info``) or a
    non-privileged name of :data:`dyngrasp.detection.registry.DETECTORS` (``rngnet``, ``heuristic``, ``cgn``,
    ``random``); detector_options: its options (rngnet's ``checkpoint`` defaults to the loop's ``panda``,
    :data:`policies.closed_loop.LOOP_RNGNET_CHECKPOINT`, not the detector's ``panda-kd``); num_centers: rngnet's
    patches per frame. loop: ``staged``
    (tracker, selector, controller, pre-grasp and descent) or ``algorithm1`` (the seed paper's loop). tracker /
    selector / controller: registry names (None: the loop's default: kalman / best / ruckig for staged, none /
    greedy / p for algorithm1), with their options dicts. latency: ``auto``, ``measured`` or seconds of compute
    per detection (:mod:`dyngrasp.latency`). The ``noise_*``, ``miss_rate``, ``false_positive_rate`` and
    ``sensor_latency`` options are the noisy oracle's (:class:`dyngrasp.privileged.NoiseOptions`)."""

    detector: str = "rngnet"
    loop: Literal["staged", "algorithm1"] = "staged"
    tracker: str | None = None
    tracker_options: dict[str, Any] | None = None
    selector: str | None = None
    selector_options: dict[str, Any] | None = None
    controller: str | None = None
    controller_options: dict[str, Any] | None = None
    latency: str | float = field(default="auto", metadata={"help": "auto | measured | seconds per detection"})
    detect_every: int = field(default=2, metadata={"range": (1, 100), "help": "control steps between detections"})
    num_centers: int | None = field(default=None, metadata={"range": (1, 4096)})
    detector_options: dict[str, Any] | None = None
    max_candidates: int = field(default=8, metadata={"range": (1, 1000), "help": "best-scored candidates per "
                                                      "detection passed to the tracker"})
    mask: Literal["auto", "foreground", "workspace"] = "auto"
    clearance_check: bool = field(default=True, metadata={"help": "rgbd tiers: drop grasps whose open hand or "
                                                          "approach corridor holds observed points "
                                                          "(dyngrasp.perception.ClearanceOptions)"})
    denoise: Literal["auto", "never"] = field(default="auto", metadata={
        "help": "rgbd tiers: filter the depth (median + bilateral) when its estimated noise is 1 mm or more "
                "before the mask and the clearance test (auto), or never (dyngrasp.depth_filter)"})
    exclude_skin: bool | None = field(default=None, metadata={
        "help": "rgbd tiers: leave skin-coloured pixels (a giver's hand) out of the detector's mask "
                "(dyngrasp.perception.skin_pixels); None: on where the scene description says a giver's hand is "
                "there (the handover: 10/20 against 6/20 on tuning seeds 100-119, collisions 2 against 7)"})
    max_tilt_deg: float = _f(35.0, 0.0, 60.0, "deg: steepest approach tilt from straight down")
    oracle_max_tilt_deg: float = _f(20.0, 0.0, 60.0, "deg: the same for the oracle tiers' ground-truth grasps")
    max_width: float = _f(MAX_OPENING, 0.01, MAX_OPENING, "m")
    fg_height: float = _f(0.008, 0.0, 0.05, "m")
    workspace_margin: float = _f(0.03, 0.0, 0.2, "m")
    max_height: float = _f(0.3, 0.05, 0.6, "m")
    track_radius: float = _f(0.08, 0.03, 0.3, "m: the mask around the target while it is tracked (rgbd tiers)")
    lock_dist: float | None = _f(None, 0.0, PREGRASP_HEIGHT, "m: no more detections this close to the grasp "
                                 "(None: the tier's default: rgbd tiers none during the descent, which follows "
                                 "the prediction, since their frames would see the hand; the oracle tiers 0, "
                                 "their ground truth does not)")
    extra_depth: float = _f(0.01, 0.0, 0.04, "m: rgbd tiers' grasps go this much deeper along the approach")
    empty_width: float = _f(0.004, 0.0, 0.02, "m: a closed hand narrower than this holds nothing")
    min_dis: float = _f(0.05, 0.005, 0.5, "m: algorithm1's distance at which it stops tracking and grasps")
    noise_position: float = _f(0.005, 0.0, 1.0, "m, per axis (noisy_oracle)")
    noise_rotation_deg: float = _f(5.0, 0.0, 180.0, "deg (noisy_oracle)")
    miss_rate: float = _f(0.1, 0.0, 1.0, "each candidate dropped per frame (noisy_oracle)")
    false_positive_rate: float = _f(0.2, 0.0, 100.0, "spurious candidates per frame, mean (noisy_oracle)")
    sensor_latency: float = _f(0.03, 0.0, 10.0, "s from capture to the detector (noisy_oracle)")

    def __post_init__(self) -> None:
        lat = self.latency
        if isinstance(lat, str):
            if lat not in ("auto", "measured"):
                try:
                    lat = float(lat)
                except ValueError:
                    raise ValueError(f"latency must be auto, measured or seconds >= 0, got {self.latency!r}") from None
                object.__setattr__(self, "latency", lat)
        if not isinstance(lat, str) and not (lat >= 0 and lat < float("inf")):
            raise ValueError(f"latency must be auto, measured or a finite number of seconds >= 0, got {lat!r}")
