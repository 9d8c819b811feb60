"""How fast does a setting learn? Validation success every few thousand steps, per variant.

    python bench/early.py --algo td3 --seeds 11 12 13 14 --steps 50000 --store /tmp/early.db \\
        --variant default= \\
        --variant noise30k=td3.exploration_noise.decay_steps=30000 \\
        --variant starts2k=td3.learning_starts=2000,td3.exploration_noise.start=0.3

Each variant is `NAME=KEY=VALUE,KEY=VALUE,...` (`NAME=` for the defaults); each (variant,
seed) is trained once (`navrl train --algo ALGO --seed S --steps STEPS` with the variant's
`--set`s, the stopping rule off, an evaluation every ``--every`` steps on ``--episodes``
fresh validation episodes; a run the store has finished is not trained again). The script
then reads the stored periodic evaluations and prints, per variant, the mean validation
success over the seeds at each evaluation, and each seed's first step at ``--target`` or
more with the wall time it took (from the run's creation to that evaluation's row: with
``--workers 2`` the runs share the machine, so compare times only between variants trained
side by side). It is for choosing early-learning settings on tuning seeds: single
evaluations of 100 episodes carry about ±3 points of noise at 90%.
"""

from __future__ import annotations

import argparse
import statistics

from runner import train_all  # bench/runner.py (this folder is on sys.path)


def parse_variant(text: str) -> tuple[str, list[str]]:
    """``NAME=K=V,K=V`` → (NAME, [K=V, K=V]); ``NAME=`` has no overrides."""
    name, sep, sets = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"a variant is NAME=KEY=VALUE,...; got {text!r}")
    return name, [s for s in sets.split(",") if s]


def first_at(points: list[tuple[int, float, float]], target: float) -> tuple[int, float] | None:
    """(step, seconds) of the first evaluation at ``target`` success or more, if any."""
    return next(((step, t) for step, rate, t in points if rate >= target - 1e-9), None)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--algo", choices=("dqn", "td3"), required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13, 14])
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--every", type=int, default=5_000, help="env steps between evaluations")
    parser.add_argument("--episodes", type=int, default=100, help="validation episodes per evaluation")
    parser.add_argument("--target", type=float, default=0.9, help="validation success to time")
    parser.add_argument("--variant", type=parse_variant, action="append", required=True)
    parser.add_argument("--store", required=True, help="a store for these runs (a fresh file is best)")
    parser.add_argument("--workers", type=int, default=1, help="runs trained at a time")
    parser.add_argument("--prefix", default="early", help="runs are named PREFIX-ALGO-VARIANT-sSEED")
    args = parser.parse_args()

    from navrl.compare import is_validation
    from navrl.store import Store

    common = [
        "--algo", args.algo, "--steps", str(args.steps),
        "--set", "train.stop_at_success=none",
        "--set", f"train.eval_every={args.every}",
        "--set", f"train.eval_episodes={args.episodes}",
    ]  # fmt: skip
    names = {(v, s): f"{args.prefix}-{args.algo}-{v}-s{s}" for v, _ in args.variant for s in args.seeds}
    jobs = []
    for seed in args.seeds:  # seed-major: the variants of one seed train side by side
        for variant, sets in args.variant:
            extra = [a for kv in sets for a in ("--set", kv)]
            jobs.append((names[variant, seed], [*common, "--seed", str(seed), *extra]))
    train_all(args.store, jobs, episodes=0, workers=args.workers)

    with Store.open(args.store) as store:
        curves: dict[tuple[str, int], list[tuple[int, float, float]]] = {}
        for key, name in names.items():
            run = store.get_run(name)
            curves[key] = [
                (e.step, e.success_rate, (e.created_at - run.created_at).total_seconds())
                for e in store.list_evaluations(run.id)
                if is_validation(e)
            ]
    steps = sorted({p[0] for c in curves.values() for p in c})
    print(f"\n{args.algo}, seeds {args.seeds}: mean validation success ({args.episodes} episodes each)\n")
    header = " | ".join(f"{s // 1000}k" for s in steps)
    print(f"| variant | {header} | to {args.target:.0%}: per seed |")
    print("|---|" + "---:|" * len(steps) + "---|")
    for variant, _ in args.variant:
        row = []
        for step in steps:
            rates = [r for s in args.seeds for st, r, _ in curves[variant, s] if st == step]
            row.append(f"{statistics.fmean(rates):.0%}" if rates else "–")
        reached = [first_at(curves[variant, s], args.target) for s in args.seeds]
        per_seed = ", ".join("never" if r is None else f"{r[0] // 1000}k ({r[1]:.0f} s)" for r in reached)
        print(f"| {variant} | " + " | ".join(row) + f" | {per_seed} |")


if __name__ == "__main__":
    main()
