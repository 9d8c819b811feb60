"""What the benches that train and evaluate runs through the CLI share: navrl as a user runs
it, the runs a store already has (an interrupted bench continues), one run trained and tested,
and a batch of them on a pool of workers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor


def navrl(store: str, *args: str) -> subprocess.CompletedProcess:
    """``navrl ARGS --store STORE`` in a child process (this interpreter), its output captured."""
    return subprocess.run(
        [sys.executable, "-m", "navrl", *args, "--store", store], capture_output=True, text=True, check=False
    )


def existing(store: str) -> set[str]:
    """The names of the finished runs in ``store`` (none when it does not exist yet); a run
    that stopped early is not among them: ``train_and_test`` resumes it."""
    return {name for name, status in _statuses(store).items() if status == "finished"}


def _statuses(store: str) -> dict[str, str]:
    """Each run's status by name (none when the store does not exist yet)."""
    if not os.path.exists(store):
        return {}
    listed = navrl(store, "runs", "list", "--json")
    return {row["name"]: row["status"] for row in json.loads(listed.stdout)} if listed.returncode == 0 else {}


def train_and_test(store: str, name: str, train_args: list[str], episodes: int) -> str:
    """``navrl train --name NAME TRAIN_ARGS`` (``navrl resume NAME`` when an interrupted bench
    left the run unfinished), then ``navrl eval NAME --episodes EPISODES`` (its best checkpoint
    on the test episodes; none with ``episodes`` 0); a line saying how it went."""
    started = time.perf_counter()
    if name in _statuses(store):
        trained = navrl(store, "resume", name)
    else:
        trained = navrl(store, "train", "--name", name, *train_args)
    if trained.returncode != 0:
        return f"{name}: train failed: {(trained.stdout + trained.stderr).strip().splitlines()[-1:]}"
    if episodes <= 0:  # the caller evaluates the run its own way
        return f"{name}: trained in {time.perf_counter() - started:.0f} s"
    evaluated = navrl(store, "eval", name, "--episodes", str(episodes))
    if evaluated.returncode != 0:
        return f"{name}: eval failed: {(evaluated.stdout + evaluated.stderr).strip().splitlines()[-1:]}"
    return f"{name}: trained and evaluated in {time.perf_counter() - started:.0f} s"


def train_all(store: str, jobs: Sequence[tuple[str, list[str]]], *, episodes: int, workers: int) -> None:
    """:func:`train_and_test` each ``(name, train_args)`` job that ``store`` has not finished,
    ``workers`` at a time, printing a line per run; the store is created first (workers
    starting together would race to create it)."""
    if not os.path.exists(store):
        navrl(store, "db", "upgrade")
    done = existing(store)
    todo = [job for job in jobs if job[0] not in done]
    with ThreadPoolExecutor(workers) as pool:
        for line in pool.map(lambda job: train_and_test(store, *job, episodes), todo):
            print(line, flush=True)
