"""Hashes of what every scene shows on seeds 0..N-1: the reset observation and then ``steps`` steps of a fixed
action sequence (zeros, then the gripper closing), so that a refactor can be checked bit-identical.

    python benchmarks/scene_hashes.py --seeds 10 --steps 30 --out out/scene_hashes.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys

import gymnasium as gym
import numpy as np

import envs


def _digest(obs, h) -> None:
    items = obs.items() if isinstance(obs, dict) else [("obs", obs)]
    for k, v in sorted(items):
        h.update(k.encode())
        h.update(np.ascontiguousarray(v).tobytes())


def scene_hash(env_id: str, seed: int, steps: int, obs_mode: str) -> str:
    """SHA-256 of the observations of one episode's first ``steps`` steps."""
    env = gym.make(env_id, obs_mode=obs_mode)
    try:
        obs, _ = env.reset(seed=seed)
        h = hashlib.sha256()
        _digest(obs, h)
        a = np.zeros(env.action_space.shape, dtype=env.action_space.dtype)
        for i in range(steps):
            a[-1] = 1.0 if i >= steps // 2 else -1.0
            obs, r, term, trunc, _ = env.step(a)
            _digest(obs, h)
            h.update(np.float64(r).tobytes())
            if term or trunc:
                break
        return h.hexdigest()
    finally:
        env.close()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--obs-mode", default="rgbd")
    p.add_argument("--out")
    a = p.parse_args()
    out = {eid: [scene_hash(eid, s, a.steps, a.obs_mode) for s in range(a.seeds)] for eid in envs.ENV_IDS}
    for eid, hs in out.items():
        print(eid, hashlib.sha256("".join(hs).encode()).hexdigest()[:16])
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"seeds": a.seeds, "steps": a.steps, "obs_mode": a.obs_mode, "hashes": out}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
