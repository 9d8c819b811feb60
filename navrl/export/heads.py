"""The exported modules: the policy network with the lidar made finite before it and the
env's action mapping after it; the state-dict file's contents and their rebuild."""

from __future__ import annotations

import copy
from typing import Any

import torch
from torch import nn

from navrl.checkpoints import Learner
from navrl.config import ALGORITHM_ACTIONS, NetworkConfig, RunConfig, from_dict, to_dict
from navrl.errors import NavrlError
from navrl.learners.networks import actor_network, q_network
from navrl.learners.registry import algorithm, algorithm_of
from navrl.sim.robot import ActionMap, ObsLayout

STATE_DICT_FORMAT = "navrl-export-state-dict-1"
INPUT_NAME = "obs"
DISCRETE_OUTPUTS = ("command", "action", "q_values")
CONTINUOUS_OUTPUTS = ("command", "action")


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
