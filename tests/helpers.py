"""What many test files share: the CLI runner, small training configs, a scripted policy, and
finished runs stored without training.

Fixtures built on these are in ``conftest.py``; import the plain helpers from here.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from navrl.cli import app
from navrl.runs import create_run, open_store, start_training
from navrl.store import Run, Store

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


def stored_run(
    db: str,
    *,
    algo: str = "dqn",
    steps: int | None = None,
    config: str | Path | None = None,
    name: str | None = None,
    world: str | None = None,
    overrides: Iterable[str] = (),
) -> Run:
    """A finished run in store ``db``, created as `navrl train` creates it (the options mean
    what they mean there) but not trained: what a test needs that only evaluates, exports,
    renders or inspects a run, in a fraction of the time. See :func:`finish_untrained`."""
    with open_store(db, create=True) as store:
        run = create_run(
            store, algo=algo, world=world, steps=steps, name=name, config_file=config, overrides=overrides
        )
        return finish_untrained(store, run)


def finish_untrained(store: Store, run: Run) -> Run:
    """Store for a `created` run what a finished run of its plan keeps, without a training step.

    The run service starts the run (status `running`, its lease) and builds its Trainer, whose
    learner the registry builds from the run's config (untrained weights). At the planned step
    the trainer's evaluator evaluates its greedy policy, as the trainer's last evaluation does
    (the evaluation row and its ``eval/*`` metrics), and the trainer's checkpoint code is used
    to store a ``best`` checkpoint (weights and the evaluation's score) and a ``final`` one (the
    full training state and weights); then the run is `finished` at its planned steps. A real
    run also keeps periodic checkpoints and ``train/*``, ``learner/*`` and ``time/*`` metrics.

    The training state is the trainer's before its first step: tests that resume a run must
    train it for real.
    """
    from navrl.checkpoints import encode, policy_weights  # torch: loaded once a test builds a run
    from navrl.evaluate import validation_seed
    from navrl.train import greedy_policy

    step = run.steps_planned
    trainer = start_training(store, run, resume=False)
    try:
        cfg = trainer.cfg.train
        policy = greedy_policy(trainer.learner)
        result = trainer.evaluator.run(policy, episodes=cfg.eval_episodes, seed=validation_seed(cfg.seed))
        summary = result.summary()
        store.add_evaluation(run.id, step=step, episodes=result.episodes, **summary)
        store.log_step(run.id, step, {f"eval/{k}": v for k, v in summary.items() if isinstance(v, float)})
        weights = policy_weights(trainer.learner)
        score = {"success_rate": result.rates["success"], "mean_return": result.mean_return}
        store.save_checkpoint(run.id, step=step, kind="best", state=None, weights=weights, eval_metrics=score)
        store.save_checkpoint(run.id, step=step, kind="final", state=encode(trainer.state()), weights=weights)
        return store.update_status(run.id, "finished", steps_done=step)
    finally:
        trainer.close()
