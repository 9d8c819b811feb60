"""Statistics across seeds, as rliable recommends (Agarwal et al., NeurIPS 2021).

A few seeds of an RL experiment are a tiny sample from a wide distribution, so a mean
without an interval says little. These are the aggregates ``navrl compare`` reports:

- :func:`iqm`, the interquartile mean: the mean of the middle 50% of the scores, robust to
  one lucky or failed seed and less noisy than the median;
- :func:`bootstrap_ci`, a percentile interval from a *stratified* bootstrap: runs are
  resampled with replacement within each task (here: world), so every resample keeps the
  task mix of the original;
- :func:`probability_of_improvement`, P(X > Y): the chance that a run of X scores higher
  than a run of Y on the same task (the Mann–Whitney U statistic over m·n, ties count ½),
  averaged over tasks.

numpy and scipy only; every resampling is seeded, so the same scores give the same output.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as sps

BOOTSTRAP_REPS = 10_000
"""Bootstrap resamples per interval (a percentile interval's endpoints move by < 0.5% of the
spread between reseeded repetitions at this size)."""
CONFIDENCE = 0.95


def _trim_weights(n: int, proportion: float = 0.25) -> np.ndarray:
    """Weights of the sorted scores for the mean between the ``proportion`` and
    ``1 - proportion`` quantiles of their empirical distribution.

    Each score carries mass 1/n; the mass below the lower cut and above the upper cut is
    removed, so a score straddling a cut counts by the part of its mass inside. For n a
    multiple of 4 this is scipy's ``trim_mean(x, 0.25)`` (what rliable computes); for other n
    it stays an interquartile mean instead of rounding the cut down (``trim_mean`` of three
    scores is their plain mean; this gives (x₁ + 4x₂ + x₃)/6).
    """
    edges = np.arange(n + 1) / n  # score i holds the mass between edges[i] and edges[i + 1]
    inside = np.clip(np.minimum(edges[1:], 1 - proportion) - np.maximum(edges[:-1], proportion), 0, None)
    return inside / inside.sum()


def iqm(scores: Sequence[float] | np.ndarray) -> float:
    """Interquartile mean of ``scores`` (see :func:`_trim_weights` for small samples)."""
    x = np.sort(np.asarray(scores, dtype=float))
    if x.size == 0:
        raise ValueError("iqm of no scores")
    return float(x @ _trim_weights(x.size))


def _iqm_rows(samples: np.ndarray) -> np.ndarray:
    """IQM of each row of a (reps, n) array."""
    return np.sort(samples, axis=1) @ _trim_weights(samples.shape[1])


def mean_se(scores: Sequence[float] | np.ndarray) -> tuple[float, float]:
    """Mean and its standard error (sample standard deviation / √n; nan for one score)."""
    x = np.asarray(scores, dtype=float)
    se = float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else math.nan
    return float(x.mean()), se


def _strata(tasks: Sequence[str] | None, n: int) -> list[np.ndarray]:
    """Index arrays of the runs of each task (one stratum when there are no tasks)."""
    if tasks is None:
        return [np.arange(n)]
    labels = np.asarray(tasks)
    return [np.flatnonzero(labels == t) for t in dict.fromkeys(tasks)]


def _resample(strata: list[np.ndarray], reps: int, rng: np.random.Generator) -> np.ndarray:
    """(reps, n) indices: each stratum resampled with replacement within itself."""
    return np.concatenate([s[rng.integers(0, s.size, size=(reps, s.size))] for s in strata], axis=1)


def _percentile(values: np.ndarray, confidence: float) -> tuple[float, float]:
    alpha = (1 - confidence) / 2
    lo, hi = np.quantile(values, [alpha, 1 - alpha])
    return float(lo), float(hi)


def bootstrap_ci(
    scores: Sequence[float] | np.ndarray,
    statistic: Callable[[np.ndarray], np.ndarray] = _iqm_rows,
    *,
    tasks: Sequence[str] | None = None,
    reps: int = BOOTSTRAP_REPS,
    confidence: float = CONFIDENCE,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile interval of ``statistic`` under a stratified bootstrap of ``scores``.

    ``statistic`` maps a (reps, n) array of resampled scores to (reps,) values (default: the
    IQM of each row). ``tasks[i]`` names the stratum of score i. One score gives the point
    interval (there is nothing to resample).
    """
    x = np.asarray(scores, dtype=float)
    idx = _resample(_strata(tasks, x.size), reps, np.random.default_rng(seed))
    return _percentile(statistic(x[idx]), confidence)


def _pairwise(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """S[i, j] = 1 if x_i > y_j, ½ if equal, 0 if less."""
    return (x[:, None] > y[None, :]) + 0.5 * (x[:, None] == y[None, :])


@dataclass(frozen=True)
class Improvement:
    """P(X > Y) with its stratified-bootstrap interval and a two-sided Mann–Whitney p-value."""

    probability: float
    ci: tuple[float, float]
    p_value: float
    tasks: int


def probability_of_improvement(
    x: Sequence[float],
    y: Sequence[float],
    *,
    x_tasks: Sequence[str] | None = None,
    y_tasks: Sequence[str] | None = None,
    reps: int = BOOTSTRAP_REPS,
    confidence: float = CONFIDENCE,
    seed: int = 0,
) -> Improvement:
    """P(X > Y) averaged over the tasks both sides have (all scores: one task).

    On one task it is U / (m·n), U the Mann–Whitney statistic of x (ties count ½). The
    interval resamples the runs of X and of Y independently within each task; the p-value
    is scipy's exact or asymptotic two-sided Mann–Whitney test on one task (on several, the
    test of the pooled scores, reported for orientation only).
    """
    xs, ys = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    xt = np.asarray(["task"] * xs.size if x_tasks is None else x_tasks)
    yt = np.asarray(["task"] * ys.size if y_tasks is None else y_tasks)
    shared = [t for t in dict.fromkeys(xt.tolist()) if t in set(yt.tolist())]
    if not shared:
        raise ValueError("the two groups have no task in common")
    rng = np.random.default_rng(seed)
    points, boots = [], []
    for task in shared:
        a, b = xs[xt == task], ys[yt == task]
        s = _pairwise(a, b)
        points.append(s.mean())
        # counts[r, i]: how often run i was drawn in resample r; P_r = w_r · S · v_r / (m n)
        # (drawing n of n with replacement = multinomial counts with equal probabilities)
        w = rng.multinomial(a.size, np.full(a.size, 1 / a.size), size=reps)
        v = rng.multinomial(b.size, np.full(b.size, 1 / b.size), size=reps)
        boots.append(np.einsum("ri,ij,rj->r", w, s, v) / (a.size * b.size))
    if len(shared) == 1:
        a, b = xs[xt == shared[0]], ys[yt == shared[0]]
    else:
        a, b = xs[np.isin(xt, shared)], ys[np.isin(yt, shared)]
    p_value = 1.0 if np.all(a == a[0]) and np.all(b == a[0]) else float(sps.mannwhitneyu(a, b).pvalue)
    return Improvement(
        probability=float(np.mean(points)),
        ci=_percentile(np.mean(boots, axis=0), confidence),
        p_value=p_value,
        tasks=len(shared),
    )
