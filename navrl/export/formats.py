"""Writing each format (ONNX, TorchScript, state dict) and loading it back as a user would."""

from __future__ import annotations

import contextlib
import io
import logging
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import torch
from torch import nn

from navrl.export.heads import INPUT_NAME, output_names, policy_from_state_dict

ONNX_OPSET = 18

Outputs = dict[str, np.ndarray]
Runner = Callable[[np.ndarray], Outputs]
"""An exported model loaded back: obs_BO (float32) -> its named outputs."""

# --- writing and loading back each format -----------------------------------------------


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """Silence the exporters' deprecation warnings and log lines (e.g. 'torchvision is not installed')."""
    torch_onnx = logging.getLogger("torch.onnx")
    level = torch_onnx.level
    torch_onnx.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        torch_onnx.setLevel(level)


def _example_obs(obs_size: int) -> torch.Tensor:
    # A batch of 2: torch.export would specialise a batch of 1 to a constant.
    return torch.zeros(2, obs_size)


def write_onnx(module: nn.Module, obs_size: int, algo: str, path: Path) -> None:
    """torch.export-based ONNX (needs onnxscript), one file, a dynamic batch axis named 'batch'."""
    with _quiet_exporter():
        torch.onnx.export(
            module,
            (_example_obs(obs_size),),
            str(path),
            input_names=[INPUT_NAME],
            output_names=list(output_names(algo)),
            opset_version=ONNX_OPSET,
            dynamo=True,
            dynamic_shapes=({0: torch.export.Dim("batch")},),
            external_data=False,
            verbose=False,
        )


def write_torchscript(module: nn.Module, obs_size: int, algo: str, path: Path) -> None:
    """A traced module (the graph has no data-dependent control flow, so tracing is exact)."""
    with _quiet_exporter():
        traced = torch.jit.trace(module, (_example_obs(obs_size),))
        write_torch(lambda f: torch.jit.save(traced, f), path)


def write_torch(save: Callable[[io.BytesIO], None], path: Path) -> None:
    """``save`` (torch.save or torch.jit.save into the file it is given) into memory, then to
    ``path`` with one write: torch's own file writer aborts the process (C++ ``terminate``)
    or raises a RuntimeError where the disk fills, a plain write raises OSError."""
    buffer = io.BytesIO()
    save(buffer)
    path.write_bytes(buffer.getvalue())


def _torch_runner(
    module: Callable[[torch.Tensor], tuple[torch.Tensor, ...]], names: tuple[str, ...]
) -> Runner:
    def run(obs_BO: np.ndarray) -> Outputs:
        with torch.inference_mode():
            outputs = module(torch.from_numpy(np.ascontiguousarray(obs_BO, np.float32)))
        return {name: out.numpy() for name, out in zip(names, outputs, strict=True)}

    return run


def load_onnx(path: Path) -> Runner:
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1  # a small MLP: threads only wait for each other
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    names = [out.name for out in session.get_outputs()]

    def run(obs_BO: np.ndarray) -> Outputs:
        outputs = session.run(names, {INPUT_NAME: np.ascontiguousarray(obs_BO, np.float32)})
        return dict(zip(names, outputs, strict=True))

    return run


def load_torchscript(path: Path, algo: str) -> Runner:
    with _quiet_exporter():  # torch.jit is deprecated in torch 2.13 (it still works)
        module = torch.jit.load(str(path))
    return _torch_runner(module, output_names(algo))


def load_state_dict(path: Path, algo: str) -> Runner:
    return _torch_runner(policy_from_state_dict(torch.load(path, weights_only=True)), output_names(algo))


def load_exported(path: Path, fmt: str, algo: str) -> Runner:
    """Load an exported file independently of the module that wrote it."""
    if fmt == "onnx":
        return load_onnx(path)
    if fmt == "torchscript":
        return load_torchscript(path, algo)
    return load_state_dict(path, algo)
