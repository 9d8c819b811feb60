"""A real PostgreSQL server for the store's tests: a fresh database per test on the server that
``$NAVRL_TEST_POSTGRES_URL`` names (``.ci/run`` starts one with ``scripts/postgres.sh``).

Without that variable the PostgreSQL half of a test is skipped, saying why — unless
``$NAVRL_REQUIRE_POSTGRES`` is set (CI sets it), where a missing server fails the test.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
import sqlalchemy as sa
from sqlalchemy.engine import make_url

POSTGRES_ENV = "NAVRL_TEST_POSTGRES_URL"
REQUIRE_ENV = "NAVRL_REQUIRE_POSTGRES"
#: The backends a store test runs on: ``@pytest.fixture(params=BACKENDS)``.
BACKENDS = ("sqlite", "postgresql")


def server_url() -> str:
    """The test server's URL; skips the test (fails it where PostgreSQL is required) without one."""
    url = os.environ.get(POSTGRES_ENV)
    if url:
        return url
    reason = (
        f"no PostgreSQL server for this test: set ${POSTGRES_ENV} "
        "(`bash scripts/postgres.sh start DIR` starts one and prints its URL)"
    )
    if os.environ.get(REQUIRE_ENV):
        pytest.fail(f"${REQUIRE_ENV} is set but {reason}")
    pytest.skip(reason)


@contextmanager
def fresh_database() -> Iterator[str]:
    """The URL of a new, empty database on the test server, dropped afterwards."""
    server = make_url(server_url())
    name = f"navrl_test_{secrets.token_hex(6)}"
    admin = sa.create_engine(server, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as connection:
            connection.exec_driver_sql(f'CREATE DATABASE "{name}"')
        yield server.set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as connection:
            connection.exec_driver_sql(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        admin.dispose()


@contextmanager
def backend_url(backend: str, tmp_path) -> Iterator[str]:
    """A URL of an empty store on ``backend``: a SQLite file under ``tmp_path``, or a fresh
    PostgreSQL database."""
    if backend == "sqlite":
        yield f"sqlite:///{tmp_path / 'navrl.db'}"
    else:
        with fresh_database() as url:
            yield url
