"""The checkpoints repository: blobs with their sha256, pruning, the best and latest ones.

The functions that take a session work in the caller's transaction (the :class:`Store`
facade opens one per public call) and return frozen :class:`Checkpoint` records;
:func:`new_checkpoint` checks and hashes a checkpoint before its transaction begins, and
:func:`verified_part` checks loaded bytes after it ends.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from typing import Any

from sqlalchemy import delete, exists, insert, select
from sqlalchemy.orm import Session

from navrl.store import models
from navrl.store.errors import (
    CheckpointNotFoundError,
    ChecksumError,
    StoreConflictError,
    StoreValueError,
)
from navrl.store.lease import _now
from navrl.store.models import (
    CHECKPOINT_KINDS,
)
from navrl.store.records import (
    BlobInfo,
    BlobPart,
    Checkpoint,
    CheckpointKind,
    CheckpointRef,
)
from navrl.store.urls import display_url
from navrl.store.values import (
    _as_bytes,
    _as_int,
    _check_choice,
    _decode_json,
    _encode_json,
)


def _checkpoint_id(ref: CheckpointRef) -> int:
    return ref.id if isinstance(ref, Checkpoint) else _as_int(ref, "checkpoint id")


def _check_step_free(session: Session, run_id: int, kind: str, step: int) -> None:
    """Refuse a second checkpoint of one kind at one step of a run (StoreConflictError)."""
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


def _checkpoints(session: Session, rows: Sequence[models.Checkpoint]) -> list[Checkpoint]:
    infos = _blob_infos(session, [row.id for row in rows])
    return [
        Checkpoint(
            id=row.id,
            run_id=row.run_id,
            step=row.step,
            kind=row.kind,  # type: ignore[arg-type]  # the CHECK constraint keeps it a CheckpointKind
            created_at=row.created_at,
            eval_metrics=None if not isinstance(row.eval_metrics, dict) else _decode_json(row.eval_metrics),
            state=infos.get(row.id, {}).get("state"),
            weights=infos.get(row.id, {}).get("weights"),
        )
        for row in rows
    ]


def new_checkpoint(
    *,
    step: int,
    state: bytes | None,
    weights: bytes | None,
    kind: CheckpointKind,
    eval_metrics: Mapping[str, Any] | None,
    keep_periodic: int | None,
) -> tuple[dict[str, Any], list[dict[str, Any]], int | None]:
    """The checked arguments of :meth:`Store.save_checkpoint`: the checkpoint's columns, its
    blob rows with their sizes and sha256, and ``keep_periodic``."""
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
    blobs = [
        {"part": part, "size_bytes": len(data), "sha256": hashlib.sha256(data).hexdigest(), "data": data}
        for part, data in parts.items()
    ]
    return {"step": step, "kind": kind, "eval_metrics": metrics}, blobs, keep_periodic


def save_checkpoint(
    session: Session,
    run_id: int,
    columns: Mapping[str, Any],
    blobs: Sequence[Mapping[str, Any]],
    *,
    keep_periodic: int | None,
) -> Checkpoint:
    """Insert a checkpoint of run ``run_id`` from :func:`new_checkpoint`, pruning the run's
    periodic states beyond ``keep_periodic`` where given."""
    _check_step_free(session, run_id, columns["kind"], columns["step"])
    row = models.Checkpoint(run_id=run_id, created_at=_now(), **columns)
    session.add(row)
    session.flush()
    session.execute(
        insert(models.CheckpointBlob.__table__), [{"checkpoint_id": row.id, **blob} for blob in blobs]
    )
    if keep_periodic is not None:
        prune(session, run_id, keep_periodic)
    return _checkpoints(session, [row])[0]


PINNED_BY = ("init", "checkpoint_id")
"""Where a run's config names the checkpoint it starts from (fine-tuning pins one)."""


def prune(session: Session, run_id: int, keep: int) -> int:
    """Drop the state of all but the ``keep`` newest periodic checkpoints of a run (a checkpoint
    left with no weights goes entirely); returns how many states were dropped. A checkpoint
    that another run starts from keeps its state until that run has a resumable checkpoint
    of its own: until then it is what that run trains from."""
    blob, checkpoint = models.CheckpointBlob, models.Checkpoint
    old = session.scalars(
        select(checkpoint.id)
        .join(blob, (blob.checkpoint_id == checkpoint.id) & (blob.part == "state"))
        .where(checkpoint.run_id == run_id, checkpoint.kind == "periodic")
        .order_by(checkpoint.step.desc(), checkpoint.id.desc())
        .offset(keep)
    ).all()
    old = sorted(set(old) - {pinned for _, pinned in waiting_on(session, old)})
    if not old:
        return 0
    session.execute(delete(blob).where(blob.checkpoint_id.in_(old), blob.part == "state"))
    # A checkpoint with nothing left (no weights snapshot) goes entirely.
    session.execute(
        delete(checkpoint).where(checkpoint.id.in_(old), ~exists().where(blob.checkpoint_id == checkpoint.id))
    )
    return len(old)


def waiting_on(session: Session, checkpoint_ids: Sequence[int]) -> list[tuple[int, int]]:
    """(run id, checkpoint id) of each run that starts from one of ``checkpoint_ids`` and still
    needs it: one with no resumable checkpoint of its own (it has not trained, or was
    stopped before its first)."""
    if not checkpoint_ids:
        return []
    run, checkpoint, blob = models.Run, models.Checkpoint, models.CheckpointBlob
    pinned = run.config[PINNED_BY].as_integer()
    own_state = (
        exists()
        .where(checkpoint.run_id == run.id)
        .where(exists().where(blob.checkpoint_id == checkpoint.id, blob.part == "state"))
    )
    query = select(run.id, pinned).where(pinned.in_(checkpoint_ids), ~own_state).order_by(run.id)
    return [(run_id, checkpoint_id) for run_id, checkpoint_id in session.execute(query)]


def runs_waiting_on(session: Session, run_id: int) -> list[int]:
    """The ids of the runs :func:`waiting_on` a checkpoint of run ``run_id``."""
    ids = session.scalars(select(models.Checkpoint.id).where(models.Checkpoint.run_id == run_id)).all()
    return sorted({child for child, _ in waiting_on(session, ids)})


def list_checkpoints(session: Session, run_id: int) -> list[Checkpoint]:
    """A run's checkpoints by step (then by save order)."""
    query = (
        select(models.Checkpoint)
        .where(models.Checkpoint.run_id == run_id)
        .order_by(models.Checkpoint.step, models.Checkpoint.id)
    )
    return _checkpoints(session, session.scalars(query).all())


def _one_checkpoint(session: Session, run_id: int, *conditions: Any) -> Checkpoint | None:
    query = (
        select(models.Checkpoint)
        .where(models.Checkpoint.run_id == run_id, *conditions)
        .order_by(models.Checkpoint.step.desc(), models.Checkpoint.id.desc())
        .limit(1)
    )
    row = session.scalar(query)
    return None if row is None else _checkpoints(session, [row])[0]


def latest_checkpoint(session: Session, run_id: int, *, resumable: bool) -> Checkpoint | None:
    """A run's checkpoint with the highest step (one with a full state, when ``resumable``)."""
    if not resumable:
        return _one_checkpoint(session, run_id)
    has_state = exists().where(
        models.CheckpointBlob.checkpoint_id == models.Checkpoint.id, models.CheckpointBlob.part == "state"
    )
    return _one_checkpoint(session, run_id, has_state)


def best_checkpoint(session: Session, run_id: int) -> Checkpoint | None:
    """A run's newest 'best' checkpoint."""
    return _one_checkpoint(session, run_id, models.Checkpoint.kind == "best")


def get_checkpoint(session: Session, checkpoint_id: int, *, url: str) -> Checkpoint:
    """The checkpoint with this id in store ``url`` (CheckpointNotFoundError names it)."""
    row = session.get(models.Checkpoint, _as_int(checkpoint_id, "checkpoint id"))
    if row is None:
        raise CheckpointNotFoundError(f"no checkpoint {checkpoint_id} in store {display_url(url)}")
    return _checkpoints(session, [row])[0]


def stored_part(
    session: Session, checkpoint_id: int, part: BlobPart
) -> tuple[models.Checkpoint | None, tuple[Any, ...] | None]:
    """A checkpoint's row and the stored (bytes, size, sha256) of one of its parts; None for
    either that is not there."""
    row = session.get(models.Checkpoint, checkpoint_id)
    blob = models.CheckpointBlob
    stored = session.execute(
        select(blob.data, blob.size_bytes, blob.sha256).where(
            blob.checkpoint_id == checkpoint_id, blob.part == part
        )
    ).first()
    return row, None if stored is None else tuple(stored)


def verified_part(
    checkpoint_id: int,
    part: BlobPart,
    row: models.Checkpoint | None,
    stored: tuple[Any, ...] | None,
    *,
    url: str,
) -> bytes:
    """The bytes :func:`stored_part` read, once their size and sha256 match the recorded ones;
    raises when the checkpoint or the part is missing, or the bytes are corrupt."""
    if row is None:
        raise CheckpointNotFoundError(f"no checkpoint {checkpoint_id} in store {display_url(url)}")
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
