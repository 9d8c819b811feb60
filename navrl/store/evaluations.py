"""The evaluations repository: evaluations of a run's policy and their episodes.

The functions that take a session work in the caller's transaction (the :class:`Store`
facade opens one per public call) and return frozen :class:`Evaluation` and
:class:`EpisodeResult` records; :func:`new_evaluation` checks an evaluation before its
transaction begins.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

from sqlalchemy import insert, select
from sqlalchemy.orm import Session

from navrl import __version__
from navrl.store import models
from navrl.store.checkpoints import _checkpoint_id
from navrl.store.errors import (
    CheckpointNotFoundError,
    EvaluationNotFoundError,
    StoreValueError,
)
from navrl.store.lease import _now
from navrl.store.models import (
    OUTCOMES,
)
from navrl.store.records import (
    CheckpointRef,
    EpisodeResult,
    Evaluation,
)
from navrl.store.urls import display_url
from navrl.store.values import (
    _as_finite,
    _as_int,
    _as_text,
    _check_choice,
)


def _evaluation_dc(row: models.Evaluation) -> Evaluation:
    return Evaluation(
        id=row.id,
        run_id=row.run_id,
        checkpoint_id=row.checkpoint_id,
        step=row.step,
        created_at=row.created_at,
        world=row.world,
        episodes=row.episodes,
        eval_seed=row.eval_seed,
        deterministic=row.deterministic,
        success_rate=row.success_rate,
        collision_rate=row.collision_rate,
        timeout_rate=row.timeout_rate,
        mean_return=row.mean_return,
        mean_steps=row.mean_steps,
        mean_path_length_m=row.mean_path_length_m,
        spl=row.spl,
        navrl_version=row.navrl_version,
        task_metrics=row.task_metrics if isinstance(row.task_metrics, dict) else {},
        conditions=row.conditions if isinstance(row.conditions, dict) else None,
    )


def _checked_rates(rows: list[dict[str, Any]], rates: Mapping[str, Any]) -> dict[str, float]:
    """The outcome rates as finite floats, each checked against the episodes' outcomes."""
    n, checked = len(rows), {}
    for (field, rate), outcome in zip(rates.items(), OUTCOMES, strict=True):
        rate = _as_finite(rate, field)
        count = sum(row["outcome"] == outcome for row in rows)
        if abs(rate - count / n) > 1e-9:
            raise StoreValueError(
                f"{field} is {rate}, but {count} of the {n} episodes ended in {outcome} ({count / n})"
            )
        checked[field] = rate
    return checked


def _episode_rows(episodes: Sequence[EpisodeResult]) -> list[dict[str, Any]]:
    if not episodes:
        raise StoreValueError("an evaluation needs at least one episode")
    rows = []
    for index, episode in enumerate(episodes):
        if not isinstance(episode, EpisodeResult):
            raise StoreValueError(f"episode {index} must be an EpisodeResult, got {type(episode).__name__}")
        where = f"episode {index}"
        optimal = episode.optimal_distance_m
        if optimal is not None:
            optimal = _as_finite(optimal, f"{where}: optimal_distance_m")
            if optimal < 0:
                raise StoreValueError(f"{where}: optimal_distance_m must be >= 0, got {optimal}")
        path = _as_finite(episode.path_length_m, f"{where}: path_length_m")
        if path < 0:
            raise StoreValueError(f"{where}: path_length_m must be >= 0, got {path}")
        rows.append(
            {
                "index": index,
                "seed": _as_int(episode.seed, f"{where}: seed", minimum=None),
                "outcome": _check_choice(episode.outcome, OUTCOMES, f"{where}: outcome"),
                "episode_return": _as_finite(episode.episode_return, f"{where}: episode_return"),
                "steps": _as_int(episode.steps, f"{where}: steps"),
                "path_length_m": path,
                "optimal_distance_m": optimal,
            }
        )
    return rows


def new_evaluation(
    episodes: Sequence[EpisodeResult],
    rates: Mapping[str, Any],
    summary: Mapping[str, Any],
    *,
    step: int,
    world: str,
    eval_seed: int,
    deterministic: bool,
    checkpoint: CheckpointRef | None,
    task_metrics: Mapping[str, Any] | None = None,
    conditions: Mapping[str, Any] | None = None,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The checked arguments of :meth:`Store.add_evaluation` — the outcome ``rates`` (checked
    against the episodes' outcomes) and the other ``summary`` figures by column name — as the
    evaluation's columns and its episode rows."""
    step = _as_int(step, "evaluation step")
    world = _as_text(world, "world", 256)
    eval_seed = _as_int(eval_seed, "eval_seed", minimum=None)
    if not isinstance(deterministic, bool):
        raise StoreValueError(f"deterministic must be true or false, got {deterministic!r}")
    rows = _episode_rows(episodes)
    checked_rates = _checked_rates(rows, rates)
    figures = {field: _as_finite(value, field) for field, value in summary.items()}
    if not 0.0 <= figures["spl"] <= 1.0:
        raise StoreValueError(f"spl must be in [0, 1], got {figures['spl']}")
    columns = {
        "checkpoint_id": None if checkpoint is None else _checkpoint_id(checkpoint),
        "step": step,
        "world": world,
        "episodes": len(rows),
        "eval_seed": eval_seed,
        "deterministic": deterministic,
        **checked_rates,
        **figures,
        "task_metrics": _task_metrics(task_metrics),
        "conditions": _conditions(conditions),
    }
    return columns, rows


def _conditions(conditions: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """An evaluation's conditions as JSON: a name of at most 64 characters and plain settings."""
    if conditions is None:
        return None
    if not isinstance(conditions, Mapping) or set(conditions) != {"name", "settings"}:
        raise StoreValueError("conditions must be {'name': ..., 'settings': {...}}")
    settings = conditions["settings"]
    if not isinstance(settings, Mapping):
        raise StoreValueError("conditions: settings must be a mapping of setting -> value")
    try:
        json.dumps(dict(settings), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise StoreValueError(f"conditions: settings must be plain finite JSON values ({exc})") from None
    return {"name": _as_text(conditions["name"], "conditions name", 64), "settings": dict(settings)}


def _task_metrics(metrics: Mapping[str, Any] | None) -> dict[str, float | None] | None:
    """Task metrics as JSON: names of at most 64 characters, numbers (NaN, none reached: null)."""
    if not metrics:
        return None
    out: dict[str, float | None] = {}
    for name, value in metrics.items():
        key = _as_text(name, "task metric name", 64)
        if value is None or (isinstance(value, float) and math.isnan(value)):
            out[key] = None
        else:
            out[key] = _as_finite(value, f"task metric {key}")
    return out


def add_evaluation(
    session: Session, run_id: int, columns: Mapping[str, Any], episodes: Sequence[Mapping[str, Any]]
) -> Evaluation:
    """Insert an evaluation of run ``run_id`` and its episode rows from :func:`new_evaluation`;
    its checkpoint, if any, must be one of the run's."""
    checkpoint_id = columns["checkpoint_id"]
    if checkpoint_id is not None:
        owner = session.scalar(select(models.Checkpoint.run_id).where(models.Checkpoint.id == checkpoint_id))
        if owner != run_id:
            raise CheckpointNotFoundError(f"run {run_id} has no checkpoint {checkpoint_id}")
    row = models.Evaluation(run_id=run_id, created_at=_now(), navrl_version=__version__, **columns)
    session.add(row)
    session.flush()
    session.execute(
        insert(models.EvaluationEpisode.__table__),
        [{"evaluation_id": row.id, **episode} for episode in episodes],
    )
    return _evaluation_dc(row)


def list_evaluations(session: Session, run_id: int) -> list[Evaluation]:
    """A run's evaluations by step (then by order of storing)."""
    query = (
        select(models.Evaluation)
        .where(models.Evaluation.run_id == run_id)
        .order_by(models.Evaluation.step, models.Evaluation.id)
    )
    return [_evaluation_dc(row) for row in session.scalars(query)]


def episodes(session: Session, evaluation_id: int, *, url: str) -> list[EpisodeResult]:
    """The per-episode rows of an evaluation in store ``url``, in episode order
    (EvaluationNotFoundError names a missing one)."""
    if session.get(models.Evaluation, evaluation_id) is None:
        raise EvaluationNotFoundError(f"no evaluation {evaluation_id} in store {display_url(url)}")
    episode = models.EvaluationEpisode
    query = select(episode).where(episode.evaluation_id == evaluation_id).order_by(episode.index)
    return [
        EpisodeResult(
            seed=row.seed,
            outcome=row.outcome,  # type: ignore[arg-type]  # the CHECK constraint keeps it an Outcome
            episode_return=row.episode_return,
            steps=row.steps,
            path_length_m=row.path_length_m,
            optimal_distance_m=row.optimal_distance_m,
        )
        for row in session.scalars(query)
    ]
