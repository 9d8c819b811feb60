"""The evaluation protocol: seeded episodes, rates with Wilson intervals, SPL."""

from __future__ import annotations

import pytest

from navrl.config import MAX_RUN_SEED, SimConfig, apply_overrides
from navrl.evaluate import (
    EVAL_SEED_OFFSET,
    TRAIN_SEEDS_PER_RUN,
    Evaluator,
    eval_seed,
    evaluate_policy,
    train_seed,
    validation_block_seed,
    validation_seed,
    wilson_interval,
)
from tests.helpers import heading_policy


def test_wilson_interval_known_values() -> None:
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(190, 200)
    assert lo == pytest.approx(0.9104, abs=1e-3) and hi == pytest.approx(0.9728, abs=1e-3)
    assert wilson_interval(5, 5)[1] == 1.0


def test_eval_seeds_never_meet_training_seeds() -> None:
    # run seeds are limited to [0, MAX_RUN_SEED]: every training robot seed lies below eval seeds
    assert eval_seed(0) == EVAL_SEED_OFFSET
    assert train_seed(MAX_RUN_SEED) + TRAIN_SEEDS_PER_RUN - 1 < eval_seed(0)
    # `navrl eval --seed` takes any seed below the validation range
    assert eval_seed(10**8) < validation_seed(0)
    assert validation_seed(MAX_RUN_SEED) + 1000 < 2**32


def test_periodic_evaluations_drive_consecutive_blocks_of_the_runs_validation_episodes() -> None:
    first = [validation_block_seed(7, n, 50) for n in range(20)]
    assert first == [validation_seed(7) + 50 * n for n in range(20)]  # no episode driven twice
    assert validation_block_seed(7, 20, 50) == validation_seed(7)  # then they cycle
    assert first[-1] + 50 == validation_seed(8)  # inside the run's own range
    assert [validation_block_seed(7, n, 300) for n in range(4)] == [
        validation_seed(7) + k for k in (0, 300, 600, 0)
    ]


def _sim(world: str) -> SimConfig:
    return apply_overrides(SimConfig(), {"world": world})


def test_a_goal_seeking_policy_succeeds_in_the_empty_room() -> None:
    from navrl.sim import NavEnv

    layout = NavEnv(world="empty").obs_layout
    result = evaluate_policy(heading_policy(layout), _sim("empty"), episodes=24, seed=eval_seed(0))
    assert len(result.episodes) == 24
    assert result.rates["success"] == 1.0
    assert 0.5 < result.spl <= 1.0
    assert [e.seed for e in result.episodes] == [eval_seed(0) + k for k in range(24)]
    lo, hi = result.intervals["success"]
    assert lo > 0.85 and hi == 1.0
    d = result.to_dict()
    assert d["episodes"] == 24 and d["success_rate"] == 1.0


def test_evaluation_is_reproducible_and_counts_every_outcome() -> None:
    from navrl.sim import NavEnv

    layout = NavEnv(world="boxes").obs_layout
    cfg = apply_overrides(_sim("boxes"), {"task.max_steps": 60})
    a = evaluate_policy(heading_policy(layout), cfg, episodes=40, seed=eval_seed(3))
    b = evaluate_policy(heading_policy(layout), cfg, episodes=40, seed=eval_seed(3))
    assert a.episodes == b.episodes
    assert sum(a.rates.values()) == pytest.approx(1.0)
    assert a.rates["collision"] > 0 and a.rates["success"] > 0  # boxes get in the way of a blind policy
    assert a.spl <= a.rates["success"]
    assert all(e.steps <= 60 for e in a.episodes)


def test_an_evaluator_reused_between_evaluations_gives_what_a_fresh_one_gives() -> None:
    from navrl.sim import NavEnv

    layout = NavEnv(world="boxes").obs_layout
    cfg = apply_overrides(_sim("boxes"), {"task.max_steps": 60})
    fresh = [
        evaluate_policy(heading_policy(layout), cfg, episodes=n, seed=eval_seed(s))
        for n, s in ((30, 1), (7, 2))
    ]
    evaluator = Evaluator(cfg)
    try:
        reused = [
            evaluator.run(heading_policy(layout), episodes=n, seed=eval_seed(s)) for n, s in ((30, 1), (7, 2))
        ]
        again = evaluator.run(heading_policy(layout), episodes=30, seed=eval_seed(1))
    finally:
        evaluator.close()
    assert [r.episodes for r in reused] == [r.episodes for r in fresh]
    assert again.episodes == fresh[0].episodes
