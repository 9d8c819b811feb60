"""navrl runs: list, show and delete the runs in the store."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from navrl.cli.app import (
    JsonOpt,
    RunArg,
    StoreOpt,
    _open_store,
    app,
    console,
    err_console,
    print_json,
    user_errors,
)
from navrl.cli.views import sparkline

runs_app = typer.Typer(help="The runs in the store: list, show, delete.", no_args_is_help=True)
app.add_typer(runs_app, name="runs")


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
