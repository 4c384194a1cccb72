"""Does the observed-clearance test survive depth noise? One conveyor frame with ``camera.depth_noise``, the closed
loop run 70 control steps (seed 100) with and without ``clearance_check``, then one perception of that frame.

    .venv/bin/python benchmarks/clearance_under_noise.py [--noise 0.01]

Prints, for each setting, the grasps the Perceiver kept on the frame, the grasps the clearance test rejected over
the run and the targets the loop chose.
"""

from __future__ import annotations

import argparse

import envs  # noqa: F401 - registers the envs
import policies
from dyngrasp.app.jobs import make_env
from dyngrasp.panda import RobotState


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--noise", type=float, default=0.01, help="m, std of the depth noise")
    args = ap.parse_args()
    for check in (True, False):
        env = make_env("ConveyorGrasp-v0", {"camera": {"depth_noise": args.noise}})
        pol = policies.make_policy("closed_loop", env, options={"clearance_check": check})
        obs, info = env.reset(seed=100)
        pol.reset(obs, info)
        for _ in range(70):
            obs, _, _, _, info = env.step(pol.act(obs, info))
        p = pol.perceiver.perceive(env.unwrapped.frame(obs), RobotState.from_obs(obs["robot"]))
        print(f"depth noise {args.noise} m, clearance_check={check}: {len(p.grasps)} grasps kept on the frame, "
              f"{pol.perceiver.rejected} rejected by the clearance test over the run, "
              f"{pol.counts.get('targets', 0)} targets chosen")
        env.close()


if __name__ == "__main__":
    main()
