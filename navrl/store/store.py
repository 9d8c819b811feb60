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
import operator
import os
import random
import re
import secrets
import socket
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal, Self, TypeVar

import sqlalchemy as sa
from sqlalchemy import delete, event, exists, func, insert, select
from sqlalchemy.engine import Connection, Engine, make_url
from sqlalchemy.exc import ArgumentError, DBAPIError, IntegrityError, NoSuchModuleError, SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from navrl import __version__
from navrl.errors import NavrlError
from navrl.store import models
from navrl.store.models import (
    BLOB_PARTS,
    CHECKPOINT_KINDS,
    METRIC_KEY_LENGTH,
    NAME_LENGTH,
    OUTCOMES,
    RUN_STATUSES,
)

T = TypeVar("T")

#: The schema revision this navrl reads and writes: the head of ``migrations/versions``.
SCHEMA_REVISION = "0002"
#: Where the Alembic environment and revisions live (shipped inside the package).
MIGRATIONS_DIR = Path(__file__).with_name("migrations")

#: Environment variable that names the store when ``--store`` is not given.
STORE_ENV = "NAVRL_STORE"
#: The store when neither ``--store`` nor ``$NAVRL_STORE`` is given (in the working directory).
DEFAULT_STORE_PATH = "navrl.db"

#: The owner of a `running` run renews its lease (``Run.heartbeat_at``) at least this often...
LEASE_RENEW_S = 30.0
#: ...and a run whose lease has not been renewed for this long may be taken over: its owner
#: is taken for gone (a host that lost power, a process stopped with Ctrl-Z). On the owner's
#: own host a dead process id frees the run at once.
LEASE_TIMEOUT_S = 300.0

#: Connection execution option that marks a write transaction (BEGIN IMMEDIATE on SQLite).
_WRITE = "navrl_write"


# ---------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------


class StoreError(NavrlError):
    """The store cannot be opened, read or written; the message says what to do."""


class StoreOpenError(StoreError):
    """The store URL is malformed, its driver is missing, or the database cannot be reached."""


class SchemaVersionError(StoreError):
    """The database holds another schema version than this navrl, or is not a navrl store."""


class StoreBusyError(StoreError):
    """Another process held the write lock for longer than the store was willing to wait."""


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


# ---------------------------------------------------------------------------------------
# Where the store is
# ---------------------------------------------------------------------------------------


def resolve_store_url(store: str | None = None) -> str:
    """The store URL: ``store`` (``--store``), else ``$NAVRL_STORE``, else ``./navrl.db``.

    A value with ``://`` is a SQLAlchemy URL and is kept as given; anything else is a
    SQLite file path, made absolute (``:memory:`` is an in-memory database).
    """
    text = (store or os.environ.get(STORE_ENV) or DEFAULT_STORE_PATH).strip()
    if "://" in text:
        try:
            make_url(text)
        except (ArgumentError, ValueError):  # ValueError: a port that is not a number
            raise StoreOpenError(
                f"'{text}' is not a database URL; give one like sqlite:///path/to/navrl.db or "
                "postgresql://user@host/dbname, or a plain file path"
            ) from None
        return text
    if text == ":memory:":
        return "sqlite://"
    return f"sqlite:///{Path(text).expanduser().absolute()}"


def display_url(url: str) -> str:
    """``url`` with any password masked, for messages."""
    try:
        return make_url(url).render_as_string(hide_password=True)
    except (ArgumentError, ValueError):
        return url


def _sqlite_file(url: str) -> Path | None:
    """The database file of a SQLite URL; None for other backends and in-memory databases."""
    parsed = make_url(url)
    if parsed.get_backend_name() != "sqlite" or parsed.database in (None, "", ":memory:"):
        return None
    if parsed.query.get("mode") == "memory" or parsed.database.startswith("file:"):
        return None
    return Path(parsed.database)


# ---------------------------------------------------------------------------------------
# What callers get back
# ---------------------------------------------------------------------------------------

RunStatus = Literal["created", "running", "interrupted", "finished", "failed"]
CheckpointKind = Literal["periodic", "best", "final"]
BlobPart = Literal["state", "weights"]
Outcome = Literal["success", "collision", "timeout"]


@dataclass(frozen=True)
class Run:
    """A training run as stored (``config`` and ``tags`` are copies; changing them stores nothing)."""

    id: int
    name: str
    algo: str
    world: str
    status: RunStatus
    config: dict[str, Any]
    seed: int
    steps_done: int
    steps_planned: int
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    navrl_version: str
    host: str
    """Host of the process that last owned the run."""
    pid: int | None
    """Process id of that owner; a `running` run whose owner is gone was killed."""
    tags: tuple[str, ...]
    notes: str
    heartbeat_at: datetime | None = None
    """When the owner of a `running` run last renewed its lease."""
    damaged: str | None = None
    """What of this run's row could not be read back (its config is then empty), else None."""

    def owner_alive(self, *, timeout_s: float = LEASE_TIMEOUT_S) -> bool:
        """Whether a live process holds this `running` run's lease (this process included)."""
        return self.status == "running" and _lease_alive(
            self.host, self.pid, self.heartbeat_at, _now(), timeout_s
        )

    def owner(self) -> str:
        """The owner in words: ``process 123 on host-a``."""
        return f"process {self.pid} on {self.host}"


@dataclass(frozen=True)
class BlobInfo:
    """Size and digest of one stored part of a checkpoint."""

    size_bytes: int
    sha256: str


@dataclass(frozen=True)
class Checkpoint:
    """A checkpoint's metadata; its bytes come from :meth:`Store.load_checkpoint`."""

    id: int
    run_id: int
    step: int
    kind: CheckpointKind
    created_at: datetime
    eval_metrics: dict[str, Any] | None
    state: BlobInfo | None
    """The full resumable training state; None once pruned."""
    weights: BlobInfo | None
    """A weights-only snapshot, kept when the state is pruned; None if none was saved."""

    @property
    def resumable(self) -> bool:
        """Whether training can continue from this checkpoint."""
        return self.state is not None

    @property
    def size_bytes(self) -> int:
        return sum(part.size_bytes for part in (self.state, self.weights) if part is not None)


@dataclass(frozen=True)
class MetricSeries:
    """One metric of a run over steps, in step order."""

    run_id: int
    key: str
    steps: tuple[int, ...]
    values: tuple[float, ...]
    wall_times: tuple[float, ...]
    """Seconds since the Unix epoch when each value was logged."""

    def __len__(self) -> int:
        return len(self.steps)


@dataclass(frozen=True)
class EpisodeResult:
    """One evaluation episode."""

    seed: int
    outcome: Outcome
    episode_return: float
    steps: int
    path_length_m: float
    """Distance the robot travelled (m)."""
    optimal_distance_m: float | None = None
    """Shortest start-to-goal distance (m) SPL is measured against; None when unknown."""


@dataclass(frozen=True)
class Evaluation:
    """One evaluation of a run's policy: its protocol and results (episodes: :meth:`Store.episodes`)."""

    id: int
    run_id: int
    checkpoint_id: int | None
    step: int
    created_at: datetime
    world: str
    episodes: int
    eval_seed: int
    deterministic: bool
    success_rate: float
    collision_rate: float
    timeout_rate: float
    mean_return: float
    mean_steps: float
    mean_path_length_m: float
    spl: float
    navrl_version: str


SchemaState = Literal["current", "behind", "ahead", "unknown", "empty", "missing"]


@dataclass(frozen=True)
class SchemaStatus:
    """Which schema revision a database holds, against the one this navrl needs."""

    url: str
    revision: str | None
    head: str
    state: SchemaState
    """current (matches), behind (needs `navrl db upgrade`), ahead (made by a newer navrl),
    unknown (a revision navrl never made), empty (no tables yet), missing (a SQLite file that
    does not exist yet)."""

    def describe(self) -> str:
        where = display_url(self.url)
        if self.state == "current":
            return f"{where}: schema {self.revision} (current)"
        if self.state == "behind":
            return (
                f"{where}: schema {self.revision}, this navrl needs {self.head}; "
                f"run `navrl db upgrade --store {where}`"
            )
        if self.state == "ahead":
            return (
                f"{where}: schema {self.revision} is newer than this navrl knows ({self.head}); "
                "upgrade navrl to use this store"
            )
        if self.state == "unknown":
            return (
                f"{where}: schema {self.revision} is not one navrl ever made (this navrl's is "
                f"{self.head}); its alembic_version table was changed by hand: repair it"
            )
        what = "no such file" if self.state == "missing" else "no navrl tables"
        return (
            f"{where}: {what} yet; it gets schema {self.head} on first use, "
            f"or now with `navrl db upgrade --store {where}`"
        )


RunRef = int | str | Run
CheckpointRef = int | Checkpoint


# ---------------------------------------------------------------------------------------
# JSON with non-finite floats (JSON has no NaN or Infinity, PostgreSQL's JSON type refuses them)
# ---------------------------------------------------------------------------------------

_FLOAT_TAG = "$float"


def _encode_json(value: Any, path: str = "config") -> Any:
    if isinstance(value, bool) or value is None or isinstance(value, str | int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else {_FLOAT_TAG: repr(value)}
    if isinstance(value, Mapping):
        out = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise StoreValueError(f"{path}: key {key!r} is not a string; JSON keys must be strings")
            out[key] = _encode_json(item, f"{path}.{key}")
        return out
    if isinstance(value, list | tuple):
        return [_encode_json(item, f"{path}[{i}]") for i, item in enumerate(value)]
    raise StoreValueError(
        f"{path}: a {type(value).__name__} cannot be stored as JSON; use numbers, strings, "
        "booleans, lists and tables"
    )


def _decode_json(value: Any) -> Any:
    if isinstance(value, dict):
        if len(value) == 1 and _FLOAT_TAG in value:
            return float(value[_FLOAT_TAG])
        return {key: _decode_json(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_decode_json(item) for item in value]
    return value


# ---------------------------------------------------------------------------------------
# Engine, SQLite connection set-up, error translation
# ---------------------------------------------------------------------------------------


def _install_sqlite_hooks(engine: Engine, *, busy_timeout_s: float, foreign_keys: bool) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # Hand BEGIN over to the "begin" hook below (the sqlite3 module's own implicit BEGIN
        # is always DEFERRED, and it skips BEGIN before SELECT and DDL).
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            # Wait this long for another process's lock instead of failing at once with
            # "database is locked". Set first, so the statements below wait as well.
            cursor.execute(f"PRAGMA busy_timeout = {round(busy_timeout_s * 1000)}")
            # Write-ahead log: readers never block the writer nor the writer readers, so
            # many processes can share one file; a crash mid-write leaves the last commit
            # intact (uncommitted pages in the log are ignored on recovery).
            cursor.execute("PRAGMA journal_mode = WAL")
            # In WAL mode NORMAL syncs at checkpoints instead of every commit: a killed
            # process loses nothing it committed and the file is never corrupted; only an
            # OS crash or power cut may drop the last commits. FULL costs an fsync per write.
            cursor.execute("PRAGMA synchronous = NORMAL")
            # SQLite enforces foreign keys only when asked, per connection; deleting a run
            # relies on them to cascade to its checkpoints, metrics and evaluations.
            # Migrations turn them off: SQLite alters a table by rebuilding it, and dropping
            # the old table would cascade-delete every child row. They check the keys with
            # PRAGMA foreign_key_check before committing instead.
            cursor.execute(f"PRAGMA foreign_keys = {'ON' if foreign_keys else 'OFF'}")
        finally:
            cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection: Connection) -> None:
        # A write takes the write lock at BEGIN, waiting busy_timeout for it. A deferred
        # transaction that has read and then writes cannot wait: it fails with SQLITE_BUSY.
        write = connection.get_execution_options().get(_WRITE, False)
        connection.exec_driver_sql("BEGIN IMMEDIATE" if write else "BEGIN")


#: The pip package of a database driver module, where the two names differ.
_DRIVER_PACKAGES = {
    "MySQLdb": "mysqlclient",
    "pymysql": "PyMySQL",
    "psycopg": "'psycopg[binary]'",
    "psycopg2": "psycopg2-binary",
    "cx_Oracle": "cx-Oracle",
    "pyodbc": "pyodbc",
}


def _create_engine(url: str, *, busy_timeout_s: float, foreign_keys: bool = True) -> Engine:
    where = display_url(url)
    try:
        engine = sa.create_engine(url)
    except NoSuchModuleError:
        raise StoreOpenError(
            f"cannot open store {where}: unknown database kind '{make_url(url).drivername}'; "
            "use a SQLAlchemy URL such as sqlite:///navrl.db or postgresql://user@host/db"
        ) from None
    except ImportError as exc:
        package = _DRIVER_PACKAGES.get((exc.name or "").split(".")[0], exc.name or "the driver")
        raise StoreOpenError(
            f"cannot open store {where}: its database driver is not installed ({exc}); "
            f"install it into navrl's environment (pip install {package})"
        ) from None
    except ArgumentError as exc:
        raise StoreOpenError(f"cannot open store {where}: {exc}; check the URL") from None
    if engine.dialect.name == "sqlite":
        _install_sqlite_hooks(engine, busy_timeout_s=busy_timeout_s, foreign_keys=foreign_keys)
    return engine


#: SQLSTATEs worth retrying: serialization failure, deadlock detected, lock not available.
_TRANSIENT_SQLSTATES = frozenset({"40001", "40P01", "55P03"})
_SQLITE_BUSY, _SQLITE_LOCKED = 5, 6


def _is_transient(exc: DBAPIError) -> bool:
    """Whether ``exc`` means "another transaction holds a lock; try again"."""
    orig = exc.orig
    code = getattr(orig, "sqlite_errorcode", None)
    if code is not None:
        return code & 0xFF in (_SQLITE_BUSY, _SQLITE_LOCKED)  # extended codes keep the base in the low byte
    state = getattr(orig, "sqlstate", None) or getattr(orig, "pgcode", None)
    return state in _TRANSIENT_SQLSTATES or "database is locked" in str(orig)


def _translate(exc: SQLAlchemyError, url: str) -> StoreError:
    """A navrl error for a database error, without the SQL statement and its parameters."""
    where = display_url(url)
    if isinstance(exc, DBAPIError):
        reason = str(exc.orig).strip() or type(exc.orig).__name__
        if _is_transient(exc):
            return StoreBusyError(f"store {where} is locked by another process ({reason})")
        if isinstance(exc, IntegrityError):
            return StoreConflictError(
                f"store {where} refused a write ({reason}); nothing was written: another process may "
                "have written the same row at the same moment, try again"
            )
        return StoreError(
            f"store {where}: database error: {reason}; check the store URL and that the database "
            f"is reachable and writable (`navrl db current --store {where}`)"
        )
    return StoreError(f"store {where}: {exc}")


def _open_error(exc: SQLAlchemyError, url: str) -> StoreOpenError:
    reason = str(exc.orig).strip() if isinstance(exc, DBAPIError) else str(exc)
    path = _sqlite_file(url)
    if path is None:
        hint = "check the URL, that the database server is up and that you may connect"
    elif path.is_dir():
        reason, hint = f"{path} is a directory", "give the path of a file"
    elif not path.parent.is_dir():
        reason, hint = f"directory {path.parent} does not exist", "create it first"
    elif "not a database" in reason or "malformed" in reason:
        size = path.stat().st_size if path.exists() else 0
        if 0 < size < 100 or "malformed" in reason:  # shorter than a SQLite header, or broken inside
            reason = f"{reason} ({path} is damaged: truncated or overwritten, {size:,} bytes)"
            hint = "restore it from a backup"
        else:
            hint = "give the path of a navrl store or of a new file"
    else:
        hint = "check that the file and its directory are readable and writable"
    return StoreOpenError(
        f"cannot open store {display_url(url)}: {reason}; {hint}, or choose another store with "
        f"--store or ${STORE_ENV}"
    )


# ---------------------------------------------------------------------------------------
# Schema version and migrations
# ---------------------------------------------------------------------------------------


def alembic_config(connection: Connection | None = None, url: str | None = None) -> Any:
    """An Alembic ``Config`` for navrl's migrations, bound to an open connection or a URL.

    The package ships no alembic.ini; a developer adds a revision with
    ``alembic.command.revision(alembic_config(url="sqlite:///dev.db"), "message", autogenerate=True)``.
    """
    from alembic.config import Config  # imported here: opening a current store never needs alembic

    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    if url is not None:
        config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    config.attributes["connection"] = connection
    return config


def _known_revisions() -> set[str]:
    from alembic.script import ScriptDirectory

    return {script.revision for script in ScriptDirectory.from_config(alembic_config()).walk_revisions()}


def _schema_status(connection: Connection, url: str) -> SchemaStatus:
    inspector = sa.inspect(connection)
    tables = set(inspector.get_table_names())
    revisions = []
    if "alembic_version" in tables:
        revisions = connection.execute(sa.text("SELECT version_num FROM alembic_version")).scalars().all()
    if not revisions:
        if tables - {"alembic_version"}:
            raise SchemaVersionError(
                f"{display_url(url)} holds tables ({', '.join(sorted(tables))}) but no navrl schema "
                f"version: it is not a navrl store; choose another store with --store or ${STORE_ENV}"
            )
        return SchemaStatus(url, None, SCHEMA_REVISION, "empty")
    if len(revisions) > 1:
        raise SchemaVersionError(
            f"{display_url(url)} records several schema versions ({', '.join(revisions)}); "
            "it was migrated by hand: repair its alembic_version table"
        )
    revision = revisions[0]
    if revision == SCHEMA_REVISION:
        return SchemaStatus(url, revision, SCHEMA_REVISION, "current")
    if revision in _known_revisions():
        return SchemaStatus(url, revision, SCHEMA_REVISION, "behind")
    newer = revision.isdigit() and SCHEMA_REVISION.isdigit() and int(revision) > int(SCHEMA_REVISION)
    return SchemaStatus(url, revision, SCHEMA_REVISION, "ahead" if newer else "unknown")


def schema_status(url: str | None = None, *, busy_timeout_s: float = 10.0) -> SchemaStatus:
    """The schema revision of the store at ``url`` (resolved as :func:`resolve_store_url`).

    Reads only; a SQLite file that does not exist is reported as ``missing``, not created.
    """
    url = resolve_store_url(url)
    path = _sqlite_file(url)
    if path is not None and not path.exists() and path.parent.is_dir():
        return SchemaStatus(url, None, SCHEMA_REVISION, "missing")
    engine = _create_engine(url, busy_timeout_s=busy_timeout_s)
    try:
        with engine.connect() as connection:
            return _schema_status(connection, url)
    except SQLAlchemyError as exc:
        raise _open_error(exc, url) from None
    finally:
        engine.dispose()


def upgrade(url: str | None = None, *, busy_timeout_s: float = 30.0) -> tuple[SchemaStatus, SchemaStatus]:
    """Bring the store at ``url`` to this navrl's schema; returns (before, after).

    One transaction that holds the write lock: concurrent upgrades and writers wait, and a
    failed migration leaves the store as it was.
    """
    url = resolve_store_url(url)
    engine = _create_engine(url, busy_timeout_s=busy_timeout_s, foreign_keys=False)
    try:
        return _migrate(engine, url)
    except SQLAlchemyError as exc:
        raise _open_error(exc, url) from None
    finally:
        engine.dispose()


def _migrate(engine: Engine, url: str) -> tuple[SchemaStatus, SchemaStatus]:
    from alembic import command  # imported here: only migrations need alembic's machinery

    with engine.execution_options(**{_WRITE: True}).connect() as connection, connection.begin():
        before = _schema_status(connection, url)  # under the lock: another process may have upgraded
        if before.state in ("ahead", "unknown"):
            raise SchemaVersionError(before.describe())
        if before.state != "current":
            command.upgrade(alembic_config(connection), SCHEMA_REVISION)
            _check_foreign_keys(connection, url)
        after = _schema_status(connection, url)
    return before, after


def _check_foreign_keys(connection: Connection, url: str) -> None:
    """Refuse to commit a migration that left dangling references (SQLite ran it without FK checks)."""
    if connection.dialect.name != "sqlite":
        return  # other backends checked every statement
    broken = connection.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
    if broken:
        raise SchemaVersionError(
            f"upgrading {display_url(url)} would leave {len(broken)} broken references "
            f"(first: {tuple(broken[0])}); nothing was changed — report this as a navrl bug"
        )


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
_NAME_RE = re.compile(rf"[A-Za-z0-9][A-Za-z0-9._-]{{0,{NAME_LENGTH - 1}}}")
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


def _now() -> datetime:
    return datetime.now(UTC)


def _lease_alive(
    host: str, pid: int | None, heartbeat_at: datetime | None, now: datetime, timeout_s: float
) -> bool:
    """Whether the lease of the owner (host, pid), last renewed at ``heartbeat_at``, still holds.

    A lease not renewed for ``timeout_s`` has lapsed. On this host the owner's process must
    also exist (kill -9 frees a run at once); on another host the heartbeat is all there is."""
    if heartbeat_at is not None and (now - heartbeat_at).total_seconds() >= timeout_s:
        return False
    if host != socket.gethostname():
        return heartbeat_at is not None
    if pid is None:
        return False
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError, ValueError):
        return False
    except PermissionError:  # it exists, owned by another user
        return True
    return True


def _is_me(row: models.Run) -> bool:
    return row.host == socket.gethostname() and row.pid == os.getpid()


def owned_elsewhere(run: Run | models.Run, doing: str) -> str | None:
    """Why ``doing`` must be refused to ``run`` — another live process trains it (the message
    names that owner) — or None."""
    if run.status != "running" or (run.host == socket.gethostname() and run.pid == os.getpid()):
        return None
    now = _now()
    if not _lease_alive(run.host, run.pid, run.heartbeat_at, now, LEASE_TIMEOUT_S):
        return None
    beat = "" if run.heartbeat_at is None else f", alive {(now - run.heartbeat_at).total_seconds():.0f} s ago"
    return (
        f"run {run.id} ({run.name}) is being trained by process {run.pid} on {run.host}{beat}; "
        f"cannot {doing} it: stop that process first (Ctrl-C), or wait for it to finish"
    )


def _check_owner(row: models.Run, doing: str) -> None:
    """Refuse ``doing`` to a run that another live process trains (RunOwnedError)."""
    message = owned_elsewhere(row, doing)
    if message is not None:
        raise RunOwnedError(message)


def _as_int(value: Any, what: str, *, minimum: int | None = 0) -> int:
    if isinstance(value, bool):
        raise StoreValueError(f"{what} must be an integer, got {value!r}")
    try:
        number = operator.index(value)
    except TypeError:
        raise StoreValueError(f"{what} must be an integer, got {value!r}") from None
    if minimum is not None and number < minimum:
        raise StoreValueError(f"{what} must be >= {minimum}, got {number}")
    return number


def _as_finite(value: Any, what: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise StoreValueError(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise StoreValueError(f"{what} must be finite, got {number}")
    return number


def _as_text(value: Any, what: str, max_length: int) -> str:
    if not isinstance(value, str) or not value.strip():
        raise StoreValueError(f"{what} must be a non-empty string, got {value!r}")
    if len(value) > max_length:
        raise StoreValueError(f"{what} must be at most {max_length} characters, got {len(value)}")
    return value


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name) or name.isdigit():
        raise StoreValueError(
            f"run name {name!r}: use letters, digits, '.', '_' and '-' (at most {NAME_LENGTH}), "
            "starting with a letter or digit, and not only digits (those are run ids)"
        )
    return name


def _check_choice(value: Any, choices: tuple[str, ...], what: str) -> str:
    if value not in choices:
        raise StoreValueError(f"{what} must be one of {', '.join(choices)}; got {value!r}")
    return value


def _as_bytes(data: Any, what: str) -> bytes:
    if isinstance(data, bytes):
        return data
    if isinstance(data, bytearray | memoryview):
        return bytes(data)
    raise StoreValueError(f"{what} must be bytes (e.g. a torch.save buffer), got {type(data).__name__}")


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
