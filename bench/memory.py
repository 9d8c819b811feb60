"""Dead ends: what lifts success where a mapless policy circles (maze, corridor)? Memory
(seeing the last k frames) and the reward's way of measuring the goal distance (straight or
geodesic), alone or together.

    .venv/bin/python bench/memory.py --store /tmp/memory.db --workers 2
    .venv/bin/python bench/memory.py --store /tmp/maze.db --workers 2 --histories 1 \\
        --grid sim.reward.progress.distance=straight,geodesic

For each world, each combination of the grid's settings (``--histories`` is the grid of
``sim.observation.history``) and each seed S it runs, through the CLI as a user would,
``navrl train --algo A --world W --seed S --set KEY=VALUE ...`` (every other setting the
default) and ``navrl eval RUN --episodes 200``, then prints ``navrl compare --eval test
--group-by KEY ... --markdown`` per world. Runs already in the store (by name) are not run
again; a run's name carries its world, its grid values and its seed.
"""

from __future__ import annotations

import argparse
import itertools

from runner import navrl, train_all  # bench/runner.py (this folder is on sys.path)


def grid_axis(text: str) -> tuple[str, list[str]]:
    key, sep, values = text.partition("=")
    if not sep or not key or not values:
        raise argparse.ArgumentTypeError(f"expected KEY=V1,V2,..., got {text!r}")
    return key, values.split(",")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", required=True)
    parser.add_argument("--algo", default="dqn", choices=["dqn", "td3"])
    parser.add_argument("--worlds", nargs="+", default=["maze"])
    parser.add_argument("--histories", type=int, nargs="+", default=[1, 4])
    parser.add_argument(
        "--grid",
        type=grid_axis,
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="another setting to vary (repeatable; every combination runs)",
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    axes = [("sim.observation.history", [str(k) for k in args.histories]), *args.grid]
    keys = [key for key, _ in axes]
    jobs = []
    for world in args.worlds:
        for values in itertools.product(*(vals for _, vals in axes)):
            tag = "-".join(_short(key, value) for key, value in zip(keys, values, strict=True))
            sets = [item for kv in zip(keys, values, strict=True) for item in ("--set", "=".join(kv))]
            base = ["--algo", args.algo, "--world", world]
            jobs += [(f"{world}-{tag}-{s}", [*base, "--seed", str(s), *sets]) for s in args.seeds]
    train_all(args.store, jobs, episodes=200, workers=args.workers)
    for world in args.worlds:
        where = ["--where", f"world={world}", "--where", f"algo={args.algo}"]
        group = [item for key in keys for item in ("--group-by", key)]
        compared = navrl(args.store, "compare", *where, *group, "--eval", "test", "--markdown")
        print(f"\n{world}:\n{compared.stdout or compared.stderr}")


def _short(key: str, value: str) -> str:
    """A run name's part for one setting: ``h4`` for the history (as before), else ``leaf-value``."""
    return f"h{value}" if key == "sim.observation.history" else f"{key.rsplit('.', 1)[-1]}-{value}"


if __name__ == "__main__":
    main()
