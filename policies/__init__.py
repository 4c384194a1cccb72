"""Policies for the dyngrasp scenes: ``make_policy(name, env)``.

>>> policy = make_policy("random", env, seed=0)
>>> policy.reset(obs, info)
>>> action = policy.act(obs, info)
"""

from __future__ import annotations

from typing import Any

from .simple import IdlePolicy, Policy, RandomPolicy

__all__ = ["POLICY_NAMES", "make_policy", "Policy", "RandomPolicy", "IdlePolicy"]

POLICY_NAMES: tuple[str, ...] = ("expert", "random", "idle")


def make_policy(name: str, env: Any, seed: int | None = None) -> Policy:
    """The policy called ``name`` for ``env`` (a Gymnasium env, wrapped or not).

    ``seed`` seeds the ``random`` policy's generator; the others ignore it.
    Raises ``ValueError`` naming the valid policies for an unknown name.
    """
    if name == "random":
        return RandomPolicy(env.action_space, seed=seed)
    if name == "idle":
        return IdlePolicy(env.action_space)
    if name == "expert":
        from .expert import ExpertPolicy

        return ExpertPolicy(env)
    raise ValueError(f"unknown policy {name!r}; valid policies: {', '.join(POLICY_NAMES)}")
