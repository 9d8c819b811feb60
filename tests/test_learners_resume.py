"""Resume equivalence: 4,000 env steps straight equal 2,000, state() to disk, a new process, 2,000 more.

Parameters, optimizer moments, replay contents, priorities, n-step windows, generators and counters
must be bitwise identical, and so must the stream of update diagnostics. The learner state goes
through ``torch.save`` / ``torch.load(weights_only=True)``; the gymnasium envs (not the learner's
concern) are pickled so that the second process resumes them mid-episode.

The straight run and the first half run in the test process; run as a script, this file is the
new process of the second half: ``python test_learners_resume.py second ALGO DIR``.
"""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch

from navrl.config import DQNConfig, TD3Config, from_dict
from navrl.learners import DQN, TD3
from navrl.learners.gym_loop import GymCollector

TOTAL_STEPS = 4_000
CASES: dict[str, dict[str, Any]] = {
    "dqn": {  # prioritized replay and 3-step returns from 2 envs; the ring buffer wraps after the resume
        "env_id": "CartPole-v1",
        "n_envs": 2,
        "cls": DQN,
        "config": from_dict(
            DQNConfig,
            {
                "learning_starts": 1_000,
                "train_freq": 4,
                "batch_size": 16,
                "target_update_interval": 100,
                "dueling": True,
                "epsilon": {"decay_steps": 2_000},
                "network": {"hidden_sizes": [32, 32]},
                "replay": {
                    "capacity": 3_000,
                    "n_step": 3,
                    "prioritized": {"enabled": True, "beta_steps": 4_000},
                },
            },
        ),
    },
    "td3": {
        "env_id": "Pendulum-v1",
        "n_envs": 1,
        "cls": TD3,
        "config": from_dict(
            TD3Config,
            {
                "learning_starts": 1_000,
                "train_freq": 4,
                "batch_size": 16,
                "exploration_noise": {"start": 0.5, "end": 0.1, "decay_steps": 4_000},
                "actor": {"hidden_sizes": [32, 32]},
                "critic": {"hidden_sizes": [32, 32]},
                "replay": {"capacity": 3_000},
            },
        ),
    },
}


def build(algo: str) -> tuple[GymCollector, DQN | TD3]:
    case = CASES[algo]
    collector = GymCollector(case["env_id"], seed=11, n_envs=case["n_envs"])
    learner = case["cls"](case["config"], collector.observation_space, collector.action_space, seed=5)
    return collector, learner


def run_phase(phase: str, algo: str, out: Path) -> None:
    """Both halves use one torch thread: the result of a reduction can depend on the thread count."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _run_phase(phase, algo, out)
    finally:
        torch.set_num_threads(threads)


def _run_phase(phase: str, algo: str, out: Path) -> None:
    steps_per_env = TOTAL_STEPS // CASES[algo]["n_envs"]
    if phase == "straight+first":
        collector, learner = build(algo)
        metrics = collector.collect(learner, steps_per_env)
        save(out / "straight", learner, collector, metrics)
        collector, learner = build(algo)
        metrics = collector.collect(learner, steps_per_env // 2)
        save(out / "first", learner, collector, metrics)
    elif phase == "second":
        collector, learner = build(algo)  # a fresh learner: everything it needs comes from the state
        learner.load_state(torch.load(out / "first" / "learner.pt", weights_only=True))
        collector = pickle.loads((out / "first" / "collector.pkl").read_bytes())
        metrics = collector.collect(learner, steps_per_env - steps_per_env // 2)
        save(out / "second", learner, collector, metrics)


def save(where: Path, learner: DQN | TD3, collector: GymCollector, metrics: list[dict[str, float]]) -> None:
    where.mkdir(parents=True)
    torch.save(learner.state(), where / "learner.pt")
    (where / "collector.pkl").write_bytes(pickle.dumps(collector))
    (where / "metrics.json").write_text(json.dumps({"metrics": metrics, "episodes": collector.episodes}))


def assert_identical(a: Any, b: Any, path: str = "state") -> None:
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape, path
        assert torch.equal(a, b), f"{path} differs"
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), f"{path}: keys differ"
        for key in a:
            assert_identical(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), f"{path}: lengths differ"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_identical(x, y, f"{path}[{i}]")
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


@pytest.mark.parametrize("algo", sorted(CASES))
def test_resume_in_a_new_process_is_bitwise_identical(algo, tmp_path):
    run_phase("straight+first", algo, tmp_path)  # here, then the second half in a new process
    subprocess.run([sys.executable, __file__, "second", algo, str(tmp_path)], check=True)
    straight = json.loads((tmp_path / "straight" / "metrics.json").read_text())
    first = json.loads((tmp_path / "first" / "metrics.json").read_text())
    second = json.loads((tmp_path / "second" / "metrics.json").read_text())
    assert len(first["metrics"]) > 50 and len(second["metrics"]) > 50  # both halves trained
    assert first["metrics"] + second["metrics"] == straight["metrics"]
    assert second["episodes"] == straight["episodes"]  # the collector keeps the whole history
    state_straight = torch.load(tmp_path / "straight" / "learner.pt", weights_only=True)
    state_resumed = torch.load(tmp_path / "second" / "learner.pt", weights_only=True)
    assert state_straight["counters"]["step"] == TOTAL_STEPS
    assert_identical(state_straight, state_resumed)


if __name__ == "__main__":
    run_phase(sys.argv[1], sys.argv[2], Path(sys.argv[3]))
