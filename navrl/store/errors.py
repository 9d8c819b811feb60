"""The store's errors: each a NavrlError whose message says what to do."""

from __future__ import annotations

from navrl.errors import NavrlError


class StoreError(NavrlError):
    """The store cannot be opened, read or written; the message says what to do."""


class StoreOpenError(StoreError):
    """The store URL is malformed, its driver is missing, or the database cannot be reached."""


class SchemaVersionError(StoreError):
    """The database holds another schema version than this navrl, or is not a navrl store."""


class StoreBusyError(StoreError):
    """Another process held the write lock for longer than the store was willing to wait."""


class StoreUnreachableError(StoreError):
    """The database server did not answer, or dropped the connection (a restart, a network
    cut): a unit of work is tried again while the outage lasts (see :class:`Store`)."""


class StoreFullError(StoreError):
    """The disk (or the database server's) holding the store is full: nothing of the write was
    stored, and what was stored before is intact."""


class StoreConflictError(StoreError):
    """The write contradicts what is stored: a taken name, a duplicate row, a bad status change."""


class RunOwnedError(StoreConflictError):
    """A live process trains the run (it holds the run's lease); only that owner may change it."""


class StoreValueError(StoreError, ValueError):
    """An argument the store cannot hold: an unknown status, a negative step, a non-number."""


class NotFoundError(StoreError, LookupError):
    """No stored row matches what was asked for."""


class RunNotFoundError(NotFoundError):
    """No run has this id or name."""


class CheckpointNotFoundError(NotFoundError):
    """The run has no checkpoint that matches, or the checkpoint lacks the requested part."""


class EvaluationNotFoundError(NotFoundError):
    """No evaluation has this id."""


class ChecksumError(StoreError):
    """A checkpoint's bytes do not match the sha256 recorded when it was saved."""
