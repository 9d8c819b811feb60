"""Checks of the values the store is given, and JSON that keeps non-finite floats."""

from __future__ import annotations

import math
import operator
import re
from collections.abc import Mapping
from typing import Any

from navrl.store.errors import StoreValueError
from navrl.store.models import NAME_LENGTH

_FLOAT_TAG = "$float"
MAX_INT = 2**63 - 1
"""The largest integer a column holds (SQLite's INTEGER, PostgreSQL's BIGINT)."""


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


_NAME_RE = re.compile(rf"[A-Za-z0-9][A-Za-z0-9._-]{{0,{NAME_LENGTH - 1}}}")


def _as_int(value: Any, what: str, *, minimum: int | None = 0) -> int:
    if isinstance(value, bool):
        raise StoreValueError(f"{what} must be an integer, got {value!r}")
    try:
        number = operator.index(value)
    except TypeError:
        raise StoreValueError(f"{what} must be an integer, got {value!r}") from None
    if minimum is not None and number < minimum:
        raise StoreValueError(f"{what} must be >= {minimum}, got {number}")
    if number > MAX_INT:
        raise StoreValueError(f"{what} must be at most {MAX_INT:,} (a 64-bit integer), got {number:.3g}")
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
