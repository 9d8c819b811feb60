"""navrl sweep: settings × seeds as ordinary runs, trained on Ray; `sweep show`, `sweep list`."""

from __future__ import annotations

import sys
from contextlib import nullcontext, redirect_stdout
from typing import Annotated

import typer
from rich.markup import escape

from navrl.cli.app import (
    AlgoOpt,
    ConfigOpt,
    JsonOpt,
    StoreOpt,
    _open_store,
    app,
    console,
    err_console,
    print_json,
    user_errors,
)
from navrl.errors import NavrlError

SWEEP_HELP = """Try settings over seeds, every trial an ordinary run in the store, trained on Ray.

\b
    navrl sweep NAME --set key=v1,v2 ... [--seeds 1-5]   create sweep NAME and run it
    navrl sweep NAME                                      continue it (finished trials are kept)
    navrl sweep show NAME                                 its trials and the best settings
    navrl sweep list                                      the store's sweeps

The trials run on a local Ray with --workers at a time (one core each), or on a Ray cluster
(--address). Compare them with `navrl compare --where sweep=NAME`.
"""


@app.command(help=SWEEP_HELP)
def sweep(
    name: Annotated[str, typer.Argument(metavar="NAME", help="The sweep (or: show NAME, list).")],
    shown: Annotated[str | None, typer.Argument(metavar="[SWEEP]", help="With show: the sweep.")] = None,
    sets: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            help="key=v1,v2 sweeps a setting (a grid of every --set), key=v fixes it for all trials; "
            "key=lo..hi or key=log:lo..hi is a range for --search random|optuna. Repeatable.",
        ),
    ] = None,
    variants: Annotated[
        list[str] | None,
        typer.Option(
            "--variant",
            metavar="'LABEL: key=v key=v'",
            help="A labelled point of settings that go together (repeatable; 'LABEL:' is the defaults).",
        ),
    ] = None,
    seeds: Annotated[str, typer.Option("--seeds", help="Seeds of every point: 1-5, 1,2,7.")] = "1",
    grid: Annotated[bool, typer.Option("--grid", help="Every point of the space (the default).")] = False,
    samples: Annotated[
        int | None, typer.Option("--samples", min=1, help="Points to draw (random, optuna).")
    ] = None,
    search: Annotated[
        str | None, typer.Option("--search", help="grid, random or optuna (Optuna's TPE sampler).")
    ] = None,
    search_seed: Annotated[int, typer.Option("--search-seed", min=0, help="Seed of the search.")] = 0,
    algo: AlgoOpt = None,
    world: Annotated[str | None, typer.Option("--world", help="World(s): a,b sweeps over them.")] = None,
    steps: Annotated[int | None, typer.Option("--steps", min=1, help="Env steps per trial.")] = None,
    config: ConfigOpt = None,
    metric: Annotated[
        str,
        typer.Option(
            "--metric",
            help="Score of a trial: its run's highest value of this metric, one where higher is better.",
        ),
    ] = "eval/success_rate",
    test_episodes: Annotated[
        int,
        typer.Option(
            "--test-episodes",
            min=0,
            help="After training, `navrl eval` each trial on this many test episodes.",
        ),
    ] = 0,
    workers: Annotated[
        int | None,
        typer.Option("--workers", min=1, help="Trials at once (default: cores / --cpus-per-trial)."),
    ] = None,
    cpus_per_trial: Annotated[int, typer.Option("--cpus-per-trial", min=1, help="Cores of each trial.")] = 1,
    address: Annotated[
        str | None,
        typer.Option(
            "--address", help="A Ray cluster: auto, HOST:PORT or ray://HOST:PORT (default: a local Ray)."
        ),
    ] = None,
    retry_failed: Annotated[
        bool, typer.Option("--retry-failed", help="Also try failed trials again.")
    ] = False,
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    from navrl import sweep as sweeps

    space = {  # the options that define a sweep's space, by whether each was given
        "--set": sets,
        "--variant": variants,
        "--seeds": seeds != "1",
        "--grid": grid,
        "--samples": samples is not None,
        "--search": search,
        "--search-seed": search_seed != 0,
        "--algo": algo,
        "--world": world,
        "--steps": steps is not None,
        "--config": config,
        "--metric": metric != sweeps.DEFAULT_METRIC,
        "--test-episodes": test_episodes,
    }
    defining = any(bool(given) for given in space.values())
    if name in ("show", "list"):
        running = {
            "--workers": workers,
            "--cpus-per-trial": cpus_per_trial != 1,
            "--address": address,
            "--retry-failed": retry_failed,
        }
        ignored = [flag for flag, given in {**space, **running}.items() if given]
        if ignored:
            with user_errors():
                raise NavrlError(f"navrl sweep {name} only reads the store; it takes no {', '.join(ignored)}")
        (_show if name == "show" else _list)(shown, store, as_json)
        return
    if shown is not None:
        with user_errors():
            raise NavrlError(
                f"navrl sweep {name} takes no second argument ({shown!r}); see navrl sweep --help"
            )
    spec = None
    with user_errors():
        if grid and (search not in (None, "grid") or samples is not None):
            raise NavrlError("--grid tries every point; leave out --samples and --search")
        if defining:  # the space and every trial's settings checked before a store is opened or made
            spec = sweeps.build_spec(
                sets=sets or (),
                variants=variants or (),
                seeds=seeds,
                search=search,
                samples=samples,
                search_seed=search_seed,
                algo=algo,
                world=world,
                steps=steps,
                config_file=None if config is None else str(config),
                metric=metric,
                test_episodes=test_episodes,
                cpus_per_trial=cpus_per_trial,
            )
            sweeps.check_sweep(name, spec)
        sweeps.check_ray(address)  # a dead address leaves nothing either
        sweeps.check_workers(address, workers, cpus_per_trial)
    count = workers or max(1, len(sweeps.local_cores()) // cpus_per_trial)
    try:
        if defining:  # Ray started (or joined) before a store is made: a Ray that fails leaves none
            with user_errors():
                sweeps.start_ray(address, count, cpus_per_trial)
        with user_errors(), _open_store(store, create=defining) as st:
            existing = {s.name for s in st.list_sweeps()}
            if name in existing:
                # The command that made it, again (after Ctrl-C, say), continues it; another space is refused.
                if defining and not sweeps.same_space(st.get_sweep(name), spec):
                    raise NavrlError(
                        f"sweep {name!r} exists with another space; `navrl sweep {name}` alone continues it "
                        "(its space is stored), or give a new name for another space"
                    )
            elif spec is None:
                raise NavrlError(
                    f"no sweep {name!r} in the store; create it with settings to sweep: "
                    f"navrl sweep {name} --set key=v1,v2 [--seeds 1-5]"
                )
            else:
                created = sweeps.create_sweep(st, name, spec)
                if not as_json:
                    trials = f"{len(created.trials)} trials stored"
                    if spec.search == "optuna":
                        trials = f"its trials are stored as optuna asks for them, {spec.samples} in all"
                    console.print(
                        f"sweep [bold]{escape(name)}[/]: {spec.n_points} points × {len(spec.seeds)} seeds "
                        f"({spec.search}); {trials}",
                        highlight=False,
                    )
            outcome = _run(st, name, count, cpus_per_trial, address, retry_failed, as_json)
            summaries = sweeps.summarize(st, outcome.sweep)
    finally:
        _stop_ray()  # the local Ray this command started, or its connection to a cluster
    _report(outcome, summaries, as_json)


def _run(st, name, workers, cpus_per_trial, address, retry_failed, as_json):
    from rich.live import Live

    from navrl import sweep as sweeps
    from navrl.cli.views import sweep_progress

    live = Live(console=console, refresh_per_second=2, transient=True) if not as_json else None
    scores: dict = {}  # a finished trial's score, read once

    def on_progress(current) -> None:
        if live is not None:
            summaries = sweeps.summarize(st, current, finished_only=True, cache=scores)
            live.update(sweep_progress(summaries, name, workers))

    try:
        if live is not None:
            live.start()
            on_progress(st.get_sweep(name))

        # Ray prints what its workers report (a worker that died, say) on stdout: with --json,
        # stdout holds the JSON alone, so those lines go to stderr.
        with redirect_stdout(sys.stderr) if as_json else nullcontext():
            return sweeps.run_sweep(
                st,
                name,
                workers=workers,
                cpus_per_trial=cpus_per_trial,
                address=address,
                retry_failed=retry_failed,
                on_progress=on_progress,
            )
    except KeyboardInterrupt:
        err_console.print(
            f"interrupted; running trials resume from their checkpoints with: navrl sweep {name}",
            highlight=False,
        )
        raise typer.Exit(130) from None
    finally:
        if live is not None:
            live.stop()


def _stop_ray() -> None:
    try:
        import ray
    except ImportError:
        return
    if ray.is_initialized():
        ray.shutdown()


def _report(outcome, summaries, as_json: bool) -> None:
    from navrl import sweep as sweeps
    from navrl.cli.views import print_sweep

    best = sweeps.best_point(summaries)
    if as_json:
        print_json(
            _sweep_json(outcome.sweep, summaries, best) | {"wall_s": outcome.wall_s, "failed": outcome.failed}
        )
    else:
        print_sweep(outcome.sweep, summaries, best)
        console.print(f"wall time {outcome.wall_s / 60:.1f} min", highlight=False)
        for run_name, why in outcome.failed:
            err_console.print(
                f"trial {escape(run_name)} failed: {escape(why)}", highlight=False, soft_wrap=True
            )
    if outcome.failed:
        raise typer.Exit(1)


def _sweep_json(sw, summaries, best) -> dict:
    return {
        "name": sw.name,
        "spec": sw.spec,
        "points": [
            {
                "point": p.index,
                "settings": p.settings,
                "states": list(p.states),
                "score": p.score,
                "scores": list(p.scores),
                "test_success": list(p.test),
            }
            for p in summaries
        ],
        "trials": [
            {
                "point": t.point,
                "seed": t.seed,
                "run": None if t.run is None else t.run.name,
                "run_id": None if t.run is None else t.run.id,
                "status": None if t.run is None else t.run.status,
                "attempts": t.attempts,
                "error": t.error,
            }
            for t in sw.trials
        ],
        "best": None
        if best is None
        else {"point": best.index, "settings": best.settings, "score": best.score},
    }


def _show(name: str | None, store: str | None, as_json: bool) -> None:
    from navrl import sweep as sweeps
    from navrl.cli.views import print_sweep

    with user_errors():
        if name is None:
            raise NavrlError("navrl sweep show NAME: name the sweep (navrl sweep list shows them)")
        with _open_store(store) as st:
            sw = st.get_sweep(name)
            summaries = sweeps.summarize(st, sw)
    best = sweeps.best_point(summaries)
    if as_json:
        print_json(_sweep_json(sw, summaries, best))
        return
    print_sweep(sw, summaries, best)


def _list(extra: str | None, store: str | None, as_json: bool) -> None:
    from navrl import sweep as sweeps
    from navrl.cli.views import print_sweep_list

    with user_errors():
        if extra is not None:
            raise NavrlError(f"navrl sweep list takes no argument ({extra!r})")
        with _open_store(store) as st:
            rows = [(sw, [sweeps.trial_state(t) for t in sw.trials]) for sw in st.list_sweeps()]
    if as_json:
        print_json([{"name": sw.name, "trials": len(states), "states": states} for sw, states in rows])
        return
    print_sweep_list(rows)
