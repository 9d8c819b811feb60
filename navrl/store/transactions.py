"""Opening a store's engine and running units of work on it in transactions.

:func:`open_engine` gives an engine on a database of the current schema (creating it in an
empty one); :class:`Transactions` runs each unit of work in one transaction, again from the
start while another process holds a lock. Writes begin with ``BEGIN IMMEDIATE`` on SQLite
(see ``engine``); database errors come out as :class:`StoreError`.
"""

from __future__ import annotations

import random
import secrets
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from typing import TypeVar

import sqlalchemy as sa
from sqlalchemy.engine import Engine
from sqlalchemy.exc import DBAPIError, SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from navrl.store import models
from navrl.store.engine import _WRITE, _create_engine, _is_transient, _open_error, _translate, _unreachable
from navrl.store.errors import SchemaVersionError, StoreBusyError, StoreError, StoreUnreachableError
from navrl.store.schema import _migrate, _schema_status
from navrl.store.urls import display_url

T = TypeVar("T")

OUTAGE_S = 120.0
"""How long a unit of work is tried again while the database server is out of reach."""
OUTAGE_BACKOFF_S = 0.5
"""The first wait before trying again after the server did not answer."""


def _outage_wait_s(outages: int) -> float:
    """The wait before trying again after the ``outages``-th time in a row that the server did
    not answer: a server restarts in seconds, not milliseconds — from 0.5 s, doubling to 5 s."""
    return min(OUTAGE_BACKOFF_S * 2 ** min(outages - 1, 4), 10 * OUTAGE_BACKOFF_S)


def open_engine(
    url: str,
    *,
    create: bool,
    busy_timeout_s: float,
    max_attempts: int,
    backoff_s: float,
    max_backoff_s: float,
    wait_for_server_s: float = 0.0,
) -> Engine:
    """An engine on the store at ``url`` (already resolved) that holds the current schema, given
    to an empty database when ``create``; tried ``max_attempts`` times with backoff while
    another process holds a lock, and for up to ``wait_for_server_s`` while the database
    server does not answer (see :meth:`Store.open`)."""
    delay = backoff_s
    jitter = random.Random(secrets.randbits(64))  # not the global generator (see Store._rng)
    first_try = time.monotonic()
    busy, outages = 0, 0
    while True:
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
            if _is_transient(exc) and (busy := busy + 1) < max_attempts:
                time.sleep(delay * (0.5 + jitter.random()))
                delay = min(2 * delay, max_backoff_s)
                continue
            if _unreachable(exc) and time.monotonic() - first_try < wait_for_server_s:
                outages += 1
                time.sleep(_outage_wait_s(outages) * (0.5 + jitter.random()))  # a server restarting
                continue
            raise _open_error(exc, url) from None
        except SQLAlchemyError as exc:
            engine.dispose()
            raise _open_error(exc, url) from None
        except BaseException:
            engine.dispose()
            raise
        return engine


class Transactions:
    """The transactions of one store: read and write sessions, retried with bounded backoff;
    and the check that it may be written."""

    def __init__(
        self,
        engine: Engine,
        url: str,
        *,
        max_attempts: int,
        backoff_s: float,
        max_backoff_s: float,
        rng: random.Random,
        outage_s: float = OUTAGE_S,
    ):
        self.engine = engine
        self.url = url
        self._max_attempts = max_attempts
        self._backoff_s = backoff_s
        self._max_backoff_s = max_backoff_s
        self._outage_s = outage_s
        self._rng = rng  # for the jitter between tries
        self._read_sessions = sessionmaker(engine, expire_on_commit=False)
        self._write_sessions = sessionmaker(
            engine.execution_options(**{_WRITE: True}), expire_on_commit=False
        )

    @contextmanager
    def session(self, *, write: bool = False) -> Iterator[Session]:
        """One unit of work: commits on success, rolls back on any error; database errors
        leave as :class:`StoreError`. ``write`` takes the write lock at BEGIN on SQLite."""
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

    def run(self, work: Callable[[Session], T], *, write: bool) -> T:
        """Run ``work`` in one transaction, again from the start while a lock is in the way
        (``max_attempts`` tries) or while the database server is out of reach (for up to
        ``outage_s``: a restart or a short network cut does not stop a sweep's trials)."""
        delay = self._backoff_s
        attempt, outages, outage_since = 0, 0, None
        while True:
            try:
                with self.session(write=write) as session:
                    return work(session)
            except StoreBusyError as exc:
                attempt += 1
                if attempt >= self._max_attempts:
                    raise StoreBusyError(
                        f"{exc}; gave up after {attempt} tries. Another process is holding the store's "
                        "write lock: let it finish and try again, or open the store with a longer "
                        "busy_timeout_s"
                    ) from exc
            except StoreUnreachableError as exc:
                outages += 1
                now = time.monotonic()
                outage_since = now if outage_since is None else outage_since
                if now - outage_since >= self._outage_s:
                    raise StoreUnreachableError(
                        f"{exc}; gave up after {now - outage_since:.0f} s of trying again"
                    ) from exc
                time.sleep(_outage_wait_s(outages) * (0.5 + self._rng.random()))
                continue
            time.sleep(delay * (0.5 + self._rng.random()))  # jitter: waiting writers do not retry in step
            delay = min(2 * delay, self._max_backoff_s)

    def check_writable(self, run_id: int) -> None:
        """Raise StoreError if the store cannot be written: rewrites run ``run_id``'s row with
        itself in a write transaction that is rolled back (see :meth:`Store.check_writable`)."""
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
