"""navrl against Stable-Baselines3 on navrl's own env: who has a reliable policy first.

    .venv/bin/pip install -e ".[bench]"                 # Stable-Baselines3, bench only
    .venv/bin/python bench/race.py --algo dqn --seeds 1 2 3
    .venv/bin/python bench/race.py --algo td3 --seeds 1 2 3 --json /tmp/race-td3.json

For each seed, two trainings run side by side, each process pinned to one core of its own:
`navrl train --algo ALGO --seed S` with navrl's defaults and nothing else (or the ``--set``
items given, for a variant), and SB3's DQN or TD3 on navrl's own gymnasium env with the
closest settings SB3 offers, read off the same navrl config (network, learning rate, batch,
replay size, learning_starts, train_freq and gradient steps per env step, n-step returns, τ,
γ, gradient clipping, the exploration schedule, the number of robots). SB3 has no double DQN
and no dueling head (navrl's DQN uses both) and no learning-rate schedules by env step;
everything else matches.

Both save their policy every ``--every`` env steps with the wall time since the two
processes were started (imports included). Afterwards every saved policy of both is scored
by navrl's own evaluation on the same ``--episodes`` held-out test episodes (`navrl eval
--seed 0`'s episodes, deterministic policies), and the script prints per seed and as the
median over seeds: env steps per second, the wall time to the first saved policy at 80%,
90% and 95% test success, the final success, and navrl's loss between its `best`
checkpoint and its final one; then per threshold each seed's times and env steps to it with
the per-seed ratios and their median. ``--report FILE`` prints that report again from a
race's ``--json`` file. navrl's steps per second includes its periodic evaluations
and checkpoints; SB3's includes neither (it runs none).

The SB3 side runs in a child process of this script (``--worker``); nothing of it is part
of navrl.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

THRESHOLDS = (0.80, 0.90, 0.95)
"""Test success rates whose first wall time is reported."""


# -- the SB3 side ------------------------------------------------------------------------------


def sb3_settings(algo: str, overrides: list[str] | None = None) -> dict:
    """SB3 keyword arguments mirroring navrl's config for ``algo`` — its defaults, or with the
    ``--set`` items ``overrides`` — (and what could not be mirrored)."""
    from navrl.config import RunConfig, build_run_config

    cfg: RunConfig = build_run_config(options={"algo": algo}, overrides=overrides or [])
    envs = cfg.train.envs
    learner = cfg.dqn if algo == "dqn" else cfg.td3
    if learner.train_freq % envs and envs % learner.train_freq:
        raise SystemExit(f"cannot mirror train_freq {learner.train_freq} with {envs} robots in SB3")
    # navrl counts train_freq in env steps of all robots together; SB3 in steps of the vector env.
    if learner.train_freq >= envs:
        train_freq, gradient_steps = learner.train_freq // envs, learner.gradient_steps
    else:
        train_freq, gradient_steps = 1, learner.gradient_steps * envs // learner.train_freq
    common = {
        "learning_rate": learner.lr if algo == "dqn" else learner.critic_lr,
        "buffer_size": learner.replay.capacity,
        "learning_starts": learner.learning_starts,
        "batch_size": learner.batch_size,
        "tau": learner.tau,
        "gamma": learner.gamma,
        "train_freq": train_freq,
        "gradient_steps": gradient_steps,
        "n_steps": learner.replay.n_step,
    }
    if algo == "dqn":
        eps = learner.epsilon
        if eps.kind != "linear":
            raise SystemExit(f"SB3's DQN has only a linear ε schedule, navrl's default is {eps.kind!r}")
        # navrl applies τ after every gradient step; SB3's DQN once per target_update_interval env
        # steps: once per training round here, with the τ of that round's gradient steps together.
        kwargs = {
            **common,
            "tau": 1.0 - (1.0 - learner.tau) ** gradient_steps,
            "target_update_interval": train_freq * envs,
            "exploration_initial_eps": eps.start,
            "exploration_final_eps": eps.end,
            "exploration_fraction": eps.decay_steps / cfg.train.steps,
            "max_grad_norm": learner.max_grad_norm or math.inf,
            "policy_kwargs": {"net_arch": list(learner.network.sizes)},
        }
    else:
        kwargs = {
            **common,
            "policy_delay": learner.policy_delay,
            "target_policy_noise": learner.policy_noise,
            "target_noise_clip": learner.noise_clip,
            "policy_kwargs": {
                "net_arch": {"pi": list(learner.actor.sizes), "qf": list(learner.critic.sizes)}
            },
        }
    return {"kwargs": kwargs, "envs": envs, "steps": cfg.train.steps, "config": cfg}


def sb3_worker(args: argparse.Namespace) -> None:
    """Train SB3 and save its policy every ``--every`` env steps (run as a child process)."""
    import numpy as np
    import torch
    from stable_baselines3 import DQN, TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import DummyVecEnv

    from navrl.evaluate import train_seed
    from navrl.sim.env import NavEnv

    torch.set_num_threads(1)
    settings = sb3_settings(args.algo, args.set)
    cfg, envs, steps = settings["config"], settings["envs"], args.steps or settings["steps"]
    out = Path(args.out)
    venv = DummyVecEnv([lambda: NavEnv(cfg.sim) for _ in range(envs)])
    venv.seed(train_seed(args.seed))
    kwargs = dict(settings["kwargs"])
    if args.algo == "dqn":
        model = DQN("MlpPolicy", venv, seed=args.seed, device="cpu", **kwargs)
    else:
        noise = cfg.td3.exploration_noise
        action_noise = NormalActionNoise(np.zeros(2), np.full(2, noise.value(0)))
        model = TD3("MlpPolicy", venv, seed=args.seed, device="cpu", action_noise=action_noise, **kwargs)

    class Saver(BaseCallback):
        """Saves the policy every ``every`` env steps and follows navrl's noise schedule."""

        def __init__(self) -> None:
            super().__init__()
            self.next_save = args.every
            self.saves: list[dict] = []

        def _on_step(self) -> bool:
            if args.algo == "td3":  # navrl decays σ by env step; SB3 takes a new σ any time
                sigma = cfg.td3.exploration_noise.value(self.num_timesteps)
                # with several envs SB3 wraps the noise in a VectorizedActionNoise, one per env
                for each in getattr(model.action_noise, "noises", [model.action_noise]):
                    each._sigma[:] = sigma
            if self.num_timesteps >= self.next_save:
                self.save()
                self.next_save += args.every
            return True

        def save(self) -> None:
            path = out / f"sb3-{self.num_timesteps}.zip"
            model.save(path)
            self.saves.append(
                {"step": self.num_timesteps, "wall_s": time.time() - args.t0, "path": str(path)}
            )

    saver = Saver()
    learn_start = time.time()
    model.learn(total_timesteps=steps, callback=saver)
    if not saver.saves or saver.saves[-1]["step"] != model.num_timesteps:
        saver.save()
    (out / "sb3.json").write_text(
        json.dumps({"saves": saver.saves, "train_s": time.time() - learn_start, "steps": model.num_timesteps})
    )


def sb3_policy(algo: str, path: str):
    """A navrl Policy (obs (N, O) -> actions) from a saved SB3 model."""
    import torch
    from stable_baselines3 import DQN, TD3

    with warnings.catch_warnings():  # SB3 warns on load that n_steps goes with its n-step buffer
        warnings.simplefilter("ignore", UserWarning)
        model = (DQN if algo == "dqn" else TD3).load(path, device="cpu")

    def act(obs):
        with torch.inference_mode():
            actions, _ = model.predict(obs, deterministic=True)
        return actions

    return act


# -- both sides ---------------------------------------------------------------------------------


@dataclass
class Side:
    """One trainer's run of one seed: saved policies and their test success."""

    name: str
    steps: int = 0
    train_s: float = 0.0
    curve: list[dict] = field(default_factory=list)
    """Per saved policy: step, wall_s (since both started), success, collision."""
    best: dict | None = None
    """navrl only: its `best` checkpoint's test score."""

    @property
    def sps(self) -> float:
        return self.steps / self.train_s if self.train_s else 0.0

    def time_to(self, rate: float) -> float | None:
        return self.first(rate, "wall_s")

    def step_to(self, rate: float) -> int | None:
        return self.first(rate, "step")

    def first(self, rate: float, key: str) -> float | None:
        """``key`` of the first saved policy at ``rate`` test success or more (None: never)."""
        return next((p[key] for p in self.curve if p["success"] >= rate - 1e-9), None)

    @property
    def final(self) -> float:
        return self.curve[-1]["success"]


def pinned(core: int):
    return lambda: os.sched_setaffinity(0, {core % os.cpu_count()})


def race_seed(args: argparse.Namespace, seed: int, workdir: Path) -> tuple[Side, Side]:
    """Train navrl and SB3 for one seed side by side, then score every saved policy."""
    from navrl.evaluate import eval_seed, evaluate_policy, load_checkpoint_policy
    from navrl.store import Store

    name = f"race-{args.algo}-s{seed}-{int(time.time())}"
    sb3_dir = workdir / name
    sb3_dir.mkdir(parents=True)
    t0 = time.time()
    navrl_cmd = [sys.executable, "-m", "navrl.cli", "train", "--algo", args.algo, "--seed", str(seed)]
    navrl_cmd += ["--name", name, "--store", args.store, "--json"]
    if args.steps:
        navrl_cmd += ["--steps", str(args.steps)]
    variant = [arg for item in args.set for arg in ("--set", item)]  # the same settings on both sides
    navrl_cmd += ["--set", f"train.checkpoint_every={args.every}", *variant]
    sb3_cmd = [sys.executable, __file__, "--worker", "--algo", args.algo, "--seed", str(seed)]
    sb3_cmd += ["--every", str(args.every), "--out", str(sb3_dir), "--t0", repr(t0)]
    sb3_cmd += variant
    if args.steps:
        sb3_cmd += ["--steps", str(args.steps)]
    print(f"seed {seed}: $ {' '.join(navrl_cmd[2:])}   |   SB3 {args.algo} (worker)", flush=True)
    procs = [
        subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=pinned(i))
        for i, cmd in enumerate((navrl_cmd, sb3_cmd))
    ]
    outputs = [p.communicate() for p in procs]
    for (_, err), p, who in zip(outputs, procs, ("navrl", "SB3"), strict=True):
        if p.returncode != 0:
            raise SystemExit(f"{who} failed (exit {p.returncode}): {err.strip()[-2000:]}")
    trained = json.loads(outputs[0][0])

    test_seed = eval_seed(args.test_seed)
    store = Store.open(args.store)
    ours = Side("navrl", steps=trained["step"], train_s=trained["wall_s"])
    run = store.get_run(name)
    scored = set()
    for cp in sorted(store.list_checkpoints(run.id), key=lambda c: c.step):
        if cp.kind == "best" or cp.weights is None or cp.step in scored:
            continue  # (a run's last periodic checkpoint and its final one can share a step)
        scored.add(cp.step)
        loaded = load_checkpoint_policy(store, run.id, which=str(cp.step))
        result = evaluate_policy(loaded.policy(), loaded.config.sim, episodes=args.episodes, seed=test_seed)
        ours.curve.append(point(cp.step, cp.created_at.timestamp() - t0, result))
    loaded = load_checkpoint_policy(store, run.id, which="best")
    result = evaluate_policy(loaded.policy(), loaded.config.sim, episodes=args.episodes, seed=test_seed)
    ours.best = point(loaded.checkpoint.step, 0.0, result)

    record = json.loads((sb3_dir / "sb3.json").read_text())
    theirs = Side("SB3", steps=record["steps"], train_s=record["train_s"])
    sim = loaded.config.sim
    for save in record["saves"]:
        result = evaluate_policy(
            sb3_policy(args.algo, save["path"]), sim, episodes=args.episodes, seed=test_seed
        )
        theirs.curve.append(point(save["step"], save["wall_s"], result))
    store.close()
    return ours, theirs


def point(step: int, wall_s: float, result) -> dict:
    return {
        "step": step,
        "wall_s": wall_s,
        "success": result.rates["success"],
        "collision": result.rates["collision"],
    }


# -- report --------------------------------------------------------------------------------------


def fmt_time(s: float | None) -> str:
    return "never" if s is None else f"{s:.0f} s"


def fmt_steps(steps: int | None) -> str:
    return "never" if steps is None else f"{steps / 1000:g}k steps"


def per_seed(what: str, pairs: list[tuple], fmt) -> None:
    """One line: each seed's navrl and SB3 figures (``fmt``), their ratios, and the median.

    The ratio of the medians (above) and the median of the per-seed ratios (here) are both
    fair readings of "the median of 3 seeds"; they differ when the seeds disagree. A seed where
    only navrl never gets there counts as an infinite ratio, one where only SB3 never does as
    0; where neither does, the seed has no ratio and is left out of the median.
    """
    ratios = []
    for ours, theirs in pairs:
        if ours is None:
            ratios.append(None if theirs is None else math.inf)
        else:
            ratios.append(0.0 if theirs is None else ours / theirs)
    known = [r for r in ratios if r is not None]
    med = statistics.median(known) if known else None
    shown = " / ".join("n/a" if r is None else f"{r:.2f}" for r in ratios)
    print(
        f"{what}: navrl {' / '.join(fmt(o) for o, _ in pairs)}, SB3 {' / '.join(fmt(t) for _, t in pairs)}; "
        f"per seed navrl / SB3 = {shown}, median {'n/a' if med is None else f'{med:.2f}'}"
    )


def median_or_none(values: list[float | None]) -> float | None:
    """The median, counting a threshold never reached as slower than any time."""
    if not values:
        return None
    ordered = sorted(values, key=lambda v: math.inf if v is None else v)
    mid = len(ordered) // 2
    if len(ordered) % 2:
        return ordered[mid]
    a, b = ordered[mid - 1], ordered[mid]
    return None if a is None or b is None else (a + b) / 2


def report(args: argparse.Namespace, results: list[tuple[int, Side, Side]]) -> dict:
    print(f"\n{args.algo}: navrl defaults against SB3, {args.episodes} test episodes per saved policy\n")
    head = "| seed | trainer | steps/s | to 80% | to 90% | to 95% | final success | final collision |"
    print(head)
    print("|---:|---|---:|---:|---:|---:|---:|---:|")
    for seed, *sides in results:
        for side in sides:
            times = " | ".join(fmt_time(side.time_to(r)) for r in THRESHOLDS)
            print(
                f"| {seed} | {side.name} | {side.sps:.0f} | {times} | {side.final:.0%} | "
                f"{side.curve[-1]['collision']:.0%} |"
            )
    summary: dict = {"algo": args.algo, "seeds": [s for s, *_ in results], "episodes": args.episodes}
    print("\nmedian over seeds:\n")
    print("| trainer | steps/s | to 80% | to 90% | to 95% | final success |")
    print("|---|---:|---:|---:|---:|---:|")
    for i, who in enumerate(("navrl", "SB3")):
        sides = [r[1 + i] for r in results]
        med = {
            "sps": statistics.median(s.sps for s in sides),
            "final": statistics.median(s.final for s in sides),
            **{f"to_{round(r * 100)}": median_or_none([s.time_to(r) for s in sides]) for r in THRESHOLDS},
        }
        summary[who] = med
        times = " | ".join(fmt_time(med[f"to_{round(r * 100)}"]) for r in THRESHOLDS)
        print(f"| {who} | {med['sps']:.0f} | {times} | {med['final']:.0%} |")
    ours, theirs = summary["navrl"], summary["SB3"]
    ratios = []
    print()
    print(f"steps/s: navrl / SB3 = {ours['sps'] / theirs['sps']:.2f}")
    for r in THRESHOLDS:
        key = f"to_{round(r * 100)}"
        a, b = ours[key], theirs[key]
        ratio = None if a is None or b is None else a / b
        ratios.append(ratio)
        said = "n/a" if ratio is None else f"{ratio:.2f}"
        print(f"time to {r:.0%}: navrl / SB3 = {said}")
    print()
    for r in THRESHOLDS:
        per_seed(f"to {r:.0%}", [(a.time_to(r), b.time_to(r)) for _, a, b in results], fmt_time)
        per_seed(f"to {r:.0%}", [(a.step_to(r), b.step_to(r)) for _, a, b in results], fmt_steps)
    drops = []
    for seed, ours_side, _ in results:
        assert ours_side.best is not None
        drop = ours_side.best["success"] - ours_side.final
        drops.append(drop)
        print(
            f"seed {seed}: navrl best checkpoint (step {ours_side.best['step']:,}) "
            f"{ours_side.best['success']:.0%}, final {ours_side.final:.0%}, "
            f"highest saved {max(p['success'] for p in ours_side.curve):.0%}"
        )
    summary["best_minus_final"] = drops
    summary["runs"] = [{"seed": seed, "navrl": vars(a), "SB3": vars(b)} for seed, a, b in results]
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--algo", choices=("dqn", "td3"), help="required unless --report")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--steps", type=int, default=None, help="env steps (default: navrl's train.steps)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a navrl setting for both sides (navrl's run, SB3's mirrored settings); default: the defaults",
    )
    parser.add_argument("--every", type=int, default=10_000, help="env steps between saved policies")
    parser.add_argument("--episodes", type=int, default=100, help="test episodes per saved policy")
    parser.add_argument(
        "--test-seed", type=int, default=0, help="the `navrl eval --seed` of the test episodes"
    )
    parser.add_argument("--store", default=None, help="navrl store for the runs (default: a temporary file)")
    parser.add_argument("--json", default=None, help="also write everything measured to this file")
    parser.add_argument(
        "--report",
        metavar="JSON",
        default=None,
        help="print the report of a race already run (its --json file) and train nothing",
    )
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--t0", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        sb3_worker(args)
        return
    if args.algo is None and not args.report:
        parser.error("--algo is required (or --report JSON)")
    if args.report:
        try:
            stored = json.loads(Path(args.report).read_text())
            args.algo, args.episodes = stored["algo"], stored["episodes"]
            results = [(r["seed"], Side(**r["navrl"]), Side(**r["SB3"])) for r in stored["runs"]]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            parser.error(f"--report {args.report}: not a race's --json file ({exc})")
        report(args, results)
        return
    with tempfile.TemporaryDirectory(prefix="navrl-race-") as tmp:
        workdir = Path(tmp)
        args.store = args.store or str(workdir / "race.db")
        results = [(seed, *race_seed(args, seed, workdir)) for seed in args.seeds]
        summary = report(args, results)
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
