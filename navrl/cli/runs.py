"""navrl runs: list, show and delete the runs in the store."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.markup import escape

from navrl.cli.app import (
    JsonOpt,
    RunArg,
    StoreOpt,
    _open_store,
    app,
    console,
    print_json,
    user_errors,
)
from navrl.cli.views import print_run, print_runs, warn_damaged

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
    print_runs(rows)
    warn_damaged(runs)


def _source_run(st, run):
    """The run ``run`` started from (``init.run``), None when it started fresh or that run is gone."""
    from navrl.errors import NavrlError

    source = (run.config.get("init") or {}).get("run")
    if source is None:
        return None
    try:
        return st.get_run(source)
    except NavrlError:
        return None


@runs_app.command("show")
def runs_show(run_ref: RunArg, store: StoreOpt = None, as_json: JsonOpt = False) -> None:
    """A run's config, status, checkpoints, last evaluation and learning curve."""
    with user_errors(), _open_store(store) as st:
        run = st.get_run(run_ref)
        checkpoints = st.list_checkpoints(run.id)
        evaluations = st.list_evaluations(run.id)
        curve = st.metric_history(run.id, "eval/success_rate")
        returns = st.metric_history(run.id, "train/episode_return")
        stages = st.metric_history(run.id, "curriculum/stage")
        source = _source_run(st, run)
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
                        "eval_seed": e.eval_seed,
                        "deterministic": e.deterministic,
                        "conditions": e.conditions,
                    }
                    for e in evaluations
                ],
            }
        )
        return
    print_run(run, checkpoints, evaluations, curve, returns, source, stages)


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
        waiting = st.runs_waiting_on(run.id)
        named = ", ".join(f"{child.id} ({child.name})" for child in waiting)
        stranded = (
            f"run {named} starts from it and has not trained yet: it could no longer train"
            if len(waiting) == 1
            else f"runs {named} start from it and have not trained yet: they could no longer train"
        )
        if not yes:
            typer.confirm(
                f"Delete run {run.id} ({run.name}) with its checkpoints, metrics and evaluations?"
                + (f" ({stranded})" if waiting else ""),
                abort=True,
            )
        st.delete_run(run.id)
    console.print(f"deleted run {run.id} ({escape(run.name)})", highlight=False)
    if waiting:
        console.print(f"note: {escape(stranded)}", highlight=False)
