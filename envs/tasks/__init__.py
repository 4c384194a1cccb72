"""One module per scene: what is spawned, how it moves, and how it is judged."""

from .base import FAILURES, GraspMonitor, Task
from .clutter import ClutterTask
from .conveyor import ConveyorTask
from .handover import HandoverTask

TASKS: dict[str, type[Task]] = {"conveyor": ConveyorTask, "handover": HandoverTask, "clutter": ClutterTask}

__all__ = ["TASKS", "Task", "GraspMonitor", "FAILURES", "ConveyorTask", "HandoverTask", "ClutterTask"]
