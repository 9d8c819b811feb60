"""TD3 (Fujimoto et al. 2018), with DDPG (Lillicrap et al. 2016) as its ablation.

Twin critics with the clipped double-Q target, target policy smoothing, delayed actor and
target updates, Polyak-averaged targets, Gaussian exploration noise on a decay schedule.
``twin=false, smoothing=false, policy_delay=1`` is DDPG. Prioritized replay and n-step
returns work as in DQN.

The actor acts in [-1, 1]^A; ``act`` maps its output to the env's action bounds and
``observe`` maps env actions back. Shape suffixes: B batch (or envs), O flat observation,
A action dimension.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from navrl.config import TD3Config, to_dict
from navrl.errors import require
from navrl.learners.mirror import BatchMirror, Mirror
from navrl.learners.networks import CriticEnsemble, actor_network, flush_denormal
from navrl.learners.optim import Adam, FlatParameters
from navrl.learners.replay import (
    Batch,
    NStepAdder,
    PrioritizedReplayBuffer,
    ReplayBuffer,
    draw_batch,
    env_transitions,
    make_replay,
    rounds_due,
)
from navrl.learners.state import check_state, cloned, numpy_generator_state, set_numpy_generator_state


def gaussian_exploration(
    actor: nn.Module, obs_BO: torch.Tensor, *, noise_std: float, rng: np.random.Generator
) -> np.ndarray:
    """clip(μ(s) + N(0, σ²), -1, 1), float32 (B, A)."""
    with torch.inference_mode():
        action_BA = actor(obs_BO).cpu().numpy()
    noise_BA = rng.normal(0.0, noise_std, action_BA.shape).astype(np.float32)
    return np.clip(action_BA + noise_BA, -1.0, 1.0)


def smoothed_target_action(
    actor_target: nn.Module,
    next_obs_BO: torch.Tensor,
    *,
    noise_std: float,
    noise_clip: float,
    generator: torch.Generator,
) -> torch.Tensor:
    """TD3's target policy smoothing: clip(μ'(s') + clip(N(0, σ²), -c, c), -1, 1)."""
    next_action_BA = actor_target(next_obs_BO)
    noise_BA = torch.randn(next_action_BA.shape, generator=generator, device=next_action_BA.device)
    noise_BA = (noise_BA * noise_std).clamp(-noise_clip, noise_clip)
    return (next_action_BA + noise_BA).clamp(-1.0, 1.0)


def summarize(diagnostics: list[torch.Tensor]) -> list[float]:
    """Per-step [loss, mean Q, max Q, mean |δ|] -> their means over the steps (the max for max Q)."""
    if len(diagnostics) == 1:
        return diagnostics[0].tolist()
    steps_S4 = torch.stack(diagnostics)
    out = steps_S4.mean(dim=0).tolist()
    out[2] = steps_S4[:, 2].max().item()
    return out


def _check_spaces(observation_space: gym.Space, action_space: gym.Space) -> None:
    """TD3 acts in a bounded 1-D Box action space on Box observations (ConfigError otherwise)."""
    require(
        isinstance(action_space, gym.spaces.Box),
        "action_space",
        f"TD3 needs a continuous (Box) action space, got {action_space}; use DQN for discrete actions",
    )
    require(
        isinstance(observation_space, gym.spaces.Box),
        "observation_space",
        f"TD3 needs a Box observation space, got {observation_space}",
    )
    assert isinstance(action_space, gym.spaces.Box)
    require(len(action_space.shape) == 1, "action_space", f"must be 1-D, got shape {action_space.shape}")
    require(action_space.is_bounded(), "action_space", f"TD3 needs finite action bounds, got {action_space}")


class TD3:
    """A TD3/DDPG learner for any gymnasium env with Box observation and bounded Box action spaces."""

    def __init__(
        self,
        config: TD3Config,
        observation_space: gym.Space,
        action_space: gym.Space,
        *,
        seed: int,
        device: str | torch.device = "cpu",
        mirror: Mirror | None = None,
    ) -> None:
        _check_spaces(observation_space, action_space)
        assert isinstance(action_space, gym.spaces.Box) and isinstance(observation_space, gym.spaces.Box)
        self.config = config
        self.device = torch.device(device)
        self.obs_size = math.prod(observation_space.shape)
        self.action_size = int(action_space.shape[0])
        self.action_low = action_space.low.astype(np.float32)
        self.action_high = action_space.high.astype(np.float32)
        self._action_dtype = action_space.dtype
        self.rng = np.random.default_rng(seed)
        """Exploration noise, random warm-up actions, replay sampling and mirroring."""
        if mirror is not None:
            require(
                len(mirror.obs_index) == self.obs_size
                and mirror.action_sign is not None
                and len(mirror.action_sign) == self.action_size,
                "mirror",
                f"does not fit {self.obs_size} observations and {self.action_size} action dimensions",
            )
        self.mirror = None if mirror is None else BatchMirror(mirror, self.device)
        """Mirrors half of every batch (the env's symmetry), or None."""
        self.torch_rng = torch.Generator(device=self.device).manual_seed(seed)
        """Target policy smoothing noise."""

        self._init_networks(seed)
        self.adder = NStepAdder(n=config.replay.n_step, gamma=config.gamma)
        self.buffer: ReplayBuffer = make_replay(
            config.replay,
            obs_size=self.obs_size,
            action_shape=(self.action_size,),
            action_dtype=np.float32,
            device=self.device,
            allow_disabled=False,
        )

        self.step = 0
        """Env transitions observed (all envs together)."""
        self.schedule_offset = 0
        """Env steps the noise schedule starts in (fine-tuning: where init.exploration enters
        it; past its start, no random warm-up either)."""
        self.updates = 0
        """Critic gradient steps taken."""
        self.actor_updates = 0
        """Actor gradient steps taken (one per policy_delay critic steps)."""
        self.rounds = 0
        """Training rounds done (one every train_freq env steps after learning_starts)."""

    def _init_networks(self, seed: int) -> None:
        """The actor and critics (seeded), their targets, the averaged actor, the two Adams."""
        config = self.config
        with torch.random.fork_rng(devices=[]):  # seeded init without touching the global generator
            torch.manual_seed(seed)
            self.actor = actor_network(self.obs_size, self.action_size, config.actor)
            self.critics = CriticEnsemble(
                self.obs_size, self.action_size, config.critic, members=2 if config.twin else 1
            )
        self.actor.to(self.device)
        self.critics.to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critics_target = copy.deepcopy(self.critics).requires_grad_(False)
        self._actor_params = FlatParameters([self.actor])
        self._critic_params = FlatParameters([self.critics])
        self.actor_optimizer = Adam(self._actor_params, lr=config.actor_lr)
        self.critic_optimizer = Adam(self._critic_params, lr=config.critic_lr)
        self._actor_target_params = FlatParameters([self.actor_target])
        self.actor_average = self.actor
        """The actor the deterministic policy uses: the online one, or its Polyak average."""
        if config.policy_average_tau is not None:
            self.actor_average = copy.deepcopy(self.actor).requires_grad_(False)
            self._actor_average_params = FlatParameters([self.actor_average])
        self._critic_target_params = FlatParameters([self.critics_target])

    # --- acting ------------------------------------------------------------------------

    @property
    def policy(self) -> nn.Module:
        """The module to export, the deterministic policy's: obs_BO (float32, flat) -> action_BA
        in [-1, 1]^A (tanh)."""
        return self.actor_average

    @property
    def noise_std(self) -> float:
        """σ of the exploration noise now, in units of the [-1, 1] action."""
        return self.config.exploration_noise.value(self.step + self.schedule_offset)

    @flush_denormal()
    def act(self, obs_BO: np.ndarray, explore: bool = True) -> np.ndarray:
        """Env actions (B, A) within the bounds; uniformly random before learning_starts when exploring."""
        obs = torch.from_numpy(np.asarray(obs_BO, np.float32).reshape(-1, self.obs_size)).to(self.device)
        if not explore:
            with torch.inference_mode():
                action_BA = self.actor_average(obs).cpu().numpy()
        elif self.step < self.config.learning_starts and not self.schedule_offset:
            action_BA = self.rng.uniform(-1.0, 1.0, (obs.shape[0], self.action_size)).astype(np.float32)
        else:
            action_BA = gaussian_exploration(self.actor, obs, noise_std=self.noise_std, rng=self.rng)
        return self.to_env_action(action_BA)

    def to_env_action(self, action_BA: np.ndarray) -> np.ndarray:
        """[-1, 1]^A -> [low, high]."""
        scaled = self.action_low + (action_BA + 1.0) * 0.5 * (self.action_high - self.action_low)
        return np.clip(scaled, self.action_low, self.action_high).astype(self._action_dtype)

    def from_env_action(self, action_BA: np.ndarray) -> np.ndarray:
        """[low, high] -> [-1, 1]^A."""
        unit = (
            2.0 * (np.asarray(action_BA, np.float32) - self.action_low) / (self.action_high - self.action_low)
        )
        return np.clip(unit - 1.0, -1.0, 1.0).astype(np.float32)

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
        """Record one step of N envs (env actions); ``next_obs`` is the final obs where an episode ended."""
        t = env_transitions(
            obs, action, reward, next_obs, terminated, truncated,
            obs_size=self.obs_size, action_shape=(self.action_size,), action_dtype=np.float32,
        )  # fmt: skip
        self.buffer.add(self.adder.push(t._replace(action=self.from_env_action(t.action))))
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
        beta = cfg.replay.prioritized.beta(self.step)
        critic_diagnostics, actor_losses = [], []
        for _ in range(n_steps):
            batch = draw_batch(self.buffer, cfg.batch_size, self.rng, beta=beta, mirror=self.mirror)
            diagnostics, actor_loss = self._learn(batch)
            critic_diagnostics.append(diagnostics)
            if actor_loss is not None:
                actor_losses.append(actor_loss)
        loss, q_mean, q_max, td_abs = summarize(critic_diagnostics)
        out = {
            "loss": loss,
            "q_mean": q_mean,
            "q_max": q_max,
            "td_abs": td_abs,
            "noise_std": self.noise_std,
            "updates": float(self.updates),
        }
        if actor_losses:
            out["actor_loss"] = sum(actor_losses) / len(actor_losses)
        if isinstance(self.buffer, PrioritizedReplayBuffer):
            out["beta"] = beta
        return out

    def _learn(self, batch: Batch) -> tuple[torch.Tensor, float | None]:
        """One critic step (and an actor step every policy_delay): [critic loss, mean Q, max Q, mean |δ|]."""
        cfg = self.config
        with torch.no_grad():
            if cfg.smoothing:
                next_action_BA = smoothed_target_action(
                    self.actor_target,
                    batch.next_obs_BO,
                    noise_std=cfg.policy_noise,
                    noise_clip=cfg.noise_clip,
                    generator=self.torch_rng,
                )
            else:
                next_action_BA = self.actor_target(batch.next_obs_BO)
            next_q_B = self.critics_target(batch.next_obs_BO, next_action_BA).amin(dim=0)  # clipped double-Q
            target_B = batch.reward_B + batch.discount_B * ~batch.terminated_B * next_q_B

        q_CB = self.critics(batch.obs_BO, batch.action_B)
        if batch.weight_B is None:  # each critic regresses on the shared target
            critic_loss = (q_CB - target_B).square().mean(dim=1).sum()
        else:  # prioritized replay: importance-weighted
            critic_loss = (batch.weight_B * (q_CB - target_B).square()).mean(dim=1).sum()
        self._critic_params.zero_grad()
        critic_loss.backward()
        if cfg.max_grad_norm is not None:
            self._critic_params.clip_grad_norm_(cfg.max_grad_norm)
        self.critic_optimizer.step()
        self.updates += 1

        actor_loss = None
        if self.updates % cfg.policy_delay == 0:
            actor_loss_t = -self.critics(batch.obs_BO, self.actor(batch.obs_BO), members=1).mean()
            self._actor_params.zero_grad()
            actor_loss_t.backward(inputs=self._actor_params.params)  # no gradients into the critics
            if cfg.max_grad_norm is not None:
                self._actor_params.clip_grad_norm_(cfg.max_grad_norm)
            self.actor_optimizer.step()
            self.actor_updates += 1
            self._actor_target_params.lerp_(self._actor_params, cfg.tau)
            self._critic_target_params.lerp_(self._critic_params, cfg.tau)
            if cfg.policy_average_tau is not None:
                self._actor_average_params.lerp_(self._actor_params, cfg.policy_average_tau)
            actor_loss = actor_loss_t.item()

        with torch.no_grad():
            td_CB = target_B - q_CB.detach()
            if isinstance(self.buffer, PrioritizedReplayBuffer):
                self.buffer.update_priorities(
                    batch.index_B.cpu().numpy(), td_CB.abs().amax(dim=0).cpu().numpy()
                )
            q_B = q_CB[0].detach()
            return torch.stack(
                (critic_loss.detach(), q_B.mean(), q_B.max(), td_CB[0].abs().mean())
            ), actor_loss

    # --- state -------------------------------------------------------------------------

    def state(self) -> dict[str, Any]:
        """Everything needed to continue exactly, as plain data (loads with weights_only=True)."""
        return {
            "algo": "td3",
            "config": to_dict(self.config),
            "obs_size": self.obs_size,
            "action_size": self.action_size,
            "actor": cloned(self.actor.state_dict()),
            "actor_target": cloned(self.actor_target.state_dict()),
            "actor_average": cloned(self.actor_average.state_dict())
            if self.actor_average is not self.actor
            else {},
            "critics": cloned(self.critics.state_dict()),
            "critics_target": cloned(self.critics_target.state_dict()),
            "actor_optimizer": cloned(self.actor_optimizer.state_dict()),
            "critic_optimizer": cloned(self.critic_optimizer.state_dict()),
            "replay": self.buffer.state(),
            "n_step": self.adder.state(),
            "rng": {"numpy": numpy_generator_state(self.rng), "torch": self.torch_rng.get_state()},
            "counters": {
                "step": self.step,
                "updates": self.updates,
                "actor_updates": self.actor_updates,
                "rounds": self.rounds,
                "schedule_offset": self.schedule_offset,
            },
        }

    def start_from(self, source: dict[str, Any], *, replay: bool = False, schedule_step: int = 0) -> None:
        """Fine-tuning: take the networks of ``source`` — another TD3's :meth:`state`, or
        ``{"policy": state dict}`` of its actor alone (a best checkpoint; the actor's target
        then starts as a copy and the critics stay fresh) — and with ``replay`` its replay
        transitions. The noise schedule starts ``schedule_step`` env steps in (0: at its start,
        after the random warm-up; otherwise the policy acts from the first step). Optimizers,
        counters and generators stay this learner's own."""
        self.schedule_offset = schedule_step
        actor = source.get("actor") or source["policy"]
        self.actor.load_state_dict(actor)
        self.actor_target.load_state_dict(source.get("actor_target") or actor)
        if self.actor_average is not self.actor:
            self.actor_average.load_state_dict(source.get("actor_average") or actor)
        if "critics" in source:
            self.critics.load_state_dict(source["critics"])
            self.critics_target.load_state_dict(source["critics_target"])
        if replay:
            self.buffer.add_saved(source["replay"])

    def load_state(self, state: dict[str, Any]) -> None:
        """Continue from what :meth:`state` returned (by a learner built with the same config and spaces)."""
        check_state(state, "td3", obs_size=self.obs_size, action_size=self.action_size)
        self.actor.load_state_dict(state["actor"])
        self.actor_target.load_state_dict(state["actor_target"])
        if self.actor_average is not self.actor:
            self.actor_average.load_state_dict(state["actor_average"])
        self.critics.load_state_dict(state["critics"])
        self.critics_target.load_state_dict(state["critics_target"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.buffer.load_state(state["replay"])
        self.adder.load_state(state["n_step"])
        set_numpy_generator_state(self.rng, state["rng"]["numpy"])
        self.torch_rng.set_state(state["rng"]["torch"])
        c = state["counters"]
        self.step, self.updates = int(c["step"]), int(c["updates"])
        self.schedule_offset = int(c.get("schedule_offset", 0))  # absent before fine-tuning had it
        self.actor_updates, self.rounds = int(c["actor_updates"]), int(c["rounds"])
