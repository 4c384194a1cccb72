"""Episodes per hour of one benchmark on each executor, measured in one run: ``serial``, ``process`` and ``ray``
with the same seeds, and whether every executor gave the same per-episode records.

    python benchmarks/scale_out.py --env ConveyorGrasp-v0 --policy closed_loop --episodes 100 --workers 2 \
        --out out/scale_out.json

Each executor runs the same ``dyngrasp bench`` request (:func:`dyngrasp.app.bench.run_episodes`), one after
another. Start-up (Ray's local cluster, the worker processes importing the code) is timed apart from the
episodes; the rate is episodes per hour after start-up.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dyngrasp.app.bench import RunOptions, parse_overrides, parse_policy_options, run_episodes


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="ConveyorGrasp-v0")
    p.add_argument("--policy", default="closed_loop")
    p.add_argument("--policy-arg", dest="policy_options", action="append", default=[])
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--executors", default="serial,process,ray")
    p.add_argument("--out", required=True)
    a = p.parse_args()
    overrides, options = parse_overrides(a.overrides), parse_policy_options(a.policy_options)
    rows, records = [], {}
    for ex in a.executors.split(","):
        workers = 1 if ex == "serial" else a.workers
        stream = str(Path(a.out).with_suffix(f".{ex}.jsonl"))
        res = run_episodes(a.env, a.policy, a.episodes, a.seed, overrides, progress=True, policy_options=options,
                           run=RunOptions(ex, workers, None, a.threads, stream, False))
        run = res["run"]
        records[ex] = res["per_episode"]
        rows.append({"executor": ex, "workers": workers, "threads": a.threads, "startup_s": run["startup_s"],
                     "run_s": run["run_s"], "wall_time_s": run["wall_time_s"],
                     "episodes_per_hour": 3600.0 * a.episodes / run["run_s"], "success_rate": res["success_rate"],
                     "ci95": res["ci95"], "policy_config": res["policy_config"]})
        print(f"{ex}: {json.dumps({k: v for k, v in rows[-1].items() if k != 'policy_config'})}", flush=True)
    base = rows[0]
    head = f"{'executor':<10} {'workers':>7} {'start-up s':>10} {'episodes s':>10} {'episodes/h':>10} " \
           f"{'speed-up':>8}  same records as {base['executor']}"
    print(head)
    print("-" * len(head))
    for r in rows:
        same = records[r["executor"]] == records[base["executor"]]
        r["speedup"] = r["episodes_per_hour"] / base["episodes_per_hour"]
        r["same_records"] = same
        print(f"{r['executor']:<10} {r['workers']:>7} {r['startup_s']:>10.1f} {r['run_s']:>10.1f} "
              f"{r['episodes_per_hour']:>10.1f} {r['speedup']:>7.2f}x  {'yes' if same else 'NO'}")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps({"env": a.env, "policy": a.policy, "policy_options": options,
                                       "overrides": overrides, "episodes": a.episodes, "seed": a.seed,
                                       "rows": rows}, indent=2) + "\n")
    print(f"wrote {a.out}")
    return 0 if all(r["same_records"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
