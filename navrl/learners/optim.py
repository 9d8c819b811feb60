"""Parameters in one flat buffer, and Adam over it: the fixed cost of an update, cut down.

At RL sizes on a CPU (a two-layer MLP, a batch of 128) most of an update's time is the
fixed cost of each kernel, not arithmetic. ``torch.optim.Adam``, gradient clipping, zeroing
and Polyak averaging each run one kernel (or more) per parameter tensor, plus the
optimizer's bookkeeping. :class:`FlatParameters` makes a module's parameters views into one
contiguous tensor and their gradients views into another, so each of these is a few
kernels on one tensor, whatever the number of layers.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import torch
from torch import nn

from navrl.errors import NavrlError


class FlatParameters:
    """The parameters of ``modules`` as views of one flat tensor, their gradients likewise.

    Backward accumulates into the gradient views in place (a defined ``.grad`` is added
    to, never replaced), so ``grad`` always holds every gradient. ``load_state_dict`` and
    in-place edits of a parameter write through to ``data``. Never set a parameter's
    ``.grad`` to None: use :meth:`zero_grad`.
    """

    def __init__(self, modules: Iterable[nn.Module]) -> None:
        self.params = [p for module in modules for p in module.parameters()]
        with torch.no_grad():
            self.data = torch.cat([p.reshape(-1) for p in self.params])
        self.grad = torch.zeros_like(self.data)
        offset = 0
        for p in self.params:
            n = p.numel()
            p.data = self.data[offset : offset + n].view_as(p)
            p.grad = self.grad[offset : offset + n].view_as(p)
            offset += n

    def zero_grad(self) -> None:
        self.grad.zero_()

    def clip_grad_norm_(self, max_norm: float) -> torch.Tensor:
        """Scale the gradient so that its L2 norm is at most ``max_norm``; the norm before."""
        norm = torch.linalg.vector_norm(self.grad)
        self.grad.mul_((max_norm / (norm + 1e-6)).clamp_(max=1.0))
        return norm

    @torch.no_grad()
    def lerp_(self, source: FlatParameters, weight: float) -> None:
        """Polyak averaging: self ← (1 - weight) self + weight source."""
        self.data.lerp_(source.data, weight)

    @torch.no_grad()
    def copy_(self, source: FlatParameters) -> None:
        self.data.copy_(source.data)


class Adam:
    """Adam (Kingma & Ba 2015) on a :class:`FlatParameters`, the same update as
    ``torch.optim.Adam`` without weight decay; ``lr`` may change between steps."""

    def __init__(
        self,
        params: FlatParameters,
        *,
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        self.params = params
        self.lr = lr
        self.beta1, self.beta2 = betas
        self.eps = eps
        self.exp_avg = torch.zeros_like(params.data)
        self.exp_avg_sq = torch.zeros_like(params.data)
        self.steps = 0

    @torch.no_grad()
    def step(self) -> None:
        self.steps += 1
        g, b1, b2 = self.params.grad, self.beta1, self.beta2
        self.exp_avg.lerp_(g, 1.0 - b1)
        self.exp_avg_sq.mul_(b2).addcmul_(g, g, value=1.0 - b2)
        bias1, bias2 = 1.0 - b1**self.steps, 1.0 - b2**self.steps
        denom = (self.exp_avg_sq.sqrt() / math.sqrt(bias2)).add_(self.eps)
        self.params.data.addcdiv_(self.exp_avg, denom, value=-self.lr / bias1)

    def state_dict(self) -> dict[str, Any]:
        return {
            "format": "flat-adam-1",
            "steps": self.steps,
            "exp_avg": self.exp_avg.clone(),
            "exp_avg_sq": self.exp_avg_sq.clone(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`, or a ``torch.optim.Adam`` state of the same parameters
        (what checkpoints of navrl 0.1 hold) by concatenating its per-parameter moments."""
        if state.get("format") == "flat-adam-1":
            exp_avg, exp_avg_sq, steps = state["exp_avg"], state["exp_avg_sq"], int(state["steps"])
        elif "param_groups" in state:
            per_param = state["state"]
            order = [i for group in state["param_groups"] for i in group["params"]]
            if not per_param:  # saved before the first step
                exp_avg, exp_avg_sq, steps = torch.zeros_like(self.exp_avg), torch.zeros_like(self.exp_avg), 0
            else:
                exp_avg = torch.cat([per_param[i]["exp_avg"].reshape(-1) for i in order])
                exp_avg_sq = torch.cat([per_param[i]["exp_avg_sq"].reshape(-1) for i in order])
                steps = int(per_param[order[0]]["step"])
        else:
            raise NavrlError("the saved optimizer state is neither navrl's Adam nor torch's")
        if exp_avg.shape != self.exp_avg.shape:
            raise NavrlError(
                f"the saved optimizer state has {exp_avg.numel()} parameters, "
                f"this network {self.exp_avg.numel()}"
            )
        self.exp_avg.copy_(exp_avg)
        self.exp_avg_sq.copy_(exp_avg_sq)
        self.steps = steps
