"""navrl render: evaluation trajectories over the world map, to a PNG."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from navrl.cli.app import (
    MAX_PANELS,
    JsonOpt,
    StoreOpt,
    _open_store,
    app,
    guard_outputs,
    print_json,
    user_errors,
)
from navrl.cli.views import print_picture_summary
from navrl.errors import NavrlError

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
            from navrl.pictures import render_recording

            run_only = (("--checkpoint", checkpoint), ("--world", world), ("--seed", seed))
            given = [name for name, value in run_only if value is not None]
            if given:
                raise NavrlError(f"{', '.join(given)}: for a run, not for a recording")
            summary = render_recording(target, output, episodes=episodes, protect=protect)
        else:
            if Path(target).is_file():  # a file that is there was meant as a recording, not a run
                raise NavrlError(
                    f"{target} is not a recording (navrl eval --record writes *.mcap); a run is "
                    "given by its id or name"
                )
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
    print_picture_summary(summary)
