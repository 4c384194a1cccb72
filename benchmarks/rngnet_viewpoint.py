"""AP against camera distance: the similar-split test scenes re-rendered with every camera at 0.5, 0.7 or 0.9 m.

    python benchmarks/rngnet_viewpoint.py --detector rngnet --scenes 10 [--distances 0.5,0.7,0.9] [--out vp.json]

Scene i uses the same env seed as similar test scene i (same objects and poses); its 4 cameras keep the
test set's azimuth spread and elevation range (35-75 degrees) but sit at one fixed distance from the
workspace centre. Scenes are cached under ``out/viewpoint/``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _poses(distance: float):
    from dyngrasp.geometry import look_at

    def make(rng: np.random.Generator, centre: np.ndarray) -> list[np.ndarray]:
        base = rng.uniform(0.0, 2.0 * np.pi)
        out = []
        for k in range(4):
            az = base + np.pi / 2 * k + np.deg2rad(rng.uniform(-15, 15))
            el = np.deg2rad(rng.uniform(35.0, 75.0))
            eye = centre + distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
            out.append(look_at(eye, centre))
        return out

    return make


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--detector", default="rngnet")
    p.add_argument("--checkpoint", default=None)
    p.add_argument("--scenes", type=int, default=10)
    p.add_argument("--num-centers", type=int, default=128, help="rngnet only")
    p.add_argument("--top-k", type=int, default=5, help="rngnet only")
    p.add_argument("--distances", default="0.5,0.7,0.9")
    p.add_argument("--cache", default="out/viewpoint")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    from dyngrasp.detection.registry import make_detector
    from dyngrasp.evaluation.ap import summarize_accuracy
    from dyngrasp.evaluation.runner import eval_scene
    from envs.datasets import _from_npz, render_clutter_scene, scene_seed

    opts = {"num_centers": a.num_centers, "top_k": a.top_k} if a.detector == "rngnet" else {}
    if a.checkpoint and a.detector == "rngnet":
        opts["checkpoint"] = a.checkpoint
    det = make_detector(a.detector, opts)
    rows = []
    for dist in (float(x) for x in a.distances.split(",")):
        accs = []
        for i in range(a.scenes):
            f = Path(a.cache) / f"similar_{i:04d}_d{dist:.2f}.npz"
            if f.exists():
                with np.load(f) as d:
                    scene = _from_npz(d)
            else:
                scene = render_clutter_scene("similar", scene_seed("similar", i), _poses(dist))
                f.parent.mkdir(parents=True, exist_ok=True)
                np.savez_compressed(f, **scene)
            acc, _ = eval_scene(det, scene)
            accs.append(acc)
        s = summarize_accuracy(np.concatenate(accs))
        rows.append({"distance_m": dist, "images": int(sum(len(x) for x in accs)), **{k: s[k] for k in
                                                                                      ("AP", "AP0.8", "AP0.4")}})
        print(f"{a.detector} camera at {dist:.1f} m: AP {s['AP']:6.2f}  AP0.8 {s['AP0.8']:6.2f}  "
              f"AP0.4 {s['AP0.4']:6.2f}  ({rows[-1]['images']} images)", flush=True)
    if a.out:
        Path(a.out).write_text(json.dumps({"detector": a.detector, "scenes": a.scenes, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
