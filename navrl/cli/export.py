"""navrl export checkpoint: a deployable policy and its sidecar."""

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
    guard_outputs,
    print_json,
    user_errors,
)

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
    """Write a checkpoint's policy (env observation → command: v m/s and ω rad/s, or the swing-up's
    force N) and a JSON sidecar, parity-checked."""
    from navrl.export import OUTPUT_SUFFIXES, export_checkpoint

    with user_errors():  # an unknown format: the export says so
        guard_outputs({"-o": output}, store=store, suffix=OUTPUT_SUFFIXES.get(fmt))
    with user_errors(), _open_store(store) as st:
        result = export_checkpoint(st, run_ref, which=checkpoint, fmt=fmt, output=output)
    meta = result.sidecar
    if as_json:
        print_json({"path": str(result.path), "sidecar_path": str(result.sidecar_path), **meta})
        return
    run, ckpt = meta["run"], meta["checkpoint"]
    opset = f", opset {meta['onnx_opset']}" if meta["onnx_opset"] is not None else ""
    size_kb = result.path.stat().st_size / 1e3
    where = meta.get("world", meta["env"])
    console.print(
        f"run {run['id']} ({escape(run['name'])}): {meta['algo']} in {escape(where)}, "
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
