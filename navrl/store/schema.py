"""The schema version (Alembic): status, upgrade in one locked transaction, checks after it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine
from sqlalchemy.exc import SQLAlchemyError

from navrl.store.engine import _WRITE, _create_engine, _open_error
from navrl.store.errors import SchemaVersionError
from navrl.store.records import SchemaStatus
from navrl.store.urls import STORE_ENV, display_url, resolve_store_url, sqlite_path

#: The schema revision this navrl reads and writes: the head of ``migrations/versions``.
SCHEMA_REVISION = "0007"
#: The key of the PostgreSQL advisory lock that schema changes hold (any fixed 64-bit number;
#: these are the bytes of "navrl-sc").
SCHEMA_LOCK_KEY = 0x6E6176726C2D7363
#: Where the Alembic environment and revisions live (shipped inside the package).
MIGRATIONS_DIR = Path(__file__).with_name("migrations")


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
    path = sqlite_path(url)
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
        _lock_schema(connection)
        before = _schema_status(connection, url)  # under the lock: another process may have upgraded
        if before.state in ("ahead", "unknown"):
            raise SchemaVersionError(before.describe())
        if before.state != "current":
            command.upgrade(alembic_config(connection), SCHEMA_REVISION)
            _check_foreign_keys(connection, url)
        after = _schema_status(connection, url)
    return before, after


def _lock_schema(connection: Connection) -> None:
    """Hold the schema lock until the transaction ends, so that processes creating or upgrading
    one store at once do it one after the other (each then finds the work done).

    SQLite's BEGIN IMMEDIATE already is that lock. PostgreSQL takes no lock that spans tables
    that do not exist yet: two processes creating the schema at once both run CREATE TABLE and
    the second fails ("duplicate key value violates unique constraint pg_type_typname_nsp_index",
    measured: 12 failures in 5 rounds of 8 processes). A transaction-scoped advisory lock
    serialises them and is released by the commit, the rollback, or a dropped connection."""
    if connection.dialect.name == "postgresql":
        connection.execute(sa.text("SELECT pg_advisory_xact_lock(:key)"), {"key": SCHEMA_LOCK_KEY})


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
