"""The run store's facade: :class:`Store`, through which navrl keeps runs, configs,
checkpoints, metrics and evaluations in one SQL database.

Open it by URL (``Store.open("sqlite:///navrl.db")``, any SQLAlchemy URL, or a file path);
every method runs in one short transaction and returns frozen dataclasses, never ORM rows.
A method checks its arguments before that transaction begins (a bad value does not wait
for a lock), then runs one function of a repository module — ``runs``, ``metrics``,
``checkpoints`` or ``evaluations`` — in it (``transactions``: writes begin with
``BEGIN IMMEDIATE`` on SQLite and are retried with bounded backoff while another process
holds the write lock). Database errors come out as :class:`StoreError`.

The schema is versioned with Alembic (``migrations/``). An empty database is given the
current schema on first use; a store of another version is refused with an error that
names ``navrl db upgrade``.
"""

from __future__ import annotations

import random
import secrets
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import AbstractContextManager
from typing import Any, Self, TypeVar

import sqlalchemy as sa
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from navrl.store import checkpoints, evaluations, metrics, models, runs, sweeps
from navrl.store.checkpoints import _checkpoint_id
from navrl.store.errors import (
    CheckpointNotFoundError,
    RunOwnedError,
    StoreConflictError,
    StoreValueError,
)
from navrl.store.metrics import MetricLogger
from navrl.store.models import BLOB_PARTS, RUN_STATUSES
from navrl.store.records import (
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
    Sweep,
)
from navrl.store.schema import SCHEMA_REVISION
from navrl.store.transactions import Transactions, open_engine
from navrl.store.urls import display_url, resolve_store_url
from navrl.store.values import _as_int, _check_choice

T = TypeVar("T")


class Store:
    """A navrl run store. Open with :meth:`Store.open`; use as a context manager or :meth:`close`.

    Its methods, grouped by what they store (runs, metrics, checkpoints, evaluations), each
    run one function of that entity's repository module in one transaction."""

    def __init__(
        self, engine: Engine, url: str, *, max_attempts: int, backoff_s: float, max_backoff_s: float
    ):
        """Use :meth:`Store.open`."""
        self.engine = engine
        self.url = url
        self._raw_inserts: dict[str, str | None] = {}  # table name -> INSERT, see _raw_insert_sql
        # A private generator for backoff jitter and run names: the global `random` belongs to
        # the trainer, whose seeded stream must not move when the store writes.
        self._rng = random.Random(secrets.randbits(64))
        self._transactions = Transactions(
            engine,
            url,
            max_attempts=max_attempts,
            backoff_s=backoff_s,
            max_backoff_s=max_backoff_s,
            rng=self._rng,
        )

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
        wait_for_server_s: float = 0.0,
    ) -> Self:
        """Open the store at ``url`` (resolved as :func:`resolve_store_url`).

        An empty database gets the current schema when ``create`` is true (a SQLite file is
        created on first use). A lock held by another process is waited for up to
        ``busy_timeout_s`` per try, and a write is tried ``max_attempts`` times with
        exponential backoff from ``backoff_s`` up to ``max_backoff_s`` between tries. A
        database server that does not answer fails the open at once (a wrong URL says so
        now), or is waited for up to ``wait_for_server_s`` (a sweep's trial, while the server
        restarts); once open, a unit of work is tried again for up to ``OUTAGE_S`` while the
        server is out of reach.
        """
        url = resolve_store_url(url)
        if max_attempts < 1 or busy_timeout_s < 0 or backoff_s < 0 or max_backoff_s < backoff_s:
            raise StoreValueError("store retry settings must be non-negative with at least one attempt")
        engine = open_engine(
            url,
            create=create,
            busy_timeout_s=busy_timeout_s,
            max_attempts=max_attempts,
            backoff_s=backoff_s,
            max_backoff_s=max_backoff_s,
            wait_for_server_s=wait_for_server_s,
        )
        return cls(engine, url, max_attempts=max_attempts, backoff_s=backoff_s, max_backoff_s=max_backoff_s)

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

    def session(self, *, write: bool = False) -> AbstractContextManager[Session]:
        """One unit of work: commits on success, rolls back on any error.

        Database errors leave as :class:`StoreError` (:class:`StoreBusyError` when a lock
        was in the way). ``write`` starts the transaction with the write lock on SQLite.
        """
        return self._transactions.session(write=write)

    def _read(self, work: Callable[[Session], T]) -> T:
        return self._transactions.run(work, write=False)

    def _write(self, work: Callable[[Session], T]) -> T:
        return self._transactions.run(work, write=True)

    def _run_id_in(self, session: Session, ref: RunRef) -> int:
        """The id of the run ``ref`` names, found in ``session`` (RunNotFoundError if none)."""
        return runs.run_row(session, ref, url=self.url).id

    def _run_id(self, ref: RunRef) -> int:
        """The id of ``ref`` without a query when it is an id or a Run (hot paths)."""
        if isinstance(ref, Run):
            return ref.id
        if isinstance(ref, int) and not isinstance(ref, bool):
            return ref
        return self.get_run(ref).id

    # -- runs -----------------------------------------------------------------------------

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
        columns = runs.new_run_columns(
            algo=algo,
            world=world,
            config=config,
            seed=seed,
            steps_planned=steps_planned,
            name=name,
            tags=tags,
            notes=notes,
        )
        return self._write(lambda s: runs.create_run(s, columns, self._rng))

    def get_run(self, ref: RunRef) -> Run:
        """The run with this id (an int or a string of digits) or name."""
        return self._read(lambda s: runs.get_run(s, ref, url=self.url))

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
        return self._read(lambda s: runs.list_runs(s, status=status, algo=algo, world=world, tag=tag))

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
        return self._write(lambda s: runs.update_status(s, ref, status, steps_done=steps_done, url=self.url))

    def vacuum(self) -> None:
        """Give the room of deleted runs back to the disk (see :func:`navrl.store.engine.vacuum`).
        Refused (RunOwnedError) while a live process trains a run of the store: a vacuum holds
        the whole store for as long as it rewrites it, longer than a trainer's write waits."""
        from navrl.store.engine import vacuum
        from navrl.store.lease import owned_elsewhere

        for run in self.list_runs():
            why = owned_elsewhere(run, "vacuum the store under")
            if why is not None:
                raise RunOwnedError(why)
        vacuum(self.engine, self.url)

    def check_writable(self, ref: RunRef) -> None:
        """Raise StoreError now if this store cannot be written (a read-only file or role), so
        that a long computation is not thrown away at the end: rewrites ``ref``'s row with
        itself in a transaction that is rolled back."""
        self._transactions.check_writable(self._run_id(ref))

    def heartbeat(self, ref: RunRef) -> Run:
        """Renew this process's lease on a `running` run. Raises :class:`RunOwnedError` when
        the run is no longer this process's (another took it over after the lease lapsed)."""
        return self._write(lambda s: runs.heartbeat(s, ref, url=self.url))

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
        changes = runs.run_changes(
            steps_done=steps_done, steps_planned=steps_planned, name=name, tags=tags, notes=notes
        )
        return self._write(lambda s: runs.update_run(s, ref, changes, url=self.url))

    def replan_run(self, ref: RunRef, steps: int) -> Run:
        """Plan ``steps`` steps in all for a run: its planned steps and its ``train.steps``."""
        return self._write(lambda s: runs.replan_run(s, ref, steps, url=self.url))

    def delete_run(self, ref: RunRef) -> Run:
        """Delete a run with its checkpoints, metrics and evaluations; returns what it was."""
        return self._write(lambda s: runs.delete_run(s, ref, url=self.url))

    def runs_waiting_on(self, ref: RunRef) -> list[Run]:
        """The runs that start from a checkpoint of run ``ref`` (fine-tuning) and have not yet
        a resumable checkpoint of their own: they cannot train once it is deleted. Pruning
        spares the states they start from."""

        def query(session: Session) -> list[Run]:
            run_id = self._run_id_in(session, ref)
            return [
                runs.get_run(session, child, url=self.url)
                for child in checkpoints.runs_waiting_on(session, run_id)
            ]

        return self._read(query)

    def rewind(self, ref: RunRef, step: int, *, trainer_seeds_from: int | None = None) -> Run:
        """Forget everything a run's training recorded after ``step`` and set its steps done to
        ``step`` (-1: all of it, 0 steps done; a planner plans again from scratch); with
        ``trainer_seeds_from``, of its evaluations only those whose eval seed is
        from there on (the trainer's periodic ones), keeping those a user asked for (their
        checkpoint, if rewound, is then none: training again remakes it).

        Resuming from a checkpoint at ``step`` after a crash replays the steps after it;
        rewinding first lets them be logged again exactly as an uninterrupted run would.
        """
        step = _as_int(step, "step", minimum=-1)
        return self._write(
            lambda s: runs.rewind(s, ref, step, url=self.url, trainer_seeds_from=trainer_seeds_from)
        )

    # -- metrics --------------------------------------------------------------------------

    def log_metrics(self, ref: RunRef, rows: Iterable[Sequence[Any]]) -> int:
        """Store a batch of ``(key, step, value)`` or ``(key, step, value, wall_time)`` rows.

        One transaction for the whole batch: all rows are stored or none. Each (key, step)
        is stored once per run; NaN and ±inf are kept. ``wall_time`` (seconds since the
        epoch) defaults to now. Returns the number of rows stored.
        """
        run_id = self._run_id(ref)
        params, batch = metrics.metric_params(run_id, rows)
        if not params:
            return 0
        table = models.Metric.__table__
        try:
            self._write(lambda s: metrics.insert_rows(s, table, params, self._raw_insert_sql(table)))
        except StoreConflictError:
            if self._read(lambda s: metrics.stored_as_given(s, run_id, params)):
                return len(params)  # stored by the try whose commit a lost connection cut off
            raise self._read(lambda s: metrics.metric_conflict(s, run_id, batch, url=self.url)) from None
        return len(params)

    def _raw_insert_sql(self, table: sa.Table) -> str | None:
        """:func:`metrics.raw_insert_sql` for this store's dialect, compiled once per table."""
        if table.name not in self._raw_inserts:
            self._raw_inserts[table.name] = metrics.raw_insert_sql(self.engine.dialect, table)
        return self._raw_inserts[table.name]

    def log_step(self, ref: RunRef, step: int, values: Mapping[str, float]) -> int:
        """Store several metrics of one step: ``log_step(run, 500, {"loss": 0.1, "q_mean": 3.2})``."""
        return self.log_metrics(ref, [(key, step, value) for key, value in values.items()])

    def metric_logger(self, ref: RunRef, *, flush_every: int = 1000) -> MetricLogger:
        """A buffer that writes a run's metrics in batches of ``flush_every`` rows."""
        return MetricLogger(self, self._run_id(ref), flush_every=flush_every)

    def metric_keys(self, ref: RunRef) -> list[str]:
        """The metric keys a run has, sorted."""
        return self._read(lambda s: metrics.metric_keys(s, self._run_id_in(s, ref)))

    def metric_history(
        self, ref: RunRef, key: str, *, min_step: int | None = None, max_step: int | None = None
    ) -> MetricSeries:
        """One metric of a run in step order, optionally only steps in [min_step, max_step]."""
        return self._read(
            lambda s: metrics.metric_history(
                s, self._run_id_in(s, ref), key, min_step=min_step, max_step=max_step
            )
        )

    def last_metrics(self, ref: RunRef) -> dict[str, tuple[int, float]]:
        """Each metric key of a run → (its last step, its value there)."""
        return self._read(lambda s: metrics.last_metrics(s, self._run_id_in(s, ref)))

    # -- checkpoints ----------------------------------------------------------------------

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
        columns, blobs, keep = checkpoints.new_checkpoint(
            step=step,
            state=state,
            weights=weights,
            kind=kind,
            eval_metrics=eval_metrics,
            keep_periodic=keep_periodic,
        )
        return self._write(
            lambda s: checkpoints.save_checkpoint(
                s, self._run_id_in(s, ref), columns, blobs, keep_periodic=keep
            )
        )

    def prune_checkpoints(self, ref: RunRef, *, keep: int) -> int:
        """Drop the resumable state of all but the ``keep`` newest periodic checkpoints of a run.

        Their weights-only snapshots stay (a checkpoint without one is deleted). 'best' and
        'final' checkpoints are never pruned. Returns how many states were dropped.
        """
        keep = _as_int(keep, "keep")
        return self._write(lambda s: checkpoints.prune(s, self._run_id_in(s, ref), keep))

    def list_checkpoints(self, ref: RunRef) -> list[Checkpoint]:
        """A run's checkpoints by step (then by save order)."""
        return self._read(lambda s: checkpoints.list_checkpoints(s, self._run_id_in(s, ref)))

    def latest_checkpoint(self, ref: RunRef, *, resumable: bool = True) -> Checkpoint | None:
        """A run's checkpoint with the highest step (one with a full state, when ``resumable``)."""
        return self._read(
            lambda s: checkpoints.latest_checkpoint(s, self._run_id_in(s, ref), resumable=resumable)
        )

    def best_checkpoint(self, ref: RunRef) -> Checkpoint | None:
        """A run's newest 'best' checkpoint (the trainer saves one each time evaluation improves)."""
        return self._read(lambda s: checkpoints.best_checkpoint(s, self._run_id_in(s, ref)))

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
        stored = self.list_checkpoints(run)
        at_step = [checkpoint for checkpoint in stored if checkpoint.step == step]
        if not at_step:
            steps = sorted({checkpoint.step for checkpoint in stored})
            have = f"it has them at steps {', '.join(map(str, steps))}" if steps else "it has none yet"
            raise CheckpointNotFoundError(f"{label} has no checkpoint at step {step}; {have}")
        return max(at_step, key=lambda checkpoint: (checkpoint.resumable, checkpoint.id))

    def get_checkpoint(self, checkpoint_id: int) -> Checkpoint:
        return self._read(lambda s: checkpoints.get_checkpoint(s, checkpoint_id, url=self.url))

    def load_checkpoint(self, checkpoint: CheckpointRef, part: BlobPart = "state") -> bytes:
        """The bytes of one part of a checkpoint, after checking their size and sha256."""
        _check_choice(part, BLOB_PARTS, "checkpoint part")
        checkpoint_id = _checkpoint_id(checkpoint)
        row, stored = self._read(lambda s: checkpoints.stored_part(s, checkpoint_id, part))
        return checkpoints.verified_part(checkpoint_id, part, row, stored, url=self.url)

    # -- evaluations ----------------------------------------------------------------------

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
        task_metrics: Mapping[str, float] | None = None,
        conditions: Mapping[str, Any] | None = None,
    ) -> Evaluation:
        """Store an evaluation of a run's policy at training ``step`` with its per-episode rows.

        The summary is computed by the evaluator; the store checks that the outcome rates
        agree with the episodes' outcomes and that every figure is finite (``task_metrics``:
        finite, or NaN for "not reached", stored as null; ``conditions``: what the evaluation
        changed from the run's settings, see :attr:`Evaluation.conditions`).
        """
        columns, rows = evaluations.new_evaluation(
            episodes,
            {"success_rate": success_rate, "collision_rate": collision_rate, "timeout_rate": timeout_rate},
            {
                "mean_return": mean_return,
                "mean_steps": mean_steps,
                "mean_path_length_m": mean_path_length_m,
                "spl": spl,
            },
            step=step,
            world=world,
            eval_seed=eval_seed,
            deterministic=deterministic,
            checkpoint=checkpoint,
            task_metrics=task_metrics,
            conditions=conditions,
        )
        return self._write(lambda s: evaluations.add_evaluation(s, self._run_id_in(s, ref), columns, rows))

    def list_evaluations(self, ref: RunRef) -> list[Evaluation]:
        """A run's evaluations by step (then by order of storing)."""
        return self._read(lambda s: evaluations.list_evaluations(s, self._run_id_in(s, ref)))

    def episodes(self, evaluation: Evaluation | int) -> list[EpisodeResult]:
        """The per-episode rows of an evaluation, in episode order."""
        evaluation_id = evaluation.id if isinstance(evaluation, Evaluation) else evaluation
        return self._read(lambda s: evaluations.episodes(s, evaluation_id, url=self.url))

    # -- sweeps ---------------------------------------------------------------------------

    def create_sweep(
        self, name: str, spec: Mapping[str, Any], trials: Sequence[sweeps.NewTrialSpec] = ()
    ) -> Sweep:
        """Store sweep ``name`` (its ``spec``: plain data) with its first trials, each a new run
        (``trials``: point, seed, settings, and the run's create_run arguments), all or nothing."""
        name = sweeps.check_sweep_name(name)
        rows = self._trial_rows(trials)
        return self._write(lambda s: sweeps.create_sweep(s, name, spec, rows, self._rng, url=self.url))

    def add_sweep_trials(self, name: str, trials: Sequence[sweeps.NewTrialSpec]) -> Sweep:
        """Add trials to sweep ``name`` (as :meth:`create_sweep`), all or nothing."""
        rows = self._trial_rows(trials)
        return self._write(lambda s: sweeps.add_trials(s, name, rows, self._rng, url=self.url))

    @staticmethod
    def _trial_rows(trials: Sequence[sweeps.NewTrialSpec]) -> list[sweeps.NewTrial]:
        return [
            (point, seed, settings, runs.new_run_columns(**{"tags": (), "notes": "", "name": None, **run}))
            for point, seed, settings, run in trials
        ]

    def get_sweep(self, name: str) -> Sweep:
        """Sweep ``name`` with its trials and their runs."""
        return self._read(lambda s: sweeps.get_sweep(s, name, url=self.url))

    def list_sweeps(self) -> list[Sweep]:
        """Every sweep, in the order they were created."""
        return self._read(sweeps.list_sweeps)

    def record_trial_attempt(self, name: str, point: int, seed: int, *, error: str | None = None) -> None:
        """A worker starts a trial of sweep ``name`` (attempts + 1), or (``error``) its attempt failed."""
        self._write(lambda s: sweeps.record_attempt(s, name, point, seed, error, url=self.url))

    def request_sweep_stop(self, name: str, stop: bool = True) -> None:
        """Ask the running trials of sweep ``name`` to checkpoint and stop (they poll
        :meth:`sweep_stop_requested`); ``stop`` False clears the request."""
        self._write(lambda s: sweeps.request_stop(s, name, stop, url=self.url))

    def claim_sweep_driver(self, name: str) -> None:
        """Become the one process that runs sweep ``name``'s trials (its lease, renewed by
        :meth:`renew_sweep_driver`); SweepDrivenError while another live process does."""
        self._write(lambda s: sweeps.claim_driver(s, name, url=self.url))

    def renew_sweep_driver(self, name: str) -> None:
        """Renew this driver's lease of sweep ``name`` (SweepDrivenError if it was taken over)."""
        self._write(lambda s: sweeps.renew_driver(s, name, url=self.url))

    def release_sweep_driver(self, name: str) -> None:
        """Give up this process's lease of sweep ``name``."""
        self._write(lambda s: sweeps.release_driver(s, name, url=self.url))

    def sweep_stop_requested(self, name: str) -> bool:
        """Whether sweep ``name``'s trials were asked to stop."""
        return self._read(lambda s: sweeps.stop_requested(s, name, url=self.url))
