"""Where the wall time of a `navrl train` run goes: updates, acting, env, evaluations, ...

    python bench/profile_train.py --algo dqn                 # the defaults, alone on the machine
    python bench/profile_train.py --algo td3 --steps 50000 --set train.envs=1

Runs `navrl train` in this process with a clock around each part of the training loop (the
learner's update, act and observe, the env step, the periodic evaluations, checkpoints and
metric rows; acting and env steps inside evaluations count as evaluation) and prints how the
process's wall time splits between them. The clocks cost well under a microsecond a call, so
unlike a profiler they do not inflate the small parts.
"""

from __future__ import annotations

import argparse
import functools
import tempfile
import time
from collections import defaultdict
from pathlib import Path

PROCESS_START = time.perf_counter()


def instrument() -> dict[str, float]:
    """Wrap the loop's parts in clocks; returns the dict of seconds they fill."""
    from navrl import train
    from navrl.learners import DQN, TD3
    from navrl.sim.env import VecNavEnv

    seconds: dict[str, float] = defaultdict(float)
    inside: list[str] = []  # the part being timed (parts inside another are not counted twice)

    def timed(cls, name: str, part: str) -> None:
        original = getattr(cls, name)

        @functools.wraps(original)
        def wrapper(*args, **kwargs):
            if inside:
                return original(*args, **kwargs)
            inside.append(part)
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                seconds[part] += time.perf_counter() - start
                inside.pop()

        setattr(cls, name, wrapper)

    for cls in (DQN, TD3):
        timed(cls, "update", "updates (learner.update)")
        timed(cls, "act", "acting (learner.act)")
        timed(cls, "observe", "replay writes (learner.observe)")
    timed(VecNavEnv, "step", "env steps (VecNavEnv.step)")
    timed(train.Trainer, "_evaluate", "periodic evaluations (validation episodes)")
    timed(train.Trainer, "_checkpoint", "checkpoints (state, weights, pruning)")
    timed(train.Trainer, "_log_window", "metric rows")
    original_train = train.Trainer.train

    def whole(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return original_train(self, *args, **kwargs)
        finally:
            seconds["loop"] += time.perf_counter() - start

    train.Trainer.train = whole
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--algo", choices=("dqn", "td3"), default="dqn")
    parser.add_argument("--seed", type=int, default=900)
    parser.add_argument("--steps", type=int, default=None, help="env steps (default: navrl's train.steps)")
    parser.add_argument("--set", action="append", default=[], help="more --set key=value for navrl train")
    args = parser.parse_args()

    seconds = instrument()
    from navrl.cli import app

    with tempfile.TemporaryDirectory(prefix="navrl-profile-") as tmp:
        command = ["train", "--algo", args.algo, "--seed", str(args.seed), "--store", str(Path(tmp) / "p.db")]
        if args.steps:
            command += ["--steps", str(args.steps)]
        for item in args.set:
            command += ["--set", item]
        command.append("--json")
        app(command, standalone_mode=False)
    total = time.perf_counter() - PROCESS_START
    loop = seconds.pop("loop")
    print(f"\n$ navrl {' '.join(command[:-1])}: where {total:.1f} s of wall time go\n")
    print("| part | seconds | share |")
    print("|---|---:|---:|")
    for part, s in sorted(seconds.items(), key=lambda kv: -kv[1]):
        print(f"| {part} | {s:.1f} | {s / total:.0%} |")
    rest = loop - sum(seconds.values())
    print(
        f"| the loop's own bookkeeping (episode counters, progress bar) | {rest:.1f} | {rest / total:.0%} |"
    )
    startup = total - loop
    print(
        f"| start-up: imports, store, envs, networks; the summary | {startup:.1f} | {startup / total:.0%} |"
    )


if __name__ == "__main__":
    main()
