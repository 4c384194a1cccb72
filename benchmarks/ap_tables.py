"""Markdown tables of ``dyngrasp eval-ap --out`` results: the AP of each run, its shape families side by side,
and the worst objects of each run.

    python benchmarks/ap_tables.py out/ap_novel2/*.json [--worst 10] [--families] [--group old=everyday,primitive]

Rows are the files in the order given, named by their ``detector`` (and checkpoint, for rngnet).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _name(res: dict) -> str:
    name = res["detector"]
    cfg = res.get("detector_config") or {}
    resolved = cfg.get("resolved") or {}
    if res["detector"].startswith("rngnet") and resolved.get("checkpoint"):
        name += f" `{Path(str(resolved['checkpoint'])).stem.replace('rngnet_', '')}` ({resolved.get('backend')})"
        if (cfg.get("options") or {}).get("center_mode", "auto") != "auto":
            name += f", centres {cfg['options']['center_mode']}"
    return name


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("files", nargs="+")
    p.add_argument("--worst", type=int, default=10, help="objects per run in the worst-objects table")
    p.add_argument("--families", action="store_true", help="the per-family table")
    p.add_argument("--group", action="append", default=[], metavar="NAME=FAMILY,FAMILY",
                   help="the per-object AP pooled over the images of these families (repeatable)")
    a = p.parse_args()
    runs = [json.loads(Path(f).read_text()) for f in a.files]
    print("| detector | split | scenes | images | AP | AP0.8 | AP0.4 | mean per-object AP |\n"
          "|---|---|---|---|---|---|---|---|")
    for r in runs:
        objs = [o["AP"] for o in r.get("per_object", [])]
        mean = f"{sum(objs) / len(objs):.1f} ({len(objs)} objects)" if objs else ""
        print(f"| {_name(r)} | {r['split']} | {r['scenes']} | {r['images']} | {r['AP']:.2f} | {r['AP0.8']:.2f} | "
              f"{r['AP0.4']:.2f} | {mean} |")
    fams = sorted({f["family"] for r in runs for f in r.get("per_family", [])})
    if a.families and fams:
        print("\n| detector | " + " | ".join(fams) + " |\n|---|" + "---|" * len(fams))
        for r in runs:
            by = {f["family"]: f for f in r.get("per_family", [])}
            print(f"| {_name(r)} | " + " | ".join(f"{by[f]['AP']:.1f}" if f in by else "" for f in fams) + " |")
        first = {f["family"]: f for f in runs[0].get("per_family", [])}
        print("\nobjects (images) per family: " + ", ".join(f"{f} {first[f]['objects']} ({first[f]['images']})"
                                                       for f in fams if f in first))
    groups = [(g.split("=", 1)[0], set(g.split("=", 1)[1].split(","))) for g in a.group]
    if groups:
        print("\n| detector | " + " | ".join(f"{n} AP (object-images)" for n, _ in groups) + " |\n|---|"
              + "---|" * len(groups))
        for r in runs:
            cells = []
            for _, fams in groups:
                rows = [f for f in r.get("per_family", []) if f["family"] in fams]
                n = sum(f["images"] for f in rows)
                cells.append(f"{sum(f['AP'] * f['images'] for f in rows) / n:.1f} ({n})" if n else "")
            print(f"| {_name(r)} | " + " | ".join(cells) + " |")
    if a.worst:
        print(f"\n| detector | worst {a.worst} objects (AP over the images each appears in) |\n|---|---|")
        for r in runs:
            cells = ", ".join(f"{o['name']} {o['AP']:.1f} ({o['images']})" for o in r["per_object"][:a.worst])
            print(f"| {_name(r)} | {cells} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
