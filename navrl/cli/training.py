"""navrl create, train and resume."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.markup import escape

from navrl.cli.app import (
    AlgoOpt,
    ConfigOpt,
    EnvOpt,
    EnvsOpt,
    InitFromOpt,
    InitReplayOpt,
    JsonOpt,
    NameOpt,
    RunArg,
    SeedOpt,
    SetOpt,
    StepsOpt,
    StoreOpt,
    WorldOpt,
    _new_run,
    _open_store,
    app,
    console,
    err_console,
    print_json,
    user_errors,
)
from navrl.cli.views import print_training_result, training_progress
from navrl.errors import NavrlError


def _announce(run, as_json: bool) -> None:
    from navrl.config import PLANNING_ALGORITHMS

    if not as_json:
        steps = "plans once" if run.algo in PLANNING_ALGORITHMS else f"{run.steps_planned:,} steps"
        console.print(
            f"run [bold]{run.id}[/] ([bold]{escape(run.name)}[/]): {run.algo} in {escape(run.world)}, "
            f"{steps}, seed {run.seed}",
            highlight=False,
        )


@app.command()
def create(
    algo: AlgoOpt = None,
    env: EnvOpt = None,
    world: WorldOpt = None,
    steps: StepsOpt = None,
    seed: SeedOpt = None,
    name: NameOpt = None,
    config: ConfigOpt = None,
    overrides: SetOpt = None,
    envs: EnvsOpt = None,
    init_from: InitFromOpt = None,
    init_replay: InitReplayOpt = None,
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Create a run (config: defaults < --config file < --set) without training it."""
    with (
        user_errors(),
        _new_run(
            store,
            name,
            algo=algo,
            env=env,
            world=world,
            steps=steps,
            seed=seed,
            config_file=config,
            overrides=overrides,
            envs=envs,
            init_from=init_from,
            init_replay=init_replay,
        ) as (_, run),
    ):
        if as_json:
            print_json({"id": run.id, "name": run.name, "status": run.status})
        else:
            _announce(run, False)


def _train_run(st, run, *, resume: bool, as_json: bool, steps: int | None = None) -> None:
    """Train ``run`` with a progress bar; exit 130 when interrupted."""
    from navrl.runs import start_training, train
    from navrl.stopping import INTERRUPTED_EXIT_CODE, stop_on_signals

    # From the claim on, Ctrl-C only sets the flag: the loop then stops at once, the run interrupted.
    with stop_on_signals() as stop:
        trainer = start_training(st, run, resume=resume, steps=steps)  # refusals come before torch loads
        run = trainer.run
        _announce(run, as_json)
        bar, trainer.on_progress = training_progress(run, trainer.loop.step, quiet=as_json)
        with bar:
            result = train(trainer, stop)
    if result.status == "interrupted":
        said = (
            f"interrupted while planning; nothing was kept. Plan it again with: navrl resume {run.id}"
            if trainer.algorithm.plans
            else f"interrupted at {result.step:,} steps; checkpoint saved. "
            f"Continue with: navrl resume {run.id}"
        )
        err_console.print(said, highlight=False)
        if as_json:
            print_json({"id": run.id, "name": run.name, "status": result.status, "step": result.step})
        raise typer.Exit(INTERRUPTED_EXIT_CODE)
    if trainer.stages and trainer.loop.stage < trainer.stages - 1:  # its own task never trained
        err_console.print(
            f"run {run.id} ended in stage {trainer.loop.stage + 1} of {trainer.stages} of its curriculum: "
            f"its own task, the last stage, has not trained (no best checkpoint); train on with "
            f"`navrl resume {run.id} --steps N`",
            highlight=False,
        )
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
    print_training_result(run, result, trainer.cfg.train, trainer.loop.recent_success)


@app.command()
def train(
    run_ref: Annotated[
        str | None, typer.Argument(metavar="[RUN]", help="Train this created run instead.")
    ] = None,
    algo: AlgoOpt = None,
    env: EnvOpt = None,
    world: WorldOpt = None,
    steps: StepsOpt = None,
    seed: SeedOpt = None,
    name: NameOpt = None,
    config: ConfigOpt = None,
    overrides: SetOpt = None,
    envs: EnvsOpt = None,
    init_from: InitFromOpt = None,
    init_replay: InitReplayOpt = None,
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Create a run and train it (or train a run made by `navrl create`). Ctrl-C checkpoints."""
    with user_errors():
        if run_ref is not None:
            given = [algo, env, world, steps, seed, name, config, overrides, envs, init_from, init_replay]
            if any(v is not None for v in given):
                raise NavrlError(
                    "settings apply when a run is created; `navrl train RUN` trains it as created"
                )
            with _open_store(store) as st:
                _train_run(st, st.get_run(run_ref), resume=False, as_json=as_json)
            return
        with _new_run(
            store,
            name,
            algo=algo,
            env=env,
            world=world,
            steps=steps,
            seed=seed,
            config_file=config,
            overrides=overrides,
            envs=envs,
            init_from=init_from,
            init_replay=init_replay,
        ) as (st, run):
            _train_run(st, run, resume=False, as_json=as_json)


@app.command()
def resume(
    run_ref: RunArg,
    steps: Annotated[
        int | None,
        typer.Option(
            "--steps",
            min=1,
            help="Train to this many steps in all: the new plan, more than the run has done.",
        ),
    ] = None,
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Continue a run exactly where its latest checkpoint left it."""
    with user_errors(), _open_store(store) as st:
        run = st.get_run(run_ref)
        _train_run(st, run, resume=True, as_json=as_json, steps=steps)
