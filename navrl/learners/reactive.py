"""Reactive navigation controllers as runs: controllers that need no training.

:class:`DWAPlanner` (the dynamic window approach) and :class:`GapPlanner` (follow the gap)
stand where a learner stands, like iLQR: the registry builds them, the training loop "plans"
with them — there is nothing to optimise, so their training stores their configuration as
the run's checkpoint and evaluates it on the validation episodes — and evaluation, `navrl
render`, `eval --record` and `navrl compare` treat the run like any other. Their actions are
the env's continuous [-1, 1]² actions that give the controller's (v, ω).
"""

from __future__ import annotations

import time
from dataclasses import astuple, dataclass, fields
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from navrl.config import DWAConfig, GapConfig, SimConfig
from navrl.control.dwa import DWAController, Sensing
from navrl.control.gap import GapController
from navrl.errors import require
from navrl.learners.state import check_state, timing_ms


class SettingsModule(nn.Module):
    """A controller's numeric settings as a buffer: what its checkpoint holds."""

    def __init__(self, values: tuple[float, ...]) -> None:
        super().__init__()
        self.register_buffer("settings", torch.tensor(values, dtype=torch.float64))

    def forward(self, obs_BO: torch.Tensor) -> torch.Tensor:  # pragma: no cover - not a network
        raise TypeError("a reactive controller is not a network: it has no forward pass to export")


@dataclass(frozen=True)
class Planned:
    """What a planner's training reports: nothing was iterated."""

    costs: tuple[float, ...] = ()
    cost_iterations: tuple[int, ...] = ()
    iterations: int = 0
    converged: bool = True


class ReactivePlanner:
    """A reactive controller behind the Learner protocol (a subclass names its controller)."""

    name = ""
    controller_class: type = DWAController

    def __init__(
        self,
        config: Any,
        observation_space: gym.Space,
        action_space: gym.Space,
        *,
        seed: int = 0,
        mirror: Any = None,
        sim: SimConfig | None = None,
    ) -> None:
        require(isinstance(action_space, gym.spaces.Box), "algo", f"{self.name} commands continuous (v, ω)")
        self.config = config
        self.sim = sim if sim is not None else SimConfig()
        self.sensing = Sensing.of(self.sim)
        self.controller = self.controller_class(config, self.sensing)
        self.policy = SettingsModule(tuple(float(v) for v in astuple(config)))
        self.device = torch.device("cpu")
        self.step = 0
        self.decision_s: list[float] = []
        """Seconds per act() call divided by its robots: the time of one decision."""

    def plan(self) -> Planned:
        """Nothing to optimise: the configuration is the controller."""
        return Planned()

    def act(self, obs_BO: np.ndarray, explore: bool = False) -> np.ndarray:
        """The env actions (B, 2) in [-1, 1] that command the controller's (v, ω)."""
        started = time.perf_counter()
        v_B, w_B = self.controller.commands(np.asarray(obs_BO))
        s = self.sensing
        span = max(s.v_max_mps - s.v_min_mps, 1e-9)
        a0 = 2.0 * (v_B - s.v_min_mps) / span - 1.0
        a1 = w_B / max(s.omega_max_radps, 1e-9)
        out = np.clip(np.stack([a0, a1], axis=1), -1.0, 1.0).astype(np.float32)
        self.decision_s.append((time.perf_counter() - started) / max(len(out), 1))
        return out

    def policy_metrics(self) -> dict[str, float]:
        """Time per decision (one robot, one step) while acting: median and 95th percentile (ms)."""
        return timing_ms("decision", self.decision_s)

    # the Learner protocol: a reactive controller learns nothing
    def observe(self, *args: Any) -> None:
        raise TypeError(f"{self.name} is a fixed controller; it takes no transitions")

    def update(self) -> dict[str, float]:
        return {}

    def state(self) -> dict[str, Any]:
        return {
            "algo": self.name,
            "settings": [f.name for f in fields(self.config)],
            "policy": self.policy.state_dict(),
        }

    def load_state(self, state: dict[str, Any]) -> None:
        check_state(state, self.name, settings=[f.name for f in fields(self.config)])
        self.policy.load_state_dict(state["policy"])


class DWAPlanner(ReactivePlanner):
    """The dynamic window approach (:mod:`navrl.control.dwa`, settings ``dwa.*``)."""

    name = "dwa"
    controller_class = DWAController

    def __init__(self, config: DWAConfig, *args: Any, **kwargs: Any) -> None:
        super().__init__(config, *args, **kwargs)


class GapPlanner(ReactivePlanner):
    """Follow the gap (:mod:`navrl.control.gap`, settings ``gap.*``)."""

    name = "gap"
    controller_class = GapController

    def __init__(self, config: GapConfig, *args: Any, **kwargs: Any) -> None:
        super().__init__(config, *args, **kwargs)
