"""Shallow against deep networks for DQN and TD3 on the default world: what their learning
curves (average Q, maximum Q, loss) and their test success say.

    .venv/bin/python bench/network_size.py --store /tmp/netsize.db --workers 2 --plot-prefix docs/netsize

For each algorithm, preset (`shallow` = one layer of 256, `deep` = 256-256-256) and seed it
runs `navrl train --algo ALGO --seed S --set NETWORK.preset=PRESET` (DQN: its Q-network;
TD3: its critics, the actor keeps its default) and `navrl eval RUN --episodes 200`, then
prints `navrl compare --eval test --markdown` per algorithm and writes `navrl plot` of
learner/q_mean, learner/q_max and learner/loss per algorithm (PREFIX-dqn.png, PREFIX-td3.png).
Runs already in the store (by name) are not run again.
"""

from __future__ import annotations

import argparse

from runner import navrl, train_all  # bench/runner.py (this folder is on sys.path)

NETWORK = {"dqn": "dqn.network.preset", "td3": "td3.critic.preset"}
"""The network each algorithm's preset sets."""
PRESETS = ("shallow", "deep")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", required=True)
    parser.add_argument("--algos", nargs="+", choices=list(NETWORK), default=list(NETWORK))
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--steps", type=int, default=None, help="train.steps (default: the algorithm's)")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--plot-prefix", default=None, help="write PREFIX-ALGO.png")
    args = parser.parse_args()
    steps = [] if args.steps is None else ["--steps", str(args.steps)]
    jobs = [
        (
            f"{algo}-{preset}-{seed}",
            ["--algo", algo, "--seed", str(seed), "--set", f"{NETWORK[algo]}={preset}", *steps],
        )
        for algo in args.algos
        for preset in PRESETS
        for seed in args.seeds
    ]
    train_all(args.store, jobs, episodes=args.episodes, workers=args.workers)
    for algo in args.algos:
        where = ["--where", f"algo={algo}", "--group-by", NETWORK[algo]]
        compared = navrl(args.store, "compare", *where, "--eval", "test", "--markdown")
        print(f"\n{algo}:\n{compared.stdout or compared.stderr}")
        if args.plot_prefix:
            metrics = [
                arg for m in ("learner/q_mean", "learner/q_max", "learner/loss") for arg in ("--metric", m)
            ]
            plotted = navrl(
                args.store, "plot", *where, *metrics, "--smooth", "5", "-o", f"{args.plot_prefix}-{algo}.png"
            )
            print(plotted.stdout or plotted.stderr)


if __name__ == "__main__":
    main()
