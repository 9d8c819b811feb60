"""navrl.stats: IQM, stratified bootstrap intervals, probability of improvement."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as sps

from navrl.stats import bootstrap_ci, iqm, mean_se, probability_of_improvement


@pytest.mark.parametrize("n", [4, 8, 12, 40])
def test_iqm_is_the_25_percent_trimmed_mean_when_n_is_a_multiple_of_4(n: int) -> None:
    x = np.random.default_rng(n).normal(size=n)
    assert iqm(x) == pytest.approx(sps.trim_mean(x, 0.25), abs=1e-12)


def test_iqm_of_small_samples_weighs_the_straddling_scores_by_their_mass_inside() -> None:
    # Three scores: the quartile cuts fall inside the outer two, which keep a quarter of their mass.
    assert iqm([0.0, 0.6, 0.9]) == pytest.approx((0.0 + 4 * 0.6 + 0.9) / 6)
    assert iqm([5.0]) == 5.0
    assert iqm([1.0, 3.0]) == pytest.approx(2.0)
    # Five scores: x1 and x5 drop out, x2 and x4 keep 3/4 of their mass (weights .15 .2 .15 over .5).
    assert iqm([0, 1, 2, 3, 100]) == pytest.approx((0.15 * 1 + 0.2 * 2 + 0.15 * 3) / 0.5)


def test_iqm_ignores_one_failed_seed_where_the_mean_does_not() -> None:
    good = [0.9, 0.92, 0.94, 0.96]
    assert iqm([*good, 0.0]) > 0.9 > np.mean([*good, 0.0])
    with pytest.raises(ValueError):
        iqm([])


def test_mean_se() -> None:
    mean, se = mean_se([1.0, 2.0, 3.0, 4.0])
    assert mean == 2.5 and se == pytest.approx(np.std([1, 2, 3, 4], ddof=1) / 2)
    assert np.isnan(mean_se([1.0])[1])


def test_bootstrap_interval_is_seeded_and_brackets_the_estimate() -> None:
    x = np.random.default_rng(1).normal(size=10)
    lo, hi = bootstrap_ci(x)
    assert lo < iqm(x) < hi
    assert bootstrap_ci(x) == (lo, hi)
    assert bootstrap_ci(x, seed=1) != (lo, hi)
    assert bootstrap_ci([0.7]) == (0.7, 0.7)


def test_bootstrap_resamples_within_each_task() -> None:
    # Task a scores 0, task b scores 1: a stratified resample keeps 2 a's and 3 b's, so every
    # resampled mean is exactly 3/5; an unstratified one varies.
    scores, tasks = [0, 0, 1, 1, 1], ["a", "a", "b", "b", "b"]
    mean = lambda s: s.mean(axis=1)  # noqa: E731
    assert bootstrap_ci(scores, mean, tasks=tasks) == pytest.approx((0.6, 0.6))
    lo, hi = bootstrap_ci(scores, mean)
    assert lo < 0.6 < hi


def test_bootstrap_interval_of_the_mean_covers_about_95_percent() -> None:
    rng = np.random.default_rng(7)
    covered = sum(
        lo <= 0.0 <= hi
        for lo, hi in (
            bootstrap_ci(rng.normal(size=30), lambda s: s.mean(axis=1), reps=2000, seed=k) for k in range(300)
        )
    )
    assert 0.89 <= covered / 300 <= 0.99


def test_probability_of_improvement_is_mann_whitney_u_over_mn() -> None:
    rng = np.random.default_rng(3)
    x, y = rng.normal(0.5, 1, 7), rng.normal(0, 1, 5)
    imp = probability_of_improvement(x, y)
    u = sps.mannwhitneyu(x, y).statistic
    assert imp.probability == pytest.approx(u / (7 * 5))
    assert imp.p_value == pytest.approx(sps.mannwhitneyu(x, y).pvalue)
    assert imp.ci[0] <= imp.probability <= imp.ci[1]
    assert probability_of_improvement(y, x).probability == pytest.approx(1 - imp.probability)


def test_ties_count_half() -> None:
    assert probability_of_improvement([1.0, 1.0], [1.0, 1.0]).probability == 0.5
    assert probability_of_improvement([1.0, 2.0], [1.0]).probability == 0.75
    assert probability_of_improvement([1.0, 1.0], [1.0, 1.0]).p_value == 1.0


def test_probability_of_improvement_averages_over_shared_tasks() -> None:
    # Task a: x always better (1); task b: x always worse (0); task c only in x: ignored.
    imp = probability_of_improvement(
        [2, 2, 0, 0, 9], [1, 1, 1, 1], x_tasks=["a", "a", "b", "b", "c"], y_tasks=["a", "a", "b", "b"]
    )
    assert imp.probability == 0.5 and imp.tasks == 2
    with pytest.raises(ValueError, match="no task in common"):
        probability_of_improvement([1], [2], x_tasks=["a"], y_tasks=["b"])
