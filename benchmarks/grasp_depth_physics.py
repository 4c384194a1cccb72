"""Does a shallower RNGNet grasp hold in physics? The top grasps per view, executed with the free-floating Panda hand.

    python benchmarks/grasp_depth_physics.py [--depths 0.02,0.01,0.005] [--split val] [--scenes 10] [--top 2] \\
        [--approach 0.10] [--out out.json]

For each grasp depth (:class:`dyngrasp.rngnet.RNGNetDetector` ``grasp_depth``: how far the fingertips reach
beyond the predicted grasp point) the detector (256 centres, top 10 cells, the AP benchmark's settings) runs on
every view of the first ``--scenes`` scenes of ``--split`` (default the validation scenes, seen objects outside
the test set). The AP evaluator (:func:`dyngrasp.evaluation.ap.eval_image`) ranks and judges its grasps, and its
``--top`` best-scored grasps per view are executed in the whole scene with :mod:`envs.gripper_trial` (approach
from ``--approach`` m back, close, lift, shake, hold). Printed per depth: the physical success rate of those
grasps with its Wilson 95 % interval, the share the evaluator judged good (force closure at some mu <= 1.2), and
the success rate among the judged-good and judged-bad ones.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def pct(x: float | None) -> str:
    return "  -  " if x is None else f"{100 * x:5.1f}"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--depths", default="0.02,0.01,0.005")
    p.add_argument("--split", default="val")
    p.add_argument("--scenes", type=int, default=10)
    p.add_argument("--views", type=int, default=4)
    p.add_argument("--top", type=int, default=2, help="grasps executed per view (the evaluator's best-scored)")
    p.add_argument("--approach", type=float, default=0.10, help="approach distance (m); 0: the hand appears there")
    p.add_argument("--checkpoint", default=None)
    p.add_argument("--out", default=None)
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args()
    from tqdm import tqdm

    from dyngrasp.evaluation.ap import eval_image
    from dyngrasp.evaluation.runner import scene_frame
    from dyngrasp.evaluation.stats import wilson_interval
    from dyngrasp.rngnet import RNGNetDetector
    from envs.datasets import TestSet
    from envs.gripper_trial import GripperTrial, TrialConfig

    ts = TestSet(a.split, scenes=a.scenes, views=a.views)
    scenes = [ts[i] for i in range(a.scenes)]
    rows, trials = [], []
    with GripperTrial(TrialConfig(approach_distance=a.approach)) as trial:
        for depth in (float(d) for d in a.depths.split(",")):
            det = RNGNetDetector(a.checkpoint, num_centers=256, top_k=10, grasp_depth=depth)
            done = []
            jobs = [(i, v) for i in range(a.scenes) for v in range(len(scenes[i]["T_world_cam"]))]
            for i, v in tqdm(jobs, desc=f"depth {depth}", unit="view", disable=a.no_progress, file=sys.stderr):
                scene = scenes[i]
                _, info = eval_image(det.detect(scene_frame(scene, v)), scene, v, return_details=True)
                g = info["grasps"].transformed(scene["T_world_cam"][v], "world")
                objs = list(zip([str(n) for n in scene["object_catalogue"]], scene["T_world_obj"]))
                for j in range(min(a.top, len(g))):
                    r = trial.run(objs, int(info["object"][j]), g.translations[j], g.rotations[j],
                                  float(g.widths[j]), float(g.depths[j]))
                    done.append({"depth": depth, "scene": i, "view": v, "rank": j, "mu": float(info["mu"][j]),
                                 "success": bool(r.success), "reason": r.reason})
            n = len(done)
            k = sum(t["success"] for t in done)
            good = [t for t in done if t["mu"] > 0]
            bad = [t for t in done if t["mu"] <= 0]
            lo, hi = wilson_interval(k, n)
            row = {"depth": depth, "n": n, "success": k / n if n else None, "ci95": [lo, hi],
                   "judged_good": len(good) / n if n else None,
                   "success_if_good": sum(t["success"] for t in good) / len(good) if good else None,
                   "success_if_bad": sum(t["success"] for t in bad) / len(bad) if bad else None,
                   "n_good": len(good), "n_bad": len(bad)}
            rows.append(row)
            trials += done
            print(f"depth {depth:.4f} m: {k}/{n} held = {pct(row['success'])} % [{100 * lo:.1f}, {100 * hi:.1f}]; "
                  f"judged good {pct(row['judged_good'])} %; held if good {pct(row['success_if_good'])} % "
                  f"(n {len(good)}), if bad {pct(row['success_if_bad'])} % (n {len(bad)})", flush=True)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps({"args": vars(a), "rows": rows, "trials": trials}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
