"""``dyngrasp`` command line: ``bench`` (N episodes of one policy) and ``sweep`` (one config key).

    dyngrasp bench --env ConveyorGrasp-v0 --policy expert --episodes 50 --seed 0 --out out/r.json
    dyngrasp sweep --env ConveyorGrasp-v0 --policy expert --param conveyor.speed --values 0.02,0.05,0.1

User errors (unknown env or policy, bad ``--set``) print one line and exit with code 2.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .bench import BenchError, parse_overrides, parse_values, plot_sweep, run_episodes, run_sweep

__all__ = ["main", "format_report", "format_sweep"]


def _pct(x: float | None) -> str:
    return "  n/a" if x is None else f"{100.0 * x:5.1f}"


def _ci(ci: Sequence[float]) -> str:
    return f"[{100.0 * ci[0]:.1f}, {100.0 * ci[1]:.1f}]"


def _secs(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.2f} s"


def format_report(res: dict[str, Any]) -> str:
    """Readable summary of a :func:`dyngrasp.bench.run_episodes` result."""
    n, k = res["episodes"], res["successes"]
    lines = [
        f"{res['env']}  policy={res['policy']}  episodes={n}  seeds {res['seed']}..{res['seed'] + n - 1}"
        f"  ({res['wall_time_s']:.1f} s wall)",
    ]
    if res.get("overrides"):
        lines.append(f"overrides      {json.dumps(res['overrides'])}")
    rate = _pct(res["success_rate"]).strip()
    lines.append(f"success        {k}/{n} = {rate} % {_ci(res['ci95'])} (95 % Wilson)")
    t = res["time_to_grasp_s"]
    lines.append(f"time to grasp  mean {_secs(t['mean'])}, median {_secs(t['median'])} (successful episodes)")
    if res["failures"]:
        lines.append("failures       count  of episodes")
        for name, c in res["failures"].items():
            lines.append(f"  {name:<12} {c:>6}  {100.0 * c / n:8.1f} %")
    else:
        lines.append("failures       none")
    if "attempts" in res:
        att, good = res["attempts"], res["successful_attempts"]
        arate = res["attempt_success_rate"]
        rate_s = "n/a" if arate is None else f"{100.0 * arate:.1f} % {_ci(res['attempt_ci95'])}"
        lines.append(f"grasp attempts {good}/{att} successful = {rate_s}")
        cl = res["clearance_rate"]
        lines.append(f"clearance      {round(cl * n)}/{n} = {100.0 * cl:.1f} % {_ci(res['clearance_ci95'])}")
        rem = [e.get("remaining", 0) for e in res.get("per_episode", [])]
        knocked = [e.get("knocked_off_count", 0) for e in res.get("per_episode", [])]
        if rem:
            lines.append(f"per episode    {sum(rem) / len(rem):.2f} objects left, "
                         f"{sum(knocked) / len(knocked):.2f} knocked off (mean)")
    if res.get("video"):
        lines.append(f"video          {res['video']}")
    return "\n".join(lines)


def format_sweep(rows: Sequence[dict[str, Any]], param: str) -> str:
    """Table of a sweep: value, successes, rate with 95 % Wilson interval, median time to grasp."""
    vals = [json.dumps(r["value"]) if not isinstance(r["value"], str) else r["value"] for r in rows]
    w = max([len(param)] + [len(v) for v in vals])
    head = f"{param:<{w}}  {'success':>9}  {'rate %':>6}  {'95 % CI':<14}  {'median t':>9}"
    lines = [head, "-" * len(head)]
    for v, r in zip(vals, rows, strict=True):
        med = r["time_to_grasp_s"]["median"]
        lines.append(f"{v:<{w}}  {r['successes']:>4}/{r['episodes']:<4}  {_pct(r['success_rate']):>6}  "
                     f"{_ci(r['ci95']):<14}  {_secs(med):>9}")
    return "\n".join(lines)


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--env", required=True, help="env id, e.g. ConveyorGrasp-v0")
    p.add_argument("--policy", default="expert", help="expert | random | idle (default expert)")
    p.add_argument("--episodes", type=_positive_int, default=10, help="episodes (per value for sweep)")
    p.add_argument("--seed", type=int, default=0, help="episode i is reset with seed + i")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="config override with a YAML value, repeatable: --set conveyor.speed=0.1")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``dyngrasp``."""
    parser = argparse.ArgumentParser(prog="dyngrasp", description="Benchmarks of grasping moving objects.")
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("bench", help="run N episodes of a policy and report success statistics")
    _common(b)
    b.add_argument("--out", help="write the full result (JSON) here")
    b.add_argument("--video", help="record the first episodes (up to 600 frames) to this .mp4")
    s = sub.add_parser("sweep", help="benchmark a policy across values of one config key")
    _common(s)
    s.add_argument("--param", required=True, help="dotted config key, e.g. conveyor.speed")
    s.add_argument("--values", required=True, help="comma-separated values (YAML each) or a YAML list")
    s.add_argument("--out", help="write all rows (JSON) here")
    s.add_argument("--plot", help="PNG path (default sweep_<param>.png)")
    return parser


def _write_json(path: str, data: Any) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(data, indent=2) + "\n")


def _bench(args: argparse.Namespace) -> int:
    overrides = parse_overrides(args.overrides)
    res = run_episodes(args.env, args.policy, args.episodes, args.seed, overrides, video=args.video,
                       progress=not args.no_progress)
    print(format_report(res))
    if args.out:
        _write_json(args.out, res)
        print(f"wrote {args.out}")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    overrides = parse_overrides(args.overrides)
    values = parse_values(args.values)
    rows = run_sweep(args.env, args.policy, args.param, values, args.episodes, args.seed, overrides,
                     progress=not args.no_progress)
    print(format_sweep(rows, args.param))
    plot = args.plot or f"sweep_{re.sub(r'[^A-Za-z0-9_.-]', '_', args.param)}.png"
    plot_sweep(rows, args.param, plot)
    print(f"wrote {plot}")
    if args.out:
        _write_json(args.out, {
            "env": args.env, "policy": args.policy, "param": args.param, "values": values,
            "episodes": args.episodes, "seed": args.seed, "overrides": overrides, "rows": rows,
        })
        print(f"wrote {args.out}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``dyngrasp``; returns the exit code (2 for user errors)."""
    args = build_parser().parse_args(argv)
    try:
        return {"bench": _bench, "sweep": _sweep}[args.command](args)
    except BenchError as e:
        print(f"dyngrasp: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dyngrasp: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
