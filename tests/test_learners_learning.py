"""Learning on standard tasks: the algorithms reproduce published results (slow; run in CI).

Settings follow the tuned RL Zoo ones for these tasks; each run evaluates the greedy policy on
20 fixed episodes every few thousand steps and stops once the mean return reaches the threshold.
Pass: at least 2 of 3 seeds reach it within the step budget. Every seed's result is printed.
"""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch

from navrl.config import DQNConfig, TD3Config, from_dict
from navrl.learners import DQN, TD3
from navrl.learners.gym_loop import run_gym

SEEDS = (0, 1, 2)

# RL Zoo DQN CartPole-v1 (500 at 50k steps); its target sync every 10 env steps with 128 gradient
# steps per 256 env steps is a hard copy after each block of 128 gradient steps.
DQN_CARTPOLE = {
    "lr": 2.3e-3,
    "batch_size": 64,
    "learning_starts": 1_000,
    "train_freq": 256,
    "gradient_steps": 128,
    "target_update_interval": 128,
    "epsilon": {"start": 1.0, "end": 0.04, "decay_steps": 8_000},
    "network": {"hidden_sizes": [256, 256]},
    "replay": {"capacity": 100_000},
}

# RL Zoo TD3 Pendulum-v1 (-152 ± 90 at 20k steps), with 1k random steps instead of 10k and batch 100.
TD3_PENDULUM = {
    "gamma": 0.98,
    "batch_size": 100,
    "learning_starts": 1_000,
    "exploration_noise": {"kind": "constant", "start": 0.1},
    "actor": {"hidden_sizes": [256, 256]},
    "critic": {"hidden_sizes": [256, 256]},
    "replay": {"capacity": 200_000},
}


def learn(
    algo: str, seed: int, *, steps: int, eval_every: int, target: float
) -> tuple[float, int | None, float]:
    torch.set_num_threads(1)
    env_id, cls, cfg = {
        "dqn": ("CartPole-v1", DQN, from_dict(DQNConfig, DQN_CARTPOLE)),
        "td3": ("Pendulum-v1", TD3, from_dict(TD3Config, TD3_PENDULUM)),
    }[algo]
    env = gym.make(env_id)
    learner = cls(cfg, env.observation_space, env.action_space, seed=seed)
    run = run_gym(
        learner, env_id, steps=steps, seed=seed, eval_every=eval_every, eval_episodes=20, target=target
    )
    return run.best, run.solved_at, run.wall_s


@pytest.mark.slow
@pytest.mark.parametrize(
    ("algo", "steps", "eval_every", "target"),
    [("dqn", 50_000, 2_500, 475.0), ("td3", 20_000, 1_000, -200.0)],
)
def test_reaches_the_published_return_for_two_of_three_seeds(algo, steps, eval_every, target):
    results = {seed: learn(algo, seed, steps=steps, eval_every=eval_every, target=target) for seed in SEEDS}
    for seed, (best, solved_at, wall_s) in results.items():
        print(
            f"{algo} seed {seed}: best eval {best:.1f}, first >= {target} at step {solved_at}, {wall_s:.0f} s"
        )
    solved = [seed for seed, (_, solved_at, _) in results.items() if solved_at is not None]
    assert len(solved) >= 2, f"only seeds {solved} reached {target} within {steps} steps: {results}"
