"""The run lease: who owns a `running` run (host, pid, heartbeat), and whether that owner lives."""

from __future__ import annotations

import os
import socket
from datetime import UTC, datetime
from typing import TYPE_CHECKING

from navrl.store import models
from navrl.store.errors import RunOwnedError

if TYPE_CHECKING:
    from navrl.store.records import Run

#: The owner of a `running` run renews its lease (``Run.heartbeat_at``) at least this often...
LEASE_RENEW_S = 30.0
#: ...and a run whose lease has not been renewed for this long may be taken over: its owner
#: is taken for gone (a host that lost power, a process stopped with Ctrl-Z). On the owner's
#: own host a dead process id frees the run at once.
LEASE_TIMEOUT_S = 300.0


def _now() -> datetime:
    return datetime.now(UTC)


def _lease_alive(
    host: str, pid: int | None, heartbeat_at: datetime | None, now: datetime, timeout_s: float
) -> bool:
    """Whether the lease of the owner (host, pid), last renewed at ``heartbeat_at``, still holds.

    A lease not renewed for ``timeout_s`` has lapsed. On this host the owner's process must
    also exist (kill -9 frees a run at once); on another host the heartbeat is all there is."""
    if heartbeat_at is not None and (now - heartbeat_at).total_seconds() >= timeout_s:
        return False
    if host != socket.gethostname():
        return heartbeat_at is not None
    if pid is None:
        return False
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError, ValueError):
        return False
    except PermissionError:  # it exists, owned by another user
        return not _zombie(pid)
    return not _zombie(pid)


def _zombie(pid: int) -> bool:
    """Whether process ``pid`` has died but is not yet reaped by its parent (Linux: state Z or
    X in /proc), which signal 0 still reaches; False where /proc cannot tell."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as stat:
            state = stat.read().rsplit(b")", 1)[1].split()[0]  # after the name, which may hold ')'
    except (OSError, IndexError):
        return False
    return state in (b"Z", b"X")


def _me() -> tuple[str, int]:
    """(host, pid) of this process, as a lease names its holder."""
    return socket.gethostname(), os.getpid()


def _is_me(row: Run | models.Run) -> bool:
    return _held_by_me(row.host, row.pid)


def _held_by_me(host: str | None, pid: int | None) -> bool:
    """Whether a lease naming (host, pid) is this process's."""
    return (host, pid) == _me()


def _alive_ago(heartbeat_at: datetime | None, now: datetime) -> str:
    """ ", alive N s ago" of a lease holder's last heartbeat, for a message ("" without one)."""
    return "" if heartbeat_at is None else f", alive {(now - heartbeat_at).total_seconds():.0f} s ago"


def owned_elsewhere(run: Run | models.Run, doing: str) -> str | None:
    """Why ``doing`` must be refused to ``run`` — another live process trains it (the message
    names that owner) — or None."""
    if run.status != "running" or _is_me(run):
        return None
    now = _now()
    if not _lease_alive(run.host, run.pid, run.heartbeat_at, now, LEASE_TIMEOUT_S):
        return None
    return (
        f"run {run.id} ({run.name}) is being trained by process {run.pid} on {run.host}"
        f"{_alive_ago(run.heartbeat_at, now)}; "
        f"cannot {doing} it: stop that process first (Ctrl-C), or wait for it to finish"
    )


def _check_owner(row: models.Run, doing: str) -> None:
    """Refuse ``doing`` to a run that another live process trains (RunOwnedError)."""
    message = owned_elsewhere(row, doing)
    if message is not None:
        raise RunOwnedError(message)
