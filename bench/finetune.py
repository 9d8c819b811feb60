"""Fine-tuning against training from scratch: the default boxes policy taken to another world.

    .venv/bin/python bench/finetune.py --store /tmp/finetune.db --workers 2

For each seed S it runs, through the CLI as a user would (defaults everywhere, DQN unless
``--algo``):

- ``boxes-S``:   ``navrl train --seed S`` (the default world), the source policy;
- ``scratch-W-S``: ``navrl train --world W --seed S``, training in W from scratch;
- ``ft-W-S``:      ``navrl train --world W --seed S --init-from boxes-S`` (its last checkpoint,
  every network; ``--replay`` adds ``--init-replay``, ``--set`` its settings, ``--tag`` another
  name than ``ft``): the same settings, started from the source's weights;

``--world-set KEY=VALUE`` is a setting of both runs in W (not of the source): the task's
variant, such as its reward; the runs from scratch are then named ``scratch-TAG-W-S``
(``--scratch-tag`` another TAG: the same runs from scratch against another fine-tuning).

then ``navrl eval RUN --episodes 200`` of both W runs and ``navrl eval boxes-S --world W``
(what the source does in W untouched). It prints the validation success (the periodic
evaluations, 50 episodes each; a run the stopping rule ended counts with its last one) of
both against steps, median over the seeds, and the steps each run needs to first reach the
target: the median over the seeds of the best validation success the runs from scratch reach
(``--target`` sets it). Runs already in the store (by name) are not run again.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics

from runner import navrl, train_all  # bench/runner.py (this folder is on sys.path)


def curve(store: str, name: str) -> dict[int, float]:
    """The run's validation success by step (``navrl plot --json`` of eval/success_rate)."""
    plotted = navrl(store, "plot", name, "--metric", "eval/success_rate", "--json")
    series = json.loads(plotted.stdout)["panels"]["eval/success_rate"][0]["runs"][0]
    return {int(x): y for x, y in zip(series["x"], series["y"], strict=True)}


def first_at(points: dict[int, float], target: float) -> int | None:
    """The first step whose validation success reaches ``target`` (None: never)."""
    return next((step for step, value in sorted(points.items()) if value >= target - 1e-9), None)


def held(points: dict[int, float], step: int) -> float:
    """The validation success at ``step``; past a run's last evaluation (the stopping rule
    ended it), its last one: a stopped run keeps the policy it stopped with."""
    last = max(points)
    return points[step] if step in points else (points[last] if step > last else math.nan)


def test_success(store: str, name: str, world: str | None = None) -> float | None:
    """The success of ``name``'s best checkpoint on the test episodes of its world (or ``world``)."""
    args = ["--world", world] if world else []
    evaluated = navrl(store, "eval", name, "--episodes", "200", *args, "--json")
    return json.loads(evaluated.stdout)["success_rate"] if evaluated.returncode == 0 else None


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", required=True)
    parser.add_argument("--world", default="maze")
    parser.add_argument("--algo", default="dqn", choices=["dqn", "td3"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--replay", action="store_true", help="fine-tune with the source's replay too")
    parser.add_argument("--target", type=float, default=None, help="validation success to reach")
    parser.add_argument("--set", action="append", default=[], help="a setting of the fine-tuned runs")
    parser.add_argument(
        "--world-set", action="append", default=[], help="a setting of both runs in the target world"
    )
    parser.add_argument(
        "--tag", default="ft", help="the fine-tuned runs' name prefix (variants side by side in one store)"
    )
    parser.add_argument(
        "--scratch-tag",
        default=None,
        help="with --world-set, the runs from scratch's name tag (default: --tag); another variant of "
        "the fine-tuned runs then reuses the runs from scratch already in the store",
    )
    args = parser.parse_args()
    algo = ["--algo", args.algo]
    tune = [arg for item in args.set for arg in ("--set", item)] + (["--init-replay"] if args.replay else [])
    task = [arg for item in args.world_set for arg in ("--set", item)]
    scratch_name = f"scratch-{args.scratch_tag or args.tag}" if task else "scratch"
    phases = [
        [(f"boxes-{s}", [*algo, "--seed", str(s)]) for s in args.seeds]
        + [
            (f"{scratch_name}-{args.world}-{s}", [*algo, "--world", args.world, "--seed", str(s), *task])
            for s in args.seeds
        ],
        [
            (
                f"{args.tag}-{args.world}-{s}",
                [*algo, "--world", args.world, "--seed", str(s), "--init-from", f"boxes-{s}", *task, *tune],
            )
            for s in args.seeds
        ],
    ]
    for jobs in phases:  # the fine-tuned runs start from the first phase's
        train_all(args.store, jobs, episodes=0, workers=args.workers)  # test_success evaluates below

    prefix = {"scratch": scratch_name, "ft": args.tag}
    run = {(name, s): f"{prefix[name]}-{args.world}-{s}" for name in prefix for s in args.seeds}
    curves = {key: curve(args.store, name) for key, name in run.items()}
    target = args.target
    if target is None:
        target = statistics.median(max(curves["scratch", s].values()) for s in args.seeds)
    steps = sorted({step for points in curves.values() for step in points})
    print(f"\nvalidation success in {args.world} (median of seeds {args.seeds}):\n")
    print("| steps | " + " | ".join(f"{step // 1000}k" for step in steps) + " |")
    print("|---|" + "---|" * len(steps))
    for name, label in (("scratch", "from scratch"), ("ft", "fine-tuned from boxes")):
        row = [statistics.median(held(curves[name, s], step) for s in args.seeds) for step in steps]
        print(f"| {label} | " + " | ".join(f"{v:.0%}" for v in row) + " |")
    print(f"\ntarget: {target:.0%} validation success (the median best of the runs from scratch)\n")
    print(
        "| seed | zero-shot test (boxes policy) | scratch: steps to target | fine-tuned: steps to target |"
        " scratch test | fine-tuned test |"
    )
    print("|---|---|---|---|---|---|")
    reached: dict[str, list[float]] = {"scratch": [], "ft": []}
    for s in args.seeds:
        cells = []
        for name in ("scratch", "ft"):
            at = first_at(curves[name, s], target)
            reached[name].append(float("inf") if at is None else at)
            cells.append("never" if at is None else f"{at:,}")
        tests = [test_success(args.store, run[name, s]) for name in ("scratch", "ft")]
        zero = test_success(args.store, f"boxes-{s}", args.world)
        print(f"| {s} | {zero:.1%} | {cells[0]} | {cells[1]} | {tests[0]:.1%} | {tests[1]:.1%} |")
    scratch, tuned = (statistics.median(reached[n]) for n in ("scratch", "ft"))
    ratio = f"{tuned / scratch:.2f}" if math.isfinite(scratch) and math.isfinite(tuned) else "n/a"
    print(
        f"\nmedian steps to {target:.0%}: from scratch {scratch:,.0f}, fine-tuned {tuned:,.0f} "
        f"(ratio {ratio})"
    )


if __name__ == "__main__":
    main()
