"""The typer app, its error handling and signals, the one output check, and the options that
several commands share. Each command group lives in its own module of this package."""

from __future__ import annotations

import atexit
import json
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape

from navrl import __version__
from navrl.errors import NavrlError

_COMMAND = {"done": False}
"""Whether this process's command has done its work (a signal after that changes nothing)."""


def _command_done(*_args: object, **_kwargs: object) -> None:
    _COMMAND["done"] = True


app = typer.Typer(
    name="navrl",
    result_callback=_command_done,
    help="Train deep-RL agents for mapless lidar navigation in pybullet; every run kept in a SQL store.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)

console = Console()
err_console = Console(stderr=True)


def fail(exc: NavrlError) -> typer.Exit:
    """Print a user error in one line; the caller raises the returned Exit(1)."""
    err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
    return typer.Exit(1)


@contextmanager
def user_errors() -> Iterator[None]:
    """Turn a NavrlError raised inside a command into one line on stderr and exit code 1."""
    try:
        yield
    except NavrlError as exc:
        raise fail(exc) from None
    except KeyboardInterrupt:  # Ctrl-C outside the training loop (which handles it itself)
        err_console.print("interrupted", highlight=False)
        raise typer.Exit(130) from None


def guard_outputs(
    outputs: dict[str, str | Path | None],
    *,
    inputs: tuple[str | Path | None, ...] = (),
    store: str | None = None,
    suffix: str | tuple[str, ...] | None = None,
) -> list[Path]:
    """The one check of the files a command is told to write (``-o``, ``--record``, ``--plot``),
    made before any work: :func:`navrl.outputs.check_output`, with the command's input files
    and the files of the store it would use (``--store``, ``$NAVRL_STORE`` or the default)
    protected; ``suffix`` (``.png``, or a tuple of them): the only kinds of file these outputs
    can be. Returns the protected list, for the writer to check again."""
    from navrl.outputs import check_output
    from navrl.store import resolve_store_url
    from navrl.store.urls import store_files

    protect = [Path(p) for p in inputs if p is not None and Path(p).is_file()]
    with suppress(NavrlError):  # a malformed store URL is reported by the command that opens it
        protect += store_files(resolve_store_url(store))
    for option, path in outputs.items():
        if path is None:
            continue
        check_output(path, protect=protect)
        suffixes = (suffix,) if isinstance(suffix, str) else suffix
        if suffixes and not str(path).lower().endswith(suffixes):
            kind = suffixes[0].lstrip(".").upper()
            names = " or ".join(f"*{s}" for s in suffixes)
            raise NavrlError(f"cannot write {path}: {option} writes a {kind} file; name it {names}")
    return protect


def print_json(data: object) -> None:
    """Machine-readable output: plain JSON on stdout, nothing else."""
    typer.echo(json.dumps(data, indent=2, allow_nan=False))


def _version(value: bool) -> None:
    if value:
        typer.echo(__version__)
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """navrl: mapless lidar navigation with deep RL."""
    _COMMAND["done"] = False
    _interrupt_on_termination()


def _interrupt(signum: int, frame: object) -> None:
    if not _COMMAND["done"]:
        raise KeyboardInterrupt


def _ignore_signals() -> None:
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)


atexit.register(_ignore_signals)  # the shutdown after a command: see _interrupt_on_termination


def _interrupt_on_termination() -> None:
    """SIGTERM and SIGHUP (a closed terminal, `kill`, a job scheduler) stop a command the way
    Ctrl-C does: temporary files are removed and it exits 130 with one line. Training installs
    its own handlers on top (it checkpoints first). Once the command has done its work, a
    signal no longer changes its exit code: while the interpreter shuts down (Python puts the
    default handlers back, and torch can take a while to unload) the signals are ignored."""
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, _interrupt)


JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]
MAX_EPISODES = 1_000_000
"""Most episodes one command runs (about 3 hours at 100 episodes a second)."""
MAX_PANELS = 400
"""Most episodes one picture draws (a 20 × 20 grid of panels)."""


StoreOpt = Annotated[
    str | None,
    typer.Option(
        "--store",
        help="The store: a SQLAlchemy URL or a SQLite file path (default: $NAVRL_STORE, else ./navrl.db).",
        show_default=False,
    ),
]


RunArg = Annotated[str, typer.Argument(metavar="RUN", help="Run id or name.", show_default=False)]
AlgoOpt = Annotated[
    str | None,
    typer.Option(
        "--algo",
        help="dqn (discrete actions) or td3 (continuous); the controllers dwa or gap (nav), ilqr or "
        "qlearning (swingup).",
    ),
]
EnvOpt = Annotated[
    str | None,
    typer.Option("--env", help="The task: nav (lidar navigation, default) or swingup (cart-pole)."),
]
WorldOpt = Annotated[str | None, typer.Option("--world", help="World name or world file.")]
StepsOpt = Annotated[int | None, typer.Option("--steps", min=1, help="Env steps to train (all robots).")]
SeedOpt = Annotated[int | None, typer.Option("--seed", min=0, help="Run seed, 0..99,999 (train.seed).")]
NameOpt = Annotated[str | None, typer.Option("--name", help="A unique name (generated when left out).")]
ConfigOpt = Annotated[
    Path | None,
    typer.Option(
        "--config", help=r"A config file: TOML (tables such as \[sim.lidar], \[dqn]) or JSON (*.json)."
    ),
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set", help="Override one setting, e.g. --set dqn.lr=3e-4 (repeatable; see navrl config keys)."
    ),
]
EnvsOpt = Annotated[
    int | None, typer.Option("--envs", min=1, help="Robots trained side by side (VecNavEnv).")
]
InitFromOpt = Annotated[
    str | None,
    typer.Option(
        "--init-from",
        metavar="RUN[:CHECKPOINT]",
        help="Start from another run's weights (fine-tuning): CHECKPOINT is last (default: every "
        "network), best (the policy only) or a step.",
    ),
]
InitReplayOpt = Annotated[
    bool | None,
    typer.Option("--init-replay", help="With --init-from: also start with that run's replay transitions."),
]


def _open_store(url: str | None, *, create: bool = False):
    from navrl.runs import open_store

    return open_store(url, create=create)


@contextmanager
def _new_run(url: str | None, name: str | None, **settings):
    """``(store, run)``: a new run of the command's options (``create`` and ``train``). Its
    config is built and checked before any store is opened — a mistake leaves no store
    behind —, then stored, in a store made if missing unless the run starts from another
    run's weights (which must be in it)."""
    from navrl.runs import new_run_config, open_store, starts_from_a_source, store_new_run

    cfg = new_run_config(**settings)
    with open_store(url, create=not starts_from_a_source(cfg)) as store:
        yield store, store_new_run(store, cfg, name=name)
