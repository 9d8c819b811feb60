"""Do the defaults work? Train with no option but --algo and --seed, then evaluate on 200 test episodes.

    python bench/defaults.py --algo dqn --seeds 1 2 3 --store /tmp/defaults.db

Each seed is trained by a real `navrl train` process (one at a time, so that the wall time
is that of a lone run) and evaluated with `navrl eval --episodes 200`. Prints the commands,
the wall-clock times and a markdown table of the evaluations.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time


def navrl(*args: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-m", "navrl.cli", *args, "--json"], capture_output=True, text=True, check=False
    )
    if out.returncode != 0:
        raise SystemExit(f"navrl {' '.join(args)} failed: {out.stderr.strip()}")
    return json.loads(out.stdout)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--algo", choices=("dqn", "td3"), required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--store", required=True, help="a store for these runs (a fresh file is best)")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--checkpoint", default="best", help="best (the navrl eval default) or last")
    parser.add_argument("--extra", nargs="*", default=[], help="more `navrl train` arguments")
    args = parser.parse_args()

    rows = []
    for seed in args.seeds:
        name = f"defaults-{args.algo}-s{seed}-{int(time.time())}"
        train = [
            "train",
            "--algo",
            args.algo,
            "--seed",
            str(seed),
            "--name",
            name,
            "--store",
            args.store,
            *args.extra,
        ]
        print("$ navrl " + " ".join(train), flush=True)
        start = time.perf_counter()
        trained = navrl(*train)
        wall = time.perf_counter() - start
        evaluation = navrl(
            "eval",
            name,
            "--episodes",
            str(args.episodes),
            "--checkpoint",
            args.checkpoint,
            "--store",
            args.store,
        )
        print(
            f"  {trained['step']:,} steps in {wall / 60:.1f} min; success {evaluation['success_rate']:.1%}",
            flush=True,
        )
        rows.append((seed, trained["step"], wall, evaluation))

    print(f"\n{args.algo}, {args.episodes} test episodes each, checkpoint '{args.checkpoint}'\n")
    print("| seed | steps | wall time | success (95% CI) | collision | timeout | mean return | SPL |")
    print("|---:|---:|---:|---|---:|---:|---:|---:|")
    for seed, steps, wall, ev in rows:
        lo, hi = ev["ci95"]["success_rate"]
        print(
            f"| {seed} | {steps:,} | {wall / 60:.1f} min | {ev['success_rate']:.1%} ({lo:.1%}–{hi:.1%}) | "
            f"{ev['collision_rate']:.1%} | {ev['timeout_rate']:.1%} | {ev['mean_return']:.1f} | "
            f"{ev['spl']:.3f} |"
        )


if __name__ == "__main__":
    main()
