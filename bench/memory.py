"""Memory for dead ends: does seeing the last k frames lift success where a mapless policy
circles (maze, corridor)?

    .venv/bin/python bench/memory.py --store /tmp/memory.db --workers 2

For each world, history k and seed S it runs, through the CLI as a user would, ``navrl train
--algo A --world W --seed S --set sim.observation.history=k`` (``W-hk-S``; every other
setting the default) and ``navrl eval RUN --episodes 200``, then prints ``navrl compare
--eval test --group-by sim.observation.history --markdown`` per world. Runs already in the
store (by name) are not run again.
"""

from __future__ import annotations

import argparse

from runner import navrl, train_all  # bench/runner.py (this folder is on sys.path)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", required=True)
    parser.add_argument("--algo", default="dqn", choices=["dqn", "td3"])
    parser.add_argument("--worlds", nargs="+", default=["maze"])
    parser.add_argument("--histories", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    jobs = [
        (
            f"{world}-h{k}-{s}",
            [
                "--algo",
                args.algo,
                "--world",
                world,
                "--seed",
                str(s),
                "--set",
                f"sim.observation.history={k}",
            ],
        )
        for world in args.worlds
        for k in args.histories
        for s in args.seeds
    ]
    train_all(args.store, jobs, episodes=200, workers=args.workers)
    for world in args.worlds:
        where = ["--where", f"world={world}", "--where", f"algo={args.algo}"]
        compared = navrl(
            args.store,
            "compare",
            *where,
            "--group-by",
            "sim.observation.history",
            "--eval",
            "test",
            "--markdown",
        )
        print(f"\n{world}:\n{compared.stdout or compared.stderr}")


if __name__ == "__main__":
    main()
