"""Network builders: multilayer perceptrons, the dueling Q head, the TD3 actor and critic.

Shape suffixes on tensor names: B batch, O flat observation, A actions (the number of
discrete actions for Q networks, the action dimension for continuous ones), H hidden.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
from collections.abc import Callable, Iterator, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from navrl.config import NetworkConfig

_SUBNORMAL_F32 = np.float32(1e-39)
_ONE_F32 = np.float32(1.0)


@contextlib.contextmanager
def flush_denormal() -> Iterator[None]:
    """Flush subnormal floats to zero (FTZ/DAZ) on the CPU inside the block, then restore the mode.

    Adam's first moment of a weight whose gradient is exactly zero (a dead ReLU unit) decays by
    β1 each step through the subnormal range (< 1.2e-38), and CPU arithmetic on subnormals is
    ~100x slower: on Pendulum-v1 TD3 about a third of the moments were subnormal and updates
    took 1.5x as long. Flushing them changes values only below 1.2e-38. The learners' act and
    update run inside this block, so their results do not depend on the caller's mode.
    """
    was_on = bool(_SUBNORMAL_F32 * _ONE_F32 == 0)  # the thread's mode, read off the CPU itself
    if not was_on:
        torch.set_flush_denormal(True)
    try:
        yield
    finally:
        if not was_on:
            torch.set_flush_denormal(False)


# In place: each follows a linear layer, whose output autograd does not keep.
_ACTIVATIONS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "relu": torch.relu_,
    "tanh": torch.tanh_,
    "elu": functools.partial(F.elu, inplace=True),
    "leaky_relu": functools.partial(F.leaky_relu, inplace=True),
}


_OUTPUT_ACTIVATIONS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {"tanh": torch.tanh}


class MLP(nn.Module):
    """Linear layers with an activation after each hidden one: x_BI -> y_BO.

    The forward pass calls the layers' weights functionally rather than as submodules: for the
    small batches of RL (a batch of one when acting) the per-module call overhead is a large
    part of the cost, and this is the same math with one module call instead of one per layer.
    """

    def __init__(
        self,
        in_size: int,
        hidden_sizes: Sequence[int],
        out_size: int | None,
        *,
        activation: str = "relu",
        output_activation: str | None = None,
    ) -> None:
        super().__init__()
        sizes = [in_size, *hidden_sizes] + ([out_size] if out_size is not None else [])
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(sizes))
        self.activation = activation
        self.output_activation = output_activation
        self._act = _ACTIVATIONS[activation]
        self._out_act = None if output_activation is None else _OUTPUT_ACTIVATIONS[output_activation]
        self._n_hidden = len(hidden_sizes)
        self.out_size = sizes[-1]

    def forward(self, x_BI: torch.Tensor) -> torch.Tensor:
        for i, layer in enumerate(self.layers):
            x_BI = F.linear(x_BI, layer.weight, layer.bias)
            if i < self._n_hidden:
                x_BI = self._act(x_BI)
        return x_BI if self._out_act is None else self._out_act(x_BI)


def mlp(in_size: int, hidden_sizes: Sequence[int], out_size: int | None, *, activation: str = "relu") -> MLP:
    """An :class:`MLP`; ``out_size=None`` ends on the last hidden layer (activated)."""
    return MLP(in_size, hidden_sizes, out_size, activation=activation)


class DuelingHead(nn.Module):
    """Q_BA = V_B1 + A_BA - mean_A(A_BA) (Wang et al. 2016), from a shared torso feature.

    The mean is taken as a product with the centring matrix I - 1/A: one small matmul costs
    less than a reduction kernel on a CPU, in the forward and the backward pass.
    """

    def __init__(self, in_size: int, n_actions: int) -> None:
        super().__init__()
        self.value = nn.Linear(in_size, 1)
        self.advantage = nn.Linear(in_size, n_actions)
        centring = torch.eye(n_actions) - 1.0 / n_actions
        self.register_buffer("centring_AA", centring, persistent=False)

    def forward(self, feature_BH: torch.Tensor) -> torch.Tensor:
        adv_BA = F.linear(feature_BH, self.advantage.weight, self.advantage.bias)
        value_B1 = F.linear(feature_BH, self.value.weight, self.value.bias)
        return torch.addmm(value_B1, adv_BA, self.centring_AA)  # V + (A - mean A), broadcast over A


def q_network(obs_size: int, n_actions: int, config: NetworkConfig, *, dueling: bool) -> nn.Module:
    """obs_BO -> q_BA: an MLP with a linear or dueling output layer."""
    if not dueling:
        return mlp(obs_size, config.sizes, n_actions, activation=config.activation)
    torso = mlp(obs_size, config.sizes, None, activation=config.activation)
    return nn.Sequential(torso, DuelingHead(config.sizes[-1], n_actions))


def actor_network(obs_size: int, action_size: int, config: NetworkConfig) -> MLP:
    """obs_BO -> action_BA in [-1, 1]^A (tanh output)."""
    return MLP(obs_size, config.sizes, action_size, activation=config.activation, output_activation="tanh")


class CriticEnsemble(nn.Module):
    """C critics (obs_BO, action_BA) -> q_CB evaluated as one batched MLP (TD3's twin critics: C = 2).

    Member c's layers are ``x @ weight[c] + bias[c]``; all members run in one ``baddbmm`` per
    layer, which costs about a fifth less than C separate MLPs at RL batch sizes on a CPU. Each
    member is initialised exactly as a separate ``nn.Linear`` stack would be.
    """

    def __init__(self, obs_size: int, action_size: int, config: NetworkConfig, *, members: int) -> None:
        super().__init__()
        sizes = [obs_size + action_size, *config.sizes, 1]
        self.members = members
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for a, b in itertools.pairwise(sizes):
            layers = [nn.Linear(a, b) for _ in range(members)]
            self.weights.append(torch.stack([layer.weight.detach().T for layer in layers]))  # (C, in, out)
            self.biases.append(torch.stack([layer.bias.detach()[None] for layer in layers]))  # (C, 1, out)
        self._act = _ACTIVATIONS[config.activation]

    def forward(
        self, obs_BO: torch.Tensor, action_BA: torch.Tensor, members: int | None = None
    ) -> torch.Tensor:
        """q_CB of the first ``members`` critics (all by default)."""
        c = self.members if members is None else members
        x_CBI = torch.cat((obs_BO, action_BA), dim=1).expand(c, -1, -1)
        last = len(self.weights) - 1
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases, strict=True)):
            if c < self.members:  # slicing all members would add a needless node to the backward pass
                weight, bias = weight[:c], bias[:c]
            x_CBI = torch.baddbmm(bias, x_CBI, weight)
            if i < last:
                x_CBI = self._act(x_CBI)
        return x_CBI.squeeze(2)
