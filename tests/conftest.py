"""Fixtures shared by the test files (plain helpers: tests/helpers.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers import FAST, TINY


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
