"""Per-frame cost of the two renderers on the same scene, measured in one run.

    python benchmarks/render_speed.py [--frames 20]

The env runs state-only and the frame is drawn after each step, so every frame sees the arm and the
objects where they have moved to (the ray caster reuses a part's last cast only if it has not moved).
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

import envs  # noqa: F401


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=20)
    args = ap.parse_args()
    res = {}
    for renderer in ("raycast", "tiny"):
        env = gym.make("ConveyorGrasp-v0", obs_mode="state", camera={"renderer": renderer})
        env.reset(seed=0)
        cam, rng = env.unwrapped.camera, np.random.default_rng(0)
        ms = []
        for _ in range(args.frames):
            env.step(np.array([0.2, 0.1, 0, 0, 0, 0.3, -1], np.float32))
            t0 = time.perf_counter()
            cam.capture(rng)
            ms.append((time.perf_counter() - t0) * 1000)
        res[renderer] = statistics.median(ms)
        env.close()
    for r, v in res.items():
        print(f"{r:<8} 640x360 RGB-D frame: median {v:6.1f} ms")
    print(f"tiny / raycast = {res['tiny'] / res['raycast']:.1f}x")


if __name__ == "__main__":
    main()
