"""How far success drops on a perturbed robot, with and without domain randomisation.

    .venv/bin/python bench/robustness.py --store /tmp/robustness.db --workers 2

For each seed S it runs, through the CLI as a user would, ``navrl train --algo A --seed S``
(``default-S``) and ``navrl train --algo A --seed S --config robust.toml`` (``robust-S``, the
domain randomisation navrl ships), then ``navrl eval RUN --robustness --episodes 200`` of each
(the test episodes, nominal and under each standard perturbation; with ``--harsh`` also under
stronger ones, evaluated in this process and not stored), and prints per condition the
success of every seed, the median and the largest drop from the run's own nominal success.
Runs already in the store (by name) are not trained again.
"""

from __future__ import annotations

import argparse
import json
import statistics
from concurrent.futures import ThreadPoolExecutor

from runner import navrl, train_all  # bench/runner.py (this folder is on sys.path)

RECIPES = {"default": [], "robust": ["--config", "robust.toml"]}
HARSH = {
    "latency 4 periods": {"sim.robot.latency_steps": 4},
    "noise 10 cm": {"sim.lidar.noise_std_m": 0.1},
    "30% dropout": {"sim.lidar.dropout_prob": 0.3},
    "wheel slip 40%": {"sim.robot.slip": 0.4},
    "actuation noise 30%": {"sim.robot.actuation_noise": 0.3},
}
"""Stronger than the standard perturbations (``--harsh``): evaluated here, not stored."""


def harsh(store: str, name: str, episodes: int) -> list[float]:
    """The test success of ``name``'s best checkpoint under each HARSH perturbation."""
    from navrl.evaluate import load_checkpoint_policy
    from navrl.robustness import evaluate_under
    from navrl.runs import open_store

    with open_store(store) as st:
        loaded = load_checkpoint_policy(st, name)
        return [evaluate_under(loaded, s, episodes=episodes, seed=0).rates["success"] for s in HARSH.values()]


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
    parser.add_argument("--harsh", action="store_true", help="also the stronger perturbations (HARSH)")
    args = parser.parse_args()
    jobs = [
        (f"{recipe}-{s}", ["--algo", args.algo, "--seed", str(s), *extra])
        for recipe, extra in RECIPES.items()
        for s in args.seeds
    ]
    train_all(args.store, jobs, episodes=0, workers=args.workers)  # scored below
    with ThreadPoolExecutor(args.workers) as pool:
        names = [f"{recipe}-{s}" for recipe in RECIPES for s in args.seeds]
        tables = dict(
            zip(names, pool.map(lambda n: robustness(args.store, n, args.episodes), names), strict=True)
        )
        if args.harsh:
            for name, success in zip(
                names, pool.map(lambda n: harsh(args.store, n, args.episodes), names), strict=True
            ):
                nominal = tables[name][0]["success_rate"]
                tables[name] += [
                    {"name": label, "success_rate": v, "success_drop": nominal - v}
                    for label, v in zip(HARSH, success, strict=True)
                ]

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
