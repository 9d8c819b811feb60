"""The run store: runs, configs, checkpoints, metrics and evaluations in one SQL database.

Open it by URL (``Store.open("sqlite:///navrl.db")``, any SQLAlchemy URL, or a file path);
every method runs in one short transaction and returns frozen dataclasses, never ORM rows.
Writes begin with ``BEGIN IMMEDIATE`` on SQLite and are retried with bounded backoff while
another process holds the write lock. Database errors come out as :class:`StoreError`.

The schema is versioned with Alembic (``migrations/``). An empty database is given the
current schema on first use; a store of another version is refused with an error that
names ``navrl db upgrade``.
"""

from __future__ import annotations

import difflib
import hashlib
import math
import os
import random
import secrets
import socket
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager, suppress
from typing import Any, Self, TypeVar

import sqlalchemy as sa
from sqlalchemy import delete, exists, func, insert, select
from sqlalchemy.engine import Engine
from sqlalchemy.exc import DBAPIError, SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from navrl import __version__
from navrl.store import models
from navrl.store.engine import _WRITE, _create_engine, _is_transient, _open_error, _translate
from navrl.store.errors import (
    CheckpointNotFoundError,
    ChecksumError,
    EvaluationNotFoundError,
    RunNotFoundError,
    RunOwnedError,
    SchemaVersionError,
    StoreBusyError,
    StoreConflictError,
    StoreError,
    StoreValueError,
)
from navrl.store.lease import _check_owner, _is_me, _now
from navrl.store.models import (
    BLOB_PARTS,
    CHECKPOINT_KINDS,
    METRIC_KEY_LENGTH,
    OUTCOMES,
    RUN_STATUSES,
)
from navrl.store.records import (
    BlobInfo,
    BlobPart,
    Checkpoint,
    CheckpointKind,
    CheckpointRef,
    EpisodeResult,
    Evaluation,
    MetricSeries,
    Run,
    RunRef,
    RunStatus,
)
from navrl.store.schema import (
    SCHEMA_REVISION,
    _migrate,
    _schema_status,
)
from navrl.store.urls import display_url, resolve_store_url
from navrl.store.values import (
    _as_bytes,
    _as_finite,
    _as_int,
    _as_text,
    _check_choice,
    _check_name,
    _decode_json,
    _encode_json,
)

T = TypeVar("T")

# ---------------------------------------------------------------------------------------
# The store
# ---------------------------------------------------------------------------------------

_TRANSITIONS: dict[str, frozenset[str]] = {
    "created": frozenset({"running", "failed"}),
    # running -> running: a resume taking over a run whose owner was killed.
    "running": frozenset({"running", "interrupted", "finished", "failed"}),
    "interrupted": frozenset({"running", "failed"}),
    "finished": frozenset({"running"}),
    "failed": frozenset({"running"}),
}

_MAX_ID = 2**31 - 1  # ids are 32-bit INTEGER columns; a larger number names no run on any backend
_ADJECTIVES = (
    "agile", "amber", "bold", "brave", "bright", "calm", "clever", "crisp", "daring", "deft",
    "eager", "fair", "fast", "fleet", "gentle", "glad", "golden", "keen", "kind", "lively",
    "lucid", "merry", "nimble", "noble", "quick", "quiet", "rapid", "ready", "shy", "silent",
    "sleek", "smart", "steady", "swift", "tidy", "vivid", "wise", "witty", "young", "zesty",
)  # fmt: skip
_NOUNS = (
    "badger", "beacon", "bison", "comet", "compass", "condor", "crane", "falcon", "ferret", "finch",
    "fox", "gecko", "heron", "ibex", "jaguar", "kestrel", "koala", "lemur", "lynx", "marten",
    "meerkat", "newt", "ocelot", "orbit", "osprey", "otter", "panda", "pilot", "puffin", "quokka",
    "raven", "robin", "rover", "sparrow", "stork", "tapir", "tern", "vole", "walrus", "wombat",
)  # fmt: skip


def _run_dc(row: models.Run) -> Run:
    config, tags, damaged = row.config, row.tags, None
    if isinstance(config, models.Unreadable) or not isinstance(config, dict):
        config, damaged = {}, "its stored config is not valid JSON (the row was damaged outside navrl)"
    if isinstance(tags, models.Unreadable) or not isinstance(tags, list):
        tags = []
        damaged = damaged or "its stored tags are not valid JSON (the row was damaged outside navrl)"
    return Run(
        id=row.id,
        name=row.name,
        algo=row.algo,
        world=row.world,
        status=row.status,  # type: ignore[arg-type]  # the CHECK constraint keeps it one of RunStatus
        config=_decode_json(config),
        seed=row.seed,
        steps_done=row.steps_done,
        steps_planned=row.steps_planned,
        created_at=row.created_at,
        started_at=row.started_at,
        finished_at=row.finished_at,
        navrl_version=row.navrl_version,
        host=row.host,
        pid=row.pid,
        tags=tuple(tags),
        notes=row.notes,
        heartbeat_at=row.heartbeat_at,
        damaged=damaged,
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
    )


def _checkpoint_id(ref: CheckpointRef) -> int:
    return ref.id if isinstance(ref, Checkpoint) else _as_int(ref, "checkpoint id")


def _metric_value(value: float | None, nonfinite: str | None) -> float:
    return float(nonfinite) if value is None else value  # float("nan"), float("inf"), float("-inf")


class Store:
    """A navrl run store. Open with :meth:`Store.open`; use as a context manager or :meth:`close`."""

    def __init__(
        self, engine: Engine, url: str, *, max_attempts: int, backoff_s: float, max_backoff_s: float
    ):
        """Use :meth:`Store.open`."""
        self.engine = engine
        self.url = url
        self._max_attempts = max_attempts
        self._backoff_s = backoff_s
        self._max_backoff_s = max_backoff_s
        self._raw_inserts: dict[str, str | None] = {}  # table name -> driver-level INSERT, see _insert_rows
        self._read_sessions = sessionmaker(engine, expire_on_commit=False)
        self._write_sessions = sessionmaker(
            engine.execution_options(**{_WRITE: True}), expire_on_commit=False
        )
        # A private generator for backoff jitter and run names: the global `random` belongs to
        # the trainer, whose seeded stream must not move when the store writes.
        self._rng = random.Random(secrets.randbits(64))

    @classmethod
    def open(
        cls,
        url: str | None = None,
        *,
        create: bool = True,
        busy_timeout_s: float = 10.0,
        max_attempts: int = 8,
        backoff_s: float = 0.05,
        max_backoff_s: float = 2.0,
    ) -> Self:
        """Open the store at ``url`` (resolved as :func:`resolve_store_url`).

        An empty database gets the current schema when ``create`` is true (a SQLite file is
        created on first use). A lock held by another process is waited for up to
        ``busy_timeout_s`` per try, and a write is tried ``max_attempts`` times with
        exponential backoff from ``backoff_s`` up to ``max_backoff_s`` between tries.
        """
        url = resolve_store_url(url)
        if max_attempts < 1 or busy_timeout_s < 0 or backoff_s < 0 or max_backoff_s < backoff_s:
            raise StoreValueError("store retry settings must be non-negative with at least one attempt")
        delay = backoff_s
        jitter = random.Random(secrets.randbits(64))  # not the global generator (see Store._rng)
        for attempt in range(1, max_attempts + 1):
            engine = _create_engine(url, busy_timeout_s=busy_timeout_s)
            try:
                with engine.connect() as connection:
                    status = _schema_status(connection, url)
                if status.state == "empty" and create:
                    # Creating tables rebuilds none, so this engine's foreign keys do not matter
                    # here; and an in-memory database exists only on this engine's connection.
                    _, status = _migrate(engine, url)
                if status.state != "current":
                    raise SchemaVersionError(f"cannot use store {status.describe()}")
            except DBAPIError as exc:
                engine.dispose()
                # Processes opening a brand-new file at once race for the lock that switches it
                # to WAL mode and creates the schema; SQLite reports the loser busy without
                # waiting. Measured: 8 processes, one failed under load. Try again.
                if attempt < max_attempts and _is_transient(exc):
                    time.sleep(delay * (0.5 + jitter.random()))
                    delay = min(2 * delay, max_backoff_s)
                    continue
                raise _open_error(exc, url) from None
            except SQLAlchemyError as exc:
                engine.dispose()
                raise _open_error(exc, url) from None
            except BaseException:
                engine.dispose()
                raise
            return cls(
                engine, url, max_attempts=max_attempts, backoff_s=backoff_s, max_backoff_s=max_backoff_s
            )
        raise AssertionError("unreachable")  # the loop returns or raises

    def close(self) -> None:
        """Release the store's connections (safe to call twice)."""
        self.engine.dispose()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Store({display_url(self.url)!r})"

    @property
    def schema_revision(self) -> str:
        return SCHEMA_REVISION

    # -- transactions ---------------------------------------------------------------------

    @contextmanager
    def session(self, *, write: bool = False) -> Iterator[Session]:
        """One unit of work: commits on success, rolls back on any error.

        Database errors leave as :class:`StoreError` (:class:`StoreBusyError` when a lock
        was in the way). ``write`` starts the transaction with the write lock on SQLite.
        """
        session = (self._write_sessions if write else self._read_sessions)()
        try:
            yield session
            session.commit()
        except BaseException as exc:
            with suppress(SQLAlchemyError):  # the error that got us here is the one to report
                session.rollback()
            if isinstance(exc, SQLAlchemyError):
                raise _translate(exc, self.url) from exc
            raise
        finally:
            session.close()

    def _transact(self, work: Callable[[Session], T], *, write: bool) -> T:
        """Run ``work`` in one transaction, again from the start while a lock is in the way."""
        delay = self._backoff_s
        for attempt in range(1, self._max_attempts + 1):
            try:
                with self.session(write=write) as session:
                    return work(session)
            except StoreBusyError as exc:
                if attempt == self._max_attempts:
                    raise StoreBusyError(
                        f"{exc}; gave up after {attempt} tries. Another process is holding the store's "
                        "write lock: let it finish and try again, or open the store with a longer "
                        "busy_timeout_s"
                    ) from exc
            time.sleep(delay * (0.5 + self._rng.random()))  # jitter: waiting writers do not retry in step
            delay = min(2 * delay, self._max_backoff_s)
        raise AssertionError("unreachable")  # the loop returns or raises

    def _read(self, work: Callable[[Session], T]) -> T:
        return self._transact(work, write=False)

    def _write(self, work: Callable[[Session], T]) -> T:
        return self._transact(work, write=True)

    # -- runs -------------------------------------------------------------------------------

    def _run_row(self, session: Session, ref: RunRef, *, lock: bool = False) -> models.Run:
        """The row of ``ref``; ``lock`` holds it (SELECT ... FOR UPDATE on PostgreSQL; a SQLite
        write transaction holds the whole database already) until the transaction ends."""
        row: models.Run | None
        if isinstance(ref, Run):
            row = session.get(models.Run, ref.id, with_for_update=lock)
        elif isinstance(ref, int | str) and not isinstance(ref, bool) and str(ref).strip().isdigit():
            run_id = int(ref)
            # beyond any id column: no run
            row = session.get(models.Run, run_id, with_for_update=lock) if run_id <= _MAX_ID else None
        elif isinstance(ref, str):
            query = select(models.Run).where(models.Run.name == ref.strip())
            row = session.scalar(query.with_for_update() if lock else query)
        else:
            raise StoreValueError(f"a run is named by its id or name, got {ref!r}")
        if row is None:
            raise RunNotFoundError(self._no_run_message(session, ref))
        return row

    def _no_run_message(self, session: Session, ref: RunRef) -> str:
        shown = ref.id if isinstance(ref, Run) else ref
        message = f"no run {shown!r} in store {display_url(self.url)}"
        if isinstance(ref, str) and not ref.strip().isdigit():
            names = session.scalars(select(models.Run.name)).all()
            close = difflib.get_close_matches(ref.strip(), names, n=1)
            if close:
                return f"{message}; did you mean '{close[0]}'?"
        return f"{message}; `navrl runs list` shows the runs it holds"

    def _run_id(self, ref: RunRef) -> int:
        """The id of ``ref`` without a query when it is an id or a Run (hot paths)."""
        if isinstance(ref, Run):
            return ref.id
        if isinstance(ref, int) and not isinstance(ref, bool):
            return ref
        return self.get_run(ref).id

    def _generate_name(self, session: Session, run_id: int) -> str:
        for _ in range(100):
            name = f"{self._rng.choice(_ADJECTIVES)}-{self._rng.choice(_NOUNS)}-{run_id}"
            if session.scalar(select(models.Run.id).where(models.Run.name == name)) is None:
                return name
        return f"run-{run_id}-{secrets.token_hex(4)}"  # every pair taken for this id: a user's doing

    def _check_name_free(self, session: Session, name: str, *, run_id: int | None = None) -> None:
        holder = session.scalar(select(models.Run.id).where(models.Run.name == name))
        if holder is not None and holder != run_id:
            raise StoreConflictError(
                f"a run named '{name}' already exists (run {holder}); choose another name, "
                "or give none to get a generated one"
            )

    def create_run(
        self,
        *,
        algo: str,
        world: str,
        config: Mapping[str, Any],
        seed: int,
        steps_planned: int,
        name: str | None = None,
        tags: Iterable[str] = (),
        notes: str = "",
    ) -> Run:
        """Store a new run with status ``created``; ``name`` is generated when not given.

        ``config`` is the full config as plain data (``navrl.config.to_dict``); non-finite
        floats in it are kept.
        """
        algo = _as_text(algo, "algo", 32)
        world = _as_text(world, "world", 256)
        seed = _as_int(seed, "seed", minimum=None)
        steps_planned = _as_int(steps_planned, "steps_planned")
        if name is not None:
            name = _check_name(name)
        tag_list = self._check_tags(tags)
        if not isinstance(notes, str):
            raise StoreValueError(f"notes must be a string, got {notes!r}")
        if not isinstance(config, Mapping):
            raise StoreValueError(f"config must be a table of settings, got {type(config).__name__}")
        encoded = _encode_json(config)
        host, pid = socket.gethostname(), os.getpid()

        def work(session: Session) -> Run:
            if name is not None:
                self._check_name_free(session, name)
            row = models.Run(
                name=name or f"~pending-{secrets.token_hex(8)}",
                algo=algo,
                world=world,
                status="created",
                config=encoded,
                seed=seed,
                steps_done=0,
                steps_planned=steps_planned,
                created_at=_now(),
                started_at=None,
                finished_at=None,
                navrl_version=__version__,
                host=host,
                pid=pid,
                tags=tag_list,
                notes=notes,
            )
            session.add(row)
            session.flush()  # assigns the id a generated name ends with
            if name is None:
                row.name = self._generate_name(session, row.id)
                session.flush()
            return _run_dc(row)

        return self._write(work)

    @staticmethod
    def _check_tags(tags: Iterable[str]) -> list[str]:
        if isinstance(tags, str):
            raise StoreValueError(f"tags must be a list of strings, got the string {tags!r}")
        tag_list = list(tags)
        for tag in tag_list:
            _as_text(tag, "a tag", 64)
        return list(dict.fromkeys(tag_list))

    def get_run(self, ref: RunRef) -> Run:
        """The run with this id (an int or a string of digits) or name."""
        return self._read(lambda session: _run_dc(self._run_row(session, ref)))

    def list_runs(
        self,
        *,
        status: str | None = None,
        algo: str | None = None,
        world: str | None = None,
        tag: str | None = None,
    ) -> list[Run]:
        """Runs in id order, optionally only those with this status, algorithm, world or tag."""
        if status is not None:
            _check_choice(status, RUN_STATUSES, "status")
        query = select(models.Run).order_by(models.Run.id)
        for column, wanted in (
            (models.Run.status, status),
            (models.Run.algo, algo),
            (models.Run.world, world),
        ):
            if wanted is not None:
                query = query.where(column == wanted)
        runs = self._read(lambda session: [_run_dc(row) for row in session.scalars(query)])
        return [run for run in runs if tag is None or tag in run.tags]  # JSON containment is not portable SQL

    def update_status(self, ref: RunRef, status: RunStatus, *, steps_done: int | None = None) -> Run:
        """Move a run to ``status``, checking the change is allowed.

        ``running`` takes the run's lease: this process becomes the owner (host, pid, a fresh
        heartbeat) in the same transaction that checks no other live process holds it
        (:class:`RunOwnedError` names that owner); a run whose owner is gone (a dead pid on
        this host, a lease older than ``LEASE_TIMEOUT_S``) is taken over. Only the owner moves
        a `running` run on. ``finished`` and ``failed`` record the finish time. Allowed
        changes: created → running/failed; running → running/interrupted/finished/failed, or
        back to created before its first step (a start that failed); interrupted →
        running/failed; finished and failed → running (a resume).
        """
        _check_choice(status, RUN_STATUSES, "status")
        if steps_done is not None:
            steps_done = _as_int(steps_done, "steps_done")
        host, pid = socket.gethostname(), os.getpid()

        def work(session: Session) -> Run:
            row = self._run_row(session, ref, lock=True)
            allowed = _TRANSITIONS[row.status]
            if row.status == "running" and status == "created" and row.steps_done == 0:
                allowed = allowed | {"created"}
            if status not in allowed:
                raise StoreConflictError(
                    f"run {row.id} ({row.name}) is {row.status}; it cannot become {status} "
                    f"(from {row.status} it can become {', '.join(sorted(allowed))})"
                )
            _check_owner(row, "start" if status == "running" else f"mark {status}")
            now = _now()
            if status == "running":
                row.started_at = row.started_at or now
                row.finished_at = None
                row.host, row.pid = host, pid
                row.heartbeat_at = now
            else:
                row.heartbeat_at = None
            if status in ("finished", "failed"):
                row.finished_at = now
            elif status == "created":
                row.started_at = None
            row.status = status
            if steps_done is not None:
                row.steps_done = steps_done
            return _run_dc(row)

        return self._write(work)

    def check_writable(self, ref: RunRef) -> None:
        """Raise StoreError now if this store cannot be written (a read-only file or role), so
        that a long computation is not thrown away at the end: rewrites ``ref``'s row with
        itself in a transaction that is rolled back."""
        run_id = self._run_id(ref)
        try:
            with (
                self.engine.execution_options(**{_WRITE: True}).connect() as connection,
                connection.begin() as transaction,
            ):
                connection.execute(
                    sa.update(models.Run).where(models.Run.id == run_id).values(notes=models.Run.notes)
                )
                transaction.rollback()
        except SQLAlchemyError as exc:
            if isinstance(exc, DBAPIError) and _is_transient(exc):
                return  # locked by a writer: writable, only busy (the write later waits its turn)
            reason = str(exc.orig).strip() if isinstance(exc, DBAPIError) else str(exc)
            raise StoreError(
                f"store {display_url(self.url)} cannot be written ({reason}); nothing was done: "
                "give a store this user may write"
            ) from None

    def heartbeat(self, ref: RunRef) -> Run:
        """Renew this process's lease on a `running` run. Raises :class:`RunOwnedError` when
        the run is no longer this process's (another took it over after the lease lapsed)."""

        def work(session: Session) -> Run:
            row = self._run_row(session, ref, lock=True)
            if row.status != "running" or not _is_me(row):
                raise RunOwnedError(
                    f"run {row.id} ({row.name}) is no longer trained by this process: it is "
                    f"{row.status}, last owned by process {row.pid} on {row.host}"
                )
            row.heartbeat_at = _now()
            return _run_dc(row)

        return self._write(work)

    def update_run(
        self,
        ref: RunRef,
        *,
        steps_done: int | None = None,
        steps_planned: int | None = None,
        name: str | None = None,
        tags: Iterable[str] | None = None,
        notes: str | None = None,
    ) -> Run:
        """Change a run's progress, plan, name, tags or notes (the status: :meth:`update_status`)."""
        if steps_done is not None:
            steps_done = _as_int(steps_done, "steps_done")
        if steps_planned is not None:
            steps_planned = _as_int(steps_planned, "steps_planned")
        if name is not None:
            name = _check_name(name)
        tag_list = None if tags is None else self._check_tags(tags)
        if notes is not None and not isinstance(notes, str):
            raise StoreValueError(f"notes must be a string, got {notes!r}")

        def work(session: Session) -> Run:
            row = self._run_row(session, ref, lock=True)
            _check_owner(row, "change")
            if name is not None:
                self._check_name_free(session, name, run_id=row.id)
                row.name = name
            if steps_done is not None:
                row.steps_done = steps_done
            if steps_planned is not None:
                row.steps_planned = steps_planned
            if tag_list is not None:
                row.tags = tag_list
            if notes is not None:
                row.notes = notes
            return _run_dc(row)

        return self._write(work)

    def delete_run(self, ref: RunRef) -> Run:
        """Delete a run with its checkpoints, metrics and evaluations; returns what it was."""

        def work(session: Session) -> Run:
            row = self._run_row(session, ref, lock=True)
            _check_owner(row, "delete")
            gone = _run_dc(row)
            # The database cascades to every child table (ON DELETE CASCADE): one statement,
            # however many metric rows the run has.
            session.execute(delete(models.Run).where(models.Run.id == row.id))
            return gone

        return self._write(work)

    def rewind(self, ref: RunRef, step: int) -> Run:
        """Forget everything a run recorded after ``step`` and set its steps done to ``step``.

        Resuming from a checkpoint at ``step`` after a crash replays the steps after it;
        rewinding first lets them be logged again exactly as an uninterrupted run would.
        """
        step = _as_int(step, "step")

        def work(session: Session) -> Run:
            row = self._run_row(session, ref, lock=True)
            _check_owner(row, "rewind")
            for table, column in (
                (models.Metric, models.Metric.step),
                (models.Evaluation, models.Evaluation.step),
                (models.Checkpoint, models.Checkpoint.step),
            ):
                session.execute(delete(table).where(table.run_id == row.id, column > step))
            row.steps_done = step
            return _run_dc(row)

        return self._write(work)

    # -- metrics ----------------------------------------------------------------------------

    def log_metrics(self, ref: RunRef, rows: Iterable[Sequence[Any]]) -> int:
        """Store a batch of ``(key, step, value)`` or ``(key, step, value, wall_time)`` rows.

        One transaction for the whole batch: all rows are stored or none. Each (key, step)
        is stored once per run; NaN and ±inf are kept. ``wall_time`` (seconds since the
        epoch) defaults to now. Returns the number of rows stored.
        """
        run_id = self._run_id(ref)
        now = time.time()
        params: list[tuple[int, str, int, float | None, str | None, float]] = []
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
        if not params:
            return 0
        try:
            self._write(lambda session: self._insert_rows(session, models.Metric.__table__, params))
        except StoreConflictError:
            raise self._metric_conflict(run_id, seen) from None
        return len(params)

    def _insert_rows(self, session: Session, table: sa.Table, rows: Sequence[tuple[Any, ...]]) -> None:
        """Insert full rows (plain int/float/str/None values, in column order) in one executemany.

        Where the driver takes positional parameters (SQLite), the rows go to it as they are,
        skipping SQLAlchemy's per-row parameter processing, which is about half the cost of
        logging metrics and has nothing to convert in such values; otherwise through Core.
        """
        if table.name not in self._raw_inserts:
            self._raw_inserts[table.name] = self._raw_insert_sql(table)
        sql = self._raw_inserts[table.name]
        if sql is not None:
            session.connection().exec_driver_sql(sql, list(rows))
        else:
            names = [column.key for column in table.columns]
            session.execute(insert(table), [dict(zip(names, row, strict=True)) for row in rows])

    def _raw_insert_sql(self, table: sa.Table) -> str | None:
        dialect = self.engine.dialect
        compiled = insert(table).compile(dialect=dialect)
        in_order = compiled.positional and list(compiled.positiontup or ()) == [c.key for c in table.columns]
        return compiled.string if in_order else None

    def _metric_conflict(self, run_id: int, batch: set[tuple[str, int]]) -> StoreError:
        """Why a batch of metric rows was refused: no such run, or a (key, step) already stored."""
        keys = {key for key, _ in batch}
        steps = [step for _, step in batch]

        def work(session: Session) -> StoreError:
            if session.get(models.Run, run_id) is None:
                return RunNotFoundError(self._no_run_message(session, run_id))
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

        return self._read(work)

    def log_step(self, ref: RunRef, step: int, values: Mapping[str, float]) -> int:
        """Store several metrics of one step: ``log_step(run, 500, {"loss": 0.1, "q_mean": 3.2})``."""
        return self.log_metrics(ref, [(key, step, value) for key, value in values.items()])

    def metric_logger(self, ref: RunRef, *, flush_every: int = 1000) -> MetricLogger:
        """A buffer that writes a run's metrics in batches of ``flush_every`` rows."""
        return MetricLogger(self, self._run_id(ref), flush_every=flush_every)

    def metric_keys(self, ref: RunRef) -> list[str]:
        """The metric keys a run has, sorted."""

        def work(session: Session) -> list[str]:
            run_id = self._run_row(session, ref).id
            query = select(models.Metric.key).where(models.Metric.run_id == run_id).distinct()
            return sorted(session.scalars(query))

        return self._read(work)

    def metric_history(
        self, ref: RunRef, key: str, *, min_step: int | None = None, max_step: int | None = None
    ) -> MetricSeries:
        """One metric of a run in step order, optionally only steps in [min_step, max_step]."""

        def work(session: Session) -> MetricSeries:
            run_id = self._run_row(session, ref).id
            query = (
                select(
                    models.Metric.step, models.Metric.value, models.Metric.nonfinite, models.Metric.wall_time
                )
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

        return self._read(work)

    def last_metrics(self, ref: RunRef) -> dict[str, tuple[int, float]]:
        """Each metric key of a run → (its last step, its value there)."""

        def work(session: Session) -> dict[str, tuple[int, float]]:
            run_id = self._run_row(session, ref).id
            last = (
                select(models.Metric.key, func.max(models.Metric.step).label("step"))
                .where(models.Metric.run_id == run_id)
                .group_by(models.Metric.key)
                .subquery()
            )
            query = select(
                models.Metric.key, models.Metric.step, models.Metric.value, models.Metric.nonfinite
            ).join(
                last,
                (models.Metric.key == last.c.key)
                & (models.Metric.step == last.c.step)
                & (models.Metric.run_id == run_id),
            )
            return {
                key: (step, _metric_value(value, nonfinite))
                for key, step, value, nonfinite in session.execute(query).all()
            }

        return self._read(work)

    # -- checkpoints ------------------------------------------------------------------------

    @staticmethod
    def _blob_infos(session: Session, checkpoint_ids: Sequence[int]) -> dict[int, dict[str, BlobInfo]]:
        infos: dict[int, dict[str, BlobInfo]] = {}
        if not checkpoint_ids:
            return infos
        blob = models.CheckpointBlob
        query = select(blob.checkpoint_id, blob.part, blob.size_bytes, blob.sha256).where(
            blob.checkpoint_id.in_(checkpoint_ids)
        )
        for checkpoint_id, part, size, sha in session.execute(query):
            infos.setdefault(checkpoint_id, {})[part] = BlobInfo(size, sha)
        return infos

    def _checkpoints(self, session: Session, rows: Sequence[models.Checkpoint]) -> list[Checkpoint]:
        infos = self._blob_infos(session, [row.id for row in rows])
        return [
            Checkpoint(
                id=row.id,
                run_id=row.run_id,
                step=row.step,
                kind=row.kind,  # type: ignore[arg-type]  # the CHECK constraint keeps it a CheckpointKind
                created_at=row.created_at,
                eval_metrics=None
                if not isinstance(row.eval_metrics, dict)
                else _decode_json(row.eval_metrics),
                state=infos.get(row.id, {}).get("state"),
                weights=infos.get(row.id, {}).get("weights"),
            )
            for row in rows
        ]

    def save_checkpoint(
        self,
        ref: RunRef,
        *,
        step: int,
        state: bytes | None,
        weights: bytes | None = None,
        kind: CheckpointKind = "periodic",
        eval_metrics: Mapping[str, Any] | None = None,
        keep_periodic: int | None = None,
    ) -> Checkpoint:
        """Store a checkpoint of a run at ``step``: its full resumable ``state`` and/or ``weights``.

        The bytes are opaque to the store (the learner's ``torch.save`` of tensors and arrays);
        their size and sha256 are recorded and checked at every load. The checkpoint becomes
        visible only complete, in one transaction. With ``keep_periodic`` the run's older
        periodic states beyond that many are pruned in the same transaction (see
        :meth:`prune_checkpoints`).
        """
        step = _as_int(step, "checkpoint step")
        _check_choice(kind, CHECKPOINT_KINDS, "checkpoint kind")
        parts = {
            part: _as_bytes(data, f"checkpoint {part}")
            for part, data in (("state", state), ("weights", weights))
            if data is not None
        }
        if not parts:
            raise StoreValueError("a checkpoint needs a state or weights to store")
        if keep_periodic is not None:
            keep_periodic = _as_int(keep_periodic, "keep_periodic")
        metrics = None if eval_metrics is None else _encode_json(eval_metrics, "eval_metrics")
        # Hash before taking the write lock: the transaction only copies bytes.
        digests = {part: hashlib.sha256(data).hexdigest() for part, data in parts.items()}

        def work(session: Session) -> Checkpoint:
            run_id = self._run_row(session, ref).id
            taken = session.scalar(
                select(models.Checkpoint.id).where(
                    models.Checkpoint.run_id == run_id,
                    models.Checkpoint.kind == kind,
                    models.Checkpoint.step == step,
                )
            )
            if taken is not None:
                raise StoreConflictError(
                    f"run {run_id} already has a {kind} checkpoint at step {step} (checkpoint {taken}); "
                    "save at another step, or rewind the run first"
                )
            row = models.Checkpoint(
                run_id=run_id, step=step, kind=kind, created_at=_now(), eval_metrics=metrics
            )
            session.add(row)
            session.flush()
            session.execute(
                insert(models.CheckpointBlob.__table__),
                [
                    {
                        "checkpoint_id": row.id,
                        "part": part,
                        "size_bytes": len(data),
                        "sha256": digests[part],
                        "data": data,
                    }
                    for part, data in parts.items()
                ],
            )
            if keep_periodic is not None:
                self._prune(session, run_id, keep_periodic)
            return self._checkpoints(session, [row])[0]

        return self._write(work)

    @staticmethod
    def _prune(session: Session, run_id: int, keep: int) -> int:
        blob, checkpoint = models.CheckpointBlob, models.Checkpoint
        old = session.scalars(
            select(checkpoint.id)
            .join(blob, (blob.checkpoint_id == checkpoint.id) & (blob.part == "state"))
            .where(checkpoint.run_id == run_id, checkpoint.kind == "periodic")
            .order_by(checkpoint.step.desc(), checkpoint.id.desc())
            .offset(keep)
        ).all()
        if not old:
            return 0
        session.execute(delete(blob).where(blob.checkpoint_id.in_(old), blob.part == "state"))
        # A checkpoint with nothing left (no weights snapshot) goes entirely.
        session.execute(
            delete(checkpoint).where(
                checkpoint.id.in_(old), ~exists().where(blob.checkpoint_id == checkpoint.id)
            )
        )
        return len(old)

    def prune_checkpoints(self, ref: RunRef, *, keep: int) -> int:
        """Drop the resumable state of all but the ``keep`` newest periodic checkpoints of a run.

        Their weights-only snapshots stay (a checkpoint without one is deleted). 'best' and
        'final' checkpoints are never pruned. Returns how many states were dropped.
        """
        keep = _as_int(keep, "keep")
        return self._write(lambda session: self._prune(session, self._run_row(session, ref).id, keep))

    def list_checkpoints(self, ref: RunRef) -> list[Checkpoint]:
        """A run's checkpoints by step (then by save order)."""

        def work(session: Session) -> list[Checkpoint]:
            run_id = self._run_row(session, ref).id
            query = (
                select(models.Checkpoint)
                .where(models.Checkpoint.run_id == run_id)
                .order_by(models.Checkpoint.step, models.Checkpoint.id)
            )
            return self._checkpoints(session, session.scalars(query).all())

        return self._read(work)

    def _one_checkpoint(self, ref: RunRef, *conditions: Any) -> Checkpoint | None:
        def work(session: Session) -> Checkpoint | None:
            run_id = self._run_row(session, ref).id
            query = (
                select(models.Checkpoint)
                .where(models.Checkpoint.run_id == run_id, *conditions)
                .order_by(models.Checkpoint.step.desc(), models.Checkpoint.id.desc())
                .limit(1)
            )
            row = session.scalar(query)
            return None if row is None else self._checkpoints(session, [row])[0]

        return self._read(work)

    def latest_checkpoint(self, ref: RunRef, *, resumable: bool = True) -> Checkpoint | None:
        """A run's checkpoint with the highest step (one with a full state, when ``resumable``)."""
        if not resumable:
            return self._one_checkpoint(ref)
        has_state = exists().where(
            models.CheckpointBlob.checkpoint_id == models.Checkpoint.id, models.CheckpointBlob.part == "state"
        )
        return self._one_checkpoint(ref, has_state)

    def best_checkpoint(self, ref: RunRef) -> Checkpoint | None:
        """A run's newest 'best' checkpoint (the trainer saves one each time evaluation improves)."""
        return self._one_checkpoint(ref, models.Checkpoint.kind == "best")

    def find_checkpoint(self, ref: RunRef, which: str | int = "last") -> Checkpoint:
        """The checkpoint a user means by ``best``, ``last`` or a step number; raises if none."""
        run = self.get_run(ref)
        label = f"run {run.id} ({run.name})"
        if which == "best":
            found = self.best_checkpoint(run)
            if found is None and self.latest_checkpoint(run, resumable=False) is None:
                raise CheckpointNotFoundError(f"{label} has no checkpoint yet; train it first")
            if found is None:
                raise CheckpointNotFoundError(
                    f"{label} has no best checkpoint (one is saved when an evaluation improves); "
                    "use --checkpoint last or a step number"
                )
            return found
        if which in ("last", "latest"):
            found = self.latest_checkpoint(run, resumable=False)
            if found is None:
                raise CheckpointNotFoundError(f"{label} has no checkpoint yet; train it first")
            return found
        text = str(which).strip()
        if not text.isdigit():
            raise StoreValueError(f"checkpoint {which!r}: use best, last or a step number")
        step = int(text)
        checkpoints = self.list_checkpoints(run)
        at_step = [checkpoint for checkpoint in checkpoints if checkpoint.step == step]
        if not at_step:
            steps = sorted({checkpoint.step for checkpoint in checkpoints})
            have = f"it has them at steps {', '.join(map(str, steps))}" if steps else "it has none yet"
            raise CheckpointNotFoundError(f"{label} has no checkpoint at step {step}; {have}")
        return max(at_step, key=lambda checkpoint: (checkpoint.resumable, checkpoint.id))

    def get_checkpoint(self, checkpoint_id: int) -> Checkpoint:
        def work(session: Session) -> Checkpoint:
            row = session.get(models.Checkpoint, _as_int(checkpoint_id, "checkpoint id"))
            if row is None:
                raise CheckpointNotFoundError(
                    f"no checkpoint {checkpoint_id} in store {display_url(self.url)}"
                )
            return self._checkpoints(session, [row])[0]

        return self._read(work)

    def load_checkpoint(self, checkpoint: CheckpointRef, part: BlobPart = "state") -> bytes:
        """The bytes of one part of a checkpoint, after checking their size and sha256."""
        _check_choice(part, BLOB_PARTS, "checkpoint part")
        checkpoint_id = _checkpoint_id(checkpoint)

        def work(session: Session) -> tuple[models.Checkpoint | None, tuple[Any, ...] | None]:
            row = session.get(models.Checkpoint, checkpoint_id)
            blob = models.CheckpointBlob
            stored = session.execute(
                select(blob.data, blob.size_bytes, blob.sha256).where(
                    blob.checkpoint_id == checkpoint_id, blob.part == part
                )
            ).first()
            return row, None if stored is None else tuple(stored)

        row, stored = self._read(work)
        if row is None:
            raise CheckpointNotFoundError(f"no checkpoint {checkpoint_id} in store {display_url(self.url)}")
        what = f"checkpoint {row.id} (run {row.run_id}, step {row.step}, {row.kind})"
        if stored is None:
            other = "weights" if part == "state" else "state"
            raise CheckpointNotFoundError(
                f"{what} holds no {part}"
                + (": its resumable state was pruned" if part == "state" else "")
                + f"; load its {other}, or use another checkpoint"
            )
        data, size, sha = stored
        data = data if isinstance(data, bytes) else bytes(data)  # some drivers return a memoryview
        digest = hashlib.sha256(data).hexdigest()
        if len(data) != size or digest != sha:
            raise ChecksumError(
                f"{what} is corrupt: its {part} has sha256 {digest[:12]}… ({len(data)} bytes), the store "
                f"recorded {sha[:12]}… ({size} bytes) when it was saved. It will not be loaded; use another "
                f"checkpoint, or delete the run (`navrl runs delete {row.run_id}`) if none is intact"
            )
        return data

    # -- evaluations ------------------------------------------------------------------------

    def add_evaluation(
        self,
        ref: RunRef,
        *,
        step: int,
        world: str,
        eval_seed: int,
        deterministic: bool,
        episodes: Sequence[EpisodeResult],
        success_rate: float,
        collision_rate: float,
        timeout_rate: float,
        mean_return: float,
        mean_steps: float,
        mean_path_length_m: float,
        spl: float,
        checkpoint: CheckpointRef | None = None,
    ) -> Evaluation:
        """Store an evaluation of a run's policy at training ``step`` with its per-episode rows.

        The summary is computed by the evaluator; the store checks that the outcome rates
        agree with the episodes' outcomes and that every figure is finite.
        """
        step = _as_int(step, "evaluation step")
        world = _as_text(world, "world", 256)
        eval_seed = _as_int(eval_seed, "eval_seed", minimum=None)
        if not isinstance(deterministic, bool):
            raise StoreValueError(f"deterministic must be true or false, got {deterministic!r}")
        rows = self._episode_rows(episodes)
        n = len(rows)
        rates = {
            "success_rate": success_rate,
            "collision_rate": collision_rate,
            "timeout_rate": timeout_rate,
        }
        for (field, rate), outcome in zip(rates.items(), OUTCOMES, strict=True):
            rate = _as_finite(rate, field)
            count = sum(row["outcome"] == outcome for row in rows)
            if abs(rate - count / n) > 1e-9:
                raise StoreValueError(
                    f"{field} is {rate}, but {count} of the {n} episodes ended in {outcome} ({count / n})"
                )
            rates[field] = rate
        summary = {
            "mean_return": _as_finite(mean_return, "mean_return"),
            "mean_steps": _as_finite(mean_steps, "mean_steps"),
            "mean_path_length_m": _as_finite(mean_path_length_m, "mean_path_length_m"),
            "spl": _as_finite(spl, "spl"),
        }
        if not 0.0 <= summary["spl"] <= 1.0:
            raise StoreValueError(f"spl must be in [0, 1], got {summary['spl']}")
        checkpoint_id = None if checkpoint is None else _checkpoint_id(checkpoint)

        def work(session: Session) -> Evaluation:
            run_id = self._run_row(session, ref).id
            if checkpoint_id is not None:
                owner = session.scalar(
                    select(models.Checkpoint.run_id).where(models.Checkpoint.id == checkpoint_id)
                )
                if owner != run_id:
                    raise CheckpointNotFoundError(f"run {run_id} has no checkpoint {checkpoint_id}")
            row = models.Evaluation(
                run_id=run_id,
                checkpoint_id=checkpoint_id,
                step=step,
                created_at=_now(),
                world=world,
                episodes=n,
                eval_seed=eval_seed,
                deterministic=deterministic,
                navrl_version=__version__,
                **rates,
                **summary,
            )
            session.add(row)
            session.flush()
            session.execute(
                insert(models.EvaluationEpisode.__table__),
                [{"evaluation_id": row.id, **episode} for episode in rows],
            )
            return _evaluation_dc(row)

        return self._write(work)

    @staticmethod
    def _episode_rows(episodes: Sequence[EpisodeResult]) -> list[dict[str, Any]]:
        if not episodes:
            raise StoreValueError("an evaluation needs at least one episode")
        rows = []
        for index, episode in enumerate(episodes):
            if not isinstance(episode, EpisodeResult):
                raise StoreValueError(
                    f"episode {index} must be an EpisodeResult, got {type(episode).__name__}"
                )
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

    def list_evaluations(self, ref: RunRef) -> list[Evaluation]:
        """A run's evaluations by step (then by order of storing)."""

        def work(session: Session) -> list[Evaluation]:
            run_id = self._run_row(session, ref).id
            query = (
                select(models.Evaluation)
                .where(models.Evaluation.run_id == run_id)
                .order_by(models.Evaluation.step, models.Evaluation.id)
            )
            return [_evaluation_dc(row) for row in session.scalars(query)]

        return self._read(work)

    def episodes(self, evaluation: Evaluation | int) -> list[EpisodeResult]:
        """The per-episode rows of an evaluation, in episode order."""
        evaluation_id = evaluation.id if isinstance(evaluation, Evaluation) else evaluation

        def work(session: Session) -> list[EpisodeResult]:
            if session.get(models.Evaluation, evaluation_id) is None:
                raise EvaluationNotFoundError(
                    f"no evaluation {evaluation_id} in store {display_url(self.url)}"
                )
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

        return self._read(work)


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
