"""navrl compare: runs side by side, statistics across seeds."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.markup import escape

from navrl.cli.app import (
    JsonOpt,
    StoreOpt,
    _open_store,
    app,
    console,
    err_console,
    guard_outputs,
    print_json,
    user_errors,
)
from navrl.cli.views import print_comparison


@app.command()
def compare(
    run_refs: Annotated[
        list[str] | None, typer.Argument(metavar="RUN", help="Runs by id or name (default: all).")
    ] = None,
    where: Annotated[
        list[str] | None,
        typer.Option(
            "--where",
            help="Keep runs where key=value or key!=value "
            "(a setting, or status, world, seed, name, tag, sweep).",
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
    from navrl.pictures import plot_comparison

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
        from navrl.cli.views import to_markdown

        typer.echo(to_markdown(result))
    else:
        print_comparison(result)
        if plot is not None:
            console.print(f"wrote {escape(str(plot))}", highlight=False)
    for warning in result.warnings:
        err_console.print(f"[yellow]warning:[/] {escape(warning)}", highlight=False, soft_wrap=True)


@app.command()
def plot(
    run_refs: Annotated[
        list[str] | None, typer.Argument(metavar="RUN", help="Runs by id or name (default: all).")
    ] = None,
    metric: Annotated[
        list[str] | None,
        typer.Option(
            "--metric",
            help="A stored metric (learner/q_mean, learner/loss, eval/success_rate, time/sps, ...); "
            "repeat for one panel each.",
        ),
    ] = None,
    where: Annotated[
        list[str] | None,
        typer.Option("--where", help="Keep runs where key=value or key!=value (as in navrl compare)."),
    ] = None,
    group_by: Annotated[
        list[str] | None,
        typer.Option("--group-by", help="Group by these settings (default: same settings but the seed)."),
    ] = None,
    smooth: Annotated[int, typer.Option(help="Points of the trailing moving average (1: none).")] = 1,
    x_axis: Annotated[
        str, typer.Option("--x", help="steps (env steps) or wall (training wall time).")
    ] = "steps",
    output: Annotated[str | None, typer.Option("-o", "--output", metavar="FILE.png", help="The PNG.")] = None,
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Curves of stored metrics against env steps or wall time, one panel per metric, runs
    grouped as in navrl compare (mean with a 95% bootstrap band, thin lines per run)."""
    from navrl.curves import metric_curves
    from navrl.errors import NavrlError
    from navrl.pictures import counted, plot_curves

    with user_errors():
        if output is None and not as_json:
            raise NavrlError("give -o FILE.png for the picture, or --json for the data")
        with _open_store(store) as st:
            protect = guard_outputs({"-o": output}, store=st.url, suffix=".png")
            curves = metric_curves(
                st,
                run_refs or [],
                metrics=metric or [],
                where=where or [],
                group_by=group_by or [],
                smooth=smooth,
                x_axis=x_axis,
            )
            if output is not None:
                plot_curves(curves, output, protect=protect)
    if as_json:
        print_json(curves.to_dict() | {"output": output})
    else:
        groups = {g.label for panel in curves.panels.values() for g in panel}
        console.print(
            f"wrote {escape(str(output))}: {counted(len(curves.metrics), 'panel')} "
            f"({', '.join(curves.metrics)}), {counted(len(groups), 'group')}, "
            f"{counted(len(curves.runs), 'run')}",
            highlight=False,
            soft_wrap=True,
        )
    for warning in curves.warnings:
        err_console.print(f"[yellow]warning:[/] {escape(warning)}", highlight=False, soft_wrap=True)
