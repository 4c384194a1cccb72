"""Batch generation of object labels into the cache (``dyngrasp labels build``), resumable."""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from dataclasses import replace
from typing import Any

from ..grippers import PANDA, GripperSpec

__all__ = ["build_labels", "gripper_with_width"]


def gripper_with_width(width: float | None) -> GripperSpec:
    """The Panda geometry with another maximum opening (m); ``None`` = Panda as is."""
    if width is None or abs(width - PANDA.max_width) < 1e-12:
        return PANDA
    return replace(PANDA, name=f"panda_w{width:g}", max_width=float(width))


def _resolve(source: str, limit: int | None) -> list[Any]:
    from ..objects import SPLITS, catalogue, object_names

    items: list[Any] = object_names(source) if source in SPLITS else catalogue(source)
    return items[:limit] if limit else items


def _one(job: tuple[Any, GripperSpec, str | None]) -> dict[str, Any]:
    obj, gripper, cache_dir = job
    from .object_labels import cached_path, object_labels

    name = obj if isinstance(obj, str) else obj.name
    try:
        if cached_path(obj, gripper, cache_dir).exists():
            return dict(name=name, cached=True, seconds=0.0, kept=None, error=None)
        t0 = time.perf_counter()
        lab = object_labels(obj, gripper, cache_dir)
        return dict(name=name, cached=False, seconds=time.perf_counter() - t0, kept=len(lab),
                    points=lab.counts.get("points"), source=lab.source, error=None)
    except Exception as e:  # report and go on with the other objects
        return dict(name=name, cached=False, seconds=0.0, kept=None, error=f"{type(e).__name__}: {e}")


def build_labels(source: str = "seen", gripper: GripperSpec = PANDA, limit: int | None = None,
                 cache_dir: str | os.PathLike | None = None, workers: int = 2, progress: bool = True) -> dict[str, Any]:
    """Generate and cache the labels of every object of a split (or a folder path), skipping
    cached ones. Returns a summary: counts, wall time, seconds per built object (mean compute
    time and wall time / built), objects per second, and the errors."""
    items = _resolve(source, limit)
    cd = None if cache_dir is None else str(cache_dir)
    jobs = [(o, gripper, cd) for o in items]
    results: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="labels", unit="obj")
    try:
        if workers <= 1 or len(jobs) <= 1:
            for j in jobs:
                results.append(_one(j))
                if bar:
                    bar.update(1)
        else:
            with mp.get_context("fork").Pool(workers) as pool:
                for r in pool.imap_unordered(_one, jobs):
                    results.append(r)
                    if bar:
                        bar.update(1)
                        bar.set_postfix_str(r["name"])
    finally:
        if bar:
            bar.close()
    wall = time.perf_counter() - t0
    built = [r for r in results if not r["cached"] and r["error"] is None]
    n_built = len(built)
    return dict(
        source=source, gripper=gripper.name, gripper_key=gripper.key(), objects=len(results), built=n_built,
        cached=sum(r["cached"] for r in results), errors=[(r["name"], r["error"]) for r in results if r["error"]],
        wall_s=wall, workers=workers,
        s_per_object_compute=(sum(r["seconds"] for r in built) / n_built) if n_built else None,
        s_per_object_wall=(wall / n_built) if n_built else None,
        objects_per_s=(n_built / wall) if n_built and wall > 0 else None,
        results=results,
    )
