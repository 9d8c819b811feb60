"""Errors a user can cause. The CLI prints their message in one line and exits 1."""

from __future__ import annotations


class NavrlError(Exception):
    """A problem the user can fix; the message says what to do."""


class ConfigError(NavrlError, ValueError):
    """A setting has an unknown key, a wrong type or a value out of range."""


def first_line(error: BaseException) -> str:
    """An error's message without what follows its first line ("" for an empty message): a
    database's statement and caret, a Ray traceback."""
    lines = str(error).strip().splitlines()
    return lines[0].strip() if lines else ""


def require(condition: bool, field: str, message: str) -> None:
    """Raise ConfigError('field: message') unless condition holds."""
    if not condition:
        raise ConfigError(f"{field}: {message}")
