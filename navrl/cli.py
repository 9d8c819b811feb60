"""The `navrl` command line: thin typer commands that parse, call one function and print."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from navrl import __version__
from navrl.errors import NavrlError

app = typer.Typer(
    name="navrl",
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


# -- navrl worlds -------------------------------------------------------------------------

JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]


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
        world = get_world(name)
        info = describe_world(world)
        if output is not None:
            from navrl.sim.env import NavEnv
            from navrl.sim.render import save_png, snapshot

            env = NavEnv(world=name)
            try:
                env.reset(seed=seed)
                save_png(snapshot(env.sim, 0), output, title=f"{world.name} (seed {seed})")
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
    """List every simulator setting (the keys of --set) with its default and meaning."""
    from navrl.config import SimConfig, describe

    rows = describe(SimConfig)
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
    episodes: Annotated[int, typer.Option(min=1, help="Number of episodes.")] = 10,
    seed: Annotated[int, typer.Option(help="Seed of the first episode; episode k uses seed + k.")] = 0,
    action: Annotated[str, typer.Option(help="Action space: discrete or continuous.")] = "discrete",
    overrides: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override a simulator setting, e.g. --set lidar.n_beams=24 (repeatable)."),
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


if __name__ == "__main__":
    app()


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
