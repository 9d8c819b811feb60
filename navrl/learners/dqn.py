"""DQN and its extensions, each a switch of :class:`~navrl.config.DQNConfig`.

Double Q-learning (van Hasselt et al. 2016), dueling head (Wang et al. 2016), prioritized replay
(Schaul et al. 2016), n-step returns, hard or soft target updates, Huber or MSE loss, gradient
clipping, ε-greedy exploration. With ``replay.enabled=false`` and ``target_update='none'`` it is
plain online gradient Q-learning, the ablation that shows what replay and target networks buy.

Shape suffixes: B batch (or envs when acting), O flat observation, A discrete actions.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from navrl.config import DQNConfig, to_dict
from navrl.errors import require
from navrl.learners.mirror import BatchMirror, Mirror
from navrl.learners.networks import flush_denormal, q_network
from navrl.learners.optim import Adam, FlatParameters
from navrl.learners.replay import (
    Batch,
    LatestBuffer,
    NStepAdder,
    PrioritizedReplayBuffer,
    ReplayBuffer,
    draw_batch,
    env_transitions,
    make_replay,
    rounds_due,
)
from navrl.learners.state import check_state, cloned, numpy_generator_state, set_numpy_generator_state


def greedy(q_net: nn.Module, obs_BO: torch.Tensor) -> np.ndarray:
    """The greedy actions, int64 (B,)."""
    with torch.inference_mode():
        return q_net(obs_BO).argmax(dim=1).cpu().numpy()


def epsilon_greedy(
    q_net: nn.Module, obs_BO: torch.Tensor, *, epsilon: float, n_actions: int, rng: np.random.Generator
) -> np.ndarray:
    """Each env takes a uniformly random action with probability ε, else the greedy one; int64 (B,).

    The random draws are the same whatever ε is, so the generator advances identically every step.
    """
    u_2B = rng.random((2, obs_BO.shape[0]))
    explore_B = u_2B[0] < epsilon
    random_B = (u_2B[1] * n_actions).astype(np.int64)  # u < 1, so random_B < n_actions
    if explore_B.all():  # early in training: skip the forward pass
        return random_B
    return np.where(explore_B, random_B, greedy(q_net, obs_BO))


def summarize(diagnostics: list[torch.Tensor]) -> list[float]:
    """Per-step [loss, mean Q, max Q, mean |δ|] -> their means over the steps (the max for max Q)."""
    if len(diagnostics) == 1:
        return diagnostics[0].tolist()
    steps_S4 = torch.stack(diagnostics)
    out = steps_S4.mean(dim=0).tolist()
    out[2] = steps_S4[:, 2].max().item()
    return out


def td_target(q_net: nn.Module, target_net: nn.Module, batch: Batch, *, double: bool) -> torch.Tensor:
    """y_B = r + γ^m (1 - terminated) Q'(s', a*), a* = argmax Q(s') (double) or argmax Q'(s')."""
    with torch.no_grad():
        next_q_BA = target_net(batch.next_obs_BO)
        if double:
            next_action_B1 = q_net(batch.next_obs_BO).argmax(dim=1, keepdim=True)
            next_q_B = next_q_BA.gather(1, next_action_B1).squeeze(1)
        else:
            next_q_B = next_q_BA.max(dim=1).values
        return batch.reward_B + batch.discount_B * ~batch.terminated_B * next_q_B


class DQN:
    """A DQN learner for any gymnasium env with a Box observation and a Discrete action space.

    The training loop calls ``act`` for a batch of observations (one per env), ``observe`` with
    the resulting transitions of all N envs, then ``update``, which runs the gradient steps that
    are due (none before ``learning_starts``) and returns their diagnostics.
    """

    def __init__(
        self,
        config: DQNConfig,
        observation_space: gym.Space,
        action_space: gym.Space,
        *,
        seed: int,
        device: str | torch.device = "cpu",
        mirror: Mirror | None = None,
    ) -> None:
        require(
            isinstance(action_space, gym.spaces.Discrete),
            "action_space",
            f"DQN needs a Discrete action space, got {action_space}; use TD3 for continuous actions",
        )
        require(
            isinstance(observation_space, gym.spaces.Box),
            "observation_space",
            f"DQN needs a Box observation space, got {observation_space}",
        )
        assert isinstance(action_space, gym.spaces.Discrete) and isinstance(observation_space, gym.spaces.Box)
        require(int(action_space.start) == 0, "action_space", f"actions must start at 0, got {action_space}")
        self.config = config
        self.device = torch.device(device)
        self.obs_size = math.prod(observation_space.shape)
        self.n_actions = int(action_space.n)
        self.rng = np.random.default_rng(seed)
        """The learner's only generator: exploration, replay sampling and mirroring."""
        if mirror is not None:
            require(
                len(mirror.obs_index) == self.obs_size
                and mirror.action_index is not None
                and len(mirror.action_index) == self.n_actions,
                "mirror",
                f"does not fit {self.obs_size} observations and {self.n_actions} discrete actions",
            )
        self.mirror = None if mirror is None else BatchMirror(mirror, self.device)
        """Mirrors half of every batch (the env's symmetry), or None."""

        self._init_networks(seed)
        self.adder = NStepAdder(n=config.replay.n_step, gamma=config.gamma)
        self.buffer: ReplayBuffer | LatestBuffer = make_replay(
            config.replay, obs_size=self.obs_size, action_shape=(), action_dtype=np.int64, device=self.device
        )

        self.step = 0
        """Env transitions observed (all envs together)."""
        self.schedule_offset = 0
        """Env steps the ε schedule starts in (fine-tuning: where init.exploration enters it)."""
        self.updates = 0
        """Gradient steps taken."""
        self.rounds = 0
        """Training rounds done (one every train_freq env steps past learning_starts)."""

    def _init_networks(self, seed: int) -> None:
        """The online network (seeded), its target, its average for the greedy policy, Adam."""
        config = self.config
        with torch.random.fork_rng(devices=[]):  # seeded init without touching the global generator
            torch.manual_seed(seed)
            self.q_net = q_network(self.obs_size, self.n_actions, config.network, dueling=config.dueling)
        self.q_net.to(self.device)
        if config.target_update == "none":
            self.target_net = self.q_net
        else:
            self.target_net = copy.deepcopy(self.q_net).requires_grad_(False)
        self._params = FlatParameters([self.q_net])
        self._target_params = (
            self._params if self.target_net is self.q_net else FlatParameters([self.target_net])
        )
        self.optimizer = Adam(self._params, lr=config.lr)
        self.average_net = self.q_net
        """The network the greedy policy uses: the online one, or its Polyak average."""
        if config.policy_average_tau is not None:
            self.average_net = copy.deepcopy(self.q_net).requires_grad_(False)
            self._average_params = FlatParameters([self.average_net])

    # --- acting ------------------------------------------------------------------------

    @property
    def policy(self) -> nn.Module:
        """The module to export, the greedy policy's: obs_BO (float32, flat) -> q_BA."""
        return self.average_net

    @property
    def epsilon(self) -> float:
        return self.config.epsilon.value(self.step + self.schedule_offset)

    @flush_denormal()
    def act(self, obs_BO: np.ndarray, explore: bool = True) -> np.ndarray:
        """Actions, int64 (B,), for a batch of observations: ε-greedy, or greedy with explore=False."""
        obs = self._obs_tensor(obs_BO)
        if explore:
            return epsilon_greedy(
                self.q_net, obs, epsilon=self.epsilon, n_actions=self.n_actions, rng=self.rng
            )
        return greedy(self.average_net, obs)

    def _obs_tensor(self, obs: np.ndarray) -> torch.Tensor:
        array = np.asarray(obs, dtype=np.float32)
        return torch.from_numpy(array.reshape(-1, self.obs_size)).to(self.device)

    # --- learning ----------------------------------------------------------------------

    def observe(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
    ) -> None:
        """Record one step of N envs; ``next_obs`` is the final observation where an episode ended."""
        t = env_transitions(
            obs, action, reward, next_obs, terminated, truncated,
            obs_size=self.obs_size, action_shape=(), action_dtype=np.int64,
        )  # fmt: skip
        self.buffer.add(self.adder.push(t))
        self.step += len(t.reward)

    @flush_denormal()
    def update(self) -> dict[str, float]:
        """Run the training rounds now due; their mean diagnostics, or {} if none ran."""
        cfg = self.config
        due = rounds_due(self.step, learning_starts=cfg.learning_starts, train_freq=cfg.train_freq)
        n_steps = (due - self.rounds) * cfg.gradient_steps
        self.rounds = due
        if n_steps <= 0 or len(self.buffer) == 0:
            return {}
        latest = None
        if isinstance(self.buffer, LatestBuffer):  # no replay: all new transitions form one batch
            latest = self.buffer.take()
            n_steps = cfg.gradient_steps
        beta = cfg.replay.prioritized.beta(self.step)
        diagnostics = []
        for _ in range(n_steps):
            if latest is not None:
                batch = latest if self.mirror is None else self.mirror(latest, self.rng)
            else:
                batch = draw_batch(self.buffer, cfg.batch_size, self.rng, beta=beta, mirror=self.mirror)
            diagnostics.append(self._learn(batch))
        loss, q_mean, q_max, td_abs = summarize(diagnostics)
        out = {
            "loss": loss,
            "q_mean": q_mean,
            "q_max": q_max,
            "td_abs": td_abs,
            "epsilon": self.epsilon,
            "updates": float(self.updates),
        }
        if isinstance(self.buffer, PrioritizedReplayBuffer):
            out["beta"] = beta
        return out

    def _learn(self, batch: Batch) -> torch.Tensor:
        """One gradient step; returns [loss, mean Q(s, a), max Q(s, ·), mean |δ|]."""
        cfg = self.config
        target_B = td_target(self.q_net, self.target_net, batch, double=cfg.double)
        q_BA = self.q_net(batch.obs_BO)
        q_B = q_BA.gather(1, batch.action_B.unsqueeze(1)).squeeze(1)
        loss_fn = F.smooth_l1_loss if cfg.loss == "huber" else F.mse_loss
        if batch.weight_B is None:
            loss = loss_fn(q_B, target_B)
        else:  # prioritized replay: importance-weighted
            loss = (batch.weight_B * loss_fn(q_B, target_B, reduction="none")).mean()

        self._params.zero_grad()
        loss.backward()
        if cfg.max_grad_norm is not None:
            self._params.clip_grad_norm_(cfg.max_grad_norm)
        self.optimizer.step()
        self.updates += 1

        with torch.no_grad():
            td_B = target_B - q_B.detach()
            if isinstance(self.buffer, PrioritizedReplayBuffer):
                self.buffer.update_priorities(batch.index_B.cpu().numpy(), td_B.abs().cpu().numpy())
            if cfg.target_update == "hard" and self.updates % cfg.target_update_interval == 0:
                self._target_params.copy_(self._params)
            elif cfg.target_update == "soft":
                self._target_params.lerp_(self._params, cfg.tau)
            if cfg.policy_average_tau is not None:
                self._average_params.lerp_(self._params, cfg.policy_average_tau)
            return torch.stack((loss.detach(), q_B.detach().mean(), q_BA.detach().max(), td_B.abs().mean()))

    # --- state -------------------------------------------------------------------------

    def state(self) -> dict[str, Any]:
        """Everything needed to continue exactly, as plain data (loads with weights_only=True)."""
        return {
            "algo": "dqn",
            "config": to_dict(self.config),
            "obs_size": self.obs_size,
            "n_actions": self.n_actions,
            "q_net": cloned(self.q_net.state_dict()),
            "target_net": cloned(self.target_net.state_dict()) if self.target_net is not self.q_net else {},
            "average_net": cloned(self.average_net.state_dict())
            if self.average_net is not self.q_net
            else {},
            "optimizer": cloned(self.optimizer.state_dict()),
            "replay": self.buffer.state(),
            "n_step": self.adder.state(),
            "rng": {"numpy": numpy_generator_state(self.rng)},
            "counters": {
                "step": self.step,
                "updates": self.updates,
                "rounds": self.rounds,
                "schedule_offset": self.schedule_offset,
            },
        }

    def start_from(self, source: dict[str, Any], *, replay: bool = False, schedule_step: int = 0) -> None:
        """Fine-tuning: take the networks of ``source`` — another DQN's :meth:`state`, or
        ``{"policy": state dict}`` of its greedy policy alone (a best checkpoint; the target
        then starts as a copy) — and with ``replay`` its replay transitions. The ε schedule
        starts ``schedule_step`` env steps in (0: at its start). The optimizer, counters and
        generators stay this learner's own, as if fresh."""
        self.schedule_offset = schedule_step
        q = source.get("q_net") or source["policy"]
        self.q_net.load_state_dict(q)
        if self.target_net is not self.q_net:
            self.target_net.load_state_dict(source.get("target_net") or q)
        if self.average_net is not self.q_net:
            self.average_net.load_state_dict(source.get("average_net") or q)
        if replay:
            self.buffer.add_saved(source["replay"])

    def load_state(self, state: dict[str, Any]) -> None:
        """Continue from what :meth:`state` returned (by a learner built with the same config and spaces)."""
        check_state(state, "dqn", obs_size=self.obs_size, n_actions=self.n_actions)
        self.q_net.load_state_dict(state["q_net"])
        if self.target_net is not self.q_net:
            self.target_net.load_state_dict(state["target_net"])
        if self.average_net is not self.q_net:
            self.average_net.load_state_dict(state["average_net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.buffer.load_state(state["replay"])
        self.adder.load_state(state["n_step"])
        set_numpy_generator_state(self.rng, state["rng"]["numpy"])
        counters = state["counters"]
        self.schedule_offset = int(counters.get("schedule_offset", 0))  # absent before fine-tuning had it
        self.step, self.updates, self.rounds = (
            int(counters["step"]),
            int(counters["updates"]),
            int(counters["rounds"]),
        )
