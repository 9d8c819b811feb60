"""Policy export: a run's checkpoint as one ONNX, TorchScript or state-dict file, checked for parity.

The exported module is policy only: it maps the raw env observation (float32, (B, O), the
vector the env returns, as the sidecar's ``observation`` describes it) to the robot command,
with the action post-processing inside the graph, so a robot needs nothing of navrl to drive:

* DQN: ``q_values`` (B, A) → ``action`` = argmax (int64, B) → ``command`` = that row of the
  discrete action table, in physical units.
* TD3: ``action`` = the actor's tanh output in [-1, 1]^C → ``command``, scaled exactly as the
  env does it (:class:`~navrl.export.tasks.CommandSpec`).

``command`` (B, C) float32 is held for one control period: ``[v_mps, omega_radps]`` for
navigation, ``[force_n]`` for the swing-up (:mod:`navrl.export.tasks`).

A real laser driver reports +inf for "no return" and NaN for an invalid beam, which the env
never does: the graph first makes the lidar slots finite and in the env's range
(:func:`sanitise_lidar`), and a policy output that is still NaN (a NaN among the other
features) gives the command zero (stop, no force), never a NaN. A JSON
sidecar (``FILE.json``) beside the file describes the observation, the action, the run and
checkpoint, the inputs and outputs, the file's sha256 and the parity figures.

Before anything is written, the exported file is loaded back the way a user would load it
(onnxruntime, ``torch.jit.load``, or the state dict into a rebuilt module) and run on env
observations from seeded episodes; it must agree with the torch policy followed by the env's
own action mapping. Both output paths are checked first (:mod:`navrl.outputs`: not the
store, not a directory or a device); the file and its sidecar are written to temporary names
beside them and renamed once that holds, so a failed export leaves the old files as they were.

Shape suffixes: B batch, O observation size, A discrete actions.
"""

from __future__ import annotations

import contextlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from navrl import __version__
from navrl.checkpoints import load_policy, policy_checkpoint, run_config
from navrl.config import RunConfig, file_sha256
from navrl.errors import NavrlError
from navrl.export.formats import ONNX_OPSET, load_exported, write_onnx, write_torch, write_torchscript
from navrl.export.heads import (
    INPUT_NAME,
    ContinuousCommandPolicy,
    DiscreteCommandPolicy,
    _discrete,
    command_policy,
    output_names,
    policy_from_state_dict,
    state_dict_payload,
)
from navrl.export.parity import PARITY_ROBOTS, Parity, check_parity, sample_observations
from navrl.export.tasks import CommandSpec, command_spec
from navrl.learners.registry import algorithm
from navrl.outputs import PathLike, atomic_outputs, cannot_write
from navrl.sim.tasks import action_space, make_sim
from navrl.store import Checkpoint, Run, Store
from navrl.store.urls import store_files

__all__ = [
    "FORMATS",
    "ONNX_OPSET",
    "OUTPUT_SUFFIXES",
    "SUFFIXES",
    "CommandSpec",
    "ContinuousCommandPolicy",
    "DiscreteCommandPolicy",
    "ExportResult",
    "Parity",
    "command_policy",
    "export_checkpoint",
    "output_names",
    "policy_from_state_dict",
]

FORMATS = ("onnx", "torchscript", "state-dict")
SUFFIXES = {"onnx": ".onnx", "torchscript": ".pt", "state-dict": ".state-dict.pt"}
"""The default file name is ``<run name>-<step><suffix>`` in the working directory."""
OUTPUT_SUFFIXES = {"onnx": (".onnx",), "torchscript": (".pt", ".pth"), "state-dict": (".pt", ".pth")}
"""The endings an ``-o`` file of each format may have."""
SIDECAR_FORMAT = "navrl-export"
SIDECAR_VERSION = 1


# --- the export -------------------------------------------------------------------------


@dataclass(frozen=True)
class ExportResult:
    path: Path
    sidecar_path: Path
    parity: Parity
    sidecar: dict[str, Any]
    """The sidecar's contents."""


def require_onnx() -> None:
    """Raise a one-line error naming the extra to install when the ONNX packages are missing."""
    for module in ("onnx", "onnxruntime", "onnxscript"):
        try:
            __import__(module)
        except ImportError:
            raise NavrlError(
                f"--format onnx needs the packages onnx, onnxruntime and onnxscript ({module} is missing): "
                "pip install 'navrl[export]'"
            ) from None


def default_output(run_name: str, step: int, fmt: str) -> Path:
    """``<run name>-<step><suffix>`` in the working directory."""
    return Path(f"{run_name}-{step}{SUFFIXES[fmt]}")


def sidecar_path(path: PathLike) -> Path:
    """``FILE.json`` beside ``FILE``."""
    return Path(f"{path}.json")


def _io_spec(algo: str, spec: CommandSpec) -> tuple[list[dict], list[dict]]:
    """The inputs and outputs of the exported model, for the sidecar."""
    inputs = [
        {
            "name": INPUT_NAME,
            "dtype": "float32",
            "shape": ["batch", spec.obs_size],
            "meaning": "the env observation, laid out as 'observation' says",
        }
    ]
    width = len(spec.names)
    command = {"name": "command", "dtype": "float32", "shape": ["batch", width], "meaning": spec.meaning}
    if _discrete(algo):
        n_actions = len(spec.table_AC)
        outputs = [
            command,
            {"name": "action", "dtype": "int64", "shape": ["batch"], "meaning": "greedy action index"},
            {"name": "q_values", "dtype": "float32", "shape": ["batch", n_actions], "meaning": "Q(s, a)"},
        ]
    else:
        outputs = [
            command,
            {
                "name": "action",
                "dtype": "float32",
                "shape": ["batch", width],
                "meaning": "actor output in [-1, 1]",
            },
        ]
    return inputs, outputs


def write_exported(module: nn.Module, fmt: str, cfg: RunConfig, spec: CommandSpec, path: Path) -> None:
    if fmt == "onnx":
        write_onnx(module, spec.obs_size, cfg.algo, path)
    elif fmt == "torchscript":
        write_torchscript(module, spec.obs_size, cfg.algo, path)
    else:
        write_torch(lambda f: torch.save(state_dict_payload(module, cfg, spec), f), path)


def describe_export(
    fmt: str, cfg: RunConfig, spec: CommandSpec, run: Run, checkpoint: Checkpoint
) -> dict[str, Any]:
    """The sidecar's description of the model: where it comes from, its inputs and outputs, their meaning."""
    inputs, outputs = _io_spec(cfg.algo, spec)
    return {
        "navrl_version": __version__,
        "torch_version": torch.__version__,
        "onnx_opset": ONNX_OPSET if fmt == "onnx" else None,
        "run": {"id": run.id, "name": run.name, "seed": run.seed},
        "checkpoint": {"id": checkpoint.id, "step": checkpoint.step, "kind": checkpoint.kind},
        "algo": cfg.algo,
        "env": cfg.env,
        **spec.task,
        "inputs": inputs,
        "outputs": outputs,
        "observation": spec.observation,
        "invalid_input": spec.invalid_input,
        "action": spec.action(),
        "control_period_s": spec.control_period_s,
    }


def export_checkpoint(
    store: Store,
    run_ref: int | str,
    *,
    which: str = "best",
    fmt: str = "onnx",
    output: PathLike | None = None,
) -> ExportResult:
    """Export a stored checkpoint's policy to ``output`` (default: see :func:`default_output`)
    and its sidecar beside it.

    Raises NavrlError for a bad run, checkpoint, format or output path (either file: see
    :func:`navrl.outputs.check_output`; the store's files are protected), a missing ONNX
    package, or a failed parity check; nothing is written then.
    """
    if fmt not in FORMATS:
        raise NavrlError(f"--format must be one of {', '.join(FORMATS)}, got '{fmt}'")
    if fmt == "onnx":
        require_onnx()
    run, checkpoint = policy_checkpoint(store, run_ref, which)
    cfg = run_config(run).final()  # a curriculum's last stage
    refusal = algorithm(cfg.algo).export
    if refusal is not None:
        raise NavrlError(f"run {run.id} ({run.name}) is a {cfg.algo} run: {refusal}")
    given = output if output is not None else default_output(run.name, checkpoint.step, fmt)
    path, meta_path = Path(given), sidecar_path(given)

    try:
        with (
            atomic_outputs([given, meta_path], protect=store_files(store.url)) as (model_tmp, meta_tmp),
            contextlib.closing(make_sim(cfg.task, PARITY_ROBOTS)) as sim,
        ):
            spec = command_spec(cfg, sim)
            learner = load_policy(store, checkpoint, cfg, sim.observation_space, action_space(sim))
            write_exported(command_policy(learner, spec), fmt, cfg, spec, model_tmp)
            runner = load_exported(model_tmp, fmt, cfg.algo)
            parity = check_parity(runner, learner, spec, sample_observations(sim, learner))
            if not parity.ok:
                raise NavrlError(
                    f"parity check failed, nothing written: {parity.describe()} "
                    f"(tolerance {parity.tolerance:g})"
                )
            sidecar = {
                "format": SIDECAR_FORMAT,
                "format_version": SIDECAR_VERSION,
                "file": path.name,
                "file_format": fmt,
                "sha256": file_sha256(model_tmp),
                **describe_export(fmt, cfg, spec, run, checkpoint),
                "parity": parity.to_dict(),
            }
            meta_tmp.write_text(json.dumps(sidecar, indent=2, allow_nan=False) + "\n")
    except OSError as exc:  # a full disk, a folder that became read-only ...
        raise cannot_write(path, exc) from None
    return ExportResult(path=path, sidecar_path=meta_path, parity=parity, sidecar=sidecar)
