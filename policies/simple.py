"""Baseline policies that need no model: uniform random and idle (zero) actions."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["Policy", "RandomPolicy", "IdlePolicy"]


@runtime_checkable
class Policy(Protocol):
    """What :func:`policies.make_policy` returns: ``reset`` once per episode, ``act`` every control step."""

    def reset(self, obs: dict, info: dict) -> None: ...

    def act(self, obs: dict, info: dict) -> np.ndarray: ...


def _bounds(action_space: Any) -> tuple[np.ndarray, np.ndarray]:
    low = np.asarray(action_space.low, dtype=np.float64)
    high = np.asarray(action_space.high, dtype=np.float64)
    return low, high


class RandomPolicy:
    """Uniform random actions within the action space's bounds, from a seeded generator.

    ``seed(s)`` restarts the generator (the benchmark calls it per episode so that an
    episode's actions depend only on its seed).
    """

    def __init__(self, action_space: Any, seed: int | None = None) -> None:
        self.low, self.high = _bounds(action_space)
        self.rng = np.random.default_rng(seed)

    def seed(self, seed: int | None) -> None:
        """Restart the generator from ``seed``."""
        self.rng = np.random.default_rng(seed)

    def reset(self, obs: dict, info: dict) -> None:
        """Nothing to reset (the generator runs on across episodes unless reseeded)."""

    def act(self, obs: dict, info: dict) -> np.ndarray:
        return self.rng.uniform(self.low, self.high).astype(np.float32)


class IdlePolicy:
    """All-zero actions: the arm holds still and the gripper stays open."""

    def __init__(self, action_space: Any) -> None:
        self.shape = tuple(action_space.shape)

    def reset(self, obs: dict, info: dict) -> None:
        """Nothing to reset."""

    def act(self, obs: dict, info: dict) -> np.ndarray:
        return np.zeros(self.shape, dtype=np.float32)
