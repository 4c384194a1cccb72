"""Scalars of TensorBoard event files as CSV (step, then one column per tag), e.g. the training reward of a
`dyngrasp train-selector` run:

    .venv/bin/python benchmarks/tb_scalars.py out/sel/logs rollout/ep_rew_mean rollout/ep_len_mean > curve.csv
"""

from __future__ import annotations

import argparse
import glob
import os
import sys


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folder", help="folder holding events.out.tfevents.* files (searched recursively)")
    ap.add_argument("tags", nargs="+")
    args = ap.parse_args()
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    rows: dict[int, dict[str, float]] = {}
    files = sorted(glob.glob(os.path.join(args.folder, "**", "events.out.tfevents.*"), recursive=True))
    if not files:
        raise SystemExit(f"no TensorBoard event files under {args.folder}")
    for f in files:
        ea = EventAccumulator(f)
        ea.Reload()
        for tag in args.tags:
            if tag in ea.Tags()["scalars"]:
                for e in ea.Scalars(tag):
                    rows.setdefault(int(e.step), {})[tag] = float(e.value)
    w = sys.stdout
    w.write(",".join(["step", *args.tags]) + "\n")
    for step in sorted(rows):
        w.write(",".join([str(step), *(f"{rows[step][t]:.4f}" if t in rows[step] else "" for t in args.tags)]) + "\n")


if __name__ == "__main__":
    main()
