"""The store's tables as SQLAlchemy 2.0 ORM classes.

These rows never leave :mod:`navrl.store.store`: callers get frozen dataclasses. Every
change here needs an Alembic migration in ``migrations/versions/`` (the test suite checks
that the migrated schema and these models agree).

Types are portable (SQLite by default, PostgreSQL as the scale-out target): times are
timezone-aware UTC, JSON is ``sqlalchemy.JSON``, floats are double precision, and
non-finite floats never reach a float column (see :class:`Metric`).
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, ClassVar

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    CheckConstraint,
    DateTime,
    Double,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
)
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from navrl.config import OUTCOMES

#: Deterministic constraint names, so migrations can name what they alter or drop.
NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

RUN_STATUSES = ("created", "running", "interrupted", "finished", "failed")
CHECKPOINT_KINDS = ("periodic", "best", "final")
BLOB_PARTS = ("state", "weights")
NONFINITE = ("nan", "inf", "-inf")

NAME_LENGTH = 128
METRIC_KEY_LENGTH = 200


def _in(column: str, values: tuple[str, ...]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


class UTCDateTime(TypeDecorator[datetime]):
    """A timezone-aware UTC datetime on every backend (SQLite keeps no zone: UTC is implied)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"naive datetime {value!r}: pass a timezone-aware time")
        return value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


class Unreadable:
    """A stored JSON value that does not parse (a row damaged outside navrl); the raw text."""

    __slots__ = ("text",)

    def __init__(self, text: Any) -> None:
        self.text = text

    def __repr__(self) -> str:
        return f"Unreadable({self.text!r:.60})"


class StoredJSON(TypeDecorator[Any]):
    """``sqlalchemy.JSON`` whose damaged values read back as :class:`Unreadable` instead of
    failing the whole query: one bad row must not hide the others."""

    impl = JSON
    cache_ok = True

    def result_processor(self, dialect: Dialect, coltype: Any) -> Any:
        parse = self.impl_instance.result_processor(dialect, coltype)
        if parse is None:  # the driver parses JSON itself (psycopg): nothing to guard
            return None

        def process(value: Any) -> Any:
            try:
                return parse(value)
            except ValueError:  # json.JSONDecodeError, a bad UTF-8 sequence
                return Unreadable(value)

        return process


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map: ClassVar[dict[Any, Any]] = {
        datetime: UTCDateTime(),
        dict[str, Any]: StoredJSON(),
        list[str]: StoredJSON(),
    }


class Run(Base):
    """One training run: its settings, its progress and who owns it."""

    __tablename__ = "runs"
    __table_args__ = (
        CheckConstraint(_in("status", RUN_STATUSES), name="status"),
        {"sqlite_autoincrement": True},  # a deleted run's id is never given out again
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(NAME_LENGTH), unique=True)
    algo: Mapped[str] = mapped_column(String(32))
    world: Mapped[str] = mapped_column(String(256))
    status: Mapped[str] = mapped_column(String(16))
    config: Mapped[dict[str, Any]]
    """The full config as plain data (non-finite floats encoded, see store._encode_json)."""
    seed: Mapped[int] = mapped_column(BigInteger)
    steps_done: Mapped[int] = mapped_column(BigInteger)
    steps_planned: Mapped[int] = mapped_column(BigInteger)
    created_at: Mapped[datetime]
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
    navrl_version: Mapped[str] = mapped_column(String(64))
    host: Mapped[str] = mapped_column(String(255))
    """Host of the process that last owned the run (created it or set it running)."""
    pid: Mapped[int | None] = mapped_column(Integer)
    """Process id of that owner on ``host``; a `running` run whose owner is gone was killed."""
    heartbeat_at: Mapped[datetime | None]
    """When the owner last renewed its lease on a `running` run (see Store.update_status)."""
    tags: Mapped[list[str]]
    notes: Mapped[str] = mapped_column(Text)


class Checkpoint(Base):
    """A saved training state of a run at a step; its bytes are in :class:`CheckpointBlob`."""

    __tablename__ = "checkpoints"
    __table_args__ = (
        CheckConstraint(_in("kind", CHECKPOINT_KINDS), name="kind"),
        CheckConstraint("step >= 0", name="step"),
        UniqueConstraint("run_id", "kind", "step"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    step: Mapped[int] = mapped_column(BigInteger)
    kind: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[datetime]
    eval_metrics: Mapped[dict[str, Any] | None]
    """The evaluation that made a 'best' checkpoint best (or any summary the trainer keeps)."""


class CheckpointBlob(Base):
    """One part of a checkpoint: the full resumable 'state', or a 'weights'-only snapshot.

    Separate from :class:`Checkpoint` so listing checkpoints never reads megabytes, and so
    pruning can drop an old resumable state while keeping its weights.
    """

    __tablename__ = "checkpoint_blobs"
    __table_args__ = (
        CheckConstraint(_in("part", BLOB_PARTS), name="part"),
        CheckConstraint("size_bytes >= 0", name="size_bytes"),
    )

    checkpoint_id: Mapped[int] = mapped_column(
        ForeignKey("checkpoints.id", ondelete="CASCADE"), primary_key=True
    )
    part: Mapped[str] = mapped_column(String(16), primary_key=True)
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    sha256: Mapped[str] = mapped_column(String(64))
    """Hex digest computed by the store at save and checked at every load."""
    data: Mapped[bytes] = mapped_column(LargeBinary)


class Metric(Base):
    """One scalar of a run: unique per (run, key, step).

    A finite value is in ``value``; a NaN or infinity is in ``nonfinite`` ('nan', 'inf',
    '-inf') with ``value`` NULL — SQLite reads a stored NaN back as NULL, and NULL-free
    aggregates (max, avg) over ``value`` then see only real numbers.
    """

    __tablename__ = "metrics"
    __table_args__ = (
        CheckConstraint("(value IS NULL) <> (nonfinite IS NULL)", name="one_value"),
        CheckConstraint(_in("nonfinite", NONFINITE), name="nonfinite"),
        # One B-tree keyed by (run, key, step) instead of a rowid table plus an index.
        {"sqlite_with_rowid": False},
    )

    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    key: Mapped[str] = mapped_column(String(METRIC_KEY_LENGTH), primary_key=True)
    step: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    value: Mapped[float | None] = mapped_column(Double)
    nonfinite: Mapped[str | None] = mapped_column(String(4))
    wall_time: Mapped[float] = mapped_column(Double)
    """Seconds since the Unix epoch when the value was logged."""


class Evaluation(Base):
    """One evaluation of a run's policy: the protocol and the summary of its episodes."""

    __tablename__ = "evaluations"
    __table_args__ = (
        CheckConstraint("episodes > 0", name="episodes"),
        Index("ix_evaluations_run_id_step", "run_id", "step"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    checkpoint_id: Mapped[int | None] = mapped_column(
        ForeignKey("checkpoints.id", ondelete="SET NULL"), index=True
    )
    step: Mapped[int] = mapped_column(BigInteger)
    """Training steps of the evaluated policy."""
    created_at: Mapped[datetime]
    world: Mapped[str] = mapped_column(String(256))
    episodes: Mapped[int] = mapped_column(Integer)
    eval_seed: Mapped[int] = mapped_column(BigInteger)
    deterministic: Mapped[bool] = mapped_column(Boolean)
    success_rate: Mapped[float] = mapped_column(Double)
    collision_rate: Mapped[float] = mapped_column(Double)
    timeout_rate: Mapped[float] = mapped_column(Double)
    mean_return: Mapped[float] = mapped_column(Double)
    mean_steps: Mapped[float] = mapped_column(Double)
    mean_path_length_m: Mapped[float] = mapped_column(Double)
    spl: Mapped[float] = mapped_column(Double)
    """Success weighted by (optimal distance / max(path length, optimal distance))."""
    navrl_version: Mapped[str] = mapped_column(String(64))
    task_metrics: Mapped[dict[str, Any] | None] = mapped_column(StoredJSON(), nullable=True)
    """Figures only one task has (name -> number), e.g. the swing-up's ``mean_abs_force_n``."""
    conditions: Mapped[dict[str, Any] | None] = mapped_column(StoredJSON(), nullable=True)
    """What the evaluation changed from the run's settings (``{"name": ..., "settings": {key:
    value}}``, a robustness perturbation); null: the run's own settings."""


class EvaluationEpisode(Base):
    """One episode of an evaluation."""

    __tablename__ = "evaluation_episodes"
    __table_args__ = (
        CheckConstraint(_in("outcome", OUTCOMES), name="outcome"),
        {"sqlite_with_rowid": False},
    )

    evaluation_id: Mapped[int] = mapped_column(
        ForeignKey("evaluations.id", ondelete="CASCADE"), primary_key=True
    )
    index: Mapped[int] = mapped_column(Integer, primary_key=True)
    seed: Mapped[int] = mapped_column(BigInteger)
    outcome: Mapped[str] = mapped_column(String(16))
    episode_return: Mapped[float] = mapped_column(Double)
    steps: Mapped[int] = mapped_column(Integer)
    path_length_m: Mapped[float] = mapped_column(Double)
    optimal_distance_m: Mapped[float | None] = mapped_column(Double)
    """Shortest start-to-goal distance (m) the SPL is measured against; None when unknown."""


class Sweep(Base):
    """A sweep: a space of settings, tried over seeds; each trial is an ordinary run."""

    __tablename__ = "sweeps"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(NAME_LENGTH), unique=True)
    spec: Mapped[dict[str, Any]]
    """The space, the search, the seeds and the base settings (``navrl.sweep.SweepSpec``)."""
    created_at: Mapped[datetime]
    navrl_version: Mapped[str] = mapped_column(String(64))
    stop_requested_at: Mapped[datetime | None]
    """When Ctrl-C asked the sweep's running trials to checkpoint and stop (they poll it); null
    while it runs."""
    driver_host: Mapped[str | None] = mapped_column(String(255))
    """The host of the ``navrl sweep`` process that runs the sweep's trials now (its lease,
    as a run's owner holds a run's); null when none does."""
    driver_pid: Mapped[int | None] = mapped_column(Integer)
    driver_heartbeat_at: Mapped[datetime | None]


class SweepTrial(Base):
    """One trial of a sweep: one point of its space with one seed, trained as run ``run_id``."""

    __tablename__ = "sweep_trials"
    __table_args__ = (CheckConstraint("attempts >= 0", name="attempts"),)

    sweep_id: Mapped[int] = mapped_column(ForeignKey("sweeps.id", ondelete="CASCADE"), primary_key=True)
    point: Mapped[int] = mapped_column(Integer, primary_key=True)
    """The point's number in the sweep (0, 1, ...): the settings its seeds share."""
    seed: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    settings: Mapped[dict[str, Any]]
    """The point's settings, dotted key -> value (and ``variant``: its label, when named)."""
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="SET NULL"), index=True)
    """The trial's run; null once that run was deleted (continuing the sweep makes it again)."""
    attempts: Mapped[int] = mapped_column(Integer)
    """How many times a worker started (or restarted) the trial."""
    error: Mapped[str | None] = mapped_column(Text)
    """Why the last attempt failed, in one line; null when it did not."""
