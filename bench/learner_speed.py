"""Learner speed: navrl against Stable-Baselines3 and a bare torch loop, with the same settings.

    .venv/bin/pip install -e ".[bench]"        # Stable-Baselines3, bench only
    .venv/bin/python bench/learner_speed.py    # about three minutes on 2 quiet cores
    .venv/bin/python bench/learner_speed.py --repeats 5 --scale 2

For each task (DQN on CartPole-v1, TD3 on Pendulum-v1) navrl and SB3 get the same network,
batch size, train_freq, buffer size, learning rate, learning_starts, target update and
exploration. Each is first warmed up past learning_starts, then timed over a fixed number of
env steps of its own full training loop (act, env step, store, update); the time spent inside
its update call is timed on the side. The bare loop is the same update math and kernels
written inline (index a numpy buffer, forward, loss, backward, Adam, target update), without
a replay class, counters or diagnostics, run back to back (warm caches): the floor navrl's
in-loop update is measured against.

navrl flushes subnormal floats to zero inside its updates (see ``flush_denormal``); SB3 does
not, so SB3 is also run with the same flushing ("SB3 + flush-to-zero") to show how much of the
gap that is. The bare loop runs with it, like navrl.

What is measured is fixed (seeds, step counts, settings); only the clock varies. Repetitions
are interleaved (navrl, SB3, SB3 + flush, bare, navrl, ...) and the median is reported, so load from other
processes hits all of them alike. Everything runs with one torch thread.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import dataclasses
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from navrl.config import DQNConfig, TD3Config, from_dict
from navrl.learners import DQN, TD3
from navrl.learners.gym_loop import GymCollector
from navrl.learners.networks import CriticEnsemble, actor_network, flush_denormal, mlp

SEED = 0
HIDDEN = (256, 256)


@dataclass(frozen=True)
class Task:
    algo: str
    name: str
    env_id: str
    warmup_steps: int
    measure_steps: int
    batch_size: int
    train_freq: int
    buffer_size: int
    lr: float
    learning_starts: int


DQN_TASK = Task("dqn", "DQN CartPole-v1", "CartPole-v1", 2_000, 10_000, 64, 4, 100_000, 1e-4, 1_000)
TD3_TASK = Task("td3", "TD3 Pendulum-v1", "Pendulum-v1", 1_500, 2_000, 100, 1, 100_000, 1e-3, 1_000)
DQN_TARGET_INTERVAL_STEPS = 10_000  # env steps (SB3 counts these); navrl counts gradient steps
EPSILON = 0.05  # constant ε for both, so no schedule changes what is measured
NOISE_STD = 0.1  # constant exploration σ (in [-1, 1] action units) for both


@dataclass
class Timing:
    """One timed stretch of a training loop."""

    wall_s: float
    update_s: float
    env_steps: int
    updates: int


# --- navrl ---------------------------------------------------------------------------------


def navrl_learner(task: Task, env: gym.Env) -> DQN | TD3:
    if task.algo == "dqn":
        dqn = from_dict(
            DQNConfig,
            {
                "lr": task.lr,
                "batch_size": task.batch_size,
                "train_freq": task.train_freq,
                "learning_starts": task.learning_starts,
                "double": False,  # SB3's DQN is not double
                "max_grad_norm": 10.0,
                "target_update_interval": DQN_TARGET_INTERVAL_STEPS // task.train_freq,
                "epsilon": {"kind": "constant", "start": EPSILON},
                "network": {"hidden_sizes": list(HIDDEN)},
                "replay": {"capacity": task.buffer_size},
            },
        )
        return DQN(dqn, env.observation_space, env.action_space, seed=SEED)
    td3 = from_dict(
        TD3Config,
        {
            "actor_lr": task.lr,
            "critic_lr": task.lr,
            "batch_size": task.batch_size,
            "train_freq": task.train_freq,
            "learning_starts": task.learning_starts,
            "exploration_noise": {"kind": "constant", "start": NOISE_STD},
            "actor": {"hidden_sizes": list(HIDDEN)},
            "critic": {"hidden_sizes": list(HIDDEN)},
            "replay": {"capacity": task.buffer_size},
        },
    )
    return TD3(td3, env.observation_space, env.action_space, seed=SEED)


class TimedUpdates:
    """Wraps a learner's update() to add up the time spent inside it."""

    def __init__(self, learner: DQN | TD3) -> None:
        self.learner = learner
        self.update_s = 0.0
        self.inner = learner.update
        learner.update = self._update  # type: ignore[method-assign]

    def _update(self) -> dict[str, float]:
        start = time.perf_counter()
        out = self.inner()
        self.update_s += time.perf_counter() - start
        return out


def navrl_runner(task: Task) -> Callable[[], Timing]:
    collector = GymCollector(task.env_id, seed=SEED)
    learner = navrl_learner(task, collector.envs[0])
    timer = TimedUpdates(learner)
    collector.collect(learner, task.warmup_steps)

    def run() -> Timing:
        updates, timer.update_s = learner.updates, 0.0
        start = time.perf_counter()
        collector.collect(learner, task.measure_steps)
        wall = time.perf_counter() - start
        return Timing(wall, timer.update_s, task.measure_steps, learner.updates - updates)

    return run


# --- Stable-Baselines3 ---------------------------------------------------------------------


def sb3_runner(task: Task, *, flush: bool = False) -> Callable[[], Timing]:
    """SB3 as shipped, or (``flush``) with subnormals flushed to zero as navrl does."""
    from stable_baselines3 import DQN as SB3DQN
    from stable_baselines3 import TD3 as SB3TD3
    from stable_baselines3.common.noise import NormalActionNoise

    env = gym.make(task.env_id)
    common = {
        "learning_rate": task.lr,
        "buffer_size": task.buffer_size,
        "learning_starts": task.learning_starts,
        "batch_size": task.batch_size,
        "train_freq": task.train_freq,
        "policy_kwargs": {"net_arch": list(HIDDEN)},
        "seed": SEED,
        "device": "cpu",
        "verbose": 0,
    }
    if task.algo == "dqn":
        model = SB3DQN(
            "MlpPolicy",
            env,
            target_update_interval=DQN_TARGET_INTERVAL_STEPS,
            exploration_initial_eps=EPSILON,
            exploration_final_eps=EPSILON,
            max_grad_norm=10.0,
            **common,
        )
    else:
        half_range = (env.action_space.high - env.action_space.low) / 2
        noise = NormalActionNoise(np.zeros(env.action_space.shape), NOISE_STD * half_range)
        model = SB3TD3("MlpPolicy", env, action_noise=noise, **common)
    update_s = [0.0]
    train = model.train

    def timed_train(gradient_steps: int, batch_size: int = 100) -> None:
        start = time.perf_counter()
        train(gradient_steps, batch_size)
        update_s[0] += time.perf_counter() - start

    model.train = timed_train  # type: ignore[method-assign]
    with flush_denormal() if flush else contextlib.nullcontext():
        model.learn(task.warmup_steps)

    def run() -> Timing:
        updates, update_s[0] = model._n_updates, 0.0
        start = time.perf_counter()
        with flush_denormal() if flush else contextlib.nullcontext():
            model.learn(task.measure_steps, reset_num_timesteps=False)
        wall = time.perf_counter() - start
        return Timing(wall, update_s[0], task.measure_steps, model._n_updates - updates)

    return run


# --- the bare torch loop -------------------------------------------------------------------


class BareBuffer:
    """Random transitions in numpy arrays of the buffer's size (values do not change the cost)."""

    def __init__(self, task: Task, env: gym.Env) -> None:
        rng = np.random.default_rng(SEED)
        n, obs_size = task.buffer_size, env.observation_space.shape[0]
        self.obs = rng.normal(size=(n, obs_size)).astype(np.float32)
        self.next_obs = rng.normal(size=(n, obs_size)).astype(np.float32)
        self.reward = rng.normal(size=n).astype(np.float32)
        self.terminated = rng.random(n) < 0.02
        self.discount = np.full(n, 0.99, np.float32)
        if isinstance(env.action_space, gym.spaces.Discrete):
            self.action = rng.integers(0, env.action_space.n, n)
        else:
            self.action = rng.uniform(-1, 1, (n, env.action_space.shape[0])).astype(np.float32)
        self.rng = rng

    def sample(self, batch_size: int) -> tuple[torch.Tensor, ...]:
        i = self.rng.integers(0, len(self.reward), batch_size)
        arrays = (self.obs, self.action, self.reward, self.next_obs, self.terminated, self.discount)
        return tuple(torch.from_numpy(a[i]) for a in arrays)


def bare_dqn(task: Task, env: gym.Env) -> Callable[[], None]:
    buffer = BareBuffer(task, env)
    n_actions = int(env.action_space.n)
    torch.manual_seed(SEED)
    q_net = mlp(env.observation_space.shape[0], HIDDEN, n_actions)
    target_net = mlp(env.observation_space.shape[0], HIDDEN, n_actions).requires_grad_(False)
    target_net.load_state_dict(q_net.state_dict())
    optimizer = torch.optim.Adam(q_net.parameters(), lr=task.lr, fused=True)
    count = [0]

    def update() -> None:
        obs, action, reward, next_obs, terminated, discount = buffer.sample(task.batch_size)
        with torch.no_grad():
            target = reward + discount * ~terminated * target_net(next_obs).max(dim=1).values
        q = q_net(obs).gather(1, action.unsqueeze(1)).squeeze(1)
        loss = F.smooth_l1_loss(q, target)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(q_net.parameters(), 10.0)
        optimizer.step()
        count[0] += 1
        if count[0] % (DQN_TARGET_INTERVAL_STEPS // task.train_freq) == 0:
            with torch.no_grad():
                torch._foreach_copy_(list(target_net.parameters()), list(q_net.parameters()))

    return update


def bare_td3(task: Task, env: gym.Env) -> Callable[[], None]:
    buffer = BareBuffer(task, env)
    obs_size, action_size = env.observation_space.shape[0], env.action_space.shape[0]
    torch.manual_seed(SEED)
    cfg = from_dict(
        TD3Config, {"actor": {"hidden_sizes": list(HIDDEN)}, "critic": {"hidden_sizes": list(HIDDEN)}}
    )
    actor = actor_network(obs_size, action_size, cfg.actor)
    critics = CriticEnsemble(obs_size, action_size, cfg.critic, members=2)
    actor_t = copy.deepcopy(actor).requires_grad_(False)
    critics_t = copy.deepcopy(critics).requires_grad_(False)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=task.lr, fused=True)
    critic_opt = torch.optim.Adam(critics.parameters(), lr=task.lr, fused=True)
    online = [*actor.parameters(), *critics.parameters()]
    targets = [*actor_t.parameters(), *critics_t.parameters()]
    generator = torch.Generator().manual_seed(SEED)
    count = [0]

    def update() -> None:
        obs, action, reward, next_obs, terminated, discount = buffer.sample(task.batch_size)
        with torch.no_grad():
            noise = (torch.randn(action.shape, generator=generator) * 0.2).clamp(-0.5, 0.5)
            next_action = (actor_t(next_obs) + noise).clamp(-1.0, 1.0)
            target = reward + discount * ~terminated * critics_t(next_obs, next_action).amin(dim=0)
        critic_loss = (critics(obs, action) - target).square().mean(dim=1).sum()
        critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        critic_opt.step()
        count[0] += 1
        if count[0] % 2 == 0:
            actor_loss = -critics(obs, actor(obs), members=1).mean()
            actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward(inputs=list(actor.parameters()))
            actor_opt.step()
            with torch.no_grad():
                torch._foreach_lerp_(targets, online, 0.005)

    return update


def bare_runner(task: Task) -> Callable[[], Timing]:
    env = gym.make(task.env_id)
    update = bare_dqn(task, env) if task.algo == "dqn" else bare_td3(task, env)
    n_updates = task.measure_steps // task.train_freq
    for _ in range(min(200, n_updates)):
        update()

    def run() -> Timing:
        start = time.perf_counter()
        with flush_denormal():  # as navrl's update
            for _ in range(n_updates):
                update()
        wall = time.perf_counter() - start
        return Timing(wall, wall, 0, n_updates)

    return run


# --- the report ----------------------------------------------------------------------------


def measure(task: Task, repeats: int) -> dict[str, list[Timing]]:
    runners = {
        "navrl": navrl_runner(task),
        "SB3": sb3_runner(task),
        "SB3 + flush-to-zero": sb3_runner(task, flush=True),
        "bare torch": bare_runner(task),
    }
    timings: dict[str, list[Timing]] = {name: [] for name in runners}
    for _ in range(repeats):
        for name, run in runners.items():
            timings[name].append(run())
    return timings


def _median(timings: list[Timing], f: Callable[[Timing], float]) -> float:
    return statistics.median(f(t) for t in timings)


def table(results: dict[str, dict[str, list[Timing]]]) -> str:
    """The markdown table: medians per task and implementation."""
    lines = [
        "| task | implementation | env-steps/s | updates/s in loop | ms/update | navrl speed-up | vs bare |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for task, timings in results.items():
        ms = {n: _median(ts, lambda t: 1e3 * t.update_s / max(1, t.updates)) for n, ts in timings.items()}
        loops = [n for n in timings if n != "bare torch"]
        rate = {n: _median(timings[n], lambda t: t.env_steps / t.wall_s) for n in loops}
        for name, ts in timings.items():
            vs_bare = f"{ms[name] / ms['bare torch']:.2f}×"
            if name == "bare torch":
                cells = ["–", f"{1e3 / ms[name]:,.0f}", f"{ms[name]:.3f}", "–", vs_bare]
            else:
                updates_per_s = _median(ts, lambda t: t.updates / t.wall_s)
                speedup = "–" if name == "navrl" else f"{rate['navrl'] / rate[name]:.2f}×"
                cells = [f"{rate[name]:,.0f}", f"{updates_per_s:,.0f}", f"{ms[name]:.3f}", speedup, vs_bare]
            lines.append(f"| {task} | {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repetitions; the median is shown")
    parser.add_argument("--scale", type=float, default=1.0, help="multiply the timed env steps by this")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    results = {}
    for base in (DQN_TASK, TD3_TASK):
        task = dataclasses.replace(base, measure_steps=int(base.measure_steps * args.scale))
        results[base.name] = measure(task, args.repeats)
    print(
        f"torch {torch.__version__}, 1 thread; hidden {HIDDEN}; timed env steps: "
        f"DQN {int(DQN_TASK.measure_steps * args.scale)}, TD3 {int(TD3_TASK.measure_steps * args.scale)}; "
        f"median of {args.repeats}\n"
    )
    print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
