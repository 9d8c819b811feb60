"""What a mix of worlds costs the simulator: random-action steps per second of 4 robots in
`boxes` alone against a mix of all six built-in worlds, side by side in one process.

    .venv/bin/python bench/mix_speed.py [--rounds 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from navrl.config import SimConfig
from navrl.sim.env import VecNavEnv

WORLDS = ("boxes", "empty,pillars,boxes,warehouse,corridor,maze")


def robot_steps_per_s(world: str, steps: int = 3000, robots: int = 4) -> float:
    env = VecNavEnv(robots, SimConfig(world=world))
    try:
        env.reset(seed=0)
        actions = np.random.default_rng(0).integers(0, 7, size=(steps, robots))
        for a in actions[:200]:  # warm-up
            env.step(a)
        started = time.perf_counter()
        for a in actions[200:]:
            env.step(a)
        return (steps - 200) * robots / (time.perf_counter() - started)
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    for k in range(args.rounds):
        alone, mix = (robot_steps_per_s(world) for world in WORLDS)
        print(f"round {k + 1}: boxes {alone:,.0f}, mix of six {mix:,.0f} robot-steps/s ({mix / alone:.2f}×)")


if __name__ == "__main__":
    main()
