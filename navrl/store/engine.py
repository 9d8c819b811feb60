"""Engines: SQLite connection settings (WAL, busy timeout, BEGIN IMMEDIATE for writes), missing
drivers, and database errors translated into one-line store errors."""

from __future__ import annotations

import shutil
from typing import Any

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.engine import Connection, Engine, make_url
from sqlalchemy.exc import (
    ArgumentError,
    DBAPIError,
    IntegrityError,
    NoSuchModuleError,
    OperationalError,
    SQLAlchemyError,
)

from navrl.errors import first_line
from navrl.store.errors import (
    StoreBusyError,
    StoreConflictError,
    StoreError,
    StoreFullError,
    StoreOpenError,
    StoreUnreachableError,
)
from navrl.store.urls import STORE_ENV, display_url, is_sqlite, read_only_url, sqlite_path

#: Connection execution option that marks a write transaction (BEGIN IMMEDIATE on SQLite).
_WRITE = "navrl_write"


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
            # A deleted row's pages go back to the file's free list for later writes. This
            # SQLite build overwrites them with zeros first (secure_delete), which writes every
            # page of a deleted checkpoint once more: deleting runs on a full disk failed, and
            # refilled it once there was room. Reclaiming the space: `navrl db vacuum`.
            cursor.execute("PRAGMA secure_delete = OFF")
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
        # A server's pooled connections may have been dropped (a restart, an idle timeout): test
        # each before use and replace a dead one, instead of failing the next write with it.
        # A store file in a folder this process cannot write is read as it is (read_only_url).
        if is_sqlite(url):
            engine = sa.create_engine(read_only_url(url))
        else:
            engine = sa.create_engine(url, pool_pre_ping=True)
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


#: SQLite's "database or disk is full"; PostgreSQL's disk_full class (53100) and out of memory.
_SQLITE_FULL, _FULL_SQLSTATES = 13, frozenset({"53100", "53200"})
#: SQLSTATEs worth retrying: serialization failure, deadlock detected, lock not available.
_TRANSIENT_SQLSTATES = frozenset({"40001", "40P01", "55P03"})
_SQLITE_BUSY, _SQLITE_LOCKED = 5, 6


def _driver_says(
    orig: BaseException, sqlite_codes: tuple[int, ...], sqlstates: frozenset[str], text: str
) -> bool:
    """Whether the driver's error ``orig`` is of a kind: by SQLite's result code (extended codes
    keep the base in the low byte), else by its SQLSTATE, else by ``text`` in its message."""
    code = getattr(orig, "sqlite_errorcode", None)
    if code is not None:
        return code & 0xFF in sqlite_codes
    state = getattr(orig, "sqlstate", None) or getattr(orig, "pgcode", None)
    return state in sqlstates or text in str(orig)


def _locked(orig: BaseException) -> bool:
    """Whether the driver's error means "another transaction holds a lock; try again"."""
    return _driver_says(orig, (_SQLITE_BUSY, _SQLITE_LOCKED), _TRANSIENT_SQLSTATES, "database is locked")


def _full(orig: BaseException) -> bool:
    """Whether the driver's error means "no room left for this write"."""
    return _driver_says(orig, (_SQLITE_FULL,), _FULL_SQLSTATES, "No space left on device")


#: SQLSTATEs of a server out of reach: a connection exception (class 08), or the server shutting
#: down or not yet accepting connections (admin_shutdown, crash_shutdown, cannot_connect_now).
_SERVER_GONE_SQLSTATES = frozenset({"57P01", "57P02", "57P03"})


#: What libpq says when the server is not there (down, restarting, the network cut or its name
#: not resolved) — not when it is there and refuses (authentication, a missing database).
_OUTAGE_SIGNS = (
    "connection refused",
    "could not connect",
    "server closed the connection unexpectedly",
    "the database system is shutting down",
    "the database system is starting up",
    "the database system is in recovery mode",
    "terminating connection",
    "connection reset",
    "connection timed out",
    "timeout expired",
    "no route to host",
    "network is unreachable",
    "could not translate host name",
    "failed to resolve host",
    "consuming input failed",
)


def _unreachable(exc: DBAPIError) -> bool:
    """Whether ``exc`` means the database server could not be reached or dropped the connection
    (a restart, a network cut) — never so for SQLite, whose file is local."""
    if getattr(exc.orig, "sqlite_errorcode", None) is not None:
        return False
    if exc.connection_invalidated:  # SQLAlchemy's verdict: the connection is gone
        return True
    state = getattr(exc.orig, "sqlstate", None) or getattr(exc.orig, "pgcode", None)
    if state:
        return state.startswith("08") or state in _SERVER_GONE_SQLSTATES
    # A failure to connect has no SQLSTATE: tell an outage ("… refused", "… is starting up")
    # from a server that answered no (a wrong password, no such database or role: no waiting).
    message = str(exc.orig).lower()
    return isinstance(exc, OperationalError) and any(sign in message for sign in _OUTAGE_SIGNS)


def _is_transient(exc: DBAPIError) -> bool:
    """Whether ``exc`` means "another transaction holds a lock; try again"."""
    return _locked(exc.orig)


def _translate(exc: SQLAlchemyError, url: str) -> StoreError:
    """A navrl error for a database error, without the SQL statement and its parameters."""
    where = display_url(url)
    if isinstance(exc, DBAPIError):
        reason = first_line(exc.orig) or type(exc.orig).__name__
        if _is_transient(exc):
            return StoreBusyError(f"store {where} is locked by another process ({reason})")
        if _unreachable(exc):
            return StoreUnreachableError(
                f"store {where}: the database server cannot be reached ({reason}); check that it "
                "runs and answers at this URL"
            )
        if _full(exc.orig):
            return StoreFullError(
                f"store {where}: the disk that holds it is full ({reason}); nothing of this write was "
                "stored, what was stored before is intact: free some space"
            )
        if "readonly database" in reason:
            return StoreError(
                f"store {where} is read-only here ({reason}); nothing was written: this command "
                "writes to the store, so give one this user may write (a copy in a writable folder)"
            )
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


def _starts_like_sqlite(path) -> bool:
    """Whether the file's bytes begin as a SQLite file's do (a truncated store still does)."""
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError:
        return False
    return bool(head) and b"SQLite format 3\x00".startswith(head)


def _disk_full(path) -> bool:
    """Whether the disk holding ``path`` has no room for SQLite's index beside it (32 KiB)."""
    try:
        return shutil.disk_usage(path.parent).free < 64 * 1024
    except OSError:
        return False


def _open_error(exc: SQLAlchemyError, url: str) -> StoreError:
    """A StoreOpenError that says why and what to do; a StoreFullError where the disk is full."""
    reason = first_line(exc.orig if isinstance(exc, DBAPIError) else exc)
    path = sqlite_path(url)
    kind: type[StoreError] = StoreOpenError
    if path is None:
        hint = "check the URL, that the database server is up and that you may connect"
    elif path.is_dir():
        reason, hint = f"{path} is a directory", "give the path of a file"
    elif not path.parent.is_dir():
        reason, hint = f"directory {path.parent} does not exist", "create it first"
    elif (isinstance(exc, DBAPIError) and _full(exc.orig)) or _disk_full(path):
        kind = StoreFullError
        reason = f"the disk that holds {path.parent} is full ({reason})"
        hint = "free some space (SQLite needs room beside the store even to read it)"
    elif "not a database" in reason or "malformed" in reason:
        size = path.stat().st_size if path.exists() else 0
        truncated = 0 < size < 100 and _starts_like_sqlite(path)  # shorter than a SQLite header
        if truncated or "malformed" in reason:  # or broken inside
            reason = f"{reason} ({path} is damaged: truncated or overwritten, {size:,} bytes)"
            hint = "restore it from a backup"
        else:
            hint = "give the path of a navrl store or of a new file"
    else:
        hint = "check that the file and its directory are readable and writable"
    return kind(
        f"cannot open store {display_url(url)}: {reason}; {hint}, or choose another store with "
        f"--store or ${STORE_ENV}"
    )


def vacuum(engine: Engine, url: str) -> None:
    """Give the room of deleted rows back to the disk: SQLite rewrites the file without its free
    pages (VACUUM, needing free room up to the store's size while it runs; then the log is
    emptied), PostgreSQL marks it reusable (VACUUM)."""
    where = display_url(url)
    raw = engine.raw_connection()
    try:
        if engine.dialect.name == "sqlite":
            raw.driver_connection.execute("VACUUM")
            raw.driver_connection.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        else:
            raw.driver_connection.autocommit = True  # VACUUM runs outside a transaction
            with raw.driver_connection.cursor() as cursor:
                cursor.execute("VACUUM")
    except Exception as exc:  # the driver's own errors: no SQLAlchemy statement around them
        reason = first_line(exc) or type(exc).__name__
        if _full(exc):
            raise StoreFullError(
                f"store {where}: cannot vacuum it ({reason}); it needs free room up to the store's size "
                "while it runs, and nothing was changed"
            ) from None
        if _locked(exc):
            raise StoreBusyError(
                f"store {where} is in use by another process ({reason}); vacuum it later"
            ) from None
        raise StoreError(f"store {where}: cannot vacuum it ({reason})") from None
    finally:
        raw.close()
