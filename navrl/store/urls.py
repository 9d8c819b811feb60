"""Where the store is: ``--store`` / ``$NAVRL_STORE`` / ``./navrl.db`` as a URL, and the one
parser of SQLite URLs (their database file, or that they are in memory) the package uses."""

from __future__ import annotations

import os
from pathlib import Path
from urllib.parse import quote, unquote, urlparse

from sqlalchemy.engine import make_url
from sqlalchemy.exc import ArgumentError

from navrl.store.errors import StoreOpenError

#: Environment variable that names the store when ``--store`` is not given.
STORE_ENV = "NAVRL_STORE"
#: The store when neither ``--store`` nor ``$NAVRL_STORE`` is given (in the working directory).
DEFAULT_STORE_PATH = "navrl.db"


def resolve_store_url(store: str | None = None) -> str:
    """The store URL: ``store`` (``--store``, which may not be empty), else ``$NAVRL_STORE``
    (empty: unset), else ``./navrl.db``.

    A value with ``://`` is a SQLAlchemy URL and is kept as given; anything else is a
    SQLite file path, made absolute (``:memory:`` is an in-memory database).
    """
    if store is not None and not store.strip():
        raise StoreOpenError(
            f"--store is empty; give a file path or a database URL, or leave it out for {DEFAULT_STORE_PATH}"
        )
    text = (store or os.environ.get(STORE_ENV, "").strip() or DEFAULT_STORE_PATH).strip()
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


def is_sqlite(url: str) -> bool:
    """Whether ``url`` names a SQLite database (False for a malformed URL)."""
    try:
        return make_url(url).get_backend_name() == "sqlite"
    except (ArgumentError, ValueError):
        return False


def sqlite_path(url: str) -> Path | None:
    """The database file of a SQLite URL, ``file:`` URIs included (``sqlite:///file:runs.db?
    mode=ro&uri=true``); None for an in-memory database, another backend or a malformed URL."""
    if not is_sqlite(url):
        return None
    parsed = make_url(url)
    database = parsed.database or ""
    if parsed.query.get("mode") == "memory":
        return None
    if database.startswith("file:"):
        database = unquote(urlparse(database).path)
    if database in ("", ":memory:"):
        return None
    return Path(database)


SQLITE_COMPANIONS = ("-wal", "-shm", "-journal")


def store_files(url: str) -> list[Path]:
    """A SQLite store's database file and its -wal, -shm and -journal companions (whether they
    exist or not); [] for an in-memory database or another kind of database."""
    db = sqlite_path(url)
    if db is None:
        return []
    return [db, *(db.with_name(db.name + suffix) for suffix in SQLITE_COMPANIONS)]


def store_bytes(url: str) -> int | None:
    """The bytes a SQLite store takes on disk, its companions included; None for an in-memory
    database or another kind of database."""
    files = store_files(url)
    return sum(f.stat().st_size for f in files if f.exists()) if files else None


def read_only_url(url: str) -> str:
    """``url``, or for a store file that nobody has open in a folder this process may not
    write (a read-only mount, another user's results) a URL that reads it as it is.

    SQLite reads a WAL store through its ``-shm`` index, made beside the file by the first
    process to open it, and a writer keeps its ``-wal`` and ``-shm`` there (through them
    SQLite reads even where it could not make them: such a URL is kept). Without them
    nobody has the store open, and it is opened ``immutable``: no index, no locks, no
    writes ("attempt to write a readonly database"); a writer would need the folder's write
    permission to start. Other URLs are kept as they are."""
    path = sqlite_path(url)
    if path is None or make_url(url).query or str(make_url(url).database).startswith("file:"):
        return url
    if not path.is_file() or os.access(path.parent, os.W_OK):
        return url
    if any(path.with_name(path.name + suffix).exists() for suffix in ("-wal", "-shm")):
        return url
    return f"sqlite:///file:{quote(str(path.resolve()))}?immutable=1&uri=true"
