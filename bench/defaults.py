"""Do the defaults work? Train with no option but --algo and --seed, then measure on test episodes.

    python bench/defaults.py --algo dqn --seeds 1 2 3 4 5 --store /tmp/defaults.db
    python bench/defaults.py --algo td3 --seeds 1 2 3 4 5 --store /tmp/defaults.db --plot docs/curves-td3.png

Each seed is trained by a real `navrl train --algo ALGO --seed S` process, one at a time, so
that its wall time is that of a run alone on the machine, and its `best` checkpoint is
measured by `navrl eval RUN --episodes 200` (the test episodes, never seen in training or
model selection). Prints the commands, a markdown table of the evaluations with each run's
wall time, the IQM and the worst seed of the test success.

Learning curves: every checkpoint the run kept weights of (every `train.checkpoint_every`
steps, and the final one) is scored on ``--curve-episodes`` of the same test episodes, in
this process and without storing those evaluations; the table of test success against env
steps is printed, and ``--plot`` draws it (one line per seed, their mean in black).
Runs already in the store under the same name are not trained again.
"""

from __future__ import annotations

import argparse
import contextlib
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


def curve(store_url: str, name: str, episodes: int) -> list[tuple[int, float]]:
    """(step, test success) of every checkpoint of the run that kept its weights."""
    from navrl.evaluate import Evaluator, eval_seed, load_checkpoint_policy
    from navrl.store import Store

    store = Store.open(store_url)
    try:
        run = store.get_run(name)
        steps = sorted({c.step for c in store.list_checkpoints(run.id) if c.kind != "best" and c.weights})
        points, evaluator = [], None
        for step in steps:
            loaded = load_checkpoint_policy(store, run.id, which=str(step))
            evaluator = evaluator or Evaluator(loaded.config.sim)
            result = evaluator.run(loaded.policy(), episodes=episodes, seed=eval_seed(0))
            points.append((step, result.rates["success"]))
        if evaluator is not None:
            evaluator.close()
        return points
    finally:
        store.close()


def last_at(points: list[tuple[int, float]], step: int) -> float:
    """The success of the last point at or before ``step`` (the first point if none is)."""
    before = [success for s, success in points if s <= step]
    return before[-1] if before else points[0][1]


def plot(curves: dict[int, list[tuple[int, float]]], algo: str, episodes: int, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(7, 4))
    for seed, points in curves.items():
        steps, success = zip(*points, strict=True)
        ax.plot(np.array(steps) / 1000, np.array(success) * 100, lw=1, alpha=0.6, label=f"seed {seed}")
    # The mean at each step over every seed; a run the stopping rule ended counts with the policy
    # it ended on (its last point), as a user of it would have that policy from then on.
    steps = sorted({s for points in curves.values() for s, _ in points})
    if steps:
        mean = [np.mean([last_at(points, s) for points in curves.values()]) * 100 for s in steps]
        ax.plot(np.array(steps) / 1000, mean, color="black", lw=2.2, label="mean (a stopped run: its last)")
    ax.set_xlabel("env steps (thousands)")
    ax.set_ylabel(f"test success (%), {episodes} episodes")
    ax.set_title(f"navrl train --algo {algo} (defaults): test success of each kept checkpoint")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"\nwrote {path}")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--algo", choices=("dqn", "td3"), required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    parser.add_argument("--store", required=True, help="a store for these runs (a fresh file is best)")
    parser.add_argument("--episodes", type=int, default=200, help="test episodes for the best checkpoint")
    parser.add_argument("--checkpoint", default="best", help="best (the navrl eval default) or last")
    parser.add_argument("--curve-episodes", type=int, default=100, help="test episodes per curve point")
    parser.add_argument("--plot", default=None, help="draw the learning curves to this PNG")
    parser.add_argument("--extra", nargs="*", default=[], help="more `navrl train` arguments")
    args = parser.parse_args()

    from navrl.stats import iqm

    existing = {}
    with contextlib.suppress(SystemExit):
        existing = {r["name"]: r for r in navrl("runs", "list", "--store", args.store)}
    rows, curves = [], {}
    for seed in args.seeds:
        name = f"defaults-{args.algo}-s{seed}"
        train = ["train", "--algo", args.algo, "--seed", str(seed), "--name", name, "--store", args.store]
        train += args.extra
        if name in existing:
            print(f"$ navrl {' '.join(train)}   (in the store already)", flush=True)
            run = navrl("runs", "show", name, "--store", args.store)
            wall, steps = run.get("wall_s"), run["steps_done"]
        else:
            print("$ navrl " + " ".join(train), flush=True)
            start = time.perf_counter()
            trained = navrl(*train)
            wall, steps = time.perf_counter() - start, trained["step"]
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
        wall_text = "?" if wall is None else f"{wall / 60:.1f} min"
        print(f"  {steps:,} steps in {wall_text}; test success {evaluation['success_rate']:.1%}", flush=True)
        rows.append((seed, steps, wall, evaluation))
        curves[seed] = curve(args.store, name, args.curve_episodes)

    print(f"\n{args.algo}, {args.episodes} test episodes each, checkpoint '{args.checkpoint}'\n")
    print("| seed | steps | wall time | best checkpoint | success (95% CI) | collision | timeout | SPL |")
    print("|---:|---:|---:|---:|---|---:|---:|---:|")
    for seed, steps, wall, ev in rows:
        lo, hi = ev["ci95"]["success_rate"]
        wall_text = "?" if wall is None else f"{wall / 60:.1f} min"
        print(
            f"| {seed} | {steps:,} | {wall_text} | {ev['checkpoint_step']:,} | "
            f"{ev['success_rate']:.1%} ({lo:.1%}–{hi:.1%}) | {ev['collision_rate']:.1%} | "
            f"{ev['timeout_rate']:.1%} | {ev['spl']:.3f} |"
        )
    success = [ev["success_rate"] for *_, ev in rows]
    walls = [w for _, _, w, _ in rows if w is not None]
    worst = min(rows, key=lambda r: r[3]["success_rate"])
    print(
        f"\nIQM of the test success over {len(rows)} seeds: {iqm(success):.1%}; "
        f"worst seed {worst[0]}: {worst[3]['success_rate']:.1%}; "
        f"collisions at most {max(ev['collision_rate'] for *_, ev in rows):.1%}; "
        f"wall time {min(walls) / 60:.1f}–{max(walls) / 60:.1f} min"
    )

    steps = sorted({s for points in curves.values() for s, _ in points})
    print(f"\ntest success against env steps ({args.curve_episodes} test episodes per point)\n")
    print("| seed | " + " | ".join(f"{s // 1000}k" for s in steps) + " |")
    print("|---:|" + "---:|" * len(steps))
    for seed, points in curves.items():
        at = dict(points)
        print(f"| {seed} | " + " | ".join(f"{at[s]:.0%}" if s in at else "" for s in steps) + " |")
    if args.plot:
        plot(curves, args.algo, args.curve_episodes, args.plot)


if __name__ == "__main__":
    main()
