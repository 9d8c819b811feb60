"""Stopping a training run cleanly: the flag that SIGINT, SIGTERM and SIGHUP set, and the exit code.

Torch-free, so that the CLI can catch a Ctrl-C from the moment it starts to claim a run:
a signal that arrives while the run is being claimed or its checkpoint loaded is kept in
the flag, and the training loop then stops at once, leaving the run `interrupted`.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

INTERRUPTED_EXIT_CODE = 130
"""Exit code of a run stopped by Ctrl-C or SIGTERM (128 + SIGINT), as shells expect."""


class StopFlag:
    """Set by SIGINT / SIGTERM while training: the loop checkpoints and stops at the next step."""

    def __init__(self) -> None:
        self.signal: int | None = None

    def __bool__(self) -> bool:
        return self.signal is not None


@contextmanager
def stop_on_signals() -> Iterator[StopFlag]:
    """While inside, Ctrl-C, SIGTERM and SIGHUP (the terminal closed) request a clean stop
    instead of killing the process.

    A second Ctrl-C while the checkpoint is being written is ignored: the checkpoint is
    one transaction, and the run is never left half-saved.
    """
    flag = StopFlag()

    def handler(signum: int, _frame: Any) -> None:
        flag.signal = signum

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        yield flag
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
