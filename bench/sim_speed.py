"""Simulator throughput: env steps per second with random actions, side by side in one run.

    python bench/sim_speed.py            # the README table (about a minute)
    python bench/sim_speed.py --quick    # fewer steps, for a smoke test

Rows: NavEnv (one robot, one pybullet client); VecNavEnv with N robots in one world and one
batched ray call per step (pybullet tracing it on one thread, the default, or two); and the
naive reference, N separate NavEnv clients stepped in turn. Run it on an idle machine:
ray threads wait for a free core. Each cell is the median of ``--repeats`` timed runs after
a warm-up, in robot-steps/s. Episodes reset as they end (inside the timing), as in training.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np

from navrl.sim import NavEnv, VecNavEnv


def time_nav_env(beams: int, steps: int, seed: int) -> float:
    env = NavEnv(world="boxes", overrides={"lidar.n_beams": beams, "ray_threads": 1})
    actions = np.random.default_rng(seed).integers(0, env.action_space.n, size=steps)
    env.reset(seed=seed)
    start = time.perf_counter()
    for a in actions:
        *_, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def time_vec_env(n: int, beams: int, steps: int, seed: int, threads: int = 1) -> float:
    env = VecNavEnv(n, world="boxes", overrides={"lidar.n_beams": beams, "ray_threads": threads})
    rounds = max(1, steps // n)
    actions = np.random.default_rng(seed).integers(0, env.single_action_space.n, size=(rounds, n))
    env.reset(seed=seed)
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    elapsed = time.perf_counter() - start
    env.close()
    return rounds * n / elapsed


def time_separate_clients(n: int, beams: int, steps: int, seed: int) -> float:
    envs = [NavEnv(world="boxes", overrides={"lidar.n_beams": beams, "ray_threads": 1}) for _ in range(n)]
    rounds = max(1, steps // n)
    actions = np.random.default_rng(seed).integers(0, envs[0].action_space.n, size=(rounds, n))
    for i, env in enumerate(envs):
        env.reset(seed=seed + i)
    start = time.perf_counter()
    for row in actions:
        for env, a in zip(envs, row, strict=True):
            *_, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
    elapsed = time.perf_counter() - start
    for env in envs:
        env.close()
    return rounds * n / elapsed


def median_of(fn, repeats: int, *args) -> float:
    fn(*args[:-2], max(200, args[-2] // 10), args[-1])  # warm-up
    return statistics.median(fn(*args[:-2], args[-2], args[-1] + r) for r in range(repeats))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=20_000, help="robot-steps per timed run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="2,000 steps, 1 repeat")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args()
    steps, repeats = (2_000, 1) if args.quick else (args.steps, args.repeats)

    rows = [
        ("NavEnv (1 robot)", lambda b, s, seed: time_nav_env(b, s, seed)),
        ("VecNavEnv N=16", lambda b, s, seed: time_vec_env(16, b, s, seed)),
        ("VecNavEnv N=16, 2 ray threads", lambda b, s, seed: time_vec_env(16, b, s, seed, threads=2)),
        ("VecNavEnv N=64", lambda b, s, seed: time_vec_env(64, b, s, seed)),
        ("VecNavEnv N=64, 2 ray threads", lambda b, s, seed: time_vec_env(64, b, s, seed, threads=2)),
        ("16 separate NavEnv clients (naive)", lambda b, s, seed: time_separate_clients(16, b, s, seed)),
    ]
    beams = (24, 36)
    results: dict[str, dict[int, float]] = {}
    for name, fn in rows:
        results[name] = {b: median_of(fn, repeats, b, steps, 0) for b in beams}

    if args.json:
        print(json.dumps({"steps": steps, "repeats": repeats, "results": results}, indent=2))
        return
    naive = results["16 separate NavEnv clients (naive)"]
    print(
        f"boxes world, random actions, {steps:,} robot-steps per run, median of {repeats}; "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores\n"
    )
    print("| configuration | 24 beams (steps/s) | 36 beams (steps/s) | vs naive at 36 |")
    print("|---|---:|---:|---:|")
    for name, _ in rows:
        r = results[name]
        print(f"| {name} | {r[24]:,.0f} | {r[36]:,.0f} | {r[36] / naive[36]:.2f}x |")


if __name__ == "__main__":
    main()
