"""Success rates with Wilson score intervals and summaries of benchmark episodes.

An episode is a dict with at least ``success`` (bool), ``failure`` (name of the first
failure, '' on success) and ``time`` (s, sim time at success or at the end). Clutter
episodes also hold ``attempts`` and ``successful_attempts``.
"""

from __future__ import annotations

import math
import statistics
from collections import Counter
from typing import Any

__all__ = ["wilson_interval", "summarize", "mcnemar_exact", "paired_outcomes"]


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval (lo, hi) for a binomial proportion ``successes / n``.

    ``z`` is the normal quantile (1.96 for 95 %). ``n = 0`` gives (0.0, 1.0).
    """
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value of paired binary outcomes with ``b`` pairs where only the first succeeded
    and ``c`` where only the second did: the binomial test of min(b, c) among b + c discordant pairs at p = 1/2
    (1.0 without discordant pairs)."""
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts must be >= 0, got b={b}, c={c}")
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def paired_outcomes(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> dict[str, Any]:
    """The paired table of two runs' episodes on the same seeds (each a dict with ``seed`` and ``success``):
    ``pairs``, ``both``, ``a_only``, ``b_only``, ``neither`` and the exact McNemar ``p_value``. Seeds that the
    runs do not share raise ``ValueError``."""
    sa, sb = {int(e["seed"]): bool(e["success"]) for e in a}, {int(e["seed"]): bool(e["success"]) for e in b}
    if set(sa) != set(sb):
        raise ValueError(f"the runs must share their seeds: {len(set(sa) ^ set(sb))} seeds are in one only")
    both = sum(sa[s] and sb[s] for s in sa)
    a_only = sum(sa[s] and not sb[s] for s in sa)
    b_only = sum(sb[s] and not sa[s] for s in sa)
    return {"pairs": len(sa), "both": both, "a_only": a_only, "b_only": b_only,
            "neither": len(sa) - both - a_only - b_only, "p_value": mcnemar_exact(a_only, b_only)}


def _mean_median(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"mean": None, "median": None}
    return {"mean": float(statistics.fmean(values)), "median": float(statistics.median(values))}


def summarize(episodes: list[dict[str, Any]], z: float = 1.96) -> dict[str, Any]:
    """Aggregate episodes into JSON-able statistics.

    Keys: ``episodes`` (count), ``successes``, ``success_rate`` (None when there are no
    episodes), ``ci95`` ([lo, hi], Wilson), ``time_to_grasp_s`` ({mean, median} in s over
    successful episodes, values None when none succeeded), ``failures`` ({name: count}
    over failed episodes, most frequent first). When any episode has ``attempts``
    (clutter), also ``attempts``, ``successful_attempts``, ``attempt_success_rate``
    (sum successful / sum attempts, None without attempts), ``attempt_ci95`` and
    ``clearance_rate`` (fraction of those episodes with success) with ``clearance_ci95``.
    """
    n = len(episodes)
    k = sum(1 for e in episodes if e.get("success"))
    lo, hi = wilson_interval(k, n, z)
    times = [float(e["time"]) for e in episodes if e.get("success") and e.get("time") is not None]
    failed = Counter(str(e.get("failure") or "unknown") for e in episodes if not e.get("success"))
    out: dict[str, Any] = {
        "episodes": n,
        "successes": k,
        "success_rate": k / n if n else None,
        "ci95": [lo, hi],
        "time_to_grasp_s": _mean_median(times),
        "failures": dict(sorted(failed.items(), key=lambda kv: (-kv[1], kv[0]))),
    }
    clutter = [e for e in episodes if "attempts" in e]
    if clutter:
        att = sum(int(e["attempts"]) for e in clutter)
        good = sum(int(e.get("successful_attempts", 0)) for e in clutter)
        cleared = sum(1 for e in clutter if e.get("success"))
        out["attempts"] = att
        out["successful_attempts"] = good
        out["attempt_success_rate"] = good / att if att else None
        out["attempt_ci95"] = list(wilson_interval(min(good, att), att, z))
        out["clearance_rate"] = cleared / len(clutter)
        out["clearance_ci95"] = list(wilson_interval(cleared, len(clutter), z))
    return out
