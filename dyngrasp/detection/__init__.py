"""Grasp detectors: the :class:`GraspDetector` protocol and its implementations."""

from .base import GraspDetector
from .oracle import OracleDetector

__all__ = ["GraspDetector", "OracleDetector"]

# baselines of the AP benchmark (dyngrasp.evaluation.ap)
from .heuristic import HeuristicDetector  # noqa: E402
from .random_detector import RandomDetector  # noqa: E402

__all__ += ["HeuristicDetector", "RandomDetector"]

from .hand_filter import HandFilter  # noqa: E402

__all__ += ["HandFilter"]
