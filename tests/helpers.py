"""What many test files share: the CLI runner, small training configs, a scripted policy.

Fixtures built on these are in ``conftest.py``; import the plain helpers from here.
"""

from __future__ import annotations

import numpy as np
from typer.testing import CliRunner

from navrl.cli import app

runner = CliRunner()

FAST = """
[train]
eval_every = 1000
eval_episodes = 3
checkpoint_every = 1000
log_every = 500

[dqn]
learning_starts = 500
batch_size = 32
[dqn.network]
hidden_sizes = [64, 64]

[td3]
learning_starts = 500
batch_size = 32
[td3.actor]
hidden_sizes = [64, 64]
[td3.critic]
hidden_sizes = [64, 64]
"""
"""Small networks and frequent evaluations: a few thousand steps train in seconds."""

TINY = """
[train]
eval_every = 400
eval_episodes = 2
checkpoint_every = 400
log_every = 200

[dqn]
learning_starts = 200
batch_size = 32
[dqn.network]
hidden_sizes = [32, 32]

[td3]
learning_starts = 200
batch_size = 32
[td3.actor]
hidden_sizes = [32, 32]
[td3.critic]
hidden_sizes = [32, 32]
"""
"""Smaller still: a run of 400 steps has a checkpoint, an evaluation and a best policy."""


def cli(*args: str, env: dict[str, str] | None = None) -> tuple[int, str]:
    """Run ``navrl ARGS`` in this process: (exit code, stdout and stderr)."""
    result = runner.invoke(app, list(args), env=env)
    return result.exit_code, result.output


def heading_policy(layout):
    """Turn toward the goal: a scripted discrete policy that reaches goals in open rooms."""

    def policy(obs: np.ndarray) -> np.ndarray:
        s = obs[:, layout.goal_sin]
        c = obs[:, layout.goal_cos]
        # actions: 0..4 = full speed with ω = -1, -1/2, 0, 1/2, 1 × ω_max; 5, 6 turn on the spot
        action = np.where(s > 0.3, 4, np.where(s < -0.3, 0, 2))
        action = np.where((c < 0) & (s >= 0), 6, np.where((c < 0) & (s < 0), 5, action))
        return action

    return policy
