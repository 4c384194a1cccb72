"""RNGNet ablations at one shared reduced budget: train each variant, then AP on the first scenes of a split.

    python benchmarks/rngnet_ablations.py --data out/rngnet_data --steps 400 --scenes 5 --split similar \\
        [--variants none,no-norm,fixed-size,...] [--out out/ablations.json]

Every variant trains from scratch with the same seed, steps, batch and patch size (runs in
``out/ablations/<variant>``, resumable); the table reports AP / AP0.8 / AP0.4 (percent). A variant is an
ablation of ``dyngrasp.app.cli_rngnet.ABLATIONS`` or several joined by '+'. The default list holds the rows of the
paper's two cumulative tables: Normalized Grasp Space (none of Norm / Adapt / Rand, then Norm, Norm + Adapt, all
three) and input modality (Z, Z + XY, Z + XY + RGB without the gate, then with it).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

PAPER_ROWS = ("fixed-size+no-scale-aug+no-norm", "fixed-size+no-scale-aug", "no-scale-aug", "none",
              "z-only+no-gate", "depth-only+no-gate", "no-gate")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True)
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--scenes", type=int, default=5)
    p.add_argument("--split", default="similar", help="test split, or several joined by ','")
    p.add_argument("--patch-size", type=int, default=32)
    p.add_argument("--variants", default=",".join(PAPER_ROWS))
    p.add_argument("--runs", default="out/ablations")
    p.add_argument("--threads", type=int, default=1, help="torch threads for training")
    p.add_argument("--seed", type=int, default=0, help="training seed (runs of seed k > 0 go to RUNS/<variant>-seedk)")
    p.add_argument("--num-centers", type=int, default=256, help="patch centres per image at evaluation")
    p.add_argument("--top-k", type=int, default=10, help="anchor cells decoded per patch at evaluation")
    p.add_argument("--grasp-depth", type=float, default=None,
                   help="fingertip depth at evaluation (m; default: the detector's, 0.01 since 2026-12-16 night)")
    p.add_argument("--stereo", type=float, default=0.0,
                   help="training: chance that an image passes through the active-stereo camera model")
    p.add_argument("--sensor", default="ideal", choices=["ideal", "stereo"], help="test images: ideal or stereo")
    p.add_argument("--fp32", action="store_true",
                   help="train and evaluate in fp32 (ONNX Runtime) instead of bf16: for CPUs without native bf16")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    from dyngrasp.app.cli_rngnet import _sampler_for
    from dyngrasp.app.scene_sources import CachedTestScenes
    from dyngrasp.evaluation.runner import eval_split
    from dyngrasp.rngnet.detector import RNGNetDetector
    from dyngrasp.rngnet.train import TrainConfig, train

    rows = []
    splits = a.split.split(",")
    for v in a.variants.split(","):
        sampler, model = _sampler_for(v, a.patch_size)
        sampler = dataclasses.replace(sampler, stereo=a.stereo)
        run = Path(a.runs) / (v if a.seed == 0 else f"{v}-seed{a.seed}")
        cfg = TrainConfig(a.data, str(run), steps=a.steps, seed=a.seed, images=4, per_image=16, bf16=not a.fp32,
                          warmup=50,
                          shift_steps=a.steps // 3, shift_every=max(a.steps // 12, 1), ckpt_every=100,
                          reload_every=0, threads=a.threads, model=model, sampler=sampler)
        tr = train(cfg, resume=True, progress=False)
        det = RNGNetDetector(run / "model.pt", backend="onnx" if a.fp32 else "bf16", num_centers=a.num_centers,
                             top_k=a.top_k, threads=a.threads, grasp_depth=a.grasp_depth)
        for split in splits:
            res = eval_split(det, split, scenes=a.scenes, source=CachedTestScenes(), progress=False, sensor=a.sensor)
            row = {"variant": v, "seed": a.seed, "split": split, "AP": res["AP"], "AP0.8": res["AP0.8"],
                   "AP0.4": res["AP0.4"], "images": res["images"],
                   "train_minutes": tr["wall_s"] / 60.0, "steps": tr["steps"]}
            rows.append(row)
            print(f"{v:<13} {split:<8} AP {row['AP']:6.2f}  AP0.8 {row['AP0.8']:6.2f}  AP0.4 {row['AP0.4']:6.2f}  "
                  f"({row['images']} images, {row['steps']} steps, {row['train_minutes']:.1f} min)", flush=True)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps({"split": a.split, "scenes": a.scenes, "steps": a.steps, "data": a.data,
                                           "stereo": a.stereo, "sensor": a.sensor, "fp32": a.fp32,
                                           "num_centers": a.num_centers, "top_k": a.top_k,
                                           "grasp_depth": det.grasp_depth, "rows": rows},
                                          indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
