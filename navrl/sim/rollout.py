"""Episodes under a uniformly random policy: a smoke test of a world and a speed reading."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from navrl.config import OUTCOMES, RunConfig, SimConfig, apply_overrides, parse_overrides
from navrl.errors import ConfigError
from navrl.sim.env import NavEnv, make_config


def rollout_config(*, world: str, action: str, overrides: Sequence[str] = ()) -> SimConfig:
    """The simulator settings of a rollout. Keys may be written as in `navrl train --set`
    (``sim.lidar.n_beams``) or bare (``lidar.n_beams``); errors name them in full."""
    run_sections = {f.name for f in dataclasses.fields(RunConfig)} - {"sim"}
    pairs = {}
    for key, value in parse_overrides(overrides).items():
        if key.split(".")[0] in run_sections:
            raise ConfigError(
                f"'{key}' is not a simulator setting: a random rollout has no learner or schedule "
                "(give sim.* settings, see navrl config keys)"
            )
        pairs[key.removeprefix("sim.")] = value
    cfg = make_config(world=world, action=action)
    return apply_overrides(cfg, pairs, prefix="sim.") if pairs else cfg


def random_rollout(
    *, world: str, action: str, episodes: int, seed: int, overrides: Sequence[str] = ()
) -> dict[str, Any]:
    """Run ``episodes`` episodes (episode k seeded with seed + k) with random actions."""
    env = NavEnv(rollout_config(world=world, action=action, overrides=overrides))
    rows, steps_total = [], 0
    start = time.perf_counter()
    try:
        env.action_space.seed(seed)
        for k in range(episodes):
            env.reset(seed=seed + k)
            ret, steps, done, info = 0.0, 0, False, {}
            while not done:
                _, r, terminated, truncated, info = env.step(env.action_space.sample())
                ret += r
                steps += 1
                done = terminated or truncated
            steps_total += steps
            rows.append(
                {
                    "episode": k,
                    "seed": seed + k,
                    "outcome": info["outcome"],
                    "steps": steps,
                    "return": ret,
                    "path_length_m": info["path_length_m"],
                }
            )
    finally:
        env.close()
    elapsed = time.perf_counter() - start
    outcomes = [r["outcome"] for r in rows]
    return {
        "world": world,
        "episodes": rows,
        "rates": {o: float(np.mean([x == o for x in outcomes])) for o in OUTCOMES},
        "steps_per_s": steps_total / elapsed if elapsed > 0 else 0.0,
    }
