"""Writing the files a user names (``-o``, ``--record``, ``--plot``): checked before any work,
written beside the target under a temporary name, renamed into place only when complete.

* :func:`check_output` refuses, in one line, what must not be written: a name ending in ``/``,
  a missing or unwritable folder, a directory, anything that is not a regular file (a device
  such as ``/dev/null``, a FIFO, a socket), a read-only file, and the files the command itself
  uses (``protect``: the run store, the input recording), and any SQLite database or its
  companion files (no output is ever one: it would be a store). A symbolic link is followed: the
  file it points to is written and the link stays a link (as ``>`` in a shell does).
* :func:`atomic_output` / :func:`atomic_outputs` reserve the temporary file(s)
  (``.NAME.navrl-XXXXXXXX.part``, so a stale one is recognisable) and rename them onto their
  targets when the block succeeds; on any exception, KeyboardInterrupt included, they are
  removed and the targets stay as they were. A new file gets the mode a plain ``open()`` gives
  (``0o666 & ~umask``); a replaced file keeps its mode.
* :func:`navrl.store.urls.store_files` names a SQLite store's files (the database and its
  -wal, -shm and -journal companions), the usual ``protect``.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import stat
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

from navrl.errors import NavrlError

TEMP_TAG = ".navrl-"
TEMP_SUFFIX = ".part"
"""A temporary file is ``.<name>.navrl-<8 hex digits>.part`` beside its target."""
SQLITE_COMPANIONS = ("-wal", "-shm", "-journal")  # as navrl.store.urls (which imports SQLAlchemy)

_MAX_NAME = 200  # bytes of the target's name kept in a temporary name (file names stop at 255)
_SPECIAL = (
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISSOCK, "a socket"),
)

PathLike = str | os.PathLike[str]


def cannot_write(path: PathLike, reason: OSError | str) -> NavrlError:
    """The one-line error for an output that cannot be written: ``cannot write PATH: REASON``."""
    if isinstance(reason, OSError):
        reason = reason.strerror or str(reason)
    return NavrlError(f"cannot write {os.fspath(path)}: {reason}")


def _kind(mode: int) -> str | None:
    """What a non-regular file is ('a FIFO' ...); None for a regular file."""
    if stat.S_ISREG(mode):
        return None
    return next((name for test, name in _SPECIAL if test(mode)), "a special file")


def check_output(path: PathLike, *, protect: Iterable[PathLike] = ()) -> Path:
    """The file to write for the user's ``path``: ``path`` itself, or the file its symbolic
    link points to. Raises NavrlError (``cannot write PATH: ...``) for what must not be written;
    ``protect`` lists the files the command uses, which it must not overwrite."""
    text = os.fspath(path)
    if not text:
        raise NavrlError("cannot write an empty file name")
    shown = text
    target = Path(os.path.realpath(text))
    if os.path.islink(text):
        shown = f"{text} (a link to {target})"
    if target.is_dir():
        raise cannot_write(shown, "it is a directory")
    if text.endswith(tuple(s for s in (os.sep, os.altsep) if s)):
        raise cannot_write(shown, "a name ending in '/' is a directory; give a file name")
    folder = target.parent
    if not folder.exists():
        raise cannot_write(shown, f"the directory {_folder_shown(text, target)} does not exist")
    if not folder.is_dir():
        raise cannot_write(shown, f"{_folder_shown(text, target)} is not a directory")
    try:
        mode = target.stat().st_mode
    except FileNotFoundError:
        mode = None
    except OSError as exc:  # a loop of links, a name too long ...
        raise cannot_write(shown, exc) from None
    if mode is not None:
        kind = _kind(mode)
        if kind is not None:
            raise cannot_write(shown, f"it is not a regular file ({kind})")
        if not os.access(target, os.W_OK):
            raise cannot_write(shown, "permission denied (the file is read-only)")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise cannot_write(shown, f"permission denied in the directory {_folder_shown(text, target)}")
    for used in protect:
        if _same_file(target, used):
            also = "" if os.fspath(used) == text else f" ({os.fspath(used)})"
            raise cannot_write(shown, f"the command uses that file itself{also}; choose another name")
    database = (
        _sqlite_database(target) if mode is not None or target.name.endswith(SQLITE_COMPANIONS) else None
    )
    if database is not None:
        what = (
            "a SQLite database"
            if database == target
            else f"a companion file of the SQLite database {database}"
        )
        raise cannot_write(shown, f"it is {what} (a navrl store?); choose another name")
    return target


SQLITE_MAGIC = b"SQLite format 3\x00"


def _sqlite_database(target: Path) -> Path | None:
    """The SQLite database that ``target`` is, or is a -wal/-shm/-journal file of; else None.
    No output navrl writes is ever a database, so replacing one is always a mistake."""
    candidates = [target]
    for suffix in SQLITE_COMPANIONS:
        if target.name.endswith(suffix) and len(target.name) > len(suffix):
            candidates.append(target.with_name(target.name[: -len(suffix)]))
    for candidate in candidates:
        try:
            with open(candidate, "rb") as f:
                if f.read(len(SQLITE_MAGIC)) == SQLITE_MAGIC:
                    return candidate
        except OSError:  # missing, unreadable: not a database we can tell
            continue
    return None


def _folder_shown(text: str, target: Path) -> str:
    """The folder to name in a message: the user's own spelling unless the name is a link."""
    return str(target.parent if os.path.islink(text) else Path(text).parent)


def _same_file(target: Path, other: PathLike) -> bool:
    if target == Path(os.path.realpath(other)):
        return True
    try:
        return os.path.samefile(target, other)  # also a hard link, another spelling of a mount
    except OSError:  # either does not exist (yet)
        return False


# --- temporary files renamed into place ----------------------------------------------------


class PendingOutput:
    """A temporary file beside an output's target: :meth:`commit` renames it onto the target,
    :meth:`discard` removes it. Creating one checks the target (:func:`check_output`).

    As a context manager it gives the temporary path and commits on success, discards on
    any exception. :func:`atomic_output` is the usual way to get one.
    """

    def __init__(self, path: PathLike, *, protect: Iterable[PathLike] = ()) -> None:
        self.path = Path(path)
        """The path as the user gave it (for messages)."""
        self.target = check_output(path, protect=protect)
        """The file that will be replaced (``path``, or the file its link points to)."""
        self.temp = _create_temp(self.path, self.target)
        try:
            existing = self.target.stat().st_mode
        except OSError:
            existing = None
        # A new file gets the mode a plain open() would give it (0o666 & ~umask, as the temp
        # was created); a replaced file keeps its own.
        self.mode = stat.S_IMODE(existing if existing is not None else self.temp.stat().st_mode)
        self.done = False

    def commit(self) -> None:
        """Rename the temporary file onto the target (atomic: the target is the old file or the
        new one, never a mix). Raises NavrlError, with the temporary file removed, on failure."""
        if self.done:
            return
        try:
            os.chmod(self.temp, self.mode)  # a writer may have re-created the file as 0600
            os.replace(self.temp, self.target)
        except BaseException as exc:
            self.discard()
            if isinstance(exc, OSError):
                raise cannot_write(self.path, exc) from None
            raise
        self.done = True

    def discard(self) -> None:
        """Remove the temporary file; the target stays as it was."""
        self.done = True
        with contextlib.suppress(FileNotFoundError):
            self.temp.unlink()

    def __enter__(self) -> Path:
        return self.temp

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


def _temp_names(target: Path) -> Iterator[Path]:
    """Fresh candidate names ``.<name>.navrl-<hex>.part`` beside ``target``."""
    stem = os.fsencode(target.name)[:_MAX_NAME].decode(errors="ignore")
    for _ in range(100):
        yield target.with_name(f".{stem}{TEMP_TAG}{secrets.token_hex(4)}{TEMP_SUFFIX}")


def _create_temp(path: Path, target: Path) -> Path:
    """A new, empty file beside ``target`` (same folder: the rename is atomic), mode 0o666 & ~umask."""
    for temp in _temp_names(target):
        try:
            fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
        except FileExistsError:
            continue
        except OSError as exc:
            raise cannot_write(path, exc) from None
        os.close(fd)
        return temp
    raise cannot_write(path, "no free temporary name beside it")


def atomic_output(path: PathLike, *, protect: Iterable[PathLike] = ()) -> PendingOutput:
    """``with atomic_output(path) as temp:`` write ``temp``; it becomes ``path`` when the block
    ends without an exception and is removed otherwise. ``path`` is checked on entry."""
    return PendingOutput(path, protect=protect)


@contextlib.contextmanager
def atomic_outputs(paths: Sequence[PathLike], *, protect: Iterable[PathLike] = ()) -> Iterator[list[Path]]:
    """:func:`atomic_output` for files that belong together (a model and its sidecar).

    Every path is checked before any temporary file is made; on success the temporary files
    are renamed in order, and should a later rename fail, those already renamed are put back
    as they were (the old file restored, or the new one removed), so the files never mix.
    """
    protect = list(protect)
    targets = [check_output(p, protect=protect) for p in paths]
    if len(set(targets)) < len(targets):
        raise cannot_write(paths[0], "the same file is named twice")
    pending: list[PendingOutput] = []
    try:
        for p in paths:
            pending.append(PendingOutput(p, protect=protect))
        yield [out.temp for out in pending]
    except BaseException:
        for out in pending:
            out.discard()
        raise
    _commit_together(pending)


def _commit_together(pending: list[PendingOutput]) -> None:
    backups: list[tuple[PendingOutput, Path | None]] = []  # committed, with the old file kept
    try:
        for i, out in enumerate(pending):
            backup = _backup(out.target) if i < len(pending) - 1 else None
            try:
                out.commit()
            except BaseException:
                if backup is not None:
                    backup.unlink(missing_ok=True)
                raise
            backups.append((out, backup))
    except BaseException:
        for out in pending:
            out.discard()
        for out, backup in reversed(backups):
            with contextlib.suppress(OSError):
                if backup is not None:
                    os.replace(backup, out.target)
                else:
                    out.target.unlink(missing_ok=True)
        raise
    for _, backup in backups:
        if backup is not None:
            backup.unlink(missing_ok=True)


def _backup(target: Path) -> Path | None:
    """A hard link to the existing ``target`` beside it (None when there is none, or the file
    system has no hard links: then a failed later rename removes the new file instead)."""
    if not target.exists():
        return None
    for backup in _temp_names(target):
        try:
            os.link(target, backup)
        except FileExistsError:
            continue
        except OSError:
            return None
        return backup
    return None
