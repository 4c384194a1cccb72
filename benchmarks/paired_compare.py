"""Paired comparison of two `dyngrasp bench` runs on the same seeds (e.g. selector=score against selector=rl).

    .venv/bin/python benchmarks/paired_compare.py A.json B.json [--names score rl]

Prints each run's success rate with its Wilson 95 % interval, the paired table (both / A only / B only /
neither) and the exact McNemar p-value (:func:`dyngrasp.evaluation.stats.mcnemar_exact`); for clutter runs also
the attempt success rates. The runs must share env, seeds and overrides.
"""

from __future__ import annotations

import argparse
import json

from dyngrasp.evaluation.stats import paired_outcomes, wilson_interval


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--names", nargs=2, default=("A", "B"))
    args = ap.parse_args()
    ra, rb = (json.load(open(p)) for p in (args.a, args.b))
    for key in ("env", "overrides"):
        if ra.get(key) != rb.get(key):
            raise SystemExit(f"the runs differ in {key}: {ra.get(key)!r} vs {rb.get(key)!r}")
    for name, r in zip(args.names, (ra, rb), strict=True):
        eps = r["per_episode"]
        k, n = sum(e["success"] for e in eps), len(eps)
        lo, hi = wilson_interval(k, n)
        line = f"{name:8s} {k}/{n} = {100 * k / n:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"
        if all("attempts" in e for e in eps):
            s, a = sum(e.get("successful_attempts", 0) for e in eps), sum(e["attempts"] for e in eps)
            alo, ahi = wilson_interval(s, a)
            line += f"; attempts {s}/{a} = {100 * s / max(a, 1):.1f} % [{100 * alo:.1f}, {100 * ahi:.1f}]"
        print(line)
    t = paired_outcomes(ra["per_episode"], rb["per_episode"])
    a, b = args.names
    print(f"paired   {t['pairs']} seeds: both {t['both']}, {a} only {t['a_only']}, {b} only {t['b_only']}, "
          f"neither {t['neither']}; {b} - {a} = {100 * (t['b_only'] - t['a_only']) / t['pairs']:+.1f} points, "
          f"exact McNemar p = {t['p_value']:.3f}")


if __name__ == "__main__":
    main()
