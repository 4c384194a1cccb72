"""Copy a trained RNGNet ``model.pt`` into the package as the shipped checkpoint, with its JSON card.

    python benchmarks/ship_checkpoint.py --run out/rngnet_main --data out/rngnet_data [--ap ap_seen.json ...] \\
        [--name rngnet_panda_kd]

The card records the training data (scenes, images, labels, objects: seen split only), the budget
(steps, patches, wall time, machine) and, when given, the AP results of ``dyngrasp eval-ap --out``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

import torch

_WIDTHS = {32: "half-width", 16: "quarter-width"}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--run", required=True)
    p.add_argument("--data", required=True)
    p.add_argument("--ap", nargs="*", default=[])
    p.add_argument("--note", default=None, help="free text recorded in the card")
    p.add_argument("--eval", default=None, help="the detector settings the AP files were measured with")
    p.add_argument("--name", default="rngnet_panda", help="file stem: rngnet_panda, rngnet_panda_kd, ...")
    p.add_argument("--dest", default=str(Path(__file__).resolve().parents[1] / "dyngrasp/rngnet/checkpoints"))
    a = p.parse_args()
    run, data = Path(a.run), Path(a.data)
    ck = torch.load(run / "model.pt", map_location="cpu", weights_only=False)
    meta = json.loads((data / "data.json").read_text())
    import numpy as np

    images = labels = 0
    for f in sorted(data.glob("shard_*.npz")):
        with np.load(f) as d:
            images += len(d["K"])
            labels += len(d["grasp_t"])
    tc = ck["train_config"]
    width = int(ck["model_config"].get("width", 32))
    card = {
        "model": f"RNGNet ({_WIDTHS.get(width, f'{width}-channel')} ResNet-18, stride-1 5x5 stem, Point-wise Gates), "
                 "dyngrasp reimplementation",
        "parameters": int(sum(v.numel() for k, v in ck["model"].items()
                              if "running" not in k and "num_batches" not in k)),
        "gripper": "Franka Panda (0.08 m opening), w_ref = 0.06 m",
        "patch_size": ck["sampler_config"]["patch_size"],
        "training_data": {"objects": "seen split only (random_urdfs 000-699 with cached labels)",
                          "object_count": len(meta.get("pool", [])),
                          "scenes": images // max(int(meta.get("views") or 1), 1),
                          "views_per_scene": meta.get("views"), "images": images, "labels": labels,
                          "camera_distance_m": meta.get("distance"), "elevation_deg": meta.get("elevation_deg"),
                          "roll_deg": meta.get("roll_deg"), "max_mu": meta.get("max_mu"),
                          "label_protocol": meta.get("label_protocol", "graspnet")},
        "budget": {"steps": ck["step"], "patches_per_step": tc["images"] * tc["per_image"],
                   "patches_seen": ck["step"] * tc["images"] * tc["per_image"],
                   "wall_minutes": round(float(ck.get("elapsed_s", 0.0)) / 60.0, 1), "bf16": tc["bf16"],
                   "machine": f"{platform.machine()} CPU, 2 cores shared with other jobs, torch {torch.__version__}"},
        "anchors": {k: [round(float(v), 4) for v in ck[k]] for k in ("gamma", "beta")},
        "ap": {}, "ap_settings": a.eval, "note": a.note,
        "licence": "weights trained by the dyngrasp project on its own synthetic data",
    }
    if ck.get("init"):  # a fine-tune: the cost of its starting point counts too
        b = card["budget"]
        b["fine_tuned_from"] = {"steps": ck.get("init_step"),
                                "wall_minutes": round(float(ck.get("init_elapsed_s", 0.0)) / 60.0, 1)}
        b["total_steps"] = int(ck["step"]) + int(ck.get("init_step") or 0)
        b["total_wall_minutes"] = round(b["wall_minutes"] + b["fine_tuned_from"]["wall_minutes"], 1)
    if ck.get("teacher"):  # distilled: the teacher's outputs were half of the loss
        card["budget"]["teacher"] = Path(str(ck["teacher"])).name
        card["budget"]["distill_weight"] = tc.get("distill_weight")
    for f in a.ap:
        r = json.loads(Path(f).read_text())
        key = r["split"] + ("+hand" if str(r.get("detector", "")).endswith("+hand") else "")
        card["ap"][key] = {k: round(r[k], 2) for k in ("AP", "AP0.8", "AP0.4")} | {
            "scenes": r["scenes"], "protocol": r.get("protocol", "graspnet")}
    dest = Path(a.dest)
    dest.mkdir(parents=True, exist_ok=True)
    slim = {k: v for k, v in ck.items() if k != "optimizer"}
    torch.save(slim, dest / f"{a.name}.pt")
    (dest / f"{a.name}.json").write_text(json.dumps(card, indent=1) + "\n")
    size = (dest / f"{a.name}.pt").stat().st_size / 1e6
    print(f"wrote {dest / a.name}.pt ({size:.1f} MB) and {a.name}.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
