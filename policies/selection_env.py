"""``GraspSelect-v0``: the closed loop's select stage as a Gymnasium env, for RL grasp selection.

    import gymnasium as gym, policies  # policies registers GraspSelect-v0
    env = gym.make("GraspSelect-v0", scene="conveyor", detector="noisy_oracle", overrides={"conveyor": {"speed": 0.2}})

Each step is one decision of the select stage (:mod:`dyngrasp.selection_rl`: when it is due, the observation,
the ``Discrete(K + 1)`` action and its mask, the same as the ``rl`` selector's at deployment). Between decisions
the closed loop (``policies.closed_loop``, its tracker, controller and grasp phases; a scripted "keep" at its
select stage) runs the scene on its own, and it runs the whole attempt once it commits to a descent. The scene is
``ConveyorGrasp-v0``, ``HandoverGrasp-v0`` or ``ClutterGrasp-v0`` with ``overrides``; privileged tiers run it
with ``obs_mode=state`` (no rendering), the RGB-D tiers with images.

**Reward** (per step, summed over the control steps it covers): ``+1`` for each success (the scene's success; in
clutter each object removed), ``-collision_penalty`` (0.5) for a collision, a knock-off or a drop, and
``-time_cost`` (0.02) per second of sim time. A success also ends the conveyor and handover episodes.

``info`` holds the scene's info and ``heuristic_action``: the action the best-score selector (``score``) would
take at this decision, for behaviour cloning (``dyngrasp train-selector --init bc``).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dyngrasp.selection import Selection
from dyngrasp.selection_rl import SelectionObserver, obs_size

from .options import PRIVILEGED_TIERS

__all__ = ["GraspSelectEnv", "SCENES"]

SCENES = {"conveyor": "ConveyorGrasp-v0", "handover": "HandoverGrasp-v0", "clutter": "ClutterGrasp-v0"}
_FAIL_FLAGS = ("collision", "knocked_off", "dropped")


class GraspSelectEnv(gym.Env):
    """One select-stage decision per step (module docstring). ``scene``: a key of :data:`SCENES`; ``detector``:
    any tier of the closed loop; ``overrides``: the scene's config overrides; ``policy_options``: more options of
    the closed loop; ``k``: candidate slots; ``decision_interval`` (s); ``collision_penalty``, ``time_cost``:
    the reward's terms. A masked-out action (Gymnasium's checker samples any) is replaced by "keep" (else the
    best valid slot) and flagged ``info["invalid_action"]``; ``strict=True`` raises ``ValueError`` instead."""

    metadata = {"render_modes": []}

    def __init__(self, scene: str = "conveyor", detector: str = "noisy_oracle", overrides: dict | None = None,
                 policy_options: dict | None = None, k: int = 8, decision_interval: float = 0.25,
                 collision_penalty: float = 0.5, time_cost: float = 0.02, strict: bool = False) -> None:
        if scene not in SCENES:
            raise ValueError(f"scene must be one of {', '.join(SCENES)}, got {scene!r}")
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise ValueError(f"k must be an int >= 1, got {k!r}")
        for name, v in (("collision_penalty", collision_penalty), ("time_cost", time_cost)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a number >= 0, got {v!r}")
        import envs  # noqa: F401 - registers the scenes

        from . import make_policy

        over = dict(overrides or {})
        if "obs_mode" not in over:
            over["obs_mode"] = "state" if detector in PRIVILEGED_TIERS else "rgbd"
        self.scene, self.detector, self.k = scene, detector, k
        self.collision_penalty, self.time_cost = float(collision_penalty), float(time_cost)
        self.strict = bool(strict)
        self._invalid = False
        self.inner = gym.make(SCENES[scene], **over)
        opts = {**(policy_options or {}), "detector": detector}
        if opts.get("selector") not in (None, "best", "score"):
            raise ValueError(f"GraspSelect-v0 makes the select stage's decisions; policy_options selector must be "
                             f"best or score (its checks), got {opts['selector']!r}")
        self.loop = make_policy("closed_loop", self.inner, options=opts)
        self.heuristic = self.loop.selector  # the best-score selector: its checks, and the BC teacher
        self.observer = SelectionObserver(self.heuristic, k, decision_interval)
        self.observation_space = spaces.Box(-10.0, 10.0, (obs_size(k),), np.float32)
        self.action_space = spaces.Discrete(k + 1)
        self._rng = np.random.default_rng()
        self._pending: tuple[Any, np.ndarray, Any] | None = None  # (input, mask, robot) of the open decision
        self._obs = np.zeros(obs_size(k), np.float32)
        self._mask = np.ones(k + 1, bool)
        self._done = False

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        s = int(seed) if seed is not None else int(self._rng.integers(0, 2**31 - 1))
        self.loop.seed(s)
        obs, info = self.inner.reset(seed=s)
        self.loop.reset(obs, info)
        self.heuristic.reset()
        self.observer.reset()
        self._inner_obs, self._info = obs, info
        self._successes = 0
        self._flags = {f: False for f in _FAIL_FLAGS}
        self._done, self._pending, self._ended, self._invalid = False, None, (False, False), False
        reward, terminated, truncated = self._run()
        self._carry = (reward, terminated, truncated)
        return self._obs.copy(), self._step_info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._done:
            raise RuntimeError("step() after the episode ended: call reset()")
        carry, self._carry = self._carry, (0.0, False, False)
        if self._pending is None:  # the episode ended before any decision: this step reports its end
            self._done = True
            return self._obs.copy(), carry[0], carry[1], carry[2], self._step_info()
        a = np.asarray(action)
        if a.size != 1 or not np.issubdtype(a.dtype, np.integer) or not 0 <= int(a.reshape(())) <= self.k:
            raise ValueError(f"action must be an integer in [0, {self.k}], got {action!r}")
        inp, mask, robot = self._pending
        self._invalid = not mask[int(a.reshape(()))]
        if self._invalid:
            if self.strict:
                raise ValueError(f"action {int(a.reshape(()))} is masked out (valid: {np.nonzero(mask)[0].tolist()})")
            a = np.int64(self.k if mask[self.k] else int(np.nonzero(mask)[0][0]))  # keep, else the best valid slot
        sel = self.observer.decide(a, inp, mask)
        self.heuristic.select(inp)  # keep the teacher's hysteresis timers in step with the loop
        self.loop.apply_selection(sel, inp)
        self._pending = None
        self._advance(self.loop.finish_cycle(robot))
        reward, terminated, truncated = self._run(carry[0] + self._last_reward)
        self._done = terminated or truncated
        return self._obs.copy(), reward, terminated, truncated, self._step_info()

    def action_masks(self) -> np.ndarray:
        """(K + 1,) bool: the valid actions of the open decision (sb3-contrib's MaskablePPO reads it)."""
        return self._mask.copy()

    def close(self) -> None:
        self.inner.close()

    # ------------------------------------------------------------------ the loop between decisions
    def _advance(self, action: np.ndarray) -> None:
        """Step the scene with ``action``; the step's reward is in ``_last_reward``."""
        obs, _, terminated, truncated, info = self.inner.step(action)
        r = -self.time_cost * float(self.loop.dt)
        won = int(info.get("successes", int(bool(info.get("success", False)))))
        r += won - self._successes
        self._successes = won
        for f in _FAIL_FLAGS:
            if bool(info.get(f, False)) and not self._flags[f]:
                r -= self.collision_penalty
                self._flags[f] = True
        self._inner_obs, self._info = obs, info
        self._last_reward = r
        self._ended = (bool(terminated), bool(truncated))

    def _run(self, reward: float = 0.0) -> tuple[float, bool, bool]:
        """Run control cycles until a decision is due (``_pending`` set) or the scene ends; returns the summed
        reward and (terminated, truncated)."""
        while self._ended == (False, False):
            robot = self.loop.begin_cycle(self._inner_obs, self._info)
            if self.loop.selecting:
                inp = self.loop.selection_input(robot, self._info)
                obs, mask = self.observer.observe(inp)
                if self.observer.due(inp, mask):
                    self._pending, self._obs, self._mask = (inp, mask, robot), obs, mask
                    self._heuristic_action = self._teacher(inp, mask)
                    return reward, False, False
                self.heuristic.select(inp)
                self.loop.apply_selection(self.observer.between(inp), inp)
            self._advance(self.loop.finish_cycle(robot))
            reward += self._last_reward
        self._mask = np.zeros(self.k + 1, bool)
        self._mask[self.k] = True  # only "keep": the step that reports the end
        return reward, self._ended[0], self._ended[1]

    def _teacher(self, inp: Any, mask: np.ndarray) -> int:
        """The best-score selector's action at ``inp`` (without advancing its timers): "keep" when it keeps or
        selects nothing, else its choice's slot; an action ``mask`` rules out (a choice outside the slots) becomes
        the first valid one."""
        sel: Selection = self.heuristic.peek(inp)
        if (sel.choice is None or sel.target(inp.current) == inp.current) and mask[self.k]:
            return self.k
        ids = inp.slot_ids(self.k)
        a = ids.index(sel.choice) if sel.choice in ids else self.k
        return a if mask[a] else int(np.nonzero(mask)[0][0])

    def _step_info(self) -> dict:
        info = dict(self._info)
        info["heuristic_action"] = int(getattr(self, "_heuristic_action", self.k)) if self._pending else self.k
        info["decision_time"] = float(self.loop.t)
        info["invalid_action"] = self._invalid
        return info
