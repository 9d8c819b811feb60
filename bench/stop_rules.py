"""Which stopping rule? Every rule's stop and `best`, read off full-length runs.

    python bench/stop_rules.py --algo dqn --seeds 11 12 13 14 15 16 --store /tmp/stop.db
    python bench/stop_rules.py --algo td3 --seeds 11 12 13 14 --store /tmp/stop.db --workers 2

Each seed is trained once with the rule off (`navrl train --algo ALGO --seed S --set
train.stop_at_success=none`, all its steps; a run the store has finished is not trained
again). A seeded run is the same run with or without a rule up to where the rule stops it,
and its stored periodic evaluations are the ones a rule pools. So for each rule (success
threshold, window of evaluations) the script finds the evaluation it would stop at and the
checkpoint that would then be `best` (as the trainer picks it: success, then mean return,
the earlier on a tie), and scores that checkpoint on ``--episodes`` test episodes (`navrl
eval`'s, in this process, not stored). It prints, per rule, the mean stop over the seeds and
the mean and worst test success, then each seed's stop, `best` and test success.
"""

from __future__ import annotations

import argparse
import statistics
from dataclasses import dataclass

from runner import train_all  # bench/runner.py (this folder is on sys.path)

RULES = ((1.0, 2), (0.99, 3), (0.99, 2), (0.98, 3), (0.98, 2), (1.0, 1))
"""(threshold, window) pairs tried besides none: the ones the README's table shows."""


@dataclass(frozen=True)
class Point:
    step: int
    success: float
    mean_return: float


def stop_and_best(points: list[Point], threshold: float | None, window: int) -> tuple[int, int]:
    """The step a rule stops at (the last evaluation's if it never does) and the step of the
    `best` checkpoint at that stop."""
    stop = len(points) - 1
    if threshold is not None:
        for i in range(window - 1, len(points)):
            pooled = statistics.fmean(p.success for p in points[i + 1 - window : i + 1])
            if pooled >= threshold - 1e-9:
                stop = i
                break
    # max() keeps the first of equal keys: the earlier checkpoint, as the trainer's strict ">"
    best = max(points[: stop + 1], key=lambda p: (p.success, p.mean_return))
    return points[stop].step, best.step


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--algo", choices=("dqn", "td3"), required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13, 14, 15, 16])
    parser.add_argument("--store", required=True, help="a store for these runs (a fresh file is best)")
    parser.add_argument("--episodes", type=int, default=200, help="test episodes per picked checkpoint")
    parser.add_argument("--workers", type=int, default=1, help="runs trained at a time")
    parser.add_argument("--prefix", default="rules", help="runs are named PREFIX-ALGO-sSEED")
    args = parser.parse_args()

    from navrl.compare import is_validation
    from navrl.evaluate import Evaluator, eval_seed, load_checkpoint_policy
    from navrl.store import Store

    names = {seed: f"{args.prefix}-{args.algo}-s{seed}" for seed in args.seeds}
    jobs = [
        (name, ["--algo", args.algo, "--seed", str(seed), "--set", "train.stop_at_success=none"])
        for seed, name in names.items()
    ]
    train_all(args.store, jobs, episodes=0, workers=args.workers)

    store = Store.open(args.store)
    evaluator, tested = None, {}

    def test(run_id: int, step: int) -> float:
        nonlocal evaluator
        if (run_id, step) not in tested:
            loaded = load_checkpoint_policy(store, run_id, which=str(step))
            evaluator = evaluator or Evaluator(loaded.config.sim)
            result = evaluator.run(loaded.policy(), episodes=args.episodes, seed=eval_seed(0))
            tested[run_id, step] = result.rates["success"]
        return tested[run_id, step]

    try:
        runs = {seed: store.get_run(name) for seed, name in names.items()}
        points = {
            seed: [
                Point(e.step, e.success_rate, e.mean_return)
                for e in store.list_evaluations(run.id)
                if is_validation(e)
            ]
            for seed, run in runs.items()
        }
        print(f"\n{args.algo}, seeds {args.seeds}, {args.episodes} test episodes per picked checkpoint\n")
        print("| rule | mean stop | test success: mean | worst | per seed: stop, best, test |")
        print("|---|---:|---:|---:|---|")
        for threshold, window in [(None, 1), *RULES]:
            rows = []
            for seed, run in runs.items():
                stop, best = stop_and_best(points[seed], threshold, window)
                rows.append((seed, stop, best, test(run.id, best)))
            label = "none" if threshold is None else f"{threshold:.0%} over {window}"
            mean_stop = statistics.fmean(r[1] for r in rows)
            successes = [r[3] for r in rows]
            per_seed = "; ".join(f"{s}: {st // 1000}k, {b // 1000}k, {v:.1%}" for s, st, b, v in rows)
            print(
                f"| {label} | {mean_stop / 1000:.0f}k | {statistics.fmean(successes):.1%} "
                f"| {min(successes):.1%} | {per_seed} |",
                flush=True,
            )
    finally:
        if evaluator is not None:
            evaluator.close()
        store.close()


if __name__ == "__main__":
    main()
