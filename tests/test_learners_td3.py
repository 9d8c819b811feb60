"""TD3 and its DDPG ablation: target smoothing, clipped double-Q, delays, action bounds, state."""

from __future__ import annotations

import io

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from navrl.config import NetworkConfig, TD3Config, from_dict
from navrl.errors import ConfigError
from navrl.learners import TD3
from navrl.learners.networks import MLP, CriticEnsemble
from navrl.learners.td3 import smoothed_target_action

OBS = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
ACTIONS = gym.spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 1.0], np.float32))
SMALL = {"actor": {"hidden_sizes": [16]}, "critic": {"hidden_sizes": [16]}, "replay": {"capacity": 1000}}


def make(seed: int = 0, **overrides) -> TD3:
    return TD3(from_dict(TD3Config, {**SMALL, **overrides}), OBS, ACTIONS, seed=seed)


def feed(learner: TD3, rng: np.random.Generator, n_envs: int = 1, reward: float | None = None) -> None:
    learner.observe(
        rng.uniform(-1, 1, (n_envs, 3)),
        rng.uniform(ACTIONS.low, ACTIONS.high, (n_envs, 2)),
        rng.normal(size=n_envs) if reward is None else np.full(n_envs, reward),
        rng.uniform(-1, 1, (n_envs, 3)),
        np.zeros(n_envs, bool),
        rng.random(n_envs) < 0.05,
    )


class Constant(nn.Module):
    def __init__(self, value: float, size: int = 2) -> None:
        super().__init__()
        self.value, self.size = value, size

    def forward(self, obs_BO: torch.Tensor) -> torch.Tensor:
        return torch.full((obs_BO.shape[0], self.size), self.value)


def test_target_smoothing_noise_is_clipped_then_the_action_is_bounded():
    generator = torch.Generator().manual_seed(0)
    obs = torch.zeros(5000, 3)
    # σ = 10 puts almost every draw beyond the clip: the noise must stop at ±c
    noisy = smoothed_target_action(Constant(0.0), obs, noise_std=10.0, noise_clip=0.3, generator=generator)
    assert noisy.abs().max().item() == pytest.approx(0.3)
    assert torch.isclose(noisy.abs(), torch.tensor(0.3)).float().mean() > 0.9
    # around μ' = 0.9 the clipped noise reaches 1.2, which the action bound cuts to 1
    near_bound = smoothed_target_action(
        Constant(0.9), obs, noise_std=10.0, noise_clip=0.3, generator=generator
    )
    assert near_bound.max().item() == 1.0 and near_bound.min().item() == pytest.approx(0.6)
    # a small σ is left alone by the clip: the noise is N(0, σ²)
    small = smoothed_target_action(Constant(0.0), obs, noise_std=0.05, noise_clip=0.5, generator=generator)
    assert small.std().item() == pytest.approx(0.05, rel=0.05) and small.abs().max().item() < 0.5


def test_critic_ensemble_members_are_independent_mlps():
    torch.manual_seed(0)
    ensemble = CriticEnsemble(3, 2, NetworkConfig(hidden_sizes=(8, 8)), members=2)
    obs, action = torch.randn(4, 3), torch.randn(4, 2)
    q_CB = ensemble(obs, action)
    assert q_CB.shape == (2, 4)
    for c in range(2):
        mlp = MLP(5, (8, 8), 1)
        for layer, weight, bias in zip(mlp.layers, ensemble.weights, ensemble.biases, strict=True):
            layer.weight.data, layer.bias.data = weight[c].T.clone(), bias[c, 0].clone()
        torch.testing.assert_close(mlp(torch.cat((obs, action), 1)).squeeze(1), q_CB[c])
    torch.testing.assert_close(ensemble(obs, action, members=1), q_CB[:1])
    assert not torch.equal(ensemble.weights[0][0], ensemble.weights[0][1])  # initialised separately


def set_constant_critics(learner: TD3, online: list[float], target: list[float]) -> None:
    """Critics that output a constant per member (all weights and biases zero but the last bias)."""
    with torch.no_grad():
        for module, values in ((learner.critics, online), (learner.critics_target, target)):
            for p in module.parameters():
                p.zero_()
            module.biases[-1][:, 0, 0] = torch.tensor(values[: module.members])


@pytest.mark.parametrize(("twin", "expected_target"), [(True, 0.5 * 1.0), (False, 0.5 * 3.0)])
def test_clipped_double_q_target_takes_the_smaller_critic(twin, expected_target):
    learner = make(
        gamma=0.5, learning_starts=0, batch_size=8, twin=twin, smoothing=twin, policy_delay=1 + twin
    )
    set_constant_critics(learner, online=[0.0, 0.0], target=[3.0, 1.0])
    rng = np.random.default_rng(0)
    feed(learner, rng, n_envs=1, reward=0.0)
    out = learner.update()
    # r = 0, γ = 0.5, Q = 0: |δ| is the target itself, min(3, 1) with twin critics, critic 0's 3 without
    assert out["td_abs"] == pytest.approx(expected_target)
    assert out["loss"] == pytest.approx((1 + twin) * expected_target**2)


def test_actor_updates_are_delayed_and_ddpg_updates_every_step():
    rng = np.random.default_rng(0)
    td3 = make(learning_starts=0, batch_size=8, policy_delay=2)
    ddpg = make(learning_starts=0, batch_size=8, twin=False, smoothing=False, policy_delay=1)
    assert td3.critics.members == 2 and ddpg.critics.members == 1
    for k in range(1, 7):
        for learner in (td3, ddpg):
            feed(learner, rng)
            actor_before = [p.clone() for p in learner.actor.parameters()]
            out = learner.update()
            moved = any(
                not torch.equal(a, b) for a, b in zip(actor_before, learner.actor.parameters(), strict=True)
            )
            actor_step = learner is ddpg or k % 2 == 0
            assert moved == actor_step and ("actor_loss" in out) == actor_step
    assert (td3.updates, td3.actor_updates) == (6, 3)
    assert (ddpg.updates, ddpg.actor_updates) == (6, 6)


def test_targets_move_by_polyak_averaging_on_actor_steps():
    learner = make(learning_starts=0, batch_size=8, policy_delay=1, tau=0.1)
    rng = np.random.default_rng(0)
    feed(learner, rng)
    targets = [*learner.actor_target.parameters(), *learner.critics_target.parameters()]
    before = [p.clone() for p in targets]
    learner.update()
    online = [*learner.actor.parameters(), *learner.critics.parameters()]
    for t0, t1, p in zip(before, targets, online, strict=True):
        torch.testing.assert_close(t1, 0.9 * t0 + 0.1 * p)


def test_the_deterministic_policy_is_a_polyak_average_of_the_actor_when_asked():
    learner = make(learning_starts=0, batch_size=8, policy_delay=1, policy_average_tau=0.5)
    assert learner.policy is learner.actor_average is not learner.actor
    plain = make()
    assert plain.policy is plain.actor_average is plain.actor
    rng = np.random.default_rng(0)
    for _ in range(3):
        feed(learner, rng)
        before = [p.clone() for p in learner.actor_average.parameters()]
        learner.update()
        for a0, a1, p in zip(
            before, learner.actor_average.parameters(), learner.actor.parameters(), strict=True
        ):
            torch.testing.assert_close(a1, 0.5 * a0 + 0.5 * p)
    obs = np.random.default_rng(1).uniform(-1, 1, (5, 3)).astype(np.float32)
    expected = learner.to_env_action(learner.actor_average(torch.from_numpy(obs)).detach().numpy())
    np.testing.assert_allclose(learner.act(obs, explore=False), expected, rtol=1e-6)
    twin = make(seed=4, learning_starts=0, batch_size=8, policy_delay=1, policy_average_tau=0.5)
    twin.load_state(roundtrip(learner.state()))
    for p, q in zip(twin.actor_average.parameters(), learner.actor_average.parameters(), strict=True):
        assert torch.equal(p, q)


def test_actions_respect_the_bounds_and_warm_up_is_uniform():
    learner = make(learning_starts=100)
    obs = np.zeros((500, 3), np.float32)
    warm = learner.act(obs)
    assert warm.shape == (500, 2) and warm.dtype == np.float32
    assert (warm >= ACTIONS.low).all() and (warm <= ACTIONS.high).all()
    assert warm[:, 0].std() == pytest.approx(4 / np.sqrt(12), rel=0.1)  # uniform on [-2, 2]
    greedy = learner.act(obs[:3], explore=False)
    expected = ACTIONS.low + (learner.policy(torch.zeros(3, 3)).detach().numpy() + 1) / 2 * (
        ACTIONS.high - ACTIONS.low
    )
    np.testing.assert_allclose(greedy, expected, rtol=1e-6)
    unit = np.array([[-1.0, 1.0], [0.0, 0.5]], np.float32)
    np.testing.assert_allclose(learner.from_env_action(learner.to_env_action(unit)), unit, atol=1e-6)


def test_exploration_noise_follows_its_schedule():
    learner = make(
        learning_starts=0, exploration_noise={"kind": "linear", "start": 0.5, "end": 0.1, "decay_steps": 10}
    )
    assert learner.noise_std == 0.5
    rng = np.random.default_rng(0)
    for _ in range(10):
        feed(learner, rng)
    assert learner.noise_std == pytest.approx(0.1)
    with torch.no_grad():
        for p in learner.actor.parameters():
            p.zero_()  # μ(s) = 0: the action is the noise
    acts = learner.from_env_action(learner.act(np.zeros((4000, 3), np.float32)))
    assert acts.std(axis=0) == pytest.approx([0.1, 0.1], rel=0.1)


def roundtrip(state: dict) -> dict:
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=True)


def test_state_round_trip_continues_identically():
    config = {"learning_starts": 20, "batch_size": 8, "replay": {"capacity": 100, "n_step": 2}}
    a = make(seed=1, **config)
    rng = np.random.default_rng(0)
    for _ in range(30):
        feed(a, rng, n_envs=2)
        a.update()
    b = make(seed=7, **config)
    b.load_state(roundtrip(a.state()))
    rng_a, rng_b, rng_obs = np.random.default_rng(4), np.random.default_rng(4), np.random.default_rng(5)
    for _ in range(15):
        obs = rng_obs.uniform(-1, 1, (2, 3))
        np.testing.assert_array_equal(a.act(obs), b.act(obs))
        feed(a, rng_a, n_envs=2)
        feed(b, rng_b, n_envs=2)
        assert a.update() == b.update()
    for p, q in zip(
        [*a.actor.parameters(), *a.critics_target.parameters()],
        [*b.actor.parameters(), *b.critics_target.parameters()],
        strict=True,
    ):
        assert torch.equal(p, q)


def test_spaces_are_checked_at_construction():
    with pytest.raises(ConfigError, match="action_space: TD3 needs a continuous"):
        TD3(TD3Config(), OBS, gym.spaces.Discrete(3), seed=0)
    with pytest.raises(ConfigError, match="finite action bounds"):
        TD3(TD3Config(), OBS, gym.spaces.Box(-np.inf, np.inf, (2,)), seed=0)
