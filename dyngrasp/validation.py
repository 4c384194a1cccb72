"""Checks of the closed-loop stages' inputs: finite vectors of a given length and workspace boxes. Each raises
``ValueError`` naming what was wrong, so that bad input is never a silent wrong answer."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["finite_vector", "workspace_box"]


def finite_vector(x: Any, n: int, what: str) -> np.ndarray:
    """``x`` as a float64 (n,) array (a copy); raises ``ValueError`` for another shape or a non-finite entry."""
    a = np.array(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{what} must have shape ({n},), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{what} must be finite, got {a.tolist()}")
    return a


def workspace_box(workspace: Any) -> tuple[np.ndarray, np.ndarray]:
    """A workspace box ``(lo, hi)`` (world frame, m) as two (3,) arrays with lo <= hi on every axis."""
    try:
        lo, hi = workspace
    except (TypeError, ValueError):
        raise ValueError(f"workspace must be a (lo, hi) pair of (3,) corners, got {workspace!r}") from None
    lo, hi = finite_vector(lo, 3, "workspace lo"), finite_vector(hi, 3, "workspace hi")
    if np.any(lo > hi):
        raise ValueError(f"workspace lo {lo.tolist()} must be <= hi {hi.tolist()} on every axis")
    return lo, hi
