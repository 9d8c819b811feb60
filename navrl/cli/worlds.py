"""navrl worlds (list, show), navrl config keys, navrl rollout: the simulator without a store."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from navrl.cli.app import (
    MAX_EPISODES,
    JsonOpt,
    app,
    console,
    guard_outputs,
    print_json,
    user_errors,
)
from navrl.cli.views import print_worlds

worlds_app = typer.Typer(help="The built-in arenas, and world files.", no_args_is_help=True)
app.add_typer(worlds_app, name="worlds")
config_app = typer.Typer(help="The settings navrl knows.", no_args_is_help=True)
app.add_typer(config_app, name="config")


@worlds_app.command("list")
def worlds_list(as_json: JsonOpt = False) -> None:
    """List the built-in worlds."""
    from navrl.sim.worlds import WORLDS, describe_world

    rows = [describe_world(w) for w in WORLDS.values()]
    if as_json:
        print_json(rows)
        return
    print_worlds(rows)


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
            from navrl.pictures import save_png
            from navrl.sim.env import NavEnv
            from navrl.sim.render import snapshot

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
    console.print(f"[bold]{escape(info['name'])}[/]: {escape(info['description'])}", highlight=False)
    console.print(
        f"size {info['size_m'][0]:g} × {info['size_m'][1]:g} m, difficulty {info['difficulty']}, "
        f"{info['fixed_obstacles']} fixed and {info['random_obstacles']} random obstacles"
    )
    if output is not None:
        console.print(f"wrote {escape(str(output))}", highlight=False)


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
