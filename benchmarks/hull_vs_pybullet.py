"""Does the evaluator's hull collision test call the same grasps collisions as PyBullet does?

    python benchmarks/hull_vs_pybullet.py out/physics/physics_agreement_v3_atpose.json [--settle 0.0005]

Reads the static trials (``--approach 0``) of a ``benchmarks/physics_agreement.py`` output, in which PyBullet
measured how deep the open hand overlapped each body where it appeared (``spawn_penetration``; the trial fails
a grasp as a collision beyond 2 mm). For the same grasps in the same test scenes it runs
:func:`dyngrasp.panda_hulls.hull_penetration` / :func:`~dyngrasp.panda_hulls.hull_collision` (what the
``panda-hull`` protocol uses) and prints how often the two agree. Trials whose target moved more than
``--settle`` m when the trial let the scene settle again are also shown apart: there PyBullet judged a
slightly different scene.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("trials", help="physics_agreement.py --out JSON of a run with --approach 0")
    p.add_argument("--settle", type=float, default=0.0005, help="m; 'settled' trials moved less than this")
    a = p.parse_args()
    from dyngrasp.evaluation.scene_models import object_models, scene_geometry, scene_solids
    from dyngrasp.geometry import invert_transform
    from dyngrasp.panda_hulls import PANDA_SPAWN_TOLERANCE, hull_collision, hull_penetration
    from envs.datasets import TestSet

    d = json.loads(open(a.trials).read())
    if d["trial_config"].get("approach_distance", 0.1) != 0:
        print("these trials approached the grasp: spawn_penetration is not at the grasp pose", file=sys.stderr)
        return 2
    ts = TestSet("seen", scenes=d["args"]["scenes"], views=d["args"]["views"])
    geos: dict[tuple[int, int], tuple[dict, list]] = {}
    rows, t0 = [], time.perf_counter()
    for tr in d["trials"]:
        key = (tr["scene"], tr["view"])
        if key not in geos:
            scene = ts[tr["scene"]]
            models = object_models(scene)
            geos[key] = (scene_geometry(scene, tr["view"], models), models, scene)
        geo, models, scene = geos[key]
        T = invert_transform(scene["T_world_cam"][tr["view"]])
        t = T[:3, :3] @ np.asarray(tr["t"]) + T[:3, 3]
        R = T[:3, :3] @ np.asarray(tr["R"])
        obj, table = hull_penetration(t[None], R[None], np.array([tr["width"]]), np.array([tr["depth"]]),
                                      scene_solids(geo, models), table=geo["table_plane"])
        ours = bool(hull_collision(obj, table)[0])
        pyb = max(tr["trial"]["spawn_penetration"].values()) > PANDA_SPAWN_TOLERANCE
        rows.append((ours, pyb, tr["trial"]["settle_shift"] < a.settle))
    print(f"{len(rows)} grasps in {time.perf_counter() - t0:.0f} s")
    print("| trials | n | agree | PyBullet collision only | hull test only | both |")
    print("|---|---|---|---|---|---|")
    for name, sel in (("all", [True] * len(rows)), (f"settled (< {1000 * a.settle:g} mm)", [r[2] for r in rows])):
        r = np.array([x[:2] for x, s in zip(rows, sel) if s], dtype=bool).reshape(-1, 2)
        print(f"| {name} | {len(r)} | {100 * (r[:, 0] == r[:, 1]).mean():.1f} % | {(~r[:, 0] & r[:, 1]).sum()} | "
              f"{(r[:, 0] & ~r[:, 1]).sum()} | {(r[:, 0] & r[:, 1]).sum()} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
