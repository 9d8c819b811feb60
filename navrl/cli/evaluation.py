"""navrl eval: measure a checkpoint on fixed test episodes."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from navrl.cli.app import (
    MAX_EPISODES,
    JsonOpt,
    RunArg,
    StoreOpt,
    _open_store,
    app,
    console,
    guard_outputs,
    print_json,
    user_errors,
)
from navrl.cli.views import print_evaluation, print_robustness


@app.command("eval")
def eval_cmd(
    run_ref: RunArg,
    checkpoint: Annotated[str, typer.Option(help="best, last, or a step number.")] = "best",
    world: Annotated[str | None, typer.Option(help="Evaluate in another world (transfer).")] = None,
    episodes: Annotated[
        int,
        typer.Option(
            min=1, max=MAX_EPISODES, help="Episodes (fixed seeds; in a mix of worlds, in each world)."
        ),
    ] = 200,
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
    robustness: Annotated[
        bool,
        typer.Option(
            "--robustness",
            help="Also run the episodes under each standard perturbation of the sensor and the drive "
            "(noise ×3, 10% dropout, 2 periods of latency, ...): one table, stored with the run.",
        ),
    ] = False,
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Measure a checkpoint on fixed episodes: success / collision / timeout with 95% CIs, return, SPL."""
    from navrl.evaluate import UnstoredEvaluation, evaluate_checkpoint

    if robustness:
        _robustness(run_ref, checkpoint, world, episodes, seed, stochastic, record, store, as_json)
        return
    with user_errors():
        guard_outputs({"--record": record}, inputs=(world,), store=store, suffix=".mcap")
    with user_errors(), _open_store(store) as st:
        try:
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
        except UnstoredEvaluation as exc:
            _print_result(exc.result, exc.checkpoint, None, as_json)
            raise
    _print_result(result, ckpt, record, as_json)


def _print_result(result, ckpt, record, as_json: bool) -> None:
    ev = result.to_dict()
    recorded = None if record is None else {"path": str(Path(record)), "bytes": Path(record).stat().st_size}
    if as_json:
        print_json({"checkpoint_step": ckpt.step, **ev, **({"record": recorded} if recorded else {})})
        return
    print_evaluation(ev, title=f"run {ckpt.run_id}, checkpoint at {ckpt.step:,} steps ({ckpt.kind})")
    if recorded is not None:
        console.print(
            f"recorded {len(result.episodes)} episode{'' if len(result.episodes) == 1 else 's'} "
            f"to {escape(str(record))} "
            f"({recorded['bytes'] / 1e6:.2f} MB); open it in Foxglove",
            highlight=False,
            soft_wrap=True,
        )


def _robustness(run_ref, checkpoint, world, episodes, seed, stochastic, record, store, as_json) -> None:
    """`navrl eval --robustness`: the nominal and perturbed evaluations, one table."""
    from navrl.errors import NavrlError
    from navrl.evaluate import UnstoredEvaluation
    from navrl.robustness import evaluate_robustness

    with user_errors():
        if record is not None or stochastic:
            raise NavrlError(
                "--robustness evaluates the deterministic policy without recording; "
                "leave out " + ("--record" if record is not None else "--stochastic")
            )
        with _open_store(store) as st:
            try:
                rows, ckpt = evaluate_robustness(
                    st, run_ref, which=checkpoint, world=world, episodes=episodes, seed=seed
                )
            except UnstoredEvaluation as exc:
                _print_robustness(exc.result, exc.checkpoint, as_json)
                raise
    _print_robustness(rows, ckpt, as_json)


def _print_robustness(rows, ckpt, as_json: bool) -> None:
    nominal = rows[0].result
    table = [row.to_dict(nominal) for row in rows]
    if as_json:
        print_json({"checkpoint_step": ckpt.step, "conditions": table})
        return
    print_robustness(
        table, title=f"run {ckpt.run_id}, checkpoint at {ckpt.step:,} steps ({ckpt.kind}): robustness"
    )
