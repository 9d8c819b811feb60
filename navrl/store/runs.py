"""The runs repository: create, find, list, change status (the lease), rename, rewind, delete.

Each function works in the session of the caller's transaction (the :class:`Store` facade
opens one per public call) and returns frozen :class:`Run` records; :func:`new_run_columns`
and :func:`run_changes` check a caller's values before that transaction begins.
"""

from __future__ import annotations

import difflib
import os
import random
import secrets
import socket
from collections.abc import Iterable, Mapping
from typing import Any

from sqlalchemy import and_, delete, select, true
from sqlalchemy.orm import Session

from navrl import __version__
from navrl.store import models
from navrl.store.errors import (
    RunNotFoundError,
    RunOwnedError,
    StoreConflictError,
    StoreValueError,
)
from navrl.store.lease import _check_owner, _is_me, _me, _now
from navrl.store.records import (
    Run,
    RunRef,
    RunStatus,
)
from navrl.store.urls import display_url
from navrl.store.values import (
    _as_int,
    _as_text,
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


def run_row(session: Session, ref: RunRef, *, url: str, lock: bool = False) -> models.Run:
    """The row of ``ref`` in store ``url`` (RunNotFoundError names it); ``lock`` holds it
    (SELECT ... FOR UPDATE on PostgreSQL; a SQLite write transaction holds the whole database
    already) until the transaction ends."""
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
        raise RunNotFoundError(no_run_message(session, ref, url=url))
    return row


def no_run_message(session: Session, ref: RunRef, *, url: str) -> str:
    """Why ``ref`` names no run of store ``url``, with the closest name when there is one."""
    shown = ref.id if isinstance(ref, Run) else ref
    message = f"no run {shown!r} in store {display_url(url)}"
    if isinstance(ref, str) and not ref.strip().isdigit():
        names = session.scalars(select(models.Run.name)).all()
        close = difflib.get_close_matches(ref.strip(), names, n=1)
        if close:
            return f"{message}; did you mean '{close[0]}'?"
    return f"{message}; `navrl runs list` shows the runs it holds"


def _generate_name(session: Session, run_id: int, rng: random.Random) -> str:
    for _ in range(100):
        name = f"{rng.choice(_ADJECTIVES)}-{rng.choice(_NOUNS)}-{run_id}"
        if session.scalar(select(models.Run.id).where(models.Run.name == name)) is None:
            return name
    return f"run-{run_id}-{secrets.token_hex(4)}"  # every pair taken for this id: a user's doing


def _check_name_free(session: Session, name: str, *, run_id: int | None = None) -> None:
    holder = session.scalar(select(models.Run.id).where(models.Run.name == name))
    if holder is not None and holder != run_id:
        raise StoreConflictError(
            f"a run named '{name}' already exists (run {holder}); choose another name, "
            "or give none to get a generated one"
        )


def _check_tags(tags: Iterable[str]) -> list[str]:
    if isinstance(tags, str):
        raise StoreValueError(f"tags must be a list of strings, got the string {tags!r}")
    tag_list = list(tags)
    for tag in tag_list:
        _as_text(tag, "a tag", 64)
    return list(dict.fromkeys(tag_list))


def _check_notes(notes: Any) -> str:
    if not isinstance(notes, str):
        raise StoreValueError(f"notes must be a string, got {notes!r}")
    return notes


def new_run_columns(
    *,
    algo: str,
    world: str,
    config: Mapping[str, Any],
    seed: int,
    steps_planned: int,
    name: str | None,
    tags: Iterable[str],
    notes: str,
) -> dict[str, Any]:
    """The checked columns of a run to create (:meth:`Store.create_run`), owned by this
    process; ``name`` None when one is to be generated."""
    algo = _as_text(algo, "algo", 32)
    world = _as_text(world, "world", 256)
    seed = _as_int(seed, "seed", minimum=None)
    steps_planned = _as_int(steps_planned, "steps_planned")
    if name is not None:
        name = _check_name(name)
    tag_list = _check_tags(tags)
    notes = _check_notes(notes)
    if not isinstance(config, Mapping):
        raise StoreValueError(f"config must be a table of settings, got {type(config).__name__}")
    encoded = _encode_json(config)
    return {
        "name": name,
        "algo": algo,
        "world": world,
        "config": encoded,
        "seed": seed,
        "steps_planned": steps_planned,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "tags": tag_list,
        "notes": notes,
    }


def create_run(session: Session, columns: Mapping[str, Any], rng: random.Random) -> Run:
    """Insert a run with status ``created`` from :func:`new_run_columns`; a missing name is
    generated (drawn from ``rng``) once the id is known."""
    name = columns["name"]
    if name is not None:
        _check_name_free(session, name)
    row = models.Run(
        **{**columns, "name": name or f"~pending-{secrets.token_hex(8)}"},
        status="created",
        steps_done=0,
        created_at=_now(),
        started_at=None,
        finished_at=None,
        navrl_version=__version__,
    )
    session.add(row)
    session.flush()  # assigns the id a generated name ends with
    if name is None:
        row.name = _generate_name(session, row.id, rng)
        session.flush()
    return _run_dc(row)


def get_run(session: Session, ref: RunRef, *, url: str) -> Run:
    """The run ``ref`` names (its id, as an int or digits, its name, or its record)."""
    return _run_dc(run_row(session, ref, url=url))


def list_runs(
    session: Session, *, status: str | None, algo: str | None, world: str | None, tag: str | None
) -> list[Run]:
    """Runs in id order, only those with the given status, algorithm, world and tag."""
    query = select(models.Run).order_by(models.Run.id)
    for column, wanted in (
        (models.Run.status, status),
        (models.Run.algo, algo),
        (models.Run.world, world),
    ):
        if wanted is not None:
            query = query.where(column == wanted)
    runs = [_run_dc(row) for row in session.scalars(query)]
    return [run for run in runs if tag is None or tag in run.tags]  # JSON containment is not portable SQL


def update_status(
    session: Session, ref: RunRef, status: RunStatus, *, steps_done: int | None, url: str
) -> Run:
    """Move a run to ``status`` if that change is allowed and this process may make it
    (:meth:`Store.update_status`)."""
    row = run_row(session, ref, url=url, lock=True)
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
        row.host, row.pid = _me()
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


def heartbeat(session: Session, ref: RunRef, *, url: str) -> Run:
    """Renew this process's lease on a `running` run (RunOwnedError when it is not ours)."""
    row = run_row(session, ref, url=url, lock=True)
    if row.status != "running" or not _is_me(row):
        raise RunOwnedError(
            f"run {row.id} ({row.name}) is no longer trained by this process: it is "
            f"{row.status}, last owned by process {row.pid} on {row.host}"
        )
    row.heartbeat_at = _now()
    return _run_dc(row)


def run_changes(
    *,
    steps_done: int | None,
    steps_planned: int | None,
    name: str | None,
    tags: Iterable[str] | None,
    notes: str | None,
) -> dict[str, Any]:
    """The checked changes of :meth:`Store.update_run`: the given columns only."""
    changes: dict[str, Any] = {}
    if steps_done is not None:
        changes["steps_done"] = _as_int(steps_done, "steps_done")
    if steps_planned is not None:
        changes["steps_planned"] = _as_int(steps_planned, "steps_planned")
    if name is not None:
        changes["name"] = _check_name(name)
    if tags is not None:
        changes["tags"] = _check_tags(tags)
    if notes is not None:
        changes["notes"] = _check_notes(notes)
    return changes


def update_run(session: Session, ref: RunRef, changes: Mapping[str, Any], *, url: str) -> Run:
    """Apply :func:`run_changes` to a run."""
    row = run_row(session, ref, url=url, lock=True)
    _check_owner(row, "change")
    if "name" in changes:
        _check_name_free(session, changes["name"], run_id=row.id)
    for column, value in changes.items():
        setattr(row, column, value)
    return _run_dc(row)


def replan_run(session: Session, ref: RunRef, steps: int, *, url: str) -> Run:
    """A new plan for a run (`navrl resume --steps`): its planned steps and its stored
    ``train.steps`` setting, which `runs show` and `compare --where` read (only a run's creation
    reads it, so nothing trains differently)."""
    steps = _as_int(steps, "steps_planned", minimum=1)
    row = run_row(session, ref, url=url, lock=True)
    _check_owner(row, "change")
    row.steps_planned = steps
    train = row.config.get("train") if isinstance(row.config, dict) else None
    if isinstance(train, dict) and "steps" in train:
        row.config = {**row.config, "train": {**train, "steps": steps}}
    return _run_dc(row)


def delete_run(session: Session, ref: RunRef, *, url: str) -> Run:
    """Delete a run with its checkpoints, metrics and evaluations; returns what it was."""
    row = run_row(session, ref, url=url, lock=True)
    _check_owner(row, "delete")
    gone = _run_dc(row)
    # The database cascades to every child table (ON DELETE CASCADE): one statement,
    # however many metric rows the run has.
    session.execute(delete(models.Run).where(models.Run.id == row.id))
    return gone


def rewind(session: Session, ref: RunRef, step: int, *, url: str, trainer_seeds_from: int | None) -> Run:
    """Delete what a run's training recorded after ``step`` — its metrics, checkpoints and
    evaluations (with ``trainer_seeds_from``: only those of eval seeds from it, the trainer's
    own; a user's evaluations stay) —; its steps done become ``step`` (-1: everything, step 0's
    records too, and 0 steps done)."""
    row = run_row(session, ref, url=url, lock=True)
    _check_owner(row, "rewind")
    trainers = true() if trainer_seeds_from is None else models.Evaluation.eval_seed >= trainer_seeds_from
    for table, condition in (
        (models.Metric, models.Metric.step > step),
        (models.Evaluation, and_(models.Evaluation.step > step, trainers)),
        (models.Checkpoint, models.Checkpoint.step > step),
    ):
        session.execute(delete(table).where(table.run_id == row.id, condition))
    row.steps_done = max(step, 0)
    return _run_dc(row)
