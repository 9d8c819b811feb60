"""The exported modules: the policy network with the lidar made finite before it (navigation)
and the env's mapping from action to command after it; the state-dict file's contents and
their rebuild."""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from navrl.checkpoints import Learner
from navrl.config import ALGORITHM_ACTIONS, NetworkConfig, RunConfig, from_dict, to_dict
from navrl.errors import NavrlError
from navrl.learners.networks import actor_network, q_network
from navrl.learners.registry import algorithm, algorithm_of

if TYPE_CHECKING:
    from navrl.export.tasks import CommandSpec

STATE_DICT_FORMAT = "navrl-export-state-dict-2"
"""Version 2 names the lidar slots of every frame; version 1 files (one [start, stop]) still load."""
READABLE_STATE_DICT_FORMATS = ("navrl-export-state-dict-1", STATE_DICT_FORMAT)
INPUT_NAME = "obs"
DISCRETE_OUTPUTS = ("command", "action", "q_values")
CONTINUOUS_OUTPUTS = ("command", "action")


# --- the exported modules ---------------------------------------------------------------

LIDAR_INVALID_INPUT = (
    "inside the model, before the network: NaN -> 0.0 (an invalid beam: an obstacle at zero range, "
    "the conservative reading), +inf -> 1.0 (no return: max range), -inf -> 0.0, then every lidar "
    "slot (of every frame, with frame history) clamped to [0, 1], the env's own range; the other "
    "features are used as given"
)


def sanitise_lidar(obs_BO: torch.Tensor, lidar: tuple[tuple[int, int], ...]) -> torch.Tensor:
    """obs_BO with the lidar slots of every frame, ``lidar`` = ((start, stop), ...) in order,
    finite and in [0, 1] (see :data:`LIDAR_INVALID_INPUT`); env observations, finite and in
    range, pass unchanged. With frame history every stacked scan is cleaned, not only the
    newest: a robot that stacks raw laser frames feeds inf beams into the older ones too."""
    if not lidar:  # no lidar (the swing-up)
        return obs_BO
    parts, done = [], 0
    for start, stop in lidar:
        ranges_BL = obs_BO[:, start:stop]
        ranges_BL = torch.where(torch.isnan(ranges_BL), torch.zeros_like(ranges_BL), ranges_BL)
        parts += [obs_BO[:, done:start], ranges_BL.clamp(0.0, 1.0)]
        done = stop
    parts.append(obs_BO[:, done:])
    return torch.cat([p for p in parts if p.shape[1] > 0], dim=1)  # the widths are constants


def _stop_where_nan(output_BX: torch.Tensor, command_BC: torch.Tensor) -> torch.Tensor:
    """``command_BC`` with zeros (stop, no force) in the rows whose ``output_BX`` holds a NaN;
    clip and ArgMax need not propagate NaN, this does not rely on it."""
    nan_B1 = torch.isnan(output_BX).any(dim=1, keepdim=True)
    return torch.where(nan_B1, torch.zeros_like(command_BC), command_BC)


class DiscreteCommandPolicy(nn.Module):
    """obs_BO -> (command_BC, action_B, q_values_BA): the greedy action and its row of the table."""

    def __init__(
        self, q_net: nn.Module, table_AC: torch.Tensor, *, lidar: tuple[tuple[int, int], ...]
    ) -> None:
        super().__init__()
        self.q_net = q_net
        self.lidar = lidar
        self.register_buffer("table_AC", table_AC.to(torch.float32))

    def forward(self, obs_BO: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        q_BA = self.q_net(sanitise_lidar(obs_BO, self.lidar))
        action_B = q_BA.argmax(dim=1)  # the first of equal maxima, as DQN.act and ONNX ArgMax
        return _stop_where_nan(q_BA, self.table_AC[action_B]), action_B, q_BA


class ContinuousCommandPolicy(nn.Module):
    """obs_BO -> (command_BC, action_BC): the actor's action and the env's scaling of it,
    ``centre_C + clip(action, -1, 1) * half_range_C`` (see :class:`~navrl.export.tasks.CommandSpec`)."""

    def __init__(
        self,
        actor: nn.Module,
        *,
        lidar: tuple[tuple[int, int], ...],
        centre_C: torch.Tensor,
        half_range_C: torch.Tensor,
    ) -> None:
        super().__init__()
        self.actor = actor
        self.lidar = lidar
        # Not persistent: the state-dict file stores them as numbers beside the weights.
        self.register_buffer("centre_C", centre_C.to(torch.float32), persistent=False)
        self.register_buffer("half_range_C", half_range_C.to(torch.float32), persistent=False)

    def forward(self, obs_BO: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        action_BC = self.actor(sanitise_lidar(obs_BO, self.lidar))
        # (TD3.to_env_action maps [-1, 1] to the env's Box, which is [-1, 1] too: the identity.)
        command_BC = self.centre_C + action_BC.clamp(-1.0, 1.0) * self.half_range_C
        return _stop_where_nan(action_BC, command_BC), action_BC


def command_policy(learner: Learner, spec: CommandSpec) -> nn.Module:
    """The module to export: a copy of the learner's policy, the lidar slots of ``spec`` made
    finite before it and the env's mapping from action to command after it."""
    policy = copy.deepcopy(learner.policy).cpu()
    module: nn.Module
    if algorithm_of(learner).action == "discrete":
        module = DiscreteCommandPolicy(policy, torch.from_numpy(spec.table_AC), lidar=spec.lidar)
    else:
        module = ContinuousCommandPolicy(
            policy,
            lidar=spec.lidar,
            centre_C=torch.from_numpy(spec.centre_C),
            half_range_C=torch.from_numpy(spec.half_range_C),
        )
    return module.eval().requires_grad_(False)


def _discrete(algo: str) -> bool:
    """Whether ``algo`` acts with discrete actions (what the export's head and outputs follow)."""
    return ALGORITHM_ACTIONS[algo] == "discrete"


def output_names(algo: str) -> tuple[str, ...]:
    return DISCRETE_OUTPUTS if _discrete(algo) else CONTINUOUS_OUTPUTS


def state_dict_payload(module: nn.Module, cfg: RunConfig, spec: CommandSpec) -> dict[str, Any]:
    """The state-dict file's contents: weights plus what rebuilds the module (plain data only)."""
    payload: dict[str, Any] = {
        "format": STATE_DICT_FORMAT,
        "algo": cfg.algo,
        "obs_size": spec.obs_size,
        "lidar": [list(frame) for frame in spec.lidar],
        "command_names": list(spec.names),
        "input_name": INPUT_NAME,
        "output_names": list(output_names(cfg.algo)),
        "state_dict": {k: v.detach().clone() for k, v in module.state_dict().items()},
    }
    algo = algorithm(cfg.algo)
    settings = algo.settings(cfg)
    payload["network"] = to_dict(algo.policy_network(settings))
    if algo.action == "discrete":
        payload |= {"dueling": bool(getattr(settings, "dueling", False)), "n_actions": len(spec.table_AC)}
    else:
        payload |= {
            "centre": [float(c) for c in spec.centre_C],
            "half_range": [float(h) for h in spec.half_range_C],
        }
    return payload


def _continuous_scaling(payload: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
    """(centre_C, half_range_C) of a state-dict file; files written before the swing-up stored
    navigation's v_min_mps, v_max_mps and omega_max_radps instead."""
    if "centre" in payload:
        return torch.tensor(payload["centre"]), torch.tensor(payload["half_range"])
    v_min, v_max = float(payload["v_min_mps"]), float(payload["v_max_mps"])
    omega = float(payload["omega_max_radps"])
    return torch.tensor([(v_min + v_max) / 2, 0.0]), torch.tensor([(v_max - v_min) / 2, omega])


def _lidar_slots(stored: list) -> tuple[tuple[int, int], ...]:
    """The lidar slots a state-dict file names: a list of [start, stop] per frame; files of
    earlier navrl versions held one [start, stop] (the newest frame; [0, 0]: none), and files
    written before navrl sanitised the lidar none."""
    if len(stored) == 2 and all(isinstance(v, int) for v in stored):
        stored = [stored] if stored[0] != stored[1] else []
    return tuple((int(start), int(stop)) for start, stop in stored)


def policy_from_state_dict(payload: dict[str, Any]) -> nn.Module:
    """Rebuild the exported module from a state-dict file's contents (``torch.load(weights_only=True)``)."""
    if payload.get("format") not in READABLE_STATE_DICT_FORMATS:
        raise NavrlError(f"not a navrl state-dict export (format {payload.get('format')!r})")
    network = from_dict(NetworkConfig, payload["network"])
    obs_size = int(payload["obs_size"])
    lidar = _lidar_slots(payload.get("lidar", []))
    command_size = len(payload.get("command_names", ("v_mps", "omega_radps")))
    state_dict = dict(payload["state_dict"])
    module: nn.Module
    if _discrete(payload["algo"]):
        n_actions = int(payload["n_actions"])
        if "table_A2" in state_dict:  # the table's name before the swing-up
            state_dict["table_AC"] = state_dict.pop("table_A2")
        q_net = q_network(obs_size, n_actions, network, dueling=bool(payload["dueling"]))
        module = DiscreteCommandPolicy(q_net, torch.zeros(n_actions, command_size), lidar=lidar)
    else:
        centre_C, half_range_C = _continuous_scaling(payload)
        module = ContinuousCommandPolicy(
            actor_network(obs_size, command_size, network),
            lidar=lidar,
            centre_C=centre_C,
            half_range_C=half_range_C,
        )
    module.load_state_dict(state_dict)  # the action table is a buffer: it comes back too
    return module.eval().requires_grad_(False)
