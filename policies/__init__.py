"""Policies for the dyngrasp scenes, by name: ``make_policy(name, env, options=...)``.

>>> policy = make_policy("random", env, seed=0)
>>> policy.reset(obs, info)
>>> action = policy.act(obs, info)
>>> expert = make_policy("expert", env, options={"grasp_source": "oracle"})
>>> seeing = make_policy("closed_loop", env, options={"detector": "heuristic", "detect_every": 4})

Each policy registers its options dataclass (:mod:`policies.options`) in :data:`POLICIES`; a policy module is
imported only when that policy is made.
"""

from __future__ import annotations

from typing import Any

from dyngrasp.registry import NoOptions, OptionError, Registry

from .options import ClosedLoopOptions, ExpertOptions
from .simple import IdlePolicy, Policy, RandomPolicy

__all__ = ["POLICIES", "make_policy", "Policy", "RandomPolicy", "IdlePolicy", "OptionError"]


def _expert(o: ExpertOptions, env: Any, seed: int | None = None) -> Policy:
    from .expert import ExpertPolicy

    return ExpertPolicy(env, o)


def _closed_loop(o: ClosedLoopOptions, env: Any, seed: int | None = None) -> Policy:
    from .closed_loop import ClosedLoopPolicy

    return ClosedLoopPolicy(env, o, seed=seed)


def _random(o: NoOptions, env: Any, seed: int | None = None) -> Policy:
    return RandomPolicy(env.action_space, seed=seed)


def _idle(o: NoOptions, env: Any, seed: int | None = None) -> Policy:
    return IdlePolicy(env.action_space)


#: Every policy by name, with its options dataclass.
POLICIES: Registry[Policy] = Registry("policy")
POLICIES.register("expert", ExpertOptions, _expert, "privileged scripted interceptor (reads info)", privileged=True)
POLICIES.register("closed_loop", ClosedLoopOptions, _closed_loop,
                  "perceive -> track -> select -> control; RGB-D tiers see observations only, oracle tiers read info")
POLICIES.register("random", NoOptions, _random, "uniform random actions (seeded per episode)")
POLICIES.register("idle", NoOptions, _idle, "zero actions")


def make_policy(name: str, env: Any, seed: int | None = None, options: dict[str, Any] | Any | None = None) -> Policy:
    """The policy ``name`` for ``env`` (a Gymnasium env, wrapped or not), built from ``options`` (a mapping or
    the policy's options dataclass). ``seed`` seeds the ``random`` policy's generator. Unknown names and
    options and bad values raise :class:`~dyngrasp.registry.OptionError` (a ``ValueError``) naming what is
    valid."""
    return POLICIES.make(name, options, env=env, seed=seed)


def _register_envs() -> None:
    """``GraspSelect-v0`` (:mod:`policies.selection_env`): grasp selection on the closed loop, for RL."""
    import gymnasium as gym

    if "GraspSelect-v0" not in gym.registry:
        gym.register("GraspSelect-v0", entry_point="policies.selection_env:GraspSelectEnv")


_register_envs()
