"""Fixtures shared by the test files (plain helpers: tests/helpers.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from navrl.store import Run
from tests.helpers import FAST, TINY, stored_run
from tests.postgres import BACKENDS, backend_url


@pytest.fixture
def fast(tmp_path: Path) -> Path:
    """A config file with FAST's settings."""
    path = tmp_path / "fast.toml"
    path.write_text(FAST)
    return path


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    """A config file with TINY's settings."""
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


@pytest.fixture(params=["dqn", "td3"])
def finished_run(request: pytest.FixtureRequest, tmp_path: Path, fast: Path) -> tuple[str, Run]:
    """(store, run): a finished run 'keep' of 1,000 steps with FAST's settings, of each
    algorithm in turn, stored without training (:func:`tests.helpers.stored_run`)."""
    db = str(tmp_path / "runs.db")
    return db, stored_run(db, algo=request.param, steps=1000, config=fast, name="keep")


@pytest.fixture(params=BACKENDS)
def empty_url(request: pytest.FixtureRequest, tmp_path: Path):
    """The URL of an empty store on each backend in turn (nothing opened it yet): a SQLite file,
    a fresh database on the test PostgreSQL server (tests/postgres.py)."""
    with backend_url(request.param, tmp_path) as url:
        yield url
