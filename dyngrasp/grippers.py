"""Parallel-jaw gripper geometry used by labels, evaluation and detectors.

All lengths in metres, in graspnetAPI's gripper frame: x = approach, y = closing,
z = finger height. A grasp point ``t`` sits ``depth`` behind the fingertips.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from .panda import MAX_OPENING

__all__ = ["GripperSpec", "PANDA", "GRASPNET_EVAL"]


@dataclass(frozen=True)
class GripperSpec:
    """A parallel gripper.

    max_width: largest opening between the finger pads.
    finger_width: finger thickness along the closing axis.
    finger_length: finger extent along the approach axis (from the palm to the tips).
    height: finger extent along the height axis.
    palm_depth: thickness of the palm plate behind the fingers (along the approach).
    w_ref: the reference width of the Normalized Grasp Space (RNGNet: 0.06 m for an 0.08 m-class gripper).
    """

    name: str
    max_width: float
    finger_width: float = 0.01
    finger_length: float = 0.06
    height: float = 0.02
    palm_depth: float = 0.02
    w_ref: float = 0.06

    def __post_init__(self) -> None:
        for f in ("max_width", "finger_width", "finger_length", "height", "palm_depth", "w_ref"):
            v = getattr(self, f)
            if not v > 0:
                raise ValueError(f"GripperSpec.{f} must be positive, got {v!r}")

    def scaled(self, factor: float, name: str | None = None) -> GripperSpec:
        """The same gripper with every length multiplied by ``factor``."""
        if not factor > 0:
            raise ValueError(f"scale factor must be positive, got {factor}")
        return replace(
            self, name=name or f"{self.name}x{factor:g}", max_width=self.max_width * factor,
            finger_width=self.finger_width * factor, finger_length=self.finger_length * factor,
            height=self.height * factor, palm_depth=self.palm_depth * factor, w_ref=self.w_ref * factor,
        )

    def key(self) -> str:
        """Stable text identifying the geometry (for cache keys)."""
        return (f"{self.max_width:.5f}-{self.finger_width:.5f}-{self.finger_length:.5f}-"
                f"{self.height:.5f}-{self.palm_depth:.5f}-{self.w_ref:.5f}")


#: Franka Emika Panda hand (:data:`dyngrasp.panda.MAX_OPENING`), fingers about 1 cm thick and 2 cm wide.
PANDA = GripperSpec(name="panda", max_width=MAX_OPENING)
#: The hard-coded gripper of graspnetAPI's evaluator (width clipped to 0.10 m).
GRASPNET_EVAL = GripperSpec(name="graspnet_eval", max_width=0.10)
