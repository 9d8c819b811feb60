"""The evaluation protocol: a policy on fixed, seeded episodes, and the numbers it earns.

Episode k of an evaluation with eval seed ``s`` is the episode a fresh robot generator
seeded with ``s + k`` draws: its layout, start, goal and sensor noise. Three disjoint seed
ranges keep the episodes apart: training robot ``i`` of a run with seed ``r`` is seeded
``r · TRAIN_SEEDS_PER_RUN + i`` (below 10⁹); `navrl eval --seed e` uses ``10⁹ + e + k``
(the test episodes); the periodic evaluations during training, which pick the best
checkpoint, use ``2·10⁹ + r · 1000 + k`` (validation episodes). Episodes run in parallel on
a VecNavEnv-style NavSim; which tile runs which episode is fixed by the schedule, so an
evaluation is reproducible bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium.utils import seeding

from navrl.config import SimConfig
from navrl.sim.env import NavSim
from navrl.sim.task import OUTCOMES
from navrl.store import EpisodeResult

EVAL_SEED_OFFSET = 1_000_000_000
"""Evaluation seeds (`navrl eval --seed s`: s + this) are offset by this from the user's --seed."""
VALIDATION_SEED_OFFSET = 2_000_000_000
"""Periodic evaluations during training use seeds from here (validation episodes), so the
checkpoint chosen as best was never picked on the episodes `navrl eval` reports."""
VALIDATION_SEEDS_PER_RUN = 1_000
TRAIN_SEEDS_PER_RUN = 10_000
"""Training robot i of a run seeded r uses env seed r * TRAIN_SEEDS_PER_RUN + i."""
MAX_RUN_SEED = EVAL_SEED_OFFSET // TRAIN_SEEDS_PER_RUN - 1
"""The largest run seed whose training seeds stay below every evaluation seed."""
EVAL_PARALLEL_ROBOTS = 16
"""Robots that run evaluation episodes side by side."""
Z_95 = 1.959963984540054
"""The standard normal quantile for a two-sided 95% interval."""

Policy = Callable[[np.ndarray], np.ndarray]
"""Maps observations (N, O) to env actions for N robots."""


def eval_seed(seed: int) -> int:
    """The first env seed of an evaluation requested with ``--seed seed``."""
    return EVAL_SEED_OFFSET + seed


def validation_seed(seed: int) -> int:
    """The first env seed of the periodic evaluations of a run with ``seed``."""
    return VALIDATION_SEED_OFFSET + seed * VALIDATION_SEEDS_PER_RUN


def train_seed(seed: int) -> int:
    """The env seed of training robot 0 of a run with ``seed``."""
    return seed * TRAIN_SEEDS_PER_RUN


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval for a binomial rate (exact coverage near 0 and 1, unlike ±1.96 SE)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # At 0 and n the bound is exactly 0 or 1; the formula leaves rounding residue there.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


@dataclass(frozen=True)
class EvalResult:
    """The episodes of one evaluation and their summary."""

    world: str
    eval_seed: int
    deterministic: bool
    episodes: list[EpisodeResult]
    rates: dict[str, float] = field(init=False)
    intervals: dict[str, tuple[float, float]] = field(init=False)

    def __post_init__(self) -> None:
        n = len(self.episodes)
        counts = {o: sum(e.outcome == o for e in self.episodes) for o in OUTCOMES}
        object.__setattr__(self, "rates", {o: counts[o] / n for o in OUTCOMES})
        object.__setattr__(self, "intervals", {o: wilson_interval(counts[o], n) for o in OUTCOMES})

    @property
    def mean_return(self) -> float:
        return float(np.mean([e.episode_return for e in self.episodes]))

    @property
    def mean_steps(self) -> float:
        return float(np.mean([e.steps for e in self.episodes]))

    @property
    def mean_path_length_m(self) -> float:
        return float(np.mean([e.path_length_m for e in self.episodes]))

    @property
    def spl(self) -> float:
        """Success weighted by path length: mean of S · l / max(p, l), l the straight-line
        start-goal distance (a lower bound of the shortest path, so SPL is understated where
        obstacles force detours)."""
        terms = [
            (e.outcome == "success") * e.optimal_distance_m / max(e.path_length_m, e.optimal_distance_m)
            for e in self.episodes
        ]
        return float(np.mean(terms))

    def summary(self) -> dict[str, Any]:
        """The figures the store keeps (keyword arguments of Store.add_evaluation)."""
        return {
            "world": self.world,
            "eval_seed": self.eval_seed,
            "deterministic": self.deterministic,
            "success_rate": self.rates["success"],
            "collision_rate": self.rates["collision"],
            "timeout_rate": self.rates["timeout"],
            "mean_return": self.mean_return,
            "mean_steps": self.mean_steps,
            "mean_path_length_m": self.mean_path_length_m,
            "spl": self.spl,
        }

    def to_dict(self) -> dict[str, Any]:
        """Summary, 95% intervals and episode count as plain data (for --json)."""
        return {
            **self.summary(),
            "episodes": len(self.episodes),
            "ci95": {f"{o}_rate": list(self.intervals[o]) for o in OUTCOMES},
        }


def evaluate_policy(
    policy: Policy,
    sim_config: SimConfig,
    *,
    episodes: int,
    seed: int,
    deterministic: bool = True,
    parallel: int = EVAL_PARALLEL_ROBOTS,
) -> EvalResult:
    """Run ``episodes`` episodes seeded ``seed, seed + 1, …`` with ``policy``.

    ``seed`` is the env seed of episode 0 (see :func:`eval_seed`). ``deterministic`` only
    records how the caller built the policy.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    n = min(parallel, episodes)
    sim = NavSim(sim_config, n)
    try:
        running: list[int | None] = [None] * n  # episode index each robot is running
        returns = np.zeros(n)
        straight = np.zeros(n)
        results: dict[int, EpisodeResult] = {}
        next_episode = 0

        def start(i: int) -> None:
            nonlocal next_episode
            if next_episode >= episodes:
                running[i] = None
                return
            running[i] = next_episode
            sim.rngs[i] = seeding.np_random(seed + next_episode)[0]
            next_episode += 1
            sim.reset_robots([i])
            returns[i] = 0.0
            straight[i] = sim.dist[i]

        for i in range(n):
            start(i)
        obs = sim.observations()
        while any(k is not None for k in running):
            _, reward, terminated, truncated, info = sim.step(policy(obs))
            returns += reward
            for i in np.flatnonzero(terminated | truncated):
                k = running[i]
                if k is not None:
                    results[k] = EpisodeResult(
                        seed=seed + k,
                        outcome=info["outcome"][i],
                        episode_return=float(returns[i]),
                        steps=int(sim.steps[i]),
                        path_length_m=float(info["path_length_m"][i]),
                        optimal_distance_m=float(straight[i]),
                    )
                start(i)
            obs = sim.observations()
    finally:
        sim.close()
    return EvalResult(
        world=sim.world.name,
        eval_seed=seed,
        deterministic=deterministic,
        episodes=[results[k] for k in range(episodes)],
    )


def evaluate_checkpoint(
    store,
    run_ref: int | str,
    *,
    which: str = "best",
    world: str | None = None,
    episodes: int = 200,
    seed: int = 0,
    stochastic: bool = False,
):
    """Evaluate a stored checkpoint's policy and store the evaluation; returns (result, checkpoint).

    ``which`` is ``best``, ``last`` or a step. ``world`` evaluates in another world than the
    run's (transfer). ``stochastic`` keeps the exploration the run had at that step.
    """
    from navrl.checkpoints import load_policy_weights, make_learner
    from navrl.config import RunConfig, apply_overrides, from_dict
    from navrl.errors import NavrlError
    from navrl.sim.env import NavSim

    run = store.get_run(run_ref)
    cfg = from_dict(RunConfig, run.config)
    if world is not None:
        cfg = apply_overrides(cfg, {"sim.world": world})
    step = int(which) if which.isdigit() else which
    if step not in ("best", "last") and not isinstance(step, int):
        raise NavrlError(f"--checkpoint must be best, last or a step number, got '{which}'")
    checkpoint = store.find_checkpoint(run.id, step)
    if checkpoint.weights is None:
        raise NavrlError(f"checkpoint at step {checkpoint.step} of run {run.id} has no policy weights")
    probe = NavSim(cfg.sim, 1)
    try:
        learner = make_learner(cfg, probe.observation_space, probe.actions.space)
    finally:
        probe.close()
    load_policy_weights(learner, store.load_checkpoint(checkpoint, "weights"))
    if stochastic:
        learner.step = checkpoint.step  # the exploration schedule as it was at that step
    result = evaluate_policy(
        lambda obs: learner.act(obs, explore=stochastic),
        cfg.sim,
        episodes=episodes,
        seed=eval_seed(seed),
        deterministic=not stochastic,
    )
    store.add_evaluation(
        run.id, step=checkpoint.step, checkpoint=checkpoint.id, episodes=result.episodes, **result.summary()
    )
    return result, checkpoint
