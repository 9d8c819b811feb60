"""The classical controllers beside the learned ones on every built-in world.

    .venv/bin/python bench/baselines.py --store /tmp/baselines.db --workers 2

For each world and controller it runs, through the CLI as a user would, `navrl train --algo
ALGO --world W --seed S` with the defaults (DWA and follow the gap "train" in seconds: they
only store their settings), then `navrl eval RUN --episodes 200` (the test episodes, the
same for every run of a world), and finally prints `navrl compare --eval test --group-by
world --group-by algo --markdown` of everything in the store. Runs already in the store (by
name) are not run again, so an interrupted bench continues; ``--workers 2`` runs two at a
time, one per core.
"""

from __future__ import annotations

import argparse

from runner import navrl, train_all  # bench/runner.py (this folder is on sys.path)

WORLDS = ("empty", "pillars", "boxes", "warehouse", "corridor", "maze")
ALGOS = ("dwa", "gap", "dqn", "td3")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", required=True)
    parser.add_argument("--worlds", nargs="+", choices=WORLDS, default=list(WORLDS))
    parser.add_argument("--algos", nargs="+", choices=ALGOS, default=list(ALGOS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[1])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    jobs = [
        (f"{algo}-{world}-{seed}", ["--algo", algo, "--world", world, "--seed", str(seed)])
        for algo in args.algos
        for world in args.worlds
        for seed in args.seeds
    ]
    train_all(args.store, jobs, episodes=args.episodes, workers=args.workers)
    compared = navrl(
        args.store, "compare", "--eval", "test", "--group-by", "world", "--group-by", "algo", "--markdown"
    )
    print(compared.stdout if compared.returncode == 0 else compared.stdout + compared.stderr)


if __name__ == "__main__":
    main()
