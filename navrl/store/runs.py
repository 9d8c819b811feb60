"""The store's runs: create, read, list, change status (the lease), rename, rewind, delete."""

from __future__ import annotations

import difflib
import os
import secrets
import socket
from collections.abc import Iterable, Mapping
from typing import Any

import sqlalchemy as sa
from sqlalchemy import delete, select
from sqlalchemy.exc import DBAPIError, SQLAlchemyError
from sqlalchemy.orm import Session

from navrl import __version__
from navrl.store import models
from navrl.store.engine import _WRITE, _is_transient
from navrl.store.errors import (
    RunNotFoundError,
    RunOwnedError,
    StoreConflictError,
    StoreError,
    StoreValueError,
)
from navrl.store.lease import _check_owner, _is_me, _now
from navrl.store.models import (
    RUN_STATUSES,
)
from navrl.store.records import (
    Run,
    RunRef,
    RunStatus,
)
from navrl.store.urls import display_url
from navrl.store.values import (
    _as_int,
    _as_text,
    _check_choice,
    _check_name,
    _decode_json,
    _encode_json,
)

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


class RunStore:
    """Store methods for runs (a part of :class:`navrl.store.Store`)."""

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
