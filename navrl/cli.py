"""The `navrl` command line: thin typer commands that parse, call one function and print."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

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
worlds_app = typer.Typer(help="The built-in arenas, and world files.", no_args_is_help=True)
app.add_typer(worlds_app, name="worlds")
config_app = typer.Typer(help="The settings navrl knows.", no_args_is_help=True)
app.add_typer(config_app, name="config")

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
    suffix: str | None = None,
) -> list[Path]:
    """The one check of the files a command is told to write (``-o``, ``--record``, ``--plot``),
    made before any work: :func:`navrl.outputs.check_output`, with the command's input files
    and the files of the store it would use (``--store``, ``$NAVRL_STORE`` or the default)
    protected; ``suffix`` (``.png``): the only kind of file these outputs can be. Returns the
    protected list, for the writer to check again."""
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
        if suffix is not None and not str(path).lower().endswith(suffix):
            kind = suffix.lstrip(".").upper()
            raise NavrlError(f"cannot write {path}: {option} writes a {kind} file; name it *{suffix}")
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


def _interrupt_on_termination() -> None:
    """SIGTERM and SIGHUP (a closed terminal, `kill`, a job scheduler) stop a command the way
    Ctrl-C does: temporary files are removed and it exits 130 with one line. Training installs
    its own handlers on top (it checkpoints first). Once the command has done its work, a
    signal no longer changes its exit code: while the interpreter shuts down (Python puts the
    default handlers back, and torch can take a while to unload) the signals are ignored."""
    import atexit
    import signal
    import threading

    def interrupt(signum: int, frame: object) -> None:
        if not _COMMAND["done"]:
            raise KeyboardInterrupt

    def ignore_signals() -> None:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_IGN)

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, interrupt)
        if not _COMMAND.get("atexit"):
            atexit.register(ignore_signals)
            _COMMAND["atexit"] = True


# -- navrl worlds -------------------------------------------------------------------------

JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]
MAX_EPISODES = 1_000_000
"""Most episodes one command runs (about 3 hours at 100 episodes a second)."""
MAX_PANELS = 400
"""Most episodes one picture draws (a 20 × 20 grid of panels)."""


@worlds_app.command("list")
def worlds_list(as_json: JsonOpt = False) -> None:
    """List the built-in worlds."""
    from navrl.sim.worlds import WORLDS, describe_world

    rows = [describe_world(w) for w in WORLDS.values()]
    if as_json:
        print_json(rows)
        return
    table = Table("name", "size (m)", "difficulty", "fixed", "random", "description")
    for r in rows:
        table.add_row(
            r["name"],
            f"{r['size_m'][0]:g} × {r['size_m'][1]:g}",
            str(r["difficulty"]),
            str(r["fixed_obstacles"]),
            str(r["random_obstacles"]),
            r["description"],
        )
    console.print(table)


@worlds_app.command("show")
def worlds_show(
    name: Annotated[str, typer.Argument(help="A built-in world name or a world file (.toml/.json).")],
    output: Annotated[
        Path | None, typer.Option("-o", "--output", help="Write a top-down picture to this PNG file.")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the episode drawn for the picture.")] = 0,
    as_json: JsonOpt = False,
) -> None:
    """Describe a world; with -o, draw one of its episodes (start, goal, lidar) to a PNG."""
    from navrl.sim.worlds import describe_world, get_world

    with user_errors():
        protect = guard_outputs({"-o": output}, inputs=(name,), suffix=".png")
        world = get_world(name)
        info = describe_world(world)
        if output is not None:
            from navrl.sim.env import NavEnv
            from navrl.sim.render import save_png, snapshot

            env = NavEnv(world=name)
            try:
                env.reset(seed=seed)
                save_png(snapshot(env.sim, 0), output, title=f"{world.name} (seed {seed})", protect=protect)
            finally:
                env.close()
            info["picture"] = str(output)
    if as_json:
        print_json(info)
        return
    console.print(f"[bold]{info['name']}[/]: {info['description']}")
    console.print(
        f"size {info['size_m'][0]:g} × {info['size_m'][1]:g} m, difficulty {info['difficulty']}, "
        f"{info['fixed_obstacles']} fixed and {info['random_obstacles']} random obstacles"
    )
    if output is not None:
        console.print(f"wrote {output}")


# -- navrl config ------------------------------------------------------------------------


@config_app.command("keys")
def config_keys(as_json: JsonOpt = False) -> None:
    """List every setting (the keys of --set) with its default and meaning."""
    from navrl.config import RunConfig, describe

    rows = describe(RunConfig)
    if as_json:
        print_json(rows)
        return
    table = Table("key", "default", "meaning")
    for r in rows:
        table.add_row(r["key"], json.dumps(r["default"]), r["help"])
    console.print(table)


# -- navrl rollout ------------------------------------------------------------------------


@app.command()
def rollout(
    world: Annotated[str, typer.Option(help="World name or world file.")] = "boxes",
    episodes: Annotated[int, typer.Option(min=1, max=MAX_EPISODES, help="Number of episodes.")] = 10,
    seed: Annotated[int, typer.Option(help="Seed of the first episode; episode k uses seed + k.")] = 0,
    action: Annotated[str, typer.Option(help="Action space: discrete or continuous.")] = "discrete",
    overrides: Annotated[
        list[str] | None,
        typer.Option(
            "--set", help="Override a simulator setting, e.g. --set sim.lidar.n_beams=24 (repeatable)."
        ),
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Drive the robot with uniformly random actions and report each episode's outcome."""
    from navrl.sim.rollout import random_rollout

    with user_errors():
        result = random_rollout(
            world=world, action=action, episodes=episodes, seed=seed, overrides=overrides or []
        )
    if as_json:
        print_json(result)
        return
    table = Table(
        "episode", "seed", "outcome", "steps", "return", "path (m)", title=f"random policy in {world}"
    )
    for ep in result["episodes"]:
        table.add_row(
            str(ep["episode"]),
            str(ep["seed"]),
            ep["outcome"],
            str(ep["steps"]),
            f"{ep['return']:.2f}",
            f"{ep['path_length_m']:.2f}",
        )
    console.print(table)
    rates = ", ".join(f"{k} {v:.0%}" for k, v in result["rates"].items())
    console.print(f"{rates}; {result['steps_per_s']:.0f} env steps/s")


# -- navrl db -----------------------------------------------------------------------------

db_app = typer.Typer(
    help="The run store's schema: create or upgrade it, show its version.", no_args_is_help=True
)

StoreOpt = Annotated[
    str | None,
    typer.Option(
        "--store",
        help="The store: a SQLAlchemy URL or a SQLite file path (default: $NAVRL_STORE, else ./navrl.db).",
        show_default=False,
    ),
]


@db_app.command("upgrade")
def db_upgrade(store: StoreOpt = None) -> None:
    """Give the store this navrl's schema: create its tables, or migrate them (one transaction)."""
    from navrl.store import display_url, upgrade

    with user_errors():
        before, after = upgrade(store)
    where = display_url(after.url)
    if before.state == "current":
        message = f"{where}: schema {after.revision} is current; nothing to do"
    elif before.revision is None:
        message = f"{where}: created schema {after.revision}"
    else:
        message = f"{where}: upgraded schema {before.revision} → {after.revision}"
    console.print(message, highlight=False, soft_wrap=True, markup=False)


@db_app.command("current")
def db_current(store: StoreOpt = None, as_json: JsonOpt = False) -> None:
    """Show the store's schema version and whether it needs `navrl db upgrade` (changes nothing)."""
    from navrl.store import display_url, schema_status

    with user_errors():
        status = schema_status(store)
    if as_json:
        print_json(
            {
                "store": display_url(status.url),
                "revision": status.revision,
                "head": status.head,
                "state": status.state,
            }
        )
        return
    console.print(status.describe(), highlight=False, soft_wrap=True, markup=False)


app.add_typer(db_app, name="db")


# -- runs: create, train, resume, eval, list, show, delete ---------------------------------

runs_app = typer.Typer(help="The runs in the store: list, show, delete.", no_args_is_help=True)
app.add_typer(runs_app, name="runs")

RunArg = Annotated[str, typer.Argument(metavar="RUN", help="Run id or name.", show_default=False)]
AlgoOpt = Annotated[str | None, typer.Option("--algo", help="dqn (discrete actions) or td3 (continuous).")]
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


def _open_store(url: str | None, *, create: bool = False):
    from navrl.runs import open_store

    return open_store(url, create=create)


def _create(store, **options):
    from navrl.runs import create_run

    return create_run(store, **options)


def _announce(run, as_json: bool) -> None:
    if not as_json:
        console.print(
            f"run [bold]{run.id}[/] ([bold]{escape(run.name)}[/]): {run.algo} in {escape(run.world)}, "
            f"{run.steps_planned:,} steps, seed {run.seed}",
            highlight=False,
        )


@app.command()
def create(
    algo: AlgoOpt = None,
    world: WorldOpt = None,
    steps: StepsOpt = None,
    seed: SeedOpt = None,
    name: NameOpt = None,
    config: ConfigOpt = None,
    overrides: SetOpt = None,
    envs: EnvsOpt = None,
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Create a run (config: defaults < --config file < --set) without training it."""
    with user_errors(), _open_store(store, create=True) as st:
        run = _create(
            st,
            algo=algo,
            world=world,
            steps=steps,
            seed=seed,
            name=name,
            config_file=config,
            overrides=overrides,
            envs=envs,
        )
    if as_json:
        print_json({"id": run.id, "name": run.name, "status": run.status})
    else:
        _announce(run, False)


def _train_run(st, run, *, resume: bool, as_json: bool, steps: int | None = None) -> None:
    """Train ``run`` with a progress bar; exit 130 when interrupted."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from navrl.runs import start_training, train
    from navrl.train import INTERRUPTED_EXIT_CODE, stop_on_signals

    trainer = start_training(st, run, resume=resume, steps=steps)
    run = trainer.run
    _announce(run, as_json)
    bar = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(bar_width=24),
        TextColumn("{task.completed:,}/{task.total:,}"),
        TextColumn("{task.fields[sps]:,.0f} sps"),
        TextColumn("eval {task.fields[success]}"),
        TimeRemainingColumn(),
        console=err_console,
        disable=as_json,
    )
    task = bar.add_task(run.name, total=run.steps_planned, completed=trainer.loop.step, sps=0.0, success="-")

    def show(p) -> None:
        success = "-" if p.last_success is None else f"{p.last_success:.0%}"
        bar.update(task, completed=p.step, sps=p.sps, success=success)

    trainer.on_progress = show
    with bar, stop_on_signals() as stop:
        result = train(trainer, stop)
    if result.status == "interrupted":
        err_console.print(
            f"interrupted at {result.step:,} steps; checkpoint saved. Continue with: navrl resume {run.id}",
            highlight=False,
        )
        if as_json:
            print_json({"id": run.id, "name": run.name, "status": result.status, "step": result.step})
        raise typer.Exit(INTERRUPTED_EXIT_CODE)
    summary = None if result.evaluation is None else result.evaluation.to_dict()
    if as_json:
        print_json(
            {
                "id": run.id,
                "name": run.name,
                "status": result.status,
                "step": result.step,
                "wall_s": result.wall_s,
                "stopped_early": result.stopped_early,
                "evaluation": summary,
            }
        )
        return
    console.print(f"finished {result.step:,} steps in {result.wall_s:.0f} s")
    if result.stopped_early:
        tc = trainer.cfg.train
        console.print(
            f"stopped early: validation success {sum(trainer.loop.recent_success) / tc.stop_window:.0%} "
            f"over the last {tc.stop_window} evaluations reached train.stop_at_success "
            f"({tc.stop_at_success:.0%})",
            highlight=False,
        )
    if result.evaluation is not None:
        _print_evaluation(
            result.evaluation.to_dict(),
            title=f"validation at {result.step:,} steps (navrl eval {run.id} reports on test episodes)",
        )


@app.command()
def train(
    run_ref: Annotated[
        str | None, typer.Argument(metavar="[RUN]", help="Train this created run instead.")
    ] = None,
    algo: AlgoOpt = None,
    world: WorldOpt = None,
    steps: StepsOpt = None,
    seed: SeedOpt = None,
    name: NameOpt = None,
    config: ConfigOpt = None,
    overrides: SetOpt = None,
    envs: EnvsOpt = None,
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Create a run and train it (or train a run made by `navrl create`). Ctrl-C checkpoints."""
    with user_errors(), _open_store(store, create=True) as st:
        if run_ref is not None:
            given = [algo, world, steps, seed, name, config, overrides, envs]
            if any(v is not None for v in given):
                raise NavrlError(
                    "settings apply when a run is created; `navrl train RUN` trains it as created"
                )
            run = st.get_run(run_ref)
        else:
            run = _create(
                st,
                algo=algo,
                world=world,
                steps=steps,
                seed=seed,
                name=name,
                config_file=config,
                overrides=overrides,
                envs=envs,
            )
        _train_run(st, run, resume=False, as_json=as_json)


@app.command()
def resume(
    run_ref: RunArg,
    steps: Annotated[
        int | None, typer.Option("--steps", min=1, help="Train to this many steps in all (extends the plan).")
    ] = None,
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Continue a run exactly where its latest checkpoint left it."""
    with user_errors(), _open_store(store) as st:
        run = st.get_run(run_ref)
        _train_run(st, run, resume=True, as_json=as_json, steps=steps)


def _print_evaluation(ev: dict, *, title: str) -> None:
    table = Table("metric", "value", "95% CI", title=title)
    from navrl.config import OUTCOMES

    for outcome in OUTCOMES:
        lo, hi = ev["ci95"][f"{outcome}_rate"]
        table.add_row(f"{outcome} rate", f"{ev[f'{outcome}_rate']:.1%}", f"{lo:.1%} – {hi:.1%}")
    table.add_row("mean return", f"{ev['mean_return']:.2f}", "")
    table.add_row("mean steps", f"{ev['mean_steps']:.1f}", "")
    table.add_row("mean path length", f"{ev['mean_path_length_m']:.2f} m", "")
    table.add_row("SPL", f"{ev['spl']:.3f}", "")
    console.print(table)
    console.print(
        f"{ev['episodes']} episode{'s' if ev['episodes'] != 1 else ''} in {ev['world']}, "
        f"eval seed {ev['eval_seed']}, "
        f"{'deterministic' if ev['deterministic'] else 'stochastic'} policy",
        highlight=False,
    )


@app.command("eval")
def eval_cmd(
    run_ref: RunArg,
    checkpoint: Annotated[str, typer.Option(help="best, last, or a step number.")] = "best",
    world: Annotated[str | None, typer.Option(help="Evaluate in another world (transfer).")] = None,
    episodes: Annotated[int, typer.Option(min=1, max=MAX_EPISODES, help="Episodes (fixed seeds).")] = 200,
    seed: Annotated[
        int, typer.Option(min=0, max=10**8, help="Evaluation seed: episode k uses env seed 10^9 + seed + k.")
    ] = 0,
    stochastic: Annotated[
        bool, typer.Option("--stochastic", help="Keep exploring (ε or noise) while evaluating.")
    ] = False,
    record: Annotated[
        str | None,  # not Path: it would drop a trailing '/', which outputs.check_output refuses
        typer.Option(
            "--record",
            metavar="FILE.mcap",
            help="Also write the episodes to this MCAP file for Foxglove (map, lidar, poses, actions, "
            "Q-values / actor output, outcomes).",
        ),
    ] = None,
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Measure a checkpoint on fixed episodes: success / collision / timeout with 95% CIs, return, SPL."""
    from navrl.evaluate import evaluate_checkpoint

    with user_errors():
        guard_outputs({"--record": record}, inputs=(world,), store=store, suffix=".mcap")
    with user_errors(), _open_store(store) as st:
        result, ckpt = evaluate_checkpoint(
            st,
            run_ref,
            which=checkpoint,
            world=world,
            episodes=episodes,
            seed=seed,
            stochastic=stochastic,
            record=record,
        )
    ev = result.to_dict()
    recorded = None if record is None else {"path": str(Path(record)), "bytes": Path(record).stat().st_size}
    if as_json:
        print_json({"checkpoint_step": ckpt.step, **ev, **({"record": recorded} if recorded else {})})
        return
    _print_evaluation(ev, title=f"run {ckpt.run_id}, checkpoint at {ckpt.step:,} steps ({ckpt.kind})")
    if recorded is not None:
        console.print(
            f"recorded {len(result.episodes)} episode{'' if len(result.episodes) == 1 else 's'} "
            f"to {escape(str(record))} "
            f"({recorded['bytes'] / 1e6:.2f} MB); open it in Foxglove",
            highlight=False,
            soft_wrap=True,
        )


def _owner_gone(run) -> bool:
    """A `running` run whose process is gone (kill -9, a crash, a lapsed lease): resume continues it."""
    return run.status == "running" and not run.owner_alive()


def _run_row(run) -> dict:
    return {
        "id": run.id,
        "name": run.name,
        "algo": run.algo,
        "world": run.world,
        "status": run.status,
        "owner_gone": _owner_gone(run),
        "damaged": run.damaged,
        "seed": run.seed,
        "steps_done": run.steps_done,
        "steps_planned": run.steps_planned,
        "created_at": run.created_at.isoformat(),
    }


@runs_app.command("list")
def runs_list(
    status: Annotated[str | None, typer.Option(help="Only runs with this status.")] = None,
    algo: Annotated[str | None, typer.Option(help="Only runs of this algorithm.")] = None,
    world: Annotated[str | None, typer.Option(help="Only runs in this world.")] = None,
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """List the runs in the store."""
    with user_errors(), _open_store(store) as st:
        runs = st.list_runs(status=status, algo=algo, world=world)
        last = {r.id: st.list_evaluations(r.id)[-1:] for r in runs}
    rows = []
    for r in runs:
        row = _run_row(r)
        row["last_success_rate"] = last[r.id][0].success_rate if last[r.id] else None
        rows.append(row)
    if as_json:
        print_json(rows)
        return
    table = Table("id", "name", "algo", "world", "status", "seed", "steps", "last eval success")
    for row in rows:
        success = "-" if row["last_success_rate"] is None else f"{row['last_success_rate']:.0%}"
        table.add_row(
            str(row["id"]),
            row["name"],
            row["algo"],
            row["world"],
            row["status"]
            + (" (owner gone)" if row["owner_gone"] else "")
            + (" (damaged)" if row["damaged"] else ""),
            str(row["seed"]),
            f"{row['steps_done']:,}/{row['steps_planned']:,}",
            success,
        )
    console.print(table)
    _warn_damaged(runs)


def _warn_damaged(runs) -> None:
    for run in runs:
        if run.damaged:
            err_console.print(
                f"[yellow]warning:[/] run {run.id} ({escape(run.name)}): {escape(run.damaged)}",
                highlight=False,
                soft_wrap=True,
            )


SPARK = "▁▂▃▄▅▆▇█"


def sparkline(values: list[float], lo: float | None = None, hi: float | None = None) -> str:
    """A one-line chart of values (lo..hi, default their range)."""
    if not values:
        return ""
    lo = min(values) if lo is None else lo
    hi = max(values) if hi is None else hi
    span = hi - lo or 1.0
    return "".join(
        SPARK[min(len(SPARK) - 1, max(0, int((v - lo) / span * (len(SPARK) - 1) + 0.5)))] for v in values
    )


@runs_app.command("show")
def runs_show(run_ref: RunArg, store: StoreOpt = None, as_json: JsonOpt = False) -> None:
    """A run's config, status, checkpoints, last evaluation and learning curve."""
    from navrl.config import RunConfig, flatten, to_dict

    with user_errors(), _open_store(store) as st:
        run = st.get_run(run_ref)
        checkpoints = st.list_checkpoints(run.id)
        evaluations = st.list_evaluations(run.id)
        curve = st.metric_history(run.id, "eval/success_rate")
        returns = st.metric_history(run.id, "train/episode_return")
    if as_json:
        print_json(
            {
                **_run_row(run),
                "config": run.config,
                "checkpoints": [
                    {
                        "id": c.id,
                        "step": c.step,
                        "kind": c.kind,
                        "resumable": c.resumable,
                        "size_bytes": c.size_bytes,
                    }
                    for c in checkpoints
                ],
                "evaluations": [
                    {
                        "step": e.step,
                        "episodes": e.episodes,
                        "success_rate": e.success_rate,
                        "collision_rate": e.collision_rate,
                        "timeout_rate": e.timeout_rate,
                        "mean_return": e.mean_return,
                        "world": e.world,
                    }
                    for e in evaluations
                ],
            }
        )
        return
    console.print(
        f"run [bold]{run.id}[/] [bold]{escape(run.name)}[/]: {run.algo} in {escape(run.world)}, "
        f"{run.status}, {run.steps_done:,}/{run.steps_planned:,} steps, seed {run.seed}",
        highlight=False,
    )
    _warn_damaged([run])
    defaults = flatten(to_dict(RunConfig()))
    changed = {k: v for k, v in flatten(run.config).items() if defaults.get(k) != v}
    if changed:
        table = Table("setting", "value", "default", title="settings that differ from the defaults")
        for k, v in changed.items():
            table.add_row(k, json.dumps(v), json.dumps(defaults.get(k)))
        console.print(table)
    if checkpoints:
        table = Table("step", "kind", "resumable", "size", title="checkpoints")
        for c in checkpoints:
            table.add_row(
                f"{c.step:,}",
                c.kind,
                "yes" if c.resumable else "weights only",
                f"{c.size_bytes / 1e6:.1f} MB",
            )
        console.print(table)
    if evaluations:
        e = evaluations[-1]
        console.print(
            f"last evaluation at {e.step:,} steps ({e.episodes} episodes in {e.world}): success "
            f"{e.success_rate:.0%}, collision {e.collision_rate:.0%}, timeout {e.timeout_rate:.0%}, "
            f"return {e.mean_return:.1f}",
            highlight=False,
        )
    if len(curve.values) > 1:
        console.print(
            f"eval success  {sparkline(list(curve.values), 0.0, 1.0)}  "
            f"({curve.steps[0]:,} → {curve.steps[-1]:,} steps)",
            highlight=False,
        )
    if len(returns.values) > 1:
        console.print(
            f"train return  {sparkline(list(returns.values))}  "
            f"({min(returns.values):.1f} … {max(returns.values):.1f})",
            highlight=False,
        )


@runs_app.command("delete")
def runs_delete(
    run_ref: RunArg,
    yes: Annotated[bool, typer.Option("--yes", "-y", help="Do not ask for confirmation.")] = False,
    store: StoreOpt = None,
) -> None:
    """Delete a run with its checkpoints, metrics and evaluations."""
    with user_errors(), _open_store(store) as st:
        run = st.get_run(run_ref)
        from navrl.store import RunOwnedError
        from navrl.store.lease import owned_elsewhere

        owned = owned_elsewhere(run, "delete")
        if owned is not None:  # before asking; the delete checks again in its transaction
            raise RunOwnedError(owned)
        if not yes:
            typer.confirm(
                f"Delete run {run.id} ({run.name}) with its checkpoints, metrics and evaluations?", abort=True
            )
        st.delete_run(run.id)
    console.print(f"deleted run {run.id} ({escape(run.name)})", highlight=False)


# -- navrl compare ------------------------------------------------------------------------


def _print_comparison(c) -> None:
    """The tables of `navrl compare`: runs, the settings that differ, groups, pairs."""
    from navrl.compare import (
        direction,
        format_ci,
        format_mean_se,
        format_p_value,
        format_pair,
        group_ids,
        pair_heading,
        run_settings,
        scores_line,
    )
    from navrl.compare import format_value as fmt

    def table(*heads: str, title: str) -> Table:
        """Columns fold rather than cut: a narrow terminal or a pipe never loses a number."""
        t = Table(title=title)
        for head in heads:
            t.add_column(head, overflow="fold")
        return t

    def sct(e) -> str:
        """Success / collision / timeout in whole percent."""
        return "/".join(f"{100 * rate:.0f}" for rate in (e.success_rate, e.collision_rate, e.timeout_rate))

    def wall(seconds: float | None) -> str:
        if seconds is None:
            return "-"
        return f"{seconds:.0f} s" if seconds < 60 else f"{seconds / 60:.1f} min"

    m = c.metric
    gid = group_ids(c)
    where = {(r.run.algo, r.run.world) for r in c.runs}
    vary = len(where) > 1  # algorithm and world get a column when they vary, else the title says them
    title = "runs" if vary else "runs: {} in {}".format(*next(iter(where)))
    heads = ["id", "name", "group", *(["algo, world"] if vary else []), "seed", "steps", "wall", "sps"]
    runs = table(*heads, "final S/C/T % · R", "best S/C/T % · R @step", "test S/C/T %", "score", title=title)
    for r in c.runs:
        runs.add_row(
            str(r.run.id),
            escape(r.run.name),
            gid[r.group],
            *([f"{r.run.algo}, {escape(r.run.world)}"] if vary else []),
            str(r.run.seed),
            f"{r.run.steps_done:,}",
            wall(r.wall_s),
            "-" if r.sps is None else f"{r.sps:,.0f}",
            "-" if r.final is None else f"{sct(r.final)} · {r.final.mean_return:.1f}",
            "-" if r.best is None else f"{sct(r.best)} · {r.best.mean_return:.1f} @{r.best.step:,}",
            "-" if r.test is None else sct(r.test),
            fmt(m, r.score),
        )
    console.print(runs)
    if c.differing:
        settings = table("id", *c.differing, title="settings that differ between these runs")
        for r in c.runs:
            flat = run_settings(r.run)
            settings.add_row(
                str(r.run.id), *(escape(json.dumps(flat[k])) if k in flat else "-" for k in c.differing)
            )
        console.print(settings)
    groups = table(
        "group", "settings", "runs", f"IQM {m} [95% CI]", "mean ± SE", title=f"groups ({direction(c)})"
    )
    for g in c.groups:
        # the settings that tell the groups apart, one per line
        groups.add_row(
            gid[g.label],
            escape(g.label).replace(" ", "\n"),
            str(len(g.runs)),
            f"{fmt(m, g.iqm)} {format_ci(m, g.iqm_ci)}",
            format_mean_se(m, g),
        )
    console.print(groups)
    if c.pairs:
        pairs = table(
            "A", "B", f"{pair_heading(c)} [95% CI]", "Mann–Whitney p", title="probability of improvement"
        )
        for p in c.pairs:
            pairs.add_row(gid[p.a], gid[p.b], format_pair(p), format_p_value(p))
        console.print(pairs)
    hint = "" if c.source == "test" else "; `navrl eval RUN` scores runs on test episodes"
    console.print(escape(scores_line(c)) + hint, highlight=False)


@app.command()
def compare(
    run_refs: Annotated[
        list[str] | None, typer.Argument(metavar="RUN", help="Runs by id or name (default: all).")
    ] = None,
    where: Annotated[
        list[str] | None,
        typer.Option(
            "--where",
            help="Keep runs where key=value or key!=value (a setting, or status, world, seed, name, tag).",
        ),
    ] = None,
    group_by: Annotated[
        list[str] | None,
        typer.Option("--group-by", help="Group by these settings (default: same settings but the seed)."),
    ] = None,
    metric: Annotated[
        str, typer.Option(help="success_rate, collision_rate, timeout_rate, mean_return, spl, ...")
    ] = "success_rate",
    source: Annotated[
        str,
        typer.Option(
            "--eval",
            help="Score by: test (navrl eval), final or best (periodic); auto: test if every run has one.",
        ),
    ] = "auto",
    plot: Annotated[
        str | None,
        typer.Option(
            "--plot", metavar="FILE.png", help="Write learning curves and a bar chart per group (PNG)."
        ),
    ] = None,
    markdown: Annotated[
        bool, typer.Option("--markdown", help="Print the group and pair tables as markdown.")
    ] = False,
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Runs side by side, groups across seeds: IQM with bootstrap CIs, mean ± SE, P(A better than B)."""
    from navrl.compare import compare as compare_runs
    from navrl.compare import plot as plot_comparison

    with user_errors(), _open_store(store) as st:
        protect = guard_outputs({"--plot": plot}, store=st.url, suffix=".png")  # before the work, not after
        result = compare_runs(
            st, run_refs or [], where=where or [], group_by=group_by or [], metric=metric, source=source
        )
        if plot is not None:
            plot_comparison(result, plot, protect=protect)
    if as_json:
        print_json(result.to_dict() | {"plot": None if plot is None else str(plot)})
    elif markdown:
        from navrl.compare import to_markdown

        typer.echo(to_markdown(result))
    else:
        _print_comparison(result)
        if plot is not None:
            console.print(f"wrote {escape(str(plot))}", highlight=False)
    for warning in result.warnings:
        err_console.print(f"[yellow]warning:[/] {escape(warning)}", highlight=False, soft_wrap=True)


# -- navrl export -------------------------------------------------------------------------

export_app = typer.Typer(help="Export a run's policy for deployment.", no_args_is_help=True)
app.add_typer(export_app, name="export")


@export_app.command("checkpoint")
def export_checkpoint_cmd(
    run_ref: RunArg,
    checkpoint: Annotated[str, typer.Option(help="best, last, or a step number.")] = "best",
    fmt: Annotated[
        str, typer.Option("--format", help="onnx, torchscript or state-dict (a torch.save file).")
    ] = "onnx",
    output: Annotated[
        str | None,  # not Path: it would drop a trailing '/', which outputs.check_output refuses
        typer.Option(
            "-o",
            "--output",
            metavar="FILE",
            help="The file to write (default: <run name>-<step>.onnx, .pt or .state-dict.pt here).",
            show_default=False,
        ),
    ] = None,
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Write a checkpoint's policy (env observation → v m/s, ω rad/s) and a JSON sidecar, parity-checked."""
    from navrl.export import export_checkpoint

    with user_errors():
        guard_outputs({"-o": output}, store=store)
    with user_errors(), _open_store(store) as st:
        result = export_checkpoint(st, run_ref, which=checkpoint, fmt=fmt, output=output)
    meta = result.sidecar
    if as_json:
        print_json({"path": str(result.path), "sidecar_path": str(result.sidecar_path), **meta})
        return
    run, ckpt = meta["run"], meta["checkpoint"]
    opset = f", opset {meta['onnx_opset']}" if meta["onnx_opset"] is not None else ""
    size_kb = result.path.stat().st_size / 1e3
    console.print(
        f"run {run['id']} ({escape(run['name'])}): {meta['algo']} in {escape(meta['world'])}, "
        f"checkpoint at {ckpt['step']:,} steps ({ckpt['kind']})",
        highlight=False,
    )
    console.print(
        f"wrote {escape(str(result.path))} ({meta['file_format']}{opset}, {size_kb:,.0f} kB) "
        f"and {escape(str(result.sidecar_path))}",
        highlight=False,
        soft_wrap=True,
    )
    console.print(result.parity.describe(), highlight=False, markup=False, soft_wrap=True)


# -- navrl render -------------------------------------------------------------------------


@app.command("render")
def render_cmd(
    target: Annotated[
        str,
        typer.Argument(
            metavar="RUN|FILE.mcap",
            help="A run id or name, or a recording made by navrl eval --record (a .mcap file).",
            show_default=False,
        ),
    ],
    output: Annotated[
        str,  # not Path: it would drop a trailing '/', which outputs.check_output refuses
        typer.Option("-o", "--output", metavar="FILE.png", help="The PNG file to write.", show_default=False),
    ],
    episodes: Annotated[
        int, typer.Option(min=1, max=MAX_PANELS, help="Episodes to draw (of a recording: its first N).")
    ] = 9,
    checkpoint: Annotated[
        str | None, typer.Option(help="RUN only: best, last, or a step number [default: best].")
    ] = None,
    world: Annotated[str | None, typer.Option(help="RUN only: drive in another world (transfer).")] = None,
    seed: Annotated[
        int | None,
        typer.Option(min=0, max=10**8, help="RUN only: evaluation seed, as for navrl eval [default: 0]."),
    ] = None,
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Draw evaluation trajectories over the world map, coloured by outcome, to a PNG.

    For RUN it runs the test episodes navrl eval would (same seeds, deterministic policy)
    and does not store that evaluation. One map holds every path where the layout is fixed;
    worlds that re-draw obstacles every episode (boxes) get one panel per episode.
    """
    with user_errors():
        protect = guard_outputs({"-o": output}, inputs=(target, world), store=store, suffix=".png")
        if target.lower().endswith(".mcap"):
            from navrl.sim.render import render_recording

            run_only = (("--checkpoint", checkpoint), ("--world", world), ("--seed", seed))
            given = [name for name, value in run_only if value is not None]
            if given:
                raise NavrlError(f"{', '.join(given)}: for a run, not for a recording")
            summary = render_recording(target, output, episodes=episodes, protect=protect)
        else:
            from navrl.evaluate import render_checkpoint

            with _open_store(store) as st:
                summary = render_checkpoint(
                    st,
                    target,
                    output,
                    which=checkpoint or "best",
                    world=world,
                    episodes=episodes,
                    seed=seed or 0,
                )
    if as_json:
        print_json(summary)
        return
    from navrl.sim.render import counted

    counts = ", ".join(f"{n} {outcome}" for outcome, n in summary["counts"].items())
    console.print(
        f"wrote {escape(summary['output'])}: {counted(summary['episodes'])} in {escape(summary['world'])} "
        f"({counts}; {'one panel per episode' if summary['layout'] == 'panels' else 'one map'})",
        highlight=False,
        soft_wrap=True,
    )


if __name__ == "__main__":
    app()
