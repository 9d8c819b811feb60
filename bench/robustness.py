"""How far success drops on a perturbed robot, with and without domain randomisation.

    .venv/bin/python bench/robustness.py --store /tmp/robustness.db --workers 2

For each seed S it runs, through the CLI as a user would, ``navrl train --algo A --seed S``
(``default-S``) and ``navrl train --algo A --seed S --config robust.toml`` (``robust-S``, the
domain randomisation navrl ships), then ``navrl eval RUN --robustness --episodes 200`` of each
(the test episodes, nominal and under each standard perturbation), and prints per condition
the success of every seed, the median and the largest drop from the run's own nominal success.
Runs already in the store (by name) are not trained again.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
from concurrent.futures import ThreadPoolExecutor

from runner import existing, navrl, train_and_test  # bench/runner.py (this folder is on sys.path)

RECIPES = {"default": [], "robust": ["--config", "robust.toml"]}


def robustness(store: str, name: str, episodes: int) -> list[dict]:
    """``navrl eval NAME --robustness``: one row per condition, the nominal one first."""
    evaluated = navrl(store, "eval", name, "--robustness", "--episodes", str(episodes), "--json")
    if evaluated.returncode != 0:
        raise SystemExit(f"{name}: {evaluated.stdout}{evaluated.stderr}")
    return json.loads(evaluated.stdout)["conditions"]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", required=True)
    parser.add_argument("--algo", default="dqn", choices=["dqn", "td3"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    if not os.path.exists(args.store):
        navrl(args.store, "db", "upgrade")
    done = existing(args.store)
    jobs = [
        (f"{recipe}-{s}", ["--algo", args.algo, "--seed", str(s), *extra])
        for recipe, extra in RECIPES.items()
        for s in args.seeds
        if f"{recipe}-{s}" not in done
    ]
    with ThreadPoolExecutor(args.workers) as pool:
        for line in pool.map(lambda job: train_and_test(args.store, *job, 0), jobs):  # scored below
            print(line, flush=True)
        names = [f"{recipe}-{s}" for recipe in RECIPES for s in args.seeds]
        tables = dict(
            zip(names, pool.map(lambda n: robustness(args.store, n, args.episodes), names), strict=True)
        )

    print(f"\n{args.algo}, {args.episodes} test episodes per condition, seeds {args.seeds}\n")
    print(
        "| condition | "
        + " | ".join(f"{r}: success per seed | {r}: median | {r}: largest drop" for r in RECIPES)
        + " |"
    )
    print("|---|" + "---|---|---|" * len(RECIPES))
    conditions = [row["name"] for row in tables[names[0]]]
    for k, condition in enumerate(conditions):
        cells = []
        for recipe in RECIPES:
            rows = [tables[f"{recipe}-{s}"] for s in args.seeds]
            success = [r[k]["success_rate"] for r in rows]
            drops = [r[k]["success_drop"] for r in rows]
            cells += [
                " / ".join(f"{v:.1%}" for v in success),
                f"{statistics.median(success):.1%}",
                "" if k == 0 else f"{100 * max(drops):+.1f} pt",
            ]
        print(f"| {condition} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
