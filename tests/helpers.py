"""What many test files share: the CLI runner, small training configs, a scripted policy, and
finished runs stored without training.

Fixtures built on these are in ``conftest.py``; import the plain helpers from here.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
import pytest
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
        # actions: 0..4 = full speed with ω = -1, -1/2, 0, 1/2, 1 × ω_max; 5, 6 the tightest turns, slowly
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
    env: str | None = None,
) -> Run:
    """A finished run in store ``db``, created as `navrl train` creates it (the options mean
    what they mean there) but not trained: what a test needs that only evaluates, exports,
    renders or inspects a run, in a fraction of the time. See :func:`finish_untrained`."""
    with open_store(db, create=True) as store:
        run = create_run(
            store,
            algo=algo,
            world=world,
            steps=steps,
            name=name,
            config_file=config,
            overrides=overrides,
            env=env,
        )
        return finish_untrained(store, run)


def finish_untrained(store: Store, run: Run) -> Run:
    """Store for a `created` run what a finished run of its plan keeps, without a training step.

    The run service starts the run (status `running`, its lease) and builds its Trainer, whose
    learner the registry builds from the run's config (untrained weights). With its step counter
    set to the plan, the trainer then runs its own periodic evaluation (the evaluation row, its
    ``eval/*`` metrics and a ``best`` checkpoint) and saves its own ``final`` checkpoint (the
    full training state and weights); then the run is `finished` at its planned steps. A real
    run also keeps periodic checkpoints and ``train/*``, ``learner/*`` and ``time/*`` metrics.

    The learner and envs are as before a first step (only the loop counter moved): tests that
    resume a run must train it for real.
    """
    step = run.steps_planned
    trainer = start_training(store, run, resume=False)
    try:
        trainer.loop.step = step  # the rows below are stored at the planned step, by the trainer's own code
        trainer._evaluate()  # the evaluation, its eval/* metrics and the `best` checkpoint
        trainer._checkpoint("final")
        return store.update_status(run.id, "finished", steps_done=step)
    finally:
        trainer.close()


def assert_sim_continues_exactly(cfg, n: int = 3, steps: int = 80) -> None:
    """A NavSim of ``cfg`` driven by random actions (ended episodes reset), saved halfway and
    loaded into a fresh one: both go on to produce the same observations, rewards and resets."""
    from navrl.sim.navsim import NavSim

    a, b = NavSim(cfg, n), NavSim(cfg, n)
    try:
        a.rngs = [np.random.default_rng(s) for s in range(n)]
        a.reset_robots(np.arange(n))
        actions = np.random.default_rng(1).integers(0, len(cfg.discrete_actions), size=(steps, n))
        for act in actions[: steps // 2]:
            _, _, terminated, truncated, _ = a.step(act)
            a.reset_robots(np.flatnonzero(terminated | truncated))
        b.load_state(a.state())
        for act in actions[steps // 2 :]:
            out_a, out_b = a.step(act), b.step(act)
            assert np.array_equal(out_a[0], out_b[0]) and np.array_equal(out_a[1], out_b[1])
            done = np.flatnonzero(out_a[2] | out_a[3])
            if done.size:
                assert np.array_equal(a.reset_robots(done), b.reset_robots(done))
        for name in a._ARRAYS:
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
    finally:
        a.close()
        b.close()


# -- folders this process cannot write, disks that are full ----------------------------------


def _mount(*args: str) -> None:
    """``mount ARGS``, or skip the test where this machine lets nobody mount (not root, or a
    container without the capability)."""
    mounted = subprocess.run(["mount", *args], capture_output=True, text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount here ({mounted.stderr.strip()}): the test needs root")


def _unmount(folder: Path) -> None:
    """Unmount ``folder`` now, even while a failing test still holds a file open there (lazy)."""
    subprocess.run(["umount", "--lazy", str(folder)], check=True)


@contextlib.contextmanager
def read_only_view(folder: Path, view: Path) -> Iterator[Path]:
    """``folder`` where this process may not write: a read-only bind mount at ``view`` (root
    writes through permissions), else the folder itself made read-only."""
    if os.geteuid() != 0:
        folder.chmod(0o555)
        try:
            yield folder
        finally:
            folder.chmod(0o755)
        return
    view.mkdir()
    _mount("--bind", "-o", "ro", str(folder), str(view))
    try:
        yield view
    finally:
        _unmount(view)


@contextlib.contextmanager
def ram_disk(folder: Path, *, size: str = "1m") -> Iterator[Path]:
    """``folder``: a RAM disk of ``size`` mounted there (root only), unmounted afterwards."""
    folder.mkdir()
    _mount("-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder))
    try:
        yield folder
    finally:
        _unmount(folder)


def resize(disk: Path, size: str) -> None:
    """Give the RAM disk at ``disk`` another size (what it holds stays)."""
    _mount("-o", f"remount,size={size}", str(disk))


def fill(disk: Path, *, free_bytes: int = 0) -> None:
    """Fill ``disk`` with the file ``filler`` until about ``free_bytes`` are left."""
    with open(disk / "filler", "ab") as filler:
        try:
            while shutil.disk_usage(disk).free > free_bytes:
                filler.write(b"\0" * 4096)
                filler.flush()
        except OSError:
            pass  # full


@contextlib.contextmanager
def full_disk(folder: Path, *, free_bytes: int = 0) -> Iterator[Path]:
    """``folder``: a small RAM disk mounted there (root only) and filled up but for about
    ``free_bytes``; unmounted afterwards."""
    with ram_disk(folder) as disk:
        fill(disk, free_bytes=free_bytes)
        yield disk
