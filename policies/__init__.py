"""Policies for the dyngrasp scenes: ``make_policy(name, env)``.

>>> policy = make_policy("random", env, seed=0)
>>> policy.reset(obs, info)
>>> action = policy.act(obs, info)
>>> expert = make_policy("expert", env, options={"grasp_source": "oracle"})
>>> seeing = make_policy("closed_loop", env, options={"detector": "heuristic", "detect_every": 4})
"""

from __future__ import annotations

from typing import Any

from .simple import IdlePolicy, Policy, RandomPolicy

__all__ = ["POLICY_NAMES", "POLICY_OPTIONS", "make_policy", "Policy", "RandomPolicy", "IdlePolicy"]

POLICY_NAMES: tuple[str, ...] = ("expert", "closed_loop", "random", "idle")
#: Options each policy takes (``make_policy(..., options=...)``, ``dyngrasp bench --policy-arg``), with defaults.
POLICY_OPTIONS: dict[str, dict[str, Any]] = {
    # ExpertPolicy's defaults: "oracle" (the ground-truth labels' executable grasps) meets every scene's target
    # over 50 episodes (BENCHMARKS.md, "Privileged expert"); "planner" is the earlier top-down planner
    "expert": {"grasp_source": "oracle", "max_tilt_deg": 20.0},
    # ClosedLoopPolicy (policies/closed_loop.py): observations only; detector = any name of
    # dyngrasp.evaluation.ap.DETECTORS but the privileged "oracle"
    "closed_loop": {"detector": "rngnet", "detect_every": 4, "num_centers": None, "detector_options": None,
                    "mask": "auto", "max_tilt_deg": 35.0, "max_width": 0.08, "fg_height": 0.008,
                    "workspace_margin": 0.03, "max_height": 0.3, "track_radius": 0.08, "assoc_dist": 0.04,
                    "lock_dist": 0.04, "extra_depth": 0.01, "feedforward": "auto", "empty_width": 0.004},
    "random": {},
    "idle": {},
}


def make_policy(name: str, env: Any, seed: int | None = None, options: dict[str, Any] | None = None) -> Policy:
    """The policy called ``name`` for ``env`` (a Gymnasium env, wrapped or not).

    ``seed`` seeds the ``random`` policy's generator; the others ignore it. ``options`` are the
    policy's keyword options (see :data:`POLICY_OPTIONS`; the expert's: ``grasp_source`` =
    ``"oracle"`` | ``"planner"``, ``max_tilt_deg``; closed_loop's: ``detector``, ``detect_every``, ...).
    Raises ``ValueError`` naming the valid policies for an unknown name, and the valid options for an
    unknown option or a bad value.
    """
    if name not in POLICY_NAMES:
        raise ValueError(f"unknown policy {name!r}; valid policies: {', '.join(POLICY_NAMES)}")
    options = dict(options or {})
    unknown = sorted(set(options) - set(POLICY_OPTIONS[name]))
    if unknown:
        valid = ", ".join(POLICY_OPTIONS[name]) or "none"
        raise ValueError(f"unknown option{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} "
                         f"for policy {name!r}; valid options: {valid}")
    if name == "random":
        return RandomPolicy(env.action_space, seed=seed)
    if name == "idle":
        return IdlePolicy(env.action_space)
    if name == "expert":
        from .expert import ExpertPolicy

        return ExpertPolicy(env, **options)
    if name == "closed_loop":
        from .closed_loop import ClosedLoopPolicy

        return ClosedLoopPolicy(env, **options)
    raise AssertionError(name)  # pragma: no cover - POLICY_NAMES lists every branch above
