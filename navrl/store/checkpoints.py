"""The store's checkpoints: blobs with their sha256, pruning, the best and latest ones."""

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
    BLOB_PARTS,
    CHECKPOINT_KINDS,
)
from navrl.store.records import (
    BlobInfo,
    BlobPart,
    Checkpoint,
    CheckpointKind,
    CheckpointRef,
    RunRef,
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


class CheckpointStore:
    """Store methods for checkpoints (a part of :class:`navrl.store.Store`)."""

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
            _check_step_free(session, run_id, kind, step)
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
