"""How still is a ClutterGrasp-v0 scene at time 0? Object drift over the first second, per spawn rule.

    python benchmarks/clutter_settle.py [--scenes 12] [--seed 2000]

Each scene is reset (seed, seed + 1, ...), then the arm holds still with the gripper open for 20
control steps (1 s); the table prints, per spawn rule, the median displacement of the objects and the
share that moved more than 5 mm.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import envs  # noqa: F401


def drift(spawn: str, scenes: int, seed: int) -> np.ndarray:
    env = gym.make("ClutterGrasp-v0", obs_mode="state", clutter={"spawn": spawn})
    u = env.unwrapped
    out: list[float] = []
    hold = np.zeros(7, np.float32)
    hold[6] = -1.0
    for s in range(scenes):
        env.reset(seed=seed + s)
        p0 = {n: np.array(u.sim.get_pose(n)[0]) for n in u.task.objects}
        for _ in range(20):
            env.step(hold)
        out += [float(np.linalg.norm(np.array(u.sim.get_pose(n)[0]) - p)) for n, p in p0.items() if u.sim.has_body(n)]
    env.close()
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=12)
    ap.add_argument("--seed", type=int, default=2000)
    args = ap.parse_args()
    print(f"{'spawn':<6} {'objects':>7} {'median drift mm':>16} {'> 5 mm':>7} {'max mm':>7}")
    for spawn in ("stack", "drop"):
        d = drift(spawn, args.scenes, args.seed)
        print(f"{spawn:<6} {len(d):7d} {np.median(d) * 1000:16.2f} {(d > 0.005).mean():7.1%} {d.max() * 1000:7.1f}")


if __name__ == "__main__":
    main()
