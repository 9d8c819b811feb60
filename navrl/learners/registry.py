"""The algorithms navrl trains, declared once: the rest of navrl asks the registry instead of
branching on the algorithm's name.

An :class:`Algorithm` says which learner class it builds from which section of the run
config, what kind of actions it takes, the networks it trains (for the memory check), the
network of its deployable policy, the settings that set its step sizes, and the extra
outputs an explained step shows. Adding an algorithm is one learner module and one entry in
:data:`ALGORITHMS` (plus its config section).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import gymnasium as gym
import numpy as np
from torch import nn

from navrl.config import NetworkConfig, RunConfig
from navrl.errors import ConfigError
from navrl.learners.dqn import DQN
from navrl.learners.ilqr import ILQRPlanner
from navrl.learners.mirror import Mirror
from navrl.learners.qlearning import QLearning
from navrl.learners.reactive import DWAPlanner, GapPlanner
from navrl.learners.td3 import TD3


class Learner(Protocol):
    """What every learner offers the training loop, evaluation and export."""

    step: int
    policy: nn.Module
    """The deterministic policy network: Q-values (discrete) or the actor's output (continuous)."""

    def act(self, obs_BO: np.ndarray, explore: bool = True) -> np.ndarray: ...

    def observe(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
    ) -> None: ...

    def update(self) -> dict[str, float]: ...

    def state(self) -> dict[str, Any]: ...

    def load_state(self, state: dict[str, Any]) -> None: ...


@dataclass(frozen=True)
class Algorithm:
    """One learning algorithm as navrl knows it."""

    name: str
    """The value of ``algo`` and the name of its config section (``dqn``)."""
    action: Literal["discrete", "continuous"]
    """The action space it needs (``sim.action``)."""
    learner: type
    """Built as ``learner(settings, observation_space, action_space, seed=, mirror=)``."""
    networks: Callable[[Any], tuple[NetworkConfig, ...]]
    """Every network it trains, from its settings (the memory check counts their parameters)."""
    policy_network: Callable[[Any], NetworkConfig]
    """The network of its deployable policy, from its settings (export rebuilds it)."""
    step_size_keys: str
    """The settings that set its step sizes, named in the message of a diverged run."""
    explain: dict[str, str] = field(default_factory=dict)
    """The extra outputs of an explained policy step (name -> description)."""
    exploration: str | None = None
    """Its exploration schedule, a setting of its section (``epsilon``): what fine-tuning's
    ``init.exploration`` enters (None: it has none)."""
    plans: bool = False
    """It optimises a plan on a model instead of learning from transitions (its training is
    :meth:`plan`, its checkpoint the plan)."""
    export: str | None = None
    """Why its policy cannot be exported as a network (None: it can)."""
    context: Callable[[RunConfig], dict[str, Any]] = field(default=lambda cfg: {})
    """Further keyword arguments of its constructor, from the run config (a planner's plant)."""
    check: Callable[[RunConfig, int], None] = field(default=lambda cfg, obs_size: None)
    """Refuses (ConfigError) settings of its section that cannot fit the task's observation
    size, when a run is created (before anything is stored)."""

    def settings(self, cfg: RunConfig) -> Any:
        """This algorithm's section of a run config."""
        return getattr(cfg, self.name)

    def build(
        self,
        cfg: RunConfig,
        observation_space: gym.Space,
        action_space: gym.Space,
        *,
        mirror: Mirror | None = None,
    ) -> Learner:
        """The run's learner for these spaces, seeded from the run seed; ``mirror``: the env's
        symmetry, to learn from mirrored batches (training only)."""
        return self.learner(
            self.settings(cfg),
            observation_space,
            action_space,
            seed=cfg.train.seed,
            mirror=mirror,
            **self.context(cfg),
        )


def _check_bins(cfg: RunConfig, obs_size: int) -> None:
    bins = cfg.qlearning.bins
    if len(bins) != obs_size:
        raise ConfigError(
            f"qlearning.bins: needs one entry per observation entry ({obs_size}), got {len(bins)}"
        )


def _controller(name: str, planner: type, what: str) -> Algorithm:
    """A navigation controller that needs no training: its settings are its checkpoint."""
    return Algorithm(
        name=name,
        action="continuous",
        learner=planner,
        networks=lambda s: (),
        policy_network=lambda s: None,
        step_size_keys=f"{name}.* (it has no step size)",
        plans=True,
        export=f"{what}, not a network; its settings are the run's checkpoint (navrl runs show)",
        context=lambda cfg: {"sim": cfg.sim},
    )


ALGORITHMS: dict[str, Algorithm] = {
    algorithm.name: algorithm
    for algorithm in (
        Algorithm(
            name="dqn",
            action="discrete",
            learner=DQN,
            networks=lambda s: (s.network,),
            policy_network=lambda s: s.network,
            step_size_keys="dqn.lr",
            explain={"q_values": "Q(s, a) of every discrete action (index = action)"},
            exploration="epsilon",
        ),
        Algorithm(
            name="td3",
            action="continuous",
            learner=TD3,
            networks=lambda s: (s.actor, s.critic, s.critic),
            policy_network=lambda s: s.actor,
            step_size_keys="td3.actor_lr / td3.critic_lr",
            explain={"actor_output": "The actor's tanh output in [-1, 1]^A (before exploration noise)"},
            exploration="exploration_noise",
        ),
        Algorithm(
            name="qlearning",
            action="discrete",
            learner=QLearning,
            networks=lambda s: (),
            policy_network=lambda s: None,
            step_size_keys="qlearning.alpha",
            explain={"q_values": "Q(cell of s, a) of every discrete action (index = action)"},
            export="a tabular Q-function is a lookup table, not a network: its `navrl eval` and "
            "`navrl runs` figures are what it offers; export a dqn or td3 run",
            check=_check_bins,
        ),
        Algorithm(
            name="ilqr",
            action="continuous",
            learner=ILQRPlanner,
            networks=lambda s: (),
            policy_network=lambda s: None,
            step_size_keys="ilqr.mu_init",
            plans=True,
            export="iLQR re-plans on the cart-pole model every step (or follows its time-varying "
            "gains): there is no network to export; its plan is the run's checkpoint",
            context=lambda cfg: {"plant": cfg.swingup.plant},
        ),
        _controller(
            "dwa",
            DWAPlanner,
            "the dynamic window approach is a fixed controller that scores arcs against the scan",
        ),
        _controller(
            "gap",
            GapPlanner,
            "follow-the-gap is a fixed controller that steers into the scan's free directions",
        ),
    )
}


def algorithm(name: str) -> Algorithm:
    """The algorithm called ``name`` (``cfg.algo``, ``run.algo``)."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ConfigError(f"algo: unknown algorithm {name!r}; known: {', '.join(ALGORITHMS)}") from None


def algorithm_of(learner: Learner) -> Algorithm:
    """The algorithm whose learner ``learner`` is."""
    for candidate in ALGORITHMS.values():
        if isinstance(learner, candidate.learner):
            return candidate
    raise TypeError(f"{type(learner).__name__} is not a registered learner")  # a bug in navrl
