"""Env speed: control steps per second as a multiple of real time, and reset time.

    python benchmarks/env_speed.py [--steps 200] [--resets 20]

Runs each scene with a fixed action sequence (a slow sweep of the arm, gripper open),
state-only and with RGB-D at the default 640x360, and prints medians over repeats, by wall
clock and by the process's CPU time (``time.process_time``: all its threads). On a shared
machine the wall clock also counts other jobs' time; the CPU column does not, and is what an
idle machine of this kind would give (less, for RGB-D, where the ray casting uses 2 threads).
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

import envs


def _actions(n: int) -> list[np.ndarray]:
    t = np.arange(n) * 0.05
    return [np.array([0.3 * np.sin(0.5 * s), 0.3 * np.cos(0.4 * s), 0.1 * np.sin(s), 0, 0, 0.2, -1.0], np.float32)
            for s in t]


def measure(env_id: str, obs_mode: str, steps: int, resets: int) -> dict:
    env = gym.make(env_id, obs_mode=obs_mode)
    u = env.unwrapped
    env.reset(seed=0)
    acts = _actions(steps)
    rates, cpu_rates = [], []
    for rep in range(3):
        env.reset(seed=rep)
        t0, c0 = time.perf_counter(), time.process_time()
        n = 0
        for a in acts:
            _, _, term, trunc, _ = env.step(a)
            n += 1
            if term or trunc:
                env.reset(seed=rep + 100)
        rates.append(n / (time.perf_counter() - t0))
        cpu_rates.append(n / (time.process_time() - c0))
    reset_ms, reset_cpu_ms = [], []
    for s in range(resets):
        c0 = time.process_time()
        env.reset(seed=1000 + s % 5)  # objects repeat: measures the steady state, not first mesh loads
        reset_cpu_ms.append((time.process_time() - c0) * 1000)
        reset_ms.append(u.reset_time * 1000)
    env.close()
    sps = statistics.median(rates)
    cps = statistics.median(cpu_rates)
    return {"env": env_id, "obs_mode": obs_mode, "steps_per_s": sps, "x_real_time": sps * u.control_dt,
            "cpu_steps_per_s": cps, "cpu_x_real_time": cps * u.control_dt,
            "reset_ms_median": statistics.median(reset_ms), "reset_cpu_ms_median": statistics.median(reset_cpu_ms)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--resets", type=int, default=20)
    args = ap.parse_args()
    print(f"{'env':<18} {'obs':<6} {'steps/s':>8} {'x real time':>12} {'cpu x real time':>16} {'reset ms':>9} "
          f"{'reset cpu ms':>13}")
    for eid in envs.ENV_IDS:
        for mode in ("state", "rgbd"):
            r = measure(eid, mode, args.steps, args.resets)
            print(f"{eid:<18} {mode:<6} {r['steps_per_s']:8.1f} {r['x_real_time']:12.2f} {r['cpu_x_real_time']:16.2f} "
                  f"{r['reset_ms_median']:9.1f} {r['reset_cpu_ms_median']:13.1f}", flush=True)


if __name__ == "__main__":
    main()
