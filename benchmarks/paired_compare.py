"""Paired comparison of two `dyngrasp bench` runs on the same seeds (e.g. selector=score against selector=rl).

    .venv/bin/python benchmarks/paired_compare.py A.json B.json [--names score rl] [--common]

Prints each run's success rate with its Wilson 95 % interval, the paired table (both / A only / B only / neither)
and the exact McNemar p-value (:func:`dyngrasp.evaluation.stats.mcnemar_exact`); for clutter runs also the attempt
success rates, and per seed which run's attempt success rate is higher, with an exact sign test. The runs must share
env and overrides; their seeds too, or with ``--common`` only the seeds both ran are compared (a run still in
progress: pass its ``.jsonl`` stream).
"""

from __future__ import annotations

import argparse
import json

from dyngrasp.evaluation.stats import mcnemar_exact, paired_outcomes, wilson_interval


def _load(path: str) -> dict:
    """A bench result (``.json``) or the stream of one (``.jsonl``: its header and the records so far)."""
    if not path.endswith(".jsonl"):
        with open(path) as f:
            return json.load(f)
    out: dict = {"per_episode": []}
    with open(path) as f:
        for line in f:
            o = json.loads(line)
            if "header" in o:
                out["env"], out["overrides"] = o["header"]["env"], o["header"]["overrides"]
            elif "result" in o:
                out["per_episode"].append(o["result"]["record"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--names", nargs=2, default=("A", "B"))
    ap.add_argument("--common", action="store_true", help="compare on the seeds both runs have")
    args = ap.parse_args()
    ra, rb = (_load(p) for p in (args.a, args.b))
    if args.common:
        shared = {e["seed"] for e in ra["per_episode"]} & {e["seed"] for e in rb["per_episode"]}
        for r in (ra, rb):
            r["per_episode"] = sorted((e for e in r["per_episode"] if e["seed"] in shared), key=lambda e: e["seed"])
        print(f"common   {len(shared)} seeds")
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
    if all("attempts" in e for r in (ra, rb) for e in r["per_episode"]):
        # clutter: each seed's attempt success rate, compared seed by seed (an exact sign test on the seeds where
        # they differ: the McNemar binomial of those counts); a seed without attempts in either run is a tie
        rate = [{e["seed"]: e.get("successful_attempts", 0) / max(e["attempts"], 1) for e in r["per_episode"]}
                for r in (ra, rb)]
        hi_a = sum(rate[0][s] > rate[1][s] for s in rate[0])
        hi_b = sum(rate[1][s] > rate[0][s] for s in rate[0])
        mean_d = sum(rate[1][s] - rate[0][s] for s in rate[0]) / max(len(rate[0]), 1)
        print(f"attempts per seed: {a} higher on {hi_a}, {b} higher on {hi_b}, ties {len(rate[0]) - hi_a - hi_b}; "
              f"mean {b} - {a} = {100 * mean_d:+.1f} points, exact sign test p = {mcnemar_exact(hi_a, hi_b):.3f}")


if __name__ == "__main__":
    main()
