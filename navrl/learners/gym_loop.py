"""Collect from gymnasium envs and evaluate deterministically: plain functions over any learner.

For tests and benchmarks on standard tasks (CartPole-v1, Pendulum-v1); the navigation loop
with its store and checkpoints is ``navrl.train``. A learner here is anything with
``act(obs_BO, explore)``, ``observe(...)``, ``update()`` and a ``step`` counter.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

if TYPE_CHECKING:
    from navrl.learners.registry import Learner


class GymCollector:
    """N copies of one gymnasium env stepped in lockstep, reset in place when an episode ends.

    Env ``i`` is seeded ``seed + i`` once; later resets continue its own generator, so a
    collector is a deterministic function of its seed and the actions it is given. It holds
    no learner and pickles with its envs (the tests use that to resume mid-episode).
    """

    def __init__(self, env_id: str, *, seed: int, n_envs: int = 1, **env_kwargs: Any) -> None:
        self.envs = [gym.make(env_id, **env_kwargs) for _ in range(n_envs)]
        self.obs_NO = np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(self.envs)])
        self._return_N = np.zeros(n_envs)
        self._length_N = np.zeros(n_envs, np.int64)
        self.episodes: list[tuple[int, float, int]] = []
        """Finished episodes as (learner step at the end, return, length)."""

    @property
    def observation_space(self) -> gym.Space:
        return self.envs[0].observation_space

    @property
    def action_space(self) -> gym.Space:
        return self.envs[0].action_space

    def collect(self, learner: Learner, steps: int) -> list[dict[str, float]]:
        """Act, step, observe, update for ``steps`` env steps per env; the diagnostics of each update."""
        metrics: list[dict[str, float]] = []
        n_envs = len(self.envs)
        reward_N = np.zeros(n_envs, np.float32)
        terminated_N = np.zeros(n_envs, np.bool_)
        truncated_N = np.zeros(n_envs, np.bool_)
        for _ in range(steps):
            obs_NO = self.obs_NO
            action_N = learner.act(obs_NO, explore=True)
            next_obs_NO = np.empty_like(obs_NO)
            reset_obs: dict[int, np.ndarray] = {}
            for i, env in enumerate(self.envs):
                next_obs_NO[i], reward_N[i], terminated_N[i], truncated_N[i], _ = env.step(action_N[i])
                if terminated_N[i] or truncated_N[i]:
                    reset_obs[i] = env.reset()[0]
            learner.observe(obs_NO, action_N, reward_N, next_obs_NO, terminated_N, truncated_N)
            self._account(learner.step, reward_N, terminated_N | truncated_N)
            for i, obs in reset_obs.items():
                next_obs_NO[i] = obs
            self.obs_NO = next_obs_NO
            diagnostics = learner.update()
            if diagnostics:
                metrics.append({"step": float(learner.step), **diagnostics})
        return metrics

    def _account(self, step: int, reward_N: np.ndarray, done_N: np.ndarray) -> None:
        self._return_N += reward_N
        self._length_N += 1
        for i in np.flatnonzero(done_N):
            self.episodes.append((step, float(self._return_N[i]), int(self._length_N[i])))
            self._return_N[i] = 0.0
            self._length_N[i] = 0

    def close(self) -> None:
        for env in self.envs:
            env.close()


def evaluate(learner: Learner, env_id: str, *, episodes: int, seed: int, **env_kwargs: Any) -> np.ndarray:
    """Returns of ``episodes`` greedy (explore=False) episodes, env i seeded ``seed + i``, as one batch."""
    envs = [gym.make(env_id, **env_kwargs) for _ in range(episodes)]
    obs_EO = np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(envs)])
    returns_E = np.zeros(episodes)
    running = np.ones(episodes, np.bool_)
    while running.any():
        live = np.flatnonzero(running)
        action_L = learner.act(obs_EO[live], explore=False)
        for j, i in enumerate(live):
            obs_EO[i], reward, terminated, truncated, _ = envs[i].step(action_L[j])
            returns_E[i] += reward
            running[i] = not (terminated or truncated)
    for env in envs:
        env.close()
    return returns_E


@dataclass
class GymRun:
    """What :func:`run_gym` did."""

    evals: list[tuple[int, float]] = field(default_factory=list)
    """(learner step, mean greedy return) at each evaluation."""
    metrics: list[dict[str, float]] = field(default_factory=list)
    """Diagnostics of every update, with the learner step."""
    episodes: list[tuple[int, float, int]] = field(default_factory=list)
    """Training episodes: (learner step at the end, return, length)."""
    solved_at: int | None = None
    """The learner step of the first evaluation that reached the target (None if none did)."""
    wall_s: float = 0.0
    """Wall time of the whole run (s), for reports only."""

    @property
    def best(self) -> float:
        return max((r for _, r in self.evals), default=float("-inf"))


def run_gym(
    learner: Learner,
    env_id: str,
    *,
    steps: int,
    seed: int,
    n_envs: int = 1,
    eval_every: int = 0,
    eval_episodes: int = 10,
    target: float | None = None,
) -> GymRun:
    """Train ``learner`` on ``env_id`` for up to ``steps`` env steps (all envs together).

    Every ``eval_every`` steps (0: only at the end) it runs ``eval_episodes`` greedy episodes on
    seeds disjoint from training; it stops early once the mean return reaches ``target``.
    """
    start = time.perf_counter()
    collector = GymCollector(env_id, seed=seed, n_envs=n_envs)
    run = GymRun()
    chunk = max(1, (eval_every or steps) // n_envs)
    while learner.step < steps:
        run.metrics += collector.collect(learner, min(chunk, (steps - learner.step + n_envs - 1) // n_envs))
        mean_return = float(evaluate(learner, env_id, episodes=eval_episodes, seed=seed + 1_000_000).mean())
        run.evals.append((learner.step, mean_return))
        if target is not None and mean_return >= target:
            run.solved_at = learner.step
            break
    run.episodes = collector.episodes
    collector.close()
    run.wall_s = time.perf_counter() - start
    return run
