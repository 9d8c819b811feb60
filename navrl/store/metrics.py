"""The metrics repository: checked rows in batched inserts, histories, last values; and
MetricLogger, which buffers a run's rows for :meth:`Store.log_metrics`.

The functions that take a session work in the caller's transaction (the :class:`Store`
facade opens one per public call); :func:`metric_params` checks rows before it begins.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, Self

import sqlalchemy as sa
from sqlalchemy import func, insert, select
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import Session

from navrl.store import models
from navrl.store.errors import (
    RunNotFoundError,
    StoreConflictError,
    StoreError,
    StoreValueError,
)
from navrl.store.models import (
    METRIC_KEY_LENGTH,
)
from navrl.store.records import (
    MetricSeries,
)
from navrl.store.runs import no_run_message
from navrl.store.values import (
    _as_int,
    _as_text,
)

if TYPE_CHECKING:
    from navrl.store.store import Store

#: A checked metric row, in the column order of the metrics table:
#: (run_id, key, step, value, nonfinite, wall_time).
MetricParams = tuple[int, str, int, float | None, str | None, float]


def _metric_value(value: float | None, nonfinite: str | None) -> float:
    return float(nonfinite) if value is None else value  # float("nan"), float("inf"), float("-inf")


def metric_params(
    run_id: int, rows: Iterable[Sequence[Any]]
) -> tuple[list[MetricParams], set[tuple[str, int]]]:
    """A batch of ``(key, step, value[, wall_time])`` rows checked as rows of run ``run_id``'s
    metrics (``wall_time`` defaults to now), and the batch's (key, step) pairs."""
    now = time.time()
    params: list[MetricParams] = []
    seen: set[tuple[str, int]] = set()
    isfinite = math.isfinite
    for row in rows:
        if len(row) == 3:
            key, step, value = row
            wall_time = now
        elif len(row) == 4:
            key, step, value, wall_time = row
        else:
            raise StoreValueError(f"a metric row is (key, step, value[, wall_time]), got {row!r}")
        if type(key) is not str or not key or len(key) > METRIC_KEY_LENGTH:
            _as_text(key, "metric key", METRIC_KEY_LENGTH)
        if type(step) is not int or step < 0:
            step = _as_int(step, f"step of metric '{key}'")
        if (key, step) in seen:
            raise StoreConflictError(f"metric '{key}' appears twice at step {step} in one batch")
        seen.add((key, step))
        try:
            number, wall_time = float(value), float(wall_time)
        except (TypeError, ValueError):
            raise StoreValueError(
                f"metric '{key}' at step {step}: value and wall time must be numbers, "
                f"got {value!r} and {wall_time!r}"
            ) from None
        if isfinite(number):
            params.append((run_id, key, step, number, None, wall_time))
        else:  # SQLite reads a stored NaN back as NULL: keep 'nan', 'inf' or '-inf' as text
            params.append((run_id, key, step, None, repr(number), wall_time))
    return params, seen


def insert_rows(
    session: Session, table: sa.Table, rows: Sequence[tuple[Any, ...]], raw_sql: str | None
) -> None:
    """Insert full rows (plain int/float/str/None values, in column order) in one executemany.

    With ``raw_sql`` (:func:`raw_insert_sql`: the driver takes positional parameters, as
    SQLite's does) the rows go to the driver as they are, skipping SQLAlchemy's per-row
    parameter processing, which is about half the cost of logging metrics and has nothing to
    convert in such values; otherwise through Core.
    """
    if raw_sql is not None:
        session.connection().exec_driver_sql(raw_sql, list(rows))
    else:
        names = [column.key for column in table.columns]
        session.execute(insert(table), [dict(zip(names, row, strict=True)) for row in rows])


def raw_insert_sql(dialect: Dialect, table: sa.Table) -> str | None:
    """The driver-level INSERT of full rows of ``table``, or None where the driver does not
    take positional parameters in column order."""
    compiled = insert(table).compile(dialect=dialect)
    in_order = compiled.positional and list(compiled.positiontup or ()) == [c.key for c in table.columns]
    return compiled.string if in_order else None


def stored_as_given(session: Session, run_id: int, params: Sequence[MetricParams]) -> bool:
    """Whether every row of the batch is stored already, value and wall time alike: the batch's
    own earlier commit, whose acknowledgement a lost connection swallowed before it was tried
    again (the wall times were taken once, when the batch was made)."""
    keys = {key for _, key, *_ in params}
    steps = [step for _, _, step, *_ in params]
    stored = {
        (key, step): (value, nonfinite, wall_time)
        for key, step, value, nonfinite, wall_time in session.execute(
            select(
                models.Metric.key,
                models.Metric.step,
                models.Metric.value,
                models.Metric.nonfinite,
                models.Metric.wall_time,
            )
            .where(models.Metric.run_id == run_id, models.Metric.key.in_(keys))
            .where(models.Metric.step.between(min(steps), max(steps)))
        )
    }
    return all(
        stored.get((key, step)) == (value, nonfinite, wall) for _, key, step, value, nonfinite, wall in params
    )


def metric_conflict(session: Session, run_id: int, batch: set[tuple[str, int]], *, url: str) -> StoreError:
    """Why a batch of metric rows was refused: no such run, or a (key, step) already stored."""
    keys = {key for key, _ in batch}
    steps = [step for _, step in batch]
    if session.get(models.Run, run_id) is None:
        return RunNotFoundError(no_run_message(session, run_id, url=url))
    stored = session.execute(
        select(models.Metric.key, models.Metric.step)
        .where(models.Metric.run_id == run_id, models.Metric.key.in_(keys))
        .where(models.Metric.step.between(min(steps), max(steps)))
        .order_by(models.Metric.step, models.Metric.key)
    )
    clash = next((tuple(pair) for pair in stored if tuple(pair) in batch), None)
    if clash is None:
        return StoreConflictError(f"store refused the metrics of run {run_id}; nothing was written")
    return StoreConflictError(
        f"run {run_id} already has metric '{clash[0]}' at step {clash[1]}; nothing of this batch "
        "was written. A (key, step) is stored once: log later steps, or rewind the run first"
    )


def metric_keys(session: Session, run_id: int) -> list[str]:
    """The metric keys a run has, sorted."""
    query = select(models.Metric.key).where(models.Metric.run_id == run_id).distinct()
    return sorted(session.scalars(query))


def metric_history(
    session: Session, run_id: int, key: str, *, min_step: int | None, max_step: int | None
) -> MetricSeries:
    """One metric of a run in step order, only steps in [min_step, max_step] where given."""
    query = (
        select(models.Metric.step, models.Metric.value, models.Metric.nonfinite, models.Metric.wall_time)
        .where(models.Metric.run_id == run_id, models.Metric.key == key)
        .order_by(models.Metric.step)
    )
    if min_step is not None:
        query = query.where(models.Metric.step >= min_step)
    if max_step is not None:
        query = query.where(models.Metric.step <= max_step)
    rows = session.execute(query).all()
    return MetricSeries(
        run_id=run_id,
        key=key,
        steps=tuple(row[0] for row in rows),
        values=tuple(_metric_value(row[1], row[2]) for row in rows),
        wall_times=tuple(row[3] for row in rows),
    )


def last_metrics(session: Session, run_id: int) -> dict[str, tuple[int, float]]:
    """Each metric key of a run → (its last step, its value there)."""
    last = (
        select(models.Metric.key, func.max(models.Metric.step).label("step"))
        .where(models.Metric.run_id == run_id)
        .group_by(models.Metric.key)
        .subquery()
    )
    query = select(models.Metric.key, models.Metric.step, models.Metric.value, models.Metric.nonfinite).join(
        last,
        (models.Metric.key == last.c.key)
        & (models.Metric.step == last.c.step)
        & (models.Metric.run_id == run_id),
    )
    return {
        key: (step, _metric_value(value, nonfinite))
        for key, step, value, nonfinite in session.execute(query).all()
    }


class MetricLogger:
    """Buffers a run's metric rows and writes them in batches; flushes when the ``with`` ends.

    A flush hands its rows to the store at once: if the write fails, the error is raised and
    those rows are not kept for another try.
    """

    def __init__(self, store: Store, run_id: int, *, flush_every: int = 1000):
        self.store = store
        self.run_id = run_id
        self.flush_every = _as_int(flush_every, "flush_every", minimum=1)
        self._rows: list[tuple[str, int, float, float]] = []

    def log(self, step: int, values: Mapping[str, float]) -> None:
        """Buffer the metrics of one step (written once ``flush_every`` rows are waiting)."""
        now = time.time()
        self._rows.extend((key, step, value, now) for key, value in values.items())
        if len(self._rows) >= self.flush_every:
            self.flush()

    def flush(self) -> int:
        """Write the buffered rows now; returns how many were written."""
        rows, self._rows = self._rows, []
        return self.store.log_metrics(self.run_id, rows) if rows else 0

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.flush()
