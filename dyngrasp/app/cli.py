"""``dyngrasp`` command line: ``bench`` (N episodes of one policy), ``sweep`` (one config key) and
``labels build`` (cache object-level grasp labels).

    dyngrasp bench --env ConveyorGrasp-v0 --policy expert --episodes 50 --seed 0 --out out/r.json
    dyngrasp bench --env ConveyorGrasp-v0 --policy closed_loop --episodes 100 --executor process --workers 2 \
        --out out/c.json [--resume]
    dyngrasp bench --env ClutterGrasp-v0 --policy expert --policy-arg grasp_source=planner
    dyngrasp bench --env ConveyorGrasp-v0 --policy closed_loop --latency measured
    dyngrasp sweep --env ConveyorGrasp-v0 --policy expert --param conveyor.speed --values 0.02,0.05,0.1
    dyngrasp labels build --objects seen --limit 10 --workers 2
    dyngrasp eval-ap --detector heuristic --split seen --scenes 30 --out out/ap.json

``--latency auto|measured|SECONDS`` (bench, sweep) sets the perception latency the policy charges in sim time:
``auto`` (the reference compute time of its detector configuration: deterministic), ``measured`` (the wall
clock each detection takes on this machine: not deterministic, and the result says ``"deterministic": false``)
or a fixed number of seconds >= 0. Not given: the policy's own default. It is the policy option ``latency``
(the same as ``--policy-arg latency=...``; giving both with different values is an error) and applies only to
policies that have one (the closed loop); the result JSON repeats the resolved latency model as ``latency``.

With a policy that reports them, the result also holds ``tracking`` (its target track against the ground truth:
:mod:`dyngrasp.app.track_eval`) and ``compute_ms`` (per stage p50 / p95 of wall-clock ms per control cycle);
``privileged`` says whether the policy reads ground truth (``expert``).

User errors (unknown env, policy or policy option, bad ``--set`` or ``--latency``) print one line and exit with
code 2.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Sequence
from typing import Any

from .bench import (
    BenchError,
    add_executor_args,
    parse_latency,
    parse_overrides,
    parse_policy_options,
    parse_values,
    plot_sweep,
    run_episodes,
    run_options_from_args,
    run_sweep,
    with_latency,
)
from .io import write_json

__all__ = ["main", "format_report", "format_sweep", "format_latency", "format_tracking", "format_compute"]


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
        f"  ({res['run']['wall_time_s']:.1f} s wall)",
    ]
    if res.get("policy_options"):
        lines.append(f"policy options {json.dumps(res['policy_options'])}")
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
    if res.get("privileged"):
        lines.append("privileged     yes: the policy reads the simulator's ground truth, not only observations")
    if isinstance(res.get("latency"), dict):
        lines.append(format_latency(res["latency"]))
    if res.get("deterministic") is False:
        lines.append("NOT DETERMINISTIC  the latency is measured on this machine's wall clock: a rerun (another "
                     "machine, another load) gives other records")
    if isinstance(res.get("tracking"), dict):
        lines.append(format_tracking(res["tracking"]))
    if isinstance(res.get("compute_ms"), dict):
        lines.append(format_compute(res["compute_ms"]))
    if res.get("video"):
        lines.append(f"video          {res['video']}")
    lines.append(format_run(res["run"]))
    return "\n".join(lines)


def _ms(x: Any) -> str:
    return "n/a" if x is None else f"{1000.0 * float(x):.1f} ms"


def format_latency(lat: dict[str, Any]) -> str:
    """One line on a resolved latency model: mode, compute and sensor latency (ms), deterministic or not."""
    mode = lat.get("mode", "?")
    det = "deterministic" if lat.get("deterministic", mode != "measured") else "not deterministic"
    compute = _ms(lat.get("compute_s"))
    if mode == "measured":
        compute = f"measured ({compute} mean so far)" if lat.get("compute_s") is not None else "measured"
    return f"latency        {mode}: compute {compute}, sensor {_ms(lat.get('sensor_s'))} per detection ({det})"


def format_tracking(tr: dict[str, Any]) -> str:
    """One line on the target tracking of a run (:func:`dyngrasp.app.bench.summarize_tracking`)."""
    pos = "n/a" if tr.get("position_rmse_m") is None else f"{1000.0 * tr['position_rmse_m']:.1f} mm"
    vel = "n/a" if tr.get("velocity_rmse_mps") is None else f"{tr['velocity_rmse_mps']:.3f} m/s"
    return (f"tracking       median RMSE position {pos}, velocity {vel}; first confirmed median "
            f"{_secs(tr.get('first_confirmed_s'))} ({tr.get('confirmed', 0)}/{tr.get('episodes', 0)} episodes); "
            f"{tr.get('target_switches', 0.0):.2f} target switches/episode")


def format_compute(cm: dict[str, dict[str, Any]]) -> str:
    """One line of per-stage compute times: p50/p95 ms (wall clock) over all control cycles."""
    def one(name: str, s: dict[str, Any]) -> str:
        if s.get("p50") is None:
            return f"{name} n/a"
        return f"{name} {s['p50']:.2f}/{s['p95']:.2f} ({s['count']})"

    return "compute ms     p50/p95 (cycles): " + ", ".join(one(k, v) for k, v in cm.items())


def format_run(run: dict[str, Any]) -> str:
    """One line on where a run ran: executor, workers, start-up time and episodes per hour after it."""
    rate = run["ran"] / run["run_s"] * 3600.0 if run["run_s"] > 0 and run["ran"] else None
    where = run["executor"] + (f" x{run['workers']}" if run["executor"] != "serial" else "")
    if run.get("address"):
        where += f" at {run['address']}"
    parts = [f"run            {where}: {run['ran']} episodes run"]
    if run["resumed"]:
        parts.append(f", {run['resumed']} resumed from the stream")
    parts.append(f"; start-up {run['startup_s']:.1f} s, then {run['run_s']:.1f} s")
    if rate is not None:
        parts.append(f" ({rate:.0f} episodes/h)")
    if run.get("retried"):
        parts.append(f"; retried after a worker died: {', '.join(run['retried'])}")
    return "".join(parts)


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
    if any(r.get("deterministic") is False for r in rows):
        lines.append("NOT DETERMINISTIC  the latency is measured on this machine's wall clock")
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
    p.add_argument("--policy", default="expert", help="expert | closed_loop | random | idle (default expert)")
    p.add_argument("--policy-arg", dest="policy_options", action="append", default=[], metavar="NAME=VALUE",
                   help="policy option with a YAML value, repeatable: --policy-arg grasp_source=planner "
                        "(the fields of policies.options: expert: grasp_source=oracle|planner, max_tilt_deg; "
                        "closed_loop: detector=rngnet|heuristic|cgn|random, detector_options={...}, ...)")
    p.add_argument("--latency", default=None, metavar="auto|measured|SECONDS",
                   help="perception latency charged in sim time (the policy option latency; closed_loop only): "
                        "auto (the detector's reference compute time, deterministic), measured (this machine's "
                        "wall clock per detection: not deterministic) or seconds >= 0; default: the policy's own")
    p.add_argument("--episodes", type=_positive_int, default=10, help="episodes (per value for sweep)")
    p.add_argument("--seed", type=int, default=0, help="episode i is reset with seed + i")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="config override with a YAML value, repeatable: --set conveyor.speed=0.1")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_executor_args(p, _positive_int)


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
    lb = sub.add_parser("labels", help="grasp label generation (object-level, cached)")
    lsub = lb.add_subparsers(dest="labels_command", required=True)
    lbb = lsub.add_parser("build", help="generate and cache object labels (resumes: skips cached objects)")
    lbb.add_argument("--objects", default="seen", help="seen | similar | novel | all | folder PATH (default seen)")
    lbb.add_argument("--gripper-width", type=float, default=None, help="max opening in m (default Panda 0.08)")
    lbb.add_argument("--limit", type=_positive_int, default=None, help="only the first N objects")
    lbb.add_argument("--cache-dir", default=None, help="labels folder (default $DYNGRASP_CACHE/labels or user cache)")
    lbb.add_argument("--workers", type=_positive_int, default=2, help="worker processes (default 2)")
    lbb.add_argument("--no-progress", action="store_true", help="no progress bar")
    from .eval_ap import add_parser as add_eval_ap

    add_eval_ap(sub, _positive_int)
    from .demo import add_parser as add_demo

    add_demo(sub, _positive_int)
    from .cli_rngnet import add_parsers

    add_parsers(sub, _positive_int)
    from .train_selector import add_parser as add_train_selector

    add_train_selector(sub, _positive_int)
    return parser


def _policy_options(args: argparse.Namespace) -> dict[str, Any]:
    """The policy options of ``--policy-arg`` with ``--latency`` merged in (:func:`with_latency`)."""
    options = parse_policy_options(args.policy_options)
    latency = None if args.latency is None else parse_latency(args.latency)
    return with_latency(args.policy, options, latency)


def _bench(args: argparse.Namespace) -> int:
    overrides = parse_overrides(args.overrides)
    options = _policy_options(args)
    res = run_episodes(args.env, args.policy, args.episodes, args.seed, overrides, video=args.video,
                       progress=not args.no_progress, policy_options=options, run=run_options_from_args(args))
    print(format_report(res))
    if args.out:
        write_json(args.out, res)
        print(f"wrote {args.out}")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    overrides = parse_overrides(args.overrides)
    values = parse_values(args.values)
    options = _policy_options(args)
    rows = run_sweep(args.env, args.policy, args.param, values, args.episodes, args.seed, overrides,
                     progress=not args.no_progress, policy_options=options, run=run_options_from_args(args))
    print(format_sweep(rows, args.param))
    plot = args.plot or f"sweep_{re.sub(r'[^A-Za-z0-9_.-]', '_', args.param)}.png"
    plot_sweep(rows, args.param, plot)
    print(f"wrote {plot}")
    if args.out:
        write_json(args.out, {
            "env": args.env, "policy": args.policy, "policy_options": options, "param": args.param, "values": values,
            "episodes": args.episodes, "seed": args.seed, "overrides": overrides, "rows": rows,
        })
        print(f"wrote {args.out}")
    return 0


def _labels(args: argparse.Namespace) -> int:
    from ..labels.build import build_labels, gripper_with_width

    if args.gripper_width is not None and not 0.0 < args.gripper_width <= 0.3:
        raise BenchError(f"--gripper-width must be in (0, 0.3] m, got {args.gripper_width}")
    try:
        res = build_labels(args.objects, gripper_with_width(args.gripper_width), args.limit, args.cache_dir,
                           args.workers, progress=not args.no_progress)
    except (ValueError, KeyError, FileNotFoundError, NotADirectoryError) as e:
        raise BenchError(str(e).strip("'\"")) from None
    for name, err in res["errors"]:
        print(f"failed  {name}: {err}")
    rate = ("n/a (nothing built)" if res["built"] == 0 else
            f"{res['s_per_object_wall']:.2f} s/object wall ({res['objects_per_s']:.3f} objects/s, "
            f"{res['workers']} workers), {res['s_per_object_compute']:.2f} s/object compute per worker")
    print(f"labels  {res['objects']} objects: {res['built']} built, {res['cached']} cached, "
          f"{len(res['errors'])} failed in {res['wall_s']:.1f} s; {rate}")
    return 1 if res["errors"] else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``dyngrasp``; returns the exit code (2 for user errors)."""
    args = build_parser().parse_args(argv)
    try:
        from .cli_rngnet import COMMANDS, UserError

        try:
            from .demo import demo_command
            from .eval_ap import eval_ap_command
            from .train_selector import main as train_selector

            cmds = {"bench": _bench, "sweep": _sweep, "labels": _labels, "eval-ap": eval_ap_command,
                    "demo": demo_command, "train-selector": train_selector, **COMMANDS}
            return cmds[args.command](args)
        except UserError as e:
            raise BenchError(str(e)) from None
    except BenchError as e:
        print(f"dyngrasp: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dyngrasp: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
