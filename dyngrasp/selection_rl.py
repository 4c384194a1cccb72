"""A learnt selector: a Stable-Baselines3 policy behind the :class:`~dyngrasp.selection.Selector` protocol, and the
observation, action mask and decision clock it shares with its training env (``policies.selection_env``,
``GraspSelect-v0``). Simulator-free; torch and sb3-contrib are imported only when a model is loaded.

**Decisions.** The select stage runs every control step while the loop has not committed to a descent. A learnt
selector decides (:meth:`SelectionObserver.due`) when some slot holds a feasible track and either
``decision_interval`` s have passed since its last decision or the current target is gone or infeasible; between
decisions it keeps the current target. With no feasible track it selects nothing, as ``best`` does.

**Action.** ``Discrete(K + 1)``: slot j < K switches to (or stays on) the track in slot j of
:meth:`~dyngrasp.selection.SelectionInput.slot_ids` (by score, best first); K is "keep" the current target. The
mask (:meth:`SelectionObserver.observe`) allows the slots that hold a feasible track, and "keep" when there is a
current target that is feasible or has no feasible rival (so a decision always has a valid action).

**Observation** (float32, :data:`OBS_SIZE`, clipped to +-10): K rows of :data:`SLOT_FEATURES`, then
:data:`ROBOT_FEATURES`. Scores enter as ranks and as the gap to the best score in the slots, scaled by their
spread, so a policy trained on one detector's scores (the oracle's 1.1 - mu) reads another's (RNGNet's) alike.
"""

from __future__ import annotations

import json
import math
import zipfile
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .control import Limits
from .registry import OptionError
from .selection import (
    KEEP,
    RLSelectorOptions,
    Selection,
    SelectionInput,
    SelectorOptions,
    _Base,
    evaluate_tracks,
)

__all__ = ["RLSelectorOptions", "RLSelector", "SelectionObserver", "SLOT_FEATURES", "ROBOT_FEATURES", "obs_size",
           "load_model", "model_path", "DEFAULT_MODEL", "SelectorModelError"]

#: Per-slot columns: EE target minus EE (m), track velocity (m/s), approach tilt (rad), width (m), score rank
#: (slot / K), score gap to the best slot over the slots' spread (<= 0), time to intercept over the horizon,
#: clearance over its cap, reach margin (m: the EE target's distance inside [reach_min, reach_max], negative
#: outside), track age (log1p of updates) and hits (log1p), failures remembered near it, whether it is the current
#: target, whether it is feasible, whether the slot holds a track.
SLOT_FEATURES = ("dx", "dy", "dz", "vx", "vy", "vz", "tilt", "width", "rank", "score_gap", "intercept_time",
                 "clearance", "reach_margin", "log_age", "log_hits", "near_failures", "is_current", "feasible",
                 "present")
#: Robot and loop columns: EE position (m, world), EE velocity (m/s), gripper opening (m), whether there is a
#: current target (the approach phase; else search), the seconds since the last decision (capped at 5), the
#: number of tracks over K.
ROBOT_FEATURES = ("ee_x", "ee_y", "ee_z", "ee_vx", "ee_vy", "ee_vz", "gripper", "has_target", "since_decision",
                  "n_tracks")
_CLIP = 10.0
#: the shipped selector (``selector=rl`` without a path): the zip and its JSON card
DEFAULT_MODEL = "selector_conveyor.zip"


class SelectorModelError(OptionError):
    """A selector model that is missing, not an SB3 zip, or built for another observation or action size."""


def obs_size(k: int) -> int:
    """Length of the observation for ``k`` slots."""
    return k * len(SLOT_FEATURES) + len(ROBOT_FEATURES)


class SelectionObserver:
    """Observation, action mask and decision clock of a learnt selector (module docstring), over the checks of
    ``selector`` (a :class:`~dyngrasp.selection._Base`: its options, limits, workspace and failure memory)."""

    def __init__(self, selector: _Base, k: int, decision_interval: float) -> None:
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise ValueError(f"k must be an int >= 1, got {k!r}")
        if not math.isfinite(decision_interval) or decision_interval < 0:
            raise ValueError(f"decision_interval must be >= 0 s, got {decision_interval!r}")
        self.selector, self.k, self.interval = selector, k, float(decision_interval)
        self.reset()

    def reset(self) -> None:
        self.last_decision = -math.inf
        self.current_feasible = False

    def observe(self, inp: SelectionInput) -> tuple[np.ndarray, np.ndarray]:
        """(observation (:func:`obs_size`,) float32, mask (K + 1,) bool) at ``inp``."""
        s, k = self.selector, self.k
        o: SelectorOptions = s.options
        evs = {e.id: e for e in evaluate_tracks(inp, o, limits=s.limits, workspace=s.workspace, memory=s.memory)}
        ids = inp.slot_ids(k)
        rows = np.zeros((k, len(SLOT_FEATURES)), np.float64)
        mask = np.zeros(k + 1, bool)
        ee = np.asarray(inp.robot.ee_position, float)
        scores = np.array([float(inp.track(i).score) for i in ids]) if ids else np.zeros(0)
        spread = float(scores.max() - scores.min()) if len(scores) > 1 else 0.0
        for j, i in enumerate(ids):
            e, tr = evs[i], inp.track(i)
            it = e.intercept_time if math.isfinite(e.intercept_time) else o.horizon
            r = float(np.linalg.norm(e.ee_target[:2]))
            gap = (float(tr.score) - float(scores.max())) / spread if spread > 1e-9 else 0.0
            rows[j] = [*(e.ee_target - ee), *tr.velocity, e.tilt, tr.width, j / k, gap, min(it, o.horizon) / o.horizon,
                       e.clearance / o.clearance_cap, min(r - o.reach_min, o.reach_max - r), math.log1p(tr.age),
                       math.log1p(tr.hits), min(e.near_failures, 3), float(i == inp.current), float(e.feasible), 1.0]
            mask[j] = e.feasible
        cur = evs.get(inp.current) if inp.current is not None else None
        self.current_feasible = cur is not None and cur.feasible
        mask[k] = cur is not None and (cur.feasible or not mask[:k].any())
        v = inp.ee_velocity if inp.ee_velocity is not None else np.zeros(3)
        since = min(inp.t - self.last_decision, 5.0) if math.isfinite(self.last_decision) else 5.0
        robot = [*ee, *v, float(inp.robot.width), float(cur is not None), since, len(inp.tracks) / k]
        obs = np.clip(np.concatenate([rows.ravel(), robot]), -_CLIP, _CLIP).astype(np.float32)
        return obs, mask

    def due(self, inp: SelectionInput, mask: np.ndarray) -> bool:
        """Whether a decision is due at ``inp`` with its ``mask`` (module docstring; "keep" is masked out without a
        current target, or when it is infeasible and another slot is feasible)."""
        if not mask[: self.k].any():
            return False
        if not mask[self.k]:  # no current target, or it became infeasible
            return True
        return inp.t - self.last_decision >= self.interval - 1e-9

    def between(self, inp: SelectionInput) -> Selection:
        """The selection between decisions: keep the current target while it is feasible (as of the last
        :meth:`observe`), else nothing."""
        if inp.has_current and self.current_feasible:
            return Selection(KEEP, "rl: between decisions, keep")
        return Selection(None, "rl: no feasible track")

    def decide(self, action: Any, inp: SelectionInput, mask: np.ndarray) -> Selection:
        """The selection of ``action`` (checked against ``mask``), stamped as a decision at ``inp.t``."""
        self.last_decision = inp.t
        return Selection.from_action(action, inp, self.k, mask)


def model_path(path: str | Path) -> Path:
    """The file of a selector model option: ``default`` is the shipped :data:`DEFAULT_MODEL`."""
    if str(path) == "default":
        return Path(str(resources.files("dyngrasp") / "selectors" / DEFAULT_MODEL))
    return Path(path)


def load_model(path: str | Path, k: int) -> Any:
    """The MaskablePPO model at ``path`` (``default``: the shipped one), checked against ``k`` slots. A missing
    file, a file that is not an SB3 zip, or a model of another size raises :class:`SelectorModelError`."""
    p = model_path(path)
    if not p.is_file():
        raise SelectorModelError(f"selector model {str(p)!r} does not exist (train one with `dyngrasp "
                                 "train-selector`, or pass selector=score)")
    if not zipfile.is_zipfile(p):
        raise SelectorModelError(f"selector model {str(p)!r} is not an SB3 zip (corrupt or another format)")
    try:
        from sb3_contrib import MaskablePPO
    except ImportError as e:  # pragma: no cover - the sb3 extra is part of `make` installs
        raise SelectorModelError("selector=rl needs sb3-contrib: pip install -e '.[sb3]'") from e
    try:
        model = MaskablePPO.load(str(p), device="cpu")
    except Exception as e:  # noqa: BLE001 - SB3 raises many kinds on a damaged archive
        raise SelectorModelError(f"selector model {str(p)!r} could not be loaded: {type(e).__name__}: {e}") from None
    n_obs, n_act = model.observation_space.shape, getattr(model.action_space, "n", None)
    if n_obs != (obs_size(k),) or n_act != k + 1:
        raise SelectorModelError(f"selector model {str(p)!r} takes observations {n_obs} and {n_act} actions; "
                                 f"k={k} slots need ({obs_size(k)},) and {k + 1}")
    return model


def model_card(path: str | Path) -> dict[str, Any] | None:
    """The JSON card beside a model zip (``X.zip`` -> ``X.json``), or None."""
    card = model_path(path).with_suffix(".json")
    return json.loads(card.read_text()) if card.is_file() else None


class RLSelector(_Base):
    """``rl``: a MaskablePPO policy picks among the candidate slots at each decision (module docstring). Context
    as the other selectors: ``limits`` and ``workspace``."""

    def __init__(self, options: RLSelectorOptions | None = None, *, limits: Limits | None = None,
                 workspace: Any = None) -> None:
        o = options if options is not None else RLSelectorOptions()
        if not isinstance(o, RLSelectorOptions):
            raise TypeError(f"options must be RLSelectorOptions, got {type(o).__name__}")
        self.model = load_model(o.path, o.k)
        self.card = model_card(o.path)
        self.observer: SelectionObserver | None = None
        super().__init__(o, limits=limits, workspace=workspace)
        self.observer = SelectionObserver(self, o.k, o.decision_interval)

    def reset(self) -> None:
        super().reset()
        if self.observer is not None:
            self.observer.reset()

    def resolved(self) -> dict[str, Any]:
        card = {k: self.card[k] for k in ("command", "timesteps", "scene", "detector") if k in self.card} \
            if self.card else None
        return {**super().resolved(), "model": str(model_path(self.options.path)), "card": card}

    def select(self, inp: SelectionInput) -> Selection:
        self._start(inp)
        obs, mask = self.observer.observe(inp)
        if not self.observer.due(inp, mask):
            return self.observer.between(inp)
        action, _ = self.model.predict(obs, action_masks=mask, deterministic=self.options.deterministic)
        return self.observer.decide(action, inp, mask)

