"""Where the closed loop's perception time goes: one RGB-D frame, the Perceiver's stages timed separately.

    .venv/bin/python benchmarks/perception_profile.py [--checkpoint panda-kd] [--threads 2] [--repeats 10]

Runs the default closed loop for 70 control steps of a conveyor episode (seed 100, so the objects are in view),
then times on that frame: the whole ``Perceiver.perceive`` (mask, detector, observed-clearance test), the mask
alone and the detector alone on that mask (ms per call, mean over ``repeats``). Wall clock of this machine.
"""

from __future__ import annotations

import argparse
import time

import envs  # noqa: F401 - registers the envs
import policies
from dyngrasp.app.jobs import make_env, pin_threads
from dyngrasp.panda import RobotState


def _ms(fn, repeats: int) -> float:
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats * 1000.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", default="panda-kd")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    pin_threads(args.threads)
    env = make_env("ConveyorGrasp-v0", {})
    pol = policies.make_policy("closed_loop", env, options={"detector_options": {"checkpoint": args.checkpoint}})
    obs, info = env.reset(seed=100)
    pol.reset(obs, info)
    for _ in range(70):
        obs, _, _, _, info = env.step(pol.act(obs, info))
    frame, state = env.unwrapped.frame(obs), RobotState.from_obs(obs["robot"])
    p = pol.perceiver
    mask, _ = p.mask(frame, state)
    print(f"checkpoint {args.checkpoint}, {args.threads} threads, {int(mask.sum())} mask pixels, "
          f"{args.repeats} repeats (ms per call)")
    print(f"perceive (mask + detect + clearance) {_ms(lambda: p.perceive(frame, state), args.repeats):8.1f}")
    print(f"mask alone                           {_ms(lambda: p.mask(frame, state), args.repeats):8.1f}")
    print(f"detector alone                       {_ms(lambda: pol.detector.detect(frame, mask), args.repeats):8.1f}")
    env.close()


if __name__ == "__main__":
    main()
