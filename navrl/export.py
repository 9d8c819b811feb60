"""Policy export: a run's checkpoint as one ONNX, TorchScript or state-dict file, checked for parity.

The exported module is policy only: it maps the raw env observation (float32, (B, O), the
vector the env returns, laid out as ``ObsLayout.to_dict()`` says) to the robot command, with
the action post-processing inside the graph, so a robot needs nothing of navrl to drive:

* DQN: ``q_values`` (B, A) → ``action`` = argmax (int64, B) → ``command`` = that row of the
  discrete action table in m/s and rad/s.
* TD3: ``action`` = the actor's tanh output in [-1, 1]^2 → ``command``, scaled exactly as the
  env's :class:`~navrl.sim.robot.ActionMap` does it (clip to [-1, 1], then v and ω).

``command`` (B, 2) float32 is ``[v_mps, omega_radps]``, held for one control period.

A real laser driver reports +inf for "no return" and NaN for an invalid beam, which the env
never does: the graph first makes the lidar slots finite and in the env's range
(:func:`sanitise_lidar`), and a policy output that is still NaN (a NaN among the other
features) gives the command ``[0, 0]``, stop, never a NaN velocity. A JSON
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
import copy
import hashlib
import json
import logging
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium.utils import seeding
from torch import nn

from navrl import __version__
from navrl.checkpoints import Learner, load_policy, policy_checkpoint, run_config
from navrl.config import ALGORITHM_ACTIONS, NetworkConfig, RunConfig, from_dict, to_dict
from navrl.errors import NavrlError
from navrl.learners.networks import actor_network, q_network
from navrl.learners.registry import algorithm, algorithm_of
from navrl.outputs import PathLike, atomic_outputs, cannot_write
from navrl.sim.env import NavSim
from navrl.sim.robot import ActionMap, ObsLayout
from navrl.store import Checkpoint, Run, Store
from navrl.store.urls import store_files

FORMATS = ("onnx", "torchscript", "state-dict")
SUFFIXES = {"onnx": ".onnx", "torchscript": ".pt", "state-dict": ".state-dict.pt"}
"""The default file name is ``<run name>-<step><suffix>`` in the working directory."""
SIDECAR_FORMAT = "navrl-export"
SIDECAR_VERSION = 1
STATE_DICT_FORMAT = "navrl-export-state-dict-1"
ONNX_OPSET = 18
INPUT_NAME = "obs"
DISCRETE_OUTPUTS = ("command", "action", "q_values")
CONTINUOUS_OUTPUTS = ("command", "action")

PARITY_OBSERVATIONS = 1_000
PARITY_TOLERANCE = 1e-5
"""Largest |Δcommand| (m/s or rad/s) allowed between the exported model and the torch policy."""
PARITY_SEED = 3_000_000_000
"""Env seed of the first parity episode: apart from training, validation and test episodes."""
PARITY_ROBOTS = 8
PARITY_RANDOM_ACTION_PROB = 0.25
"""Share of steps driven by a random action while sampling, so the observations are varied."""

Outputs = dict[str, np.ndarray]
Runner = Callable[[np.ndarray], Outputs]
"""An exported model loaded back: obs_BO (float32) -> its named outputs."""


# --- the exported modules ---------------------------------------------------------------

LIDAR_INVALID_INPUT = (
    "inside the model, before the network: NaN -> 0.0 (an invalid beam: an obstacle at zero range, "
    "the conservative reading), +inf -> 1.0 (no return: max range), -inf -> 0.0, then every lidar "
    "slot clamped to [0, 1], the env's own range; the other features are used as given"
)
COMMAND_INVALID_OUTPUT = (
    "where the policy output is NaN (a NaN among the other features), command = [0, 0]: stop"
)


def sanitise_lidar(obs_BO: torch.Tensor, lidar: tuple[int, int]) -> torch.Tensor:
    """obs_BO with the lidar slots ``lidar`` = (start, stop) finite and in [0, 1] (see
    :data:`LIDAR_INVALID_INPUT`); env observations, finite and in range, pass unchanged."""
    start, stop = lidar
    ranges_BL = obs_BO[:, start:stop]
    ranges_BL = torch.where(torch.isnan(ranges_BL), torch.zeros_like(ranges_BL), ranges_BL)
    parts = [obs_BO[:, :start], ranges_BL.clamp(0.0, 1.0), obs_BO[:, stop:]]
    return torch.cat([p for p in parts if p.shape[1] > 0], dim=1)  # the widths are constants


def _stop_where_nan(output_BX: torch.Tensor, command_B2: torch.Tensor) -> torch.Tensor:
    """``command_B2`` with [0, 0] in the rows whose ``output_BX`` holds a NaN (see
    :data:`COMMAND_INVALID_OUTPUT`); clip and ArgMax need not propagate NaN, this does not rely on it."""
    nan_B1 = torch.isnan(output_BX).any(dim=1, keepdim=True)
    return torch.where(nan_B1, torch.zeros_like(command_B2), command_B2)


class DiscreteCommandPolicy(nn.Module):
    """obs_BO -> (command_B2, action_B, q_values_BA): the greedy action and its row of the table."""

    def __init__(self, q_net: nn.Module, table_A2: torch.Tensor, *, lidar: tuple[int, int]) -> None:
        super().__init__()
        self.q_net = q_net
        self.lidar = lidar
        self.register_buffer("table_A2", table_A2.to(torch.float32))

    def forward(self, obs_BO: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        q_BA = self.q_net(sanitise_lidar(obs_BO, self.lidar))
        action_B = q_BA.argmax(dim=1)  # the first of equal maxima, as DQN.act and ONNX ArgMax
        return _stop_where_nan(q_BA, self.table_A2[action_B]), action_B, q_BA


class ContinuousCommandPolicy(nn.Module):
    """obs_BO -> (command_B2, action_B2): the actor's action and the env's scaling of it."""

    def __init__(
        self,
        actor: nn.Module,
        *,
        lidar: tuple[int, int],
        v_min_mps: float,
        v_max_mps: float,
        omega_max_radps: float,
    ) -> None:
        super().__init__()
        self.actor = actor
        self.lidar = lidar
        self.v_min_mps, self.v_max_mps, self.omega_max_radps = v_min_mps, v_max_mps, omega_max_radps

    def forward(self, obs_BO: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        action_B2 = self.actor(sanitise_lidar(obs_BO, self.lidar))
        # ActionMap.commands: clip to [-1, 1], v = v_min + (a0 + 1)/2 (v_max - v_min), ω = a1 ω_max.
        # (TD3.to_env_action maps [-1, 1] to the env's Box, which is [-1, 1] too: the identity.)
        a_B2 = action_B2.clamp(-1.0, 1.0)
        v_B = self.v_min_mps + (a_B2[:, 0] + 1.0) * 0.5 * (self.v_max_mps - self.v_min_mps)
        omega_B = a_B2[:, 1] * self.omega_max_radps
        return _stop_where_nan(action_B2, torch.stack((v_B, omega_B), dim=1)), action_B2


def _lidar_slots(layout: ObsLayout) -> tuple[int, int]:
    return layout.lidar.start, layout.lidar.stop


def command_policy(learner: Learner, actions: ActionMap, layout: ObsLayout) -> nn.Module:
    """The module to export: a copy of the learner's policy, the lidar of ``layout`` made finite
    before it and the env's action mapping after it."""
    policy = copy.deepcopy(learner.policy).cpu()
    lidar = _lidar_slots(layout)
    if algorithm_of(learner).action == "discrete":
        module: nn.Module = DiscreteCommandPolicy(policy, torch.tensor(actions.table()), lidar=lidar)
    else:
        module = ContinuousCommandPolicy(
            policy,
            lidar=lidar,
            v_min_mps=actions.v_min,
            v_max_mps=actions.v_max,
            omega_max_radps=actions.w_max,
        )
    return module.eval().requires_grad_(False)


def _discrete(algo: str) -> bool:
    """Whether ``algo`` acts with discrete actions (what the export's head and outputs follow)."""
    return ALGORITHM_ACTIONS[algo] == "discrete"


def output_names(algo: str) -> tuple[str, ...]:
    return DISCRETE_OUTPUTS if _discrete(algo) else CONTINUOUS_OUTPUTS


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
        torch.jit.save(traced, str(path))


def state_dict_payload(
    module: nn.Module, cfg: RunConfig, actions: ActionMap, layout: ObsLayout
) -> dict[str, Any]:
    """The state-dict file's contents: weights plus what rebuilds the module (plain data only)."""
    payload: dict[str, Any] = {
        "format": STATE_DICT_FORMAT,
        "algo": cfg.algo,
        "obs_size": layout.size,
        "lidar": list(_lidar_slots(layout)),
        "input_name": INPUT_NAME,
        "output_names": list(output_names(cfg.algo)),
        "state_dict": {k: v.detach().clone() for k, v in module.state_dict().items()},
    }
    algo = algorithm(cfg.algo)
    settings = algo.settings(cfg)
    payload["network"] = to_dict(algo.policy_network(settings))
    if algo.action == "discrete":
        payload |= {"dueling": bool(getattr(settings, "dueling", False)), "n_actions": int(actions.space.n)}
    else:
        payload |= {
            "v_min_mps": actions.v_min,
            "v_max_mps": actions.v_max,
            "omega_max_radps": actions.w_max,
        }
    return payload


def policy_from_state_dict(payload: dict[str, Any]) -> nn.Module:
    """Rebuild the exported module from a state-dict file's contents (``torch.load(weights_only=True)``)."""
    if payload.get("format") != STATE_DICT_FORMAT:
        raise NavrlError(f"not a navrl state-dict export (format {payload.get('format')!r})")
    network = from_dict(NetworkConfig, payload["network"])
    obs_size = int(payload["obs_size"])
    start, stop = payload.get("lidar", (0, 0))  # files written before navrl sanitised the lidar: none
    lidar = (int(start), int(stop))
    module: nn.Module
    if _discrete(payload["algo"]):
        n_actions = int(payload["n_actions"])
        q_net = q_network(obs_size, n_actions, network, dueling=bool(payload["dueling"]))
        module = DiscreteCommandPolicy(q_net, torch.zeros(n_actions, 2), lidar=lidar)
    else:
        module = ContinuousCommandPolicy(
            actor_network(obs_size, 2, network),
            lidar=lidar,
            v_min_mps=float(payload["v_min_mps"]),
            v_max_mps=float(payload["v_max_mps"]),
            omega_max_radps=float(payload["omega_max_radps"]),
        )
    module.load_state_dict(payload["state_dict"])  # the action table is a buffer: it comes back too
    return module.eval().requires_grad_(False)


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


# --- the parity check -------------------------------------------------------------------


def sample_observations(
    sim: NavSim,
    learner: Learner,
    *,
    n: int = PARITY_OBSERVATIONS,
    seed: int = PARITY_SEED,
    random_prob: float = PARITY_RANDOM_ACTION_PROB,
) -> np.ndarray:
    """(n, O) float32 observations from seeded episodes driven by the greedy policy, with a
    share ``random_prob`` of random actions; the same for the same sim config, policy and seed."""
    rng = np.random.default_rng(seed)
    next_seed = seed

    def start(idx: list[int]) -> None:
        nonlocal next_seed
        for i in idx:
            sim.rngs[i] = seeding.np_random(next_seed)[0]
            next_seed += 1
        sim.reset_robots(idx)

    start(list(range(sim.n)))
    obs_NO = sim.observations()
    chunks, count = [], 0
    while count < n:
        chunks.append(obs_NO.copy())
        count += len(obs_NO)
        actions = learner.act(obs_NO, explore=False)
        if sim.actions.mode == "discrete":
            random_actions = rng.integers(0, sim.actions.space.n, sim.n)
        else:
            random_actions = rng.uniform(-1.0, 1.0, (sim.n, 2)).astype(np.float32)
        use_random = rng.random(sim.n) < random_prob
        mask = use_random if actions.ndim == 1 else use_random[:, None]
        actions = np.where(mask, random_actions, actions)
        _, _, terminated, truncated, _ = sim.step(actions)
        ended = np.flatnonzero(terminated | truncated).tolist()
        if ended:
            start(ended)
        obs_NO = sim.observations()
    return np.concatenate(chunks)[:n].astype(np.float32)


@dataclass(frozen=True)
class Parity:
    """How closely an exported model follows the torch policy and the env's action mapping."""

    observations: int
    max_abs_command_diff: float
    """max |Δcommand| over all observations and both components (m/s, rad/s)."""
    max_abs_raw_diff: float
    """max |Δ| of the raw output: q_values (DQN) or the [-1, 1] action (TD3)."""
    actions_identical: int | None
    """Observations whose discrete action is the same (DQN); None for TD3."""
    tolerance: float = PARITY_TOLERANCE

    @property
    def ok(self) -> bool:
        # `not (x > tol)` would let NaN pass; `x <= tol` does not.
        close = self.max_abs_command_diff <= self.tolerance
        return close and self.actions_identical in (None, self.observations)

    def describe(self) -> str:
        text = (
            f"parity on {self.observations:,} env observations: "
            f"max |Δcommand| {self.max_abs_command_diff:.1e}"
        )
        if self.actions_identical is None:
            return f"{text}, max |Δaction| {self.max_abs_raw_diff:.1e}"
        return f"{text}, discrete actions identical {self.actions_identical}/{self.observations}"

    def to_dict(self) -> dict[str, Any]:
        continuous = self.actions_identical is None
        return {
            "observations": self.observations,
            "max_abs_command_diff": self.max_abs_command_diff,
            "max_abs_action_diff" if continuous else "max_abs_q_values_diff": self.max_abs_raw_diff,
            "discrete_actions_identical": self.actions_identical,
            "tolerance": self.tolerance,
            "sampling": {
                "env_seed": PARITY_SEED,
                "robots": PARITY_ROBOTS,
                "random_action_prob": PARITY_RANDOM_ACTION_PROB,
            },
        }


def _max_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    if a.shape != b.shape:
        return float("inf")
    return float(np.max(np.abs(a.astype(np.float64) - b.astype(np.float64)), initial=0.0))


def reference_outputs(learner: Learner, actions: ActionMap, obs_BO: np.ndarray) -> Outputs:
    """What the torch policy and the env make of the observations: the reference for parity."""
    env_action = learner.act(obs_BO, explore=False)
    v_B, omega_B = actions.commands(env_action)  # the env's own mapping, in float64
    with torch.inference_mode():
        raw = learner.policy(torch.from_numpy(obs_BO)).cpu().numpy()
    out = {"command": np.stack((v_B, omega_B), axis=1), "raw": raw}
    if algorithm_of(learner).action == "discrete":
        out["action"] = env_action
    return out


def check_parity(runner: Runner, learner: Learner, actions: ActionMap, obs_BO: np.ndarray) -> Parity:
    """Run the exported model and the reference on the same observations and compare."""
    ref = reference_outputs(learner, actions, obs_BO)
    got = runner(obs_BO)
    discrete = algorithm_of(learner).action == "discrete"
    identical = None
    if discrete:
        same = np.asarray(got["action"]).reshape(-1) == ref["action"]
        identical = int(same.sum()) if same.shape == ref["action"].shape else 0
    return Parity(
        observations=len(obs_BO),
        max_abs_command_diff=_max_abs_diff(got["command"], ref["command"]),
        max_abs_raw_diff=_max_abs_diff(got["q_values" if discrete else "action"], ref["raw"]),
        actions_identical=identical,
    )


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


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _io_spec(algo: str, obs_size: int, n_actions: int) -> tuple[list[dict], list[dict]]:
    """The inputs and outputs of the exported model, for the sidecar."""
    inputs = [
        {
            "name": INPUT_NAME,
            "dtype": "float32",
            "shape": ["batch", obs_size],
            "meaning": "the env observation, laid out as 'observation' says",
        }
    ]
    command = {
        "name": "command",
        "dtype": "float32",
        "shape": ["batch", 2],
        "meaning": "[v_mps, omega_radps]: linear (m/s) and angular (rad/s, CCW) velocity",
    }
    if _discrete(algo):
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
                "shape": ["batch", 2],
                "meaning": "actor output in [-1, 1]",
            },
        ]
    return inputs, outputs


def _observation_spec(sim: NavSim) -> dict[str, Any]:
    """The observation layout, with its scales also as numbers."""
    layout = sim.obs_layout
    return {
        **layout.to_dict(),
        "dtype": "float32",
        "lidar_beams": layout.n_beams,
        "lidar_max_range_m": layout.max_range_m,
        "goal_distance_scale_m": layout.goal_distance_scale_m,
        "v_max_mps": layout.v_max_mps,
        "omega_max_radps": layout.omega_max_radps,
    }


def _action_spec(algo: str, actions: ActionMap) -> dict[str, Any]:
    if _discrete(algo):
        return {
            "kind": "discrete",
            "command": f"command = table[argmax(q_values)]; {COMMAND_INVALID_OUTPUT}",
            "table": [{"index": i, "v_mps": v, "omega_radps": w} for i, (v, w) in enumerate(actions.table())],
        }
    return {
        "kind": "continuous",
        "command": (
            "a = clip(action, -1, 1); v_mps = v_min_mps + (a[0] + 1) / 2 * (v_max_mps - v_min_mps); "
            f"omega_radps = a[1] * omega_max_radps; {COMMAND_INVALID_OUTPUT}"
        ),
        "v_min_mps": actions.v_min,
        "v_max_mps": actions.v_max,
        "omega_max_radps": actions.w_max,
    }


def write_exported(module: nn.Module, fmt: str, cfg: RunConfig, sim: NavSim, path: Path) -> None:
    obs_size = sim.obs_layout.size
    if fmt == "onnx":
        write_onnx(module, obs_size, cfg.algo, path)
    elif fmt == "torchscript":
        write_torchscript(module, obs_size, cfg.algo, path)
    else:
        torch.save(state_dict_payload(module, cfg, sim.actions, sim.obs_layout), path)


def describe_export(
    fmt: str, cfg: RunConfig, sim: NavSim, run: Run, checkpoint: Checkpoint
) -> dict[str, Any]:
    """The sidecar's description of the model: where it comes from, its inputs and outputs, their meaning."""
    inputs, outputs = _io_spec(cfg.algo, sim.obs_layout.size, len(sim.actions.table()))
    return {
        "navrl_version": __version__,
        "torch_version": torch.__version__,
        "onnx_opset": ONNX_OPSET if fmt == "onnx" else None,
        "run": {"id": run.id, "name": run.name, "seed": run.seed},
        "checkpoint": {"id": checkpoint.id, "step": checkpoint.step, "kind": checkpoint.kind},
        "algo": cfg.algo,
        "world": cfg.sim.world,
        "inputs": inputs,
        "outputs": outputs,
        "observation": _observation_spec(sim),
        "invalid_input": {"lidar": LIDAR_INVALID_INPUT, "command": COMMAND_INVALID_OUTPUT},
        "action": _action_spec(cfg.algo, sim.actions),
        "control_period_s": cfg.sim.robot.control_period_s,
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
    given = output if output is not None else default_output(run.name, checkpoint.step, fmt)
    path, meta_path = Path(given), sidecar_path(given)
    cfg = run_config(run)

    try:
        with (
            atomic_outputs([given, meta_path], protect=store_files(store.url)) as (model_tmp, meta_tmp),
            contextlib.closing(NavSim(cfg.sim, PARITY_ROBOTS)) as sim,
        ):
            learner = load_policy(store, checkpoint, cfg, sim.observation_space, sim.actions.space)
            write_exported(command_policy(learner, sim.actions, sim.obs_layout), fmt, cfg, sim, model_tmp)
            runner = load_exported(model_tmp, fmt, cfg.algo)
            parity = check_parity(runner, learner, sim.actions, sample_observations(sim, learner))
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
                **describe_export(fmt, cfg, sim, run, checkpoint),
                "parity": parity.to_dict(),
            }
            meta_tmp.write_text(json.dumps(sidecar, indent=2, allow_nan=False) + "\n")
    except OSError as exc:  # a full disk, a folder that became read-only ...
        raise cannot_write(path, exc) from None
    return ExportResult(path=path, sidecar_path=meta_path, parity=parity, sidecar=sidecar)
