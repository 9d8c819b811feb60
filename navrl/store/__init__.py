"""Persistence of runs, configs, checkpoints, metrics and evaluations (knows nothing of pybullet).

Modules: ``store`` (the :class:`Store` facade: each method checks its arguments, then runs
one repository function in one transaction); the repositories, one per entity — ``runs``,
``metrics`` (and MetricLogger), ``checkpoints``, ``evaluations`` — functions of a SQLAlchemy
session that return the frozen records of ``records``; ``transactions`` (opening a store,
sessions, retries with backoff), ``engine`` (connections and error translation), ``urls``
(where the store is; the one SQLite URL parser), ``schema`` (Alembic versions), ``lease``
(who owns a running run), ``values`` (argument checks, JSON with non-finite floats),
``errors``, ``models`` (the ORM tables) and ``migrations/``.

``Store.open(url)`` opens a store; :func:`resolve_store_url` turns ``--store`` /
``$NAVRL_STORE`` / the default ``./navrl.db`` into a URL; :func:`upgrade` and
:func:`schema_status` back ``navrl db upgrade`` and ``navrl db current``.
"""

from navrl.store.errors import (
    CheckpointNotFoundError,
    ChecksumError,
    EvaluationNotFoundError,
    NotFoundError,
    RunNotFoundError,
    RunOwnedError,
    SchemaVersionError,
    StoreBusyError,
    StoreConflictError,
    StoreError,
    StoreFullError,
    StoreOpenError,
    StoreUnreachableError,
    StoreValueError,
)
from navrl.store.lease import LEASE_RENEW_S, LEASE_TIMEOUT_S
from navrl.store.metrics import MetricLogger
from navrl.store.records import (
    BlobInfo,
    Checkpoint,
    EpisodeResult,
    Evaluation,
    MetricSeries,
    Run,
    SchemaStatus,
    Sweep,
    SweepTrial,
)
from navrl.store.schema import SCHEMA_REVISION, schema_status, upgrade
from navrl.store.store import Store
from navrl.store.sweeps import SweepDrivenError, SweepNotFoundError
from navrl.store.urls import DEFAULT_STORE_PATH, STORE_ENV, display_url, resolve_store_url

__all__ = [
    "DEFAULT_STORE_PATH",
    "LEASE_RENEW_S",
    "LEASE_TIMEOUT_S",
    "SCHEMA_REVISION",
    "STORE_ENV",
    "BlobInfo",
    "Checkpoint",
    "CheckpointNotFoundError",
    "ChecksumError",
    "EpisodeResult",
    "Evaluation",
    "EvaluationNotFoundError",
    "MetricLogger",
    "MetricSeries",
    "NotFoundError",
    "Run",
    "RunNotFoundError",
    "RunOwnedError",
    "SchemaStatus",
    "SchemaVersionError",
    "Store",
    "StoreBusyError",
    "StoreConflictError",
    "StoreError",
    "StoreFullError",
    "StoreOpenError",
    "StoreUnreachableError",
    "StoreValueError",
    "Sweep",
    "SweepDrivenError",
    "SweepNotFoundError",
    "SweepTrial",
    "display_url",
    "resolve_store_url",
    "schema_status",
    "upgrade",
]
