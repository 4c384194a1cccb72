"""Markdown tables of the closed-loop suite's results (benchmarks/closed_loop_suite.sh), read from its JSON files.

    .venv/bin/python benchmarks/closed_loop_table.py [docs/benchmarks/data]
    .venv/bin/python benchmarks/closed_loop_table.py --first 20 RUN.json [RUN.json ...]  # their seeds 0-19

One row per bench result: success with the 95 % Wilson interval, median time to grasp, the failure breakdown, the
target track's median position / velocity RMSE against the true grasp point, and the per-cycle compute times
(p50 / p95 ms of the detector and of whole cycles that ran it). Sweeps get one row per value and their v50: the
speed at which the success rate first (and last) falls below 50 %, interpolated linearly between the two cells
around it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _pct(r: dict) -> str:
    lo, hi = r["ci95"]
    return f"{r['successes']}/{r['episodes']} = {100 * r['success_rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def _row(name: str, r: dict) -> str:
    t = r["time_to_grasp_s"]["median"]
    fails = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in r["failures"].items()) or "none"
    tr = r.get("tracking") or {}
    pos, vel = tr.get("position_rmse_m"), tr.get("velocity_rmse_mps")
    track = "n/a" if pos is None else f"{1000 * pos:.1f} mm / {vel:.3f} m/s"
    cm = r.get("compute_ms") or {}
    det, cyc = cm.get("detect") or {}, cm.get("detect_cycle") or {}
    comp = "n/a" if det.get("p50") is None else f"{det['p50']:.1f} / {det['p95']:.1f}"
    if cyc.get("p50") is not None:
        comp += f"; cycle {cyc['p50']:.1f} / {cyc['p95']:.1f}"
    extra = ""
    if "attempts" in r:
        rate = 100 * (r["attempt_success_rate"] or 0)
        extra = (f"; attempts {r['successful_attempts']}/{r['attempts']} = {rate:.1f} %"
                 f", cleared {100 * r['clearance_rate']:.1f} %")
    med = "n/a" if t is None else f"{t:.2f} s"
    return f"| {name} | {_pct(r)}{extra} | {med} | {fails} | {track} | {comp} |"


def v50(rows: list[dict], last: bool = False) -> float | None:
    """The swept value at which the success rate falls below 50 % (the first such fall, or with ``last`` the last
    one: with 20 episodes a cell, the rate need not fall monotonically), interpolated linearly between the cells on
    either side (None when it never falls below)."""
    pts = sorted((float(r["value"]), r["success_rate"]) for r in rows)
    found = [v0 + (v1 - v0) * (s0 - 0.5) / (s0 - s1) for (v0, s0), (v1, s1) in zip(pts, pts[1:]) if s0 >= 0.5 > s1]
    if not found:
        return pts[0][0] if pts and pts[0][1] < 0.5 else None
    return found[-1] if last else found[0]


def main(folder: str = "docs/benchmarks/data") -> int:
    print("| run | success (95 % Wilson) | median time to grasp | failures | tracking RMSE pos / vel "
          "| detect ms p50 / p95 |")
    print("|---|---|---|---|---|---|")
    for p in sorted(Path(folder).glob("*.json")):
        r = json.loads(p.read_text())
        if "rows" in r or isinstance(r, list):  # a sweep
            rows = r["rows"] if isinstance(r, dict) else r
            for row in rows:
                print(_row(f"{p.stem} {row['value']}", row))
            first, last = v50(rows), v50(rows, last=True)
            text = ("not reached" if first is None
                    else f"{100 * first:.1f} cm/s (last fall below 50 %: {100 * last:.1f})")
            print(f"| {p.stem}: v50 | {text} | | | | |")
        elif "successes" in r:
            print(_row(p.stem, r))
    return 0


def first(n: int, paths: list[str]) -> int:
    """Rows of bench results summarised over their first ``n`` seeds (an ablation's or a sweep's cell taken from a
    50-episode run on the same seeds)."""
    from dyngrasp.evaluation.stats import summarize

    for path in paths:
        r = json.loads(Path(path).read_text())
        eps = sorted(r["per_episode"], key=lambda e: e["seed"])[:n]
        print(_row(f"{Path(path).stem}, seeds {eps[0]['seed']}-{eps[-1]['seed']}", summarize(eps)))
    return 0


if __name__ == "__main__":
    args = sys.argv[1:]
    if args[:1] == ["--first"]:
        sys.exit(first(int(args[1]), args[2:]))
    sys.exit(main(*args))
