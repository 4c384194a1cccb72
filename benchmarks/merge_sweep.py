"""Add cells to a recorded sweep from 50-episode bench runs of the same policy (no rerun).

    .venv/bin/python benchmarks/merge_sweep.py SWEEP.json OUT.json VALUE=BENCH.json [VALUE=BENCH.json ...]

A sweep's cells are seeds seed..seed+episodes-1 (``dyngrasp sweep``); a bench run with the same policy, options
and overrides but for the swept key, seeds 0..49, holds those episodes as its first ones. Each VALUE=BENCH.json
becomes the cell of that value, summarised (:func:`dyngrasp.evaluation.stats.summarize`) over the bench's records
of the sweep's seeds; the rows are sorted by value. A bench whose policy or options differ from the sweep's, or
that lacks one of the seeds, is an error.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dyngrasp.evaluation.stats import summarize


def main(argv: list[str]) -> int:
    if len(argv) < 3:
        print(__doc__, file=sys.stderr)
        return 2
    sweep = json.loads(Path(argv[0]).read_text())
    rows, param = sweep["rows"], sweep["rows"][0]["param"]
    seeds = list(range(sweep["seed"], sweep["seed"] + sweep["episodes"]))
    for spec in argv[2:]:
        value, path = spec.split("=", 1)
        bench = json.loads(Path(path).read_text())
        for key in ("env", "policy", "policy_options"):
            if bench.get(key) != sweep.get(key):
                raise SystemExit(f"{path}: {key} {bench.get(key)!r} differs from the sweep's {sweep.get(key)!r}")
        by_seed = {e["seed"]: e for e in bench["per_episode"]}
        missing = [s for s in seeds if s not in by_seed]
        if missing:
            raise SystemExit(f"{path} lacks seeds {missing[:5]}")
        eps = [by_seed[s] for s in seeds]
        rows.append({"param": param, "value": float(value), **summarize(eps), "source": str(path)})
    sweep["rows"] = sorted(rows, key=lambda r: float(r["value"]))
    Path(argv[1]).write_text(json.dumps(sweep, indent=1))
    print(f"wrote {argv[1]}: {len(sweep['rows'])} cells ({', '.join(str(r['value']) for r in sweep['rows'])})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
