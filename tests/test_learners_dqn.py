"""DQN: the TD target, the dueling head, the update schedule, ablations, acting and state."""

from __future__ import annotations

import io
import random
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from navrl.config import DQNConfig, NetworkConfig, ScheduleConfig, from_dict
from navrl.errors import ConfigError, NavrlError
from navrl.learners import DQN
from navrl.learners.dqn import td_target
from navrl.learners.networks import DuelingHead, q_network
from navrl.learners.replay import Batch

OBS = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
ACTIONS = gym.spaces.Discrete(4)
SMALL = {"network": {"hidden_sizes": [16]}, "replay": {"capacity": 1000}}


def make(seed: int = 0, **overrides) -> DQN:
    return DQN(from_dict(DQNConfig, {**SMALL, **overrides}), OBS, ACTIONS, seed=seed)


def feed(learner: DQN, rng: np.random.Generator, n_envs: int = 1) -> None:
    """One step of n_envs random transitions."""
    learner.observe(
        rng.uniform(-1, 1, (n_envs, 3)),
        rng.integers(0, 4, n_envs),
        rng.normal(size=n_envs),
        rng.uniform(-1, 1, (n_envs, 3)),
        rng.random(n_envs) < 0.1,
        rng.random(n_envs) < 0.05,
    )


class QTable(nn.Module):
    """Q values looked up by the integer in obs[:, 0]."""

    def __init__(self, q_SA: list[list[float]]) -> None:
        super().__init__()
        self.q_SA = torch.tensor(q_SA)

    def forward(self, obs_BO: torch.Tensor) -> torch.Tensor:
        return self.q_SA[obs_BO[:, 0].long()]


def hand_batch() -> Batch:
    return Batch(
        obs_BO=torch.zeros(2, 1),
        action_B=torch.zeros(2, dtype=torch.int64),
        reward_B=torch.tensor([1.0, 2.0]),
        next_obs_BO=torch.tensor([[0.0], [1.0]]),
        terminated_B=torch.tensor([False, True]),
        truncated_B=torch.tensor([False, False]),
        discount_B=torch.tensor([0.9, 0.81]),
        weight_B=None,
        index_B=torch.arange(2),
    )


def test_double_dqn_target_matches_a_hand_computation():
    online = QTable([[1.0, 5.0, 3.0], [2.0, 0.0, 1.0]])
    target = QTable([[10.0, 20.0, 30.0], [40.0, 50.0, 60.0]])
    # double: the online net picks a* = [1, 0], the target net values it: [20, 40]; state 1 is terminal
    assert td_target(online, target, hand_batch(), double=True).tolist() == [1 + 0.9 * 20, 2.0]
    # plain: max of the target net: [30, 60]
    assert td_target(online, target, hand_batch(), double=False).tolist() == [1 + 0.9 * 30, 2.0]
    truncated = hand_batch()._replace(
        terminated_B=torch.tensor([False, False]), truncated_B=torch.tensor([False, True])
    )
    # a timeout bootstraps: 2 + 0.81 * Q'(s', argmax Q(s')) = 2 + 0.81 * 40
    assert td_target(online, target, truncated, double=True).tolist() == pytest.approx([19.0, 2 + 0.81 * 40])


def test_dueling_head_subtracts_the_mean_advantage():
    torch.manual_seed(0)
    head = DuelingHead(8, 5)
    feature_BH = torch.randn(6, 8)
    q_BA = head(feature_BH)
    value_B1, adv_BA = head.value(feature_BH), head.advantage(feature_BH)
    torch.testing.assert_close(q_BA.mean(dim=1, keepdim=True), value_B1)
    torch.testing.assert_close(q_BA - value_B1, adv_BA - adv_BA.mean(dim=1, keepdim=True))
    net = q_network(3, 5, NetworkConfig(hidden_sizes=(8, 8)), dueling=True)
    assert net(torch.randn(4, 3)).shape == (4, 5)
    assert isinstance(net[-1], DuelingHead)


def test_network_presets_and_explicit_sizes():
    def widths(config: NetworkConfig) -> list[int]:
        return [layer.out_features for layer in q_network(3, 2, config, dueling=False).layers]

    assert widths(NetworkConfig(preset="shallow")) == [256, 2]
    assert widths(NetworkConfig(preset="deep")) == [256, 256, 256, 2]
    assert widths(NetworkConfig(hidden_sizes=(32, 16))) == [32, 16, 2]


def test_update_schedule_counts_steps_of_all_envs():
    learner = make(learning_starts=10, train_freq=4, gradient_steps=2, batch_size=8)
    rng = np.random.default_rng(0)
    for _ in range(20):
        before = learner.updates
        feed(learner, rng, n_envs=3)
        diagnostics = learner.update()
        # a round at env steps 14, 18, 22, ...: 2 gradient steps each, however the 3 envs straddle them
        rounds = max(0, (learner.step - 10) // 4)
        assert learner.updates == 2 * rounds
        assert bool(diagnostics) == (learner.updates > before)
        if diagnostics:
            assert diagnostics["updates"] == learner.updates
    assert set(diagnostics) >= {"loss", "q_mean", "q_max", "td_abs", "epsilon", "updates"}
    assert make().update() == {}  # nothing before learning starts


def test_no_replay_learns_from_each_new_transition_once():
    learner = make(
        learning_starts=0,
        train_freq=1,
        double=False,
        target_update="none",
        replay={"enabled": False, "capacity": 10},
    )
    assert learner.target_net is learner.q_net  # no target network: the target is the online net
    seen = []
    learn = learner._learn
    learner._learn = lambda batch: seen.append(batch.reward_B.tolist()) or learn(batch)
    rng = np.random.default_rng(0)
    rewards = []
    for _ in range(3):
        feed(learner, rng, n_envs=2)
        rewards.append(learner.buffer._pending[0].reward.tolist())
        assert learner.update()
    assert seen == rewards  # each update used exactly the latest two transitions
    assert len(learner.buffer) == 0


def test_hard_and_soft_target_updates():
    rng = np.random.default_rng(0)
    hard = make(learning_starts=0, train_freq=1, target_update="hard", target_update_interval=3)
    for k in range(1, 7):
        before = [p.clone() for p in hard.target_net.parameters()]
        feed(hard, rng)
        hard.update()
        same = all(
            torch.equal(a, b)
            for a, b in zip(hard.target_net.parameters(), hard.q_net.parameters(), strict=True)
        )
        assert same == (k % 3 == 0)
        if k % 3:
            assert all(torch.equal(a, b) for a, b in zip(before, hard.target_net.parameters(), strict=True))
    soft = make(learning_starts=0, train_freq=1, target_update="soft", tau=0.25)
    feed(soft, rng)
    target_before = [p.clone() for p in soft.target_net.parameters()]
    soft.update()
    for t0, t1, q in zip(target_before, soft.target_net.parameters(), soft.q_net.parameters(), strict=True):
        torch.testing.assert_close(t1, 0.75 * t0 + 0.25 * q)


def test_the_greedy_policy_is_a_polyak_average_of_the_online_network_when_asked():
    learner = make(learning_starts=0, train_freq=1, policy_average_tau=0.25)
    plain = make(learning_starts=0, train_freq=1)
    assert plain.policy is plain.q_net and learner.policy is learner.average_net is not learner.q_net
    rng = np.random.default_rng(0)
    for _ in range(3):
        feed(learner, rng)
        average_before = [p.clone() for p in learner.average_net.parameters()]
        learner.update()
        for a0, a1, q in zip(
            average_before, learner.average_net.parameters(), learner.q_net.parameters(), strict=True
        ):
            torch.testing.assert_close(a1, 0.75 * a0 + 0.25 * q)
    obs = np.random.default_rng(1).uniform(-1, 1, (64, 3)).astype(np.float32)
    greedy = learner.act(obs, explore=False)
    assert greedy.tolist() == learner.average_net(torch.from_numpy(obs)).argmax(1).tolist()
    twin = make(seed=9, learning_starts=0, train_freq=1, policy_average_tau=0.25)
    twin.load_state(roundtrip(learner.state()))
    for p, q in zip(twin.average_net.parameters(), learner.average_net.parameters(), strict=True):
        assert torch.equal(p, q)


def test_prioritized_update_reweights_and_reprioritizes():
    learner = make(
        learning_starts=0,
        train_freq=1,
        batch_size=16,
        replay={"capacity": 64, "prioritized": {"enabled": True}},
    )
    rng = np.random.default_rng(0)
    for _ in range(8):
        feed(learner, rng, n_envs=4)
        out = learner.update()
    assert 0.4 < out["beta"] < 1.0
    priorities = learner.buffer.tree[np.arange(len(learner.buffer))]
    assert len(np.unique(priorities)) > 10  # sampled slots got their own |δ|-based priorities


def test_act_is_batched_epsilon_greedy_and_greedy_when_not_exploring():
    learner = make(epsilon={"kind": "constant", "start": 0.0})
    obs = np.random.default_rng(0).uniform(-1, 1, (7, 3)).astype(np.float32)
    greedy = learner.act(obs, explore=False)
    assert greedy.shape == (7,) and greedy.dtype == np.int64
    assert greedy.tolist() == learner.policy(torch.from_numpy(obs)).argmax(1).tolist()
    assert learner.act(obs).tolist() == greedy.tolist()  # ε = 0
    random_actor = make(epsilon={"kind": "constant", "start": 1.0})
    actions = np.concatenate([random_actor.act(obs) for _ in range(200)])
    assert set(actions.tolist()) == {0, 1, 2, 3}


def test_epsilon_schedules():
    linear = ScheduleConfig(kind="linear", start=1.0, end=0.1, decay_steps=100)
    assert [linear.value(s) for s in (0, 50, 100, 1000)] == pytest.approx([1.0, 0.55, 0.1, 0.1])
    expo = ScheduleConfig(kind="exponential", start=1.0, end=0.1, decay_steps=100)
    assert expo.value(100) == pytest.approx(0.1 + 0.9 / np.e)
    assert ScheduleConfig(kind="constant", start=0.3).value(10**6) == 0.3


def roundtrip(state: dict) -> dict:
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=True)


@pytest.mark.parametrize(
    "extra", [{}, {"replay": {"capacity": 200, "n_step": 3, "prioritized": {"enabled": True}}}]
)
def test_state_round_trip_continues_identically(extra):
    config = {"learning_starts": 20, "train_freq": 2, "batch_size": 8, "dueling": True, **extra}
    a = make(seed=3, **config)
    rng = np.random.default_rng(0)
    for _ in range(30):
        feed(a, rng, n_envs=2)
        a.update()
    b = make(seed=99, **config)  # a different seed: everything must come from the state
    b.load_state(roundtrip(a.state()))
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    obs = np.zeros((2, 3), np.float32)
    for _ in range(20):
        assert a.act(obs).tolist() == b.act(obs).tolist()
        feed(a, rng_a, n_envs=2)
        feed(b, rng_b, n_envs=2)
        assert a.update() == b.update()
    for p, q in zip(a.q_net.parameters(), b.q_net.parameters(), strict=True):
        assert torch.equal(p, q)


def test_state_is_a_snapshot_and_load_checks_its_origin():
    learner = make(learning_starts=0, train_freq=1)
    rng = np.random.default_rng(0)
    feed(learner, rng)
    state = learner.state()
    frozen = state["q_net"]["layers.0.weight"].clone()
    feed(learner, rng)
    learner.update()
    assert torch.equal(state["q_net"]["layers.0.weight"], frozen)  # no aliasing of live tensors
    with pytest.raises(NavrlError, match="'td3' learner state, not 'dqn'"):
        make().load_state({**state, "algo": "td3"})
    other = DQN(from_dict(DQNConfig, SMALL), OBS, gym.spaces.Discrete(3), seed=0)
    with pytest.raises(NavrlError, match="n_actions"):
        other.load_state(state)


def test_learner_leaves_global_generators_alone():
    py, np_state, torch_state = random.getstate(), np.random.get_state(), torch.get_rng_state()
    learner = make(learning_starts=0, train_freq=1)
    rng = np.random.default_rng(0)
    for _ in range(5):
        learner.act(np.zeros((1, 3)))
        feed(learner, rng)
        learner.update()
    assert random.getstate() == py
    assert all(np.array_equal(a, b) for a, b in zip(np.random.get_state(), np_state, strict=True))
    assert torch.equal(torch.get_rng_state(), torch_state)


def test_spaces_are_checked_at_construction():
    with pytest.raises(ConfigError, match="action_space: DQN needs a Discrete"):
        DQN(DQNConfig(), OBS, gym.spaces.Box(-1, 1, (2,)), seed=0)
    with pytest.raises(ConfigError, match="observation_space"):
        DQN(DQNConfig(), gym.spaces.Discrete(3), ACTIONS, seed=0)


def test_learners_import_no_simulator_store_or_cli():
    code = (
        "import sys, navrl.learners, navrl.learners.gym_loop\n"
        "bad = [m for m in sys.modules if m.split('.')[0] == 'pybullet'"
        " or m.startswith(('navrl.sim', 'navrl.store', 'navrl.cli'))]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_global_generator_states_round_trip_as_plain_data():
    from navrl.learners.state import global_rng_state, set_global_rng_state

    random.seed(1)
    np.random.seed(2)
    torch.manual_seed(3)
    random.gauss(0, 1)  # leaves a cached gauss_next
    np.random.standard_normal()  # leaves a cached gauss
    saved = roundtrip(global_rng_state())
    expected = (random.random(), random.gauss(0, 1), np.random.standard_normal(), torch.rand(3))
    random.seed(9)
    np.random.seed(9)
    torch.manual_seed(9)
    set_global_rng_state(saved)
    got = (random.random(), random.gauss(0, 1), np.random.standard_normal(), torch.rand(3))
    assert got[:3] == expected[:3] and torch.equal(got[3], expected[3])
