"""The scene sources of the composition root: where :func:`dyngrasp.evaluation.runner.eval_split` gets its test
scenes from (:class:`~dyngrasp.evaluation.runner.SceneSource`).

:class:`CachedTestScenes` is the offline test set of :mod:`envs.datasets`: ClutterGrasp-v0 scenes built on first
use and cached as ``.npz`` under ``root`` (default ``$DYNGRASP_CACHE`` or the user cache), keyed by the scene
fingerprint; with ``objects`` the scenes of a user's folder of objects, keyed by the folder's content hash too.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

__all__ = ["CachedTestScenes"]


@dataclass(frozen=True)
class CachedTestScenes:
    """The test splits ``seen``, ``similar``, ``novel`` (``all`` = the three) and the validation split ``val`` of
    :class:`envs.datasets.TestSet`, rendered from ``views`` cameras at ``width`` x ``height``; with ``objects`` (a
    folder of ``.urdf``/``.obj`` files) the one split ``user`` of scenes drawn from that folder."""

    root: str | Path | None = None
    views: int = 4
    width: int = 640
    height: int = 360
    objects: str | None = None

    __test__ = False  # not a pytest test class

    def splits(self, split: str) -> tuple[str, ...]:
        from envs.datasets import TEST_SPLITS, USER_SPLIT, VAL_SPLIT

        if self.objects is not None:
            if split != USER_SPLIT:
                raise ValueError(f"the scenes of a folder of objects are split {USER_SPLIT!r}, not {split!r}")
            return (USER_SPLIT,)
        if split == "all":
            return tuple(TEST_SPLITS)
        if split not in (*TEST_SPLITS, VAL_SPLIT):
            raise ValueError(f"unknown split {split!r}; expected one of {', '.join(TEST_SPLITS)}, all, {VAL_SPLIT}")
        return (split,)

    def scene_set(self, split: str, scenes: int):
        from envs.datasets import TestSet

        return TestSet(split, root=self.root, scenes=scenes, views=self.views, width=self.width, height=self.height,
                       objects=self.objects)

    def family(self, name: str) -> str | None:
        """The shape family of a catalogue object (:func:`dyngrasp.objects.family_of`); ``None`` for a user folder's
        objects, which have no families."""
        if self.objects is not None:
            return None
        from ..objects import family_of

        return family_of(name)
