"""The generalist recipe (`navrl train --config generalist.toml`): one policy for every
built-in world, measured world by world.

    .venv/bin/python bench/generalist.py --store /tmp/generalist.db --workers 2
    .venv/bin/python bench/generalist.py --store /tmp/generalist.db --workers 2 --tag geo \\
        --set sim.reward.progress.distance=geodesic

For each seed S it runs, through the CLI as a user would, ``navrl train --config
generalist.toml --seed S`` (plus the ``--set`` items given) and ``navrl eval RUN --episodes
200`` (the best checkpoint; 200 test episodes in each world of the mix), then prints per
world the test success of each seed, its IQM over the seeds, and the collision range; each
run's training time is printed as it finishes. Runs already in the store (by name) are not
trained again.
"""

from __future__ import annotations

import argparse
import json

from runner import navrl, train_all  # bench/runner.py (this folder is on sys.path)

from navrl.stats import iqm


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--tag", default="generalist", help="run names: TAG-S")
    parser.add_argument("--episodes", type=int, default=200, help="test episodes per world")
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    sets = [item for kv in args.sets for item in ("--set", kv)]
    names = [f"{args.tag}-{s}" for s in args.seeds]
    jobs = [
        (name, ["--config", "generalist.toml", "--seed", str(s), *sets])
        for name, s in zip(names, args.seeds, strict=True)
    ]
    train_all(args.store, jobs, episodes=0, workers=args.workers)
    per_world: dict[str, list[tuple[float, float]]] = {}
    for name in names:
        evaluated = navrl(args.store, "eval", name, "--episodes", str(args.episodes), "--json")
        if evaluated.returncode != 0:
            raise SystemExit(f"{name}: eval failed: {evaluated.stderr.strip()}")
        report = json.loads(evaluated.stdout)
        for world, part in report["per_world"].items():
            per_world.setdefault(world, []).append((part["success_rate"], part["collision_rate"]))
    seeds = " / ".join(str(s) for s in args.seeds)
    print(f"\n| world | success, seeds {seeds} | IQM | collisions |\n|---|---|---|---|")
    for world, rows in per_world.items():
        success = [s for s, _ in rows]
        collisions = [c for _, c in rows]
        print(
            f"| {world} | {' / '.join(f'{100 * s:.1f}' for s in success)}% | {100 * iqm(success):.1f}% | "
            f"{100 * min(collisions):.1f}–{100 * max(collisions):.1f}% |"
        )


if __name__ == "__main__":
    main()
