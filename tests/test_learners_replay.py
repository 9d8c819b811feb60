"""Replay: ring buffer, sum tree, prioritized sampling, n-step returns at episode ends."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from navrl.errors import NavrlError
from navrl.learners.replay import (
    LatestBuffer,
    NStepAdder,
    PrioritizedReplayBuffer,
    ReplayBuffer,
    SumTree,
    Transitions,
)

GAMMA = 0.9


def steps(n_envs: int, obs: float, reward: list[float], *, terminated=None, truncated=None) -> Transitions:
    """One env step of N envs with scalar observations ``obs`` (next_obs = obs + 1)."""
    ones = np.ones((n_envs, 1), np.float32)
    return Transitions(
        obs=ones * obs,
        action=np.full(n_envs, int(obs), np.int64),
        reward=np.array(reward, np.float32),
        next_obs=ones * (obs + 1),
        terminated=np.array(terminated or [False] * n_envs),
        truncated=np.array(truncated or [False] * n_envs),
        discount=np.zeros(n_envs, np.float32),
    )


def roundtrip(state: dict) -> dict:
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=True)


# --- ring buffer -----------------------------------------------------------------------


def test_ring_buffer_keeps_dtypes_wraps_and_keeps_flags_apart():
    buffer = ReplayBuffer(capacity=5, obs_size=1, action_shape=(), action_dtype=np.int64)
    for k in range(7):
        buffer.add(
            steps(1, k, [k], terminated=[k == 3], truncated=[k == 4])._replace(
                discount=np.ones(1, np.float32)
            )
        )
    assert len(buffer) == 5 and buffer.pos == 2
    assert buffer.obs[:, 0].tolist() == [5, 6, 2, 3, 4]  # slots 0 and 1 overwritten by steps 5 and 6
    assert buffer.terminated.tolist() == [False, False, False, True, False]
    assert buffer.truncated.tolist() == [False, False, False, False, True]
    batch = buffer.batch(np.array([3, 4]), None)
    assert batch.obs_BO.dtype == torch.float32 and batch.action_B.dtype == torch.int64
    assert batch.terminated_B.dtype == torch.bool and batch.truncated_B.dtype == torch.bool
    assert batch.terminated_B.tolist() == [True, False] and batch.truncated_B.tolist() == [False, True]
    assert batch.weight_B is None


def test_ring_buffer_state_round_trips_through_weights_only_load():
    buffer = ReplayBuffer(capacity=8, obs_size=1, action_shape=(2,), action_dtype=np.float32)
    rng = np.random.default_rng(0)
    for k in range(11):
        t = steps(1, k, [k])
        buffer.add(t._replace(action=rng.normal(size=(1, 2)).astype(np.float32)))
    state = roundtrip(buffer.state())
    other = ReplayBuffer(capacity=8, obs_size=1, action_shape=(2,), action_dtype=np.float32)
    other.load_state(state)
    assert (other.pos, other.size) == (buffer.pos, buffer.size)
    for name in Transitions._fields:
        np.testing.assert_array_equal(getattr(other, name), getattr(buffer, name))
    with pytest.raises(NavrlError, match="capacity"):
        ReplayBuffer(capacity=9, obs_size=1, action_shape=(2,), action_dtype=np.float32).load_state(state)


# --- sum tree and prioritized replay -----------------------------------------------------


def test_sum_tree_sums_minima_and_prefix_search():
    tree = SumTree(5)  # rounded up to 8 leaves
    tree.set(np.arange(5), np.array([1.0, 2.0, 0.0, 3.0, 4.0]))
    assert tree.total == 10.0 and tree.min == 0.0
    # cumulative: [0,1) -> 0, [1,3) -> 1, leaf 2 is empty, [3,6) -> 3, [6,10) -> 4
    found = tree.find(np.array([0.0, 0.99, 1.0, 2.99, 3.0, 5.99, 6.0, 9.999]))
    assert found.tolist() == [0, 0, 1, 1, 3, 3, 4, 4]
    tree.set(np.array([4, 4]), np.array([9.0, 0.5]))  # a repeated index keeps the last value
    assert tree.total == 6.5
    assert tree.find(np.array([10.0])).tolist() == [4]  # rounding past the total stays on a real leaf


def test_sum_tree_sampling_proportions():
    priorities = np.array([1.0, 2.0, 3.0, 4.0, 0.0, 10.0])
    tree = SumTree(len(priorities))
    tree.set(np.arange(len(priorities)), priorities)
    rng = np.random.default_rng(0)
    n = 200_000
    counts = np.bincount(tree.find(rng.random(n) * tree.total), minlength=len(priorities))
    expected = priorities / priorities.sum()
    np.testing.assert_allclose(counts / n, expected, atol=0.004)
    assert counts[4] == 0


def test_prioritized_sampling_follows_priorities_and_weights_correct_it():
    alpha = 0.5
    buffer = PrioritizedReplayBuffer(
        alpha=alpha, epsilon=1e-6, capacity=4, obs_size=1, action_shape=(), action_dtype=np.int64
    )
    buffer.add(
        Transitions(*(np.concatenate(x) for x in zip(*[steps(1, k, [k]) for k in range(4)], strict=True)))
    )
    assert buffer.tree[np.arange(4)].tolist() == [1.0] * 4  # new transitions get the max priority
    td_abs = np.array([0.0, 1.0, 4.0, 9.0])
    buffer.update_priorities(np.arange(4), td_abs)
    p = (td_abs + 1e-6) ** alpha
    probs = p / p.sum()
    rng = np.random.default_rng(1)
    index, weights = [], []
    for _ in range(2000):
        batch = buffer.sample(32, rng, beta=0.4)
        index.append(batch.index_B.numpy())
        weights.append(batch.weight_B.numpy())
    index_all, weight_all = np.concatenate(index), np.concatenate(weights)
    np.testing.assert_allclose(np.bincount(index_all, minlength=4) / len(index_all), probs, atol=0.01)
    expected_w = (probs / probs[probs > 0].min()) ** -0.4  # (N P(i))^-β / max_j (N P(j))^-β
    np.testing.assert_allclose(weight_all, expected_w[index_all].astype(np.float32), rtol=1e-5)
    assert buffer.max_priority == pytest.approx(9.0 + 1e-6)
    buffer.add(steps(1, 9, [0]))  # overwrites slot 0 with the max priority
    assert buffer.tree[np.array([0])][0] == pytest.approx((9.0 + 1e-6) ** alpha)


def test_prioritized_state_round_trip_rebuilds_the_same_tree():
    kwargs = {
        "alpha": 0.6,
        "epsilon": 1e-6,
        "capacity": 6,
        "obs_size": 1,
        "action_shape": (),
        "action_dtype": np.int64,
    }
    buffer = PrioritizedReplayBuffer(**kwargs)
    for k in range(5):
        buffer.add(steps(1, k, [k]))
    buffer.update_priorities(np.array([0, 3, 4]), np.array([0.5, 2.0, 0.1]))
    other = PrioritizedReplayBuffer(**kwargs)
    other.load_state(roundtrip(buffer.state()))
    np.testing.assert_array_equal(other.tree._sum, buffer.tree._sum)
    np.testing.assert_array_equal(other.tree._min, buffer.tree._min)
    assert other.max_priority == buffer.max_priority
    a, b = (
        buffer.sample(8, np.random.default_rng(3), beta=0.5),
        other.sample(8, np.random.default_rng(3), beta=0.5),
    )
    assert torch.equal(a.index_B, b.index_B) and torch.equal(a.weight_B, b.weight_B)


# --- n-step returns ----------------------------------------------------------------------


def as_rows(t: Transitions) -> list[tuple]:
    return [
        (float(t.obs[i, 0]), round(float(t.reward[i]), 5), float(t.next_obs[i, 0]), bool(t.terminated[i]),
         bool(t.truncated[i]), round(float(t.discount[i]), 5))
        for i in range(len(t.reward))
    ]  # fmt: skip


def test_n_step_returns_match_a_hand_computation():
    adder = NStepAdder(n=3, gamma=GAMMA)
    r = [1.0, 2.0, 3.0, 4.0, 5.0]
    assert as_rows(adder.push(steps(1, 0, [r[0]]))) == []
    assert as_rows(adder.push(steps(1, 1, [r[1]]))) == []
    # window [0,1,2] completes: R = 1 + 0.9*2 + 0.81*3 = 5.23, bootstrap from obs 3 with γ^3
    assert as_rows(adder.push(steps(1, 2, [r[2]]))) == [(0.0, 5.23, 3.0, False, False, 0.729)]
    assert as_rows(adder.push(steps(1, 3, [r[3]]))) == [
        (1.0, 2 + 0.9 * 3 + 0.81 * 4, 4.0, False, False, 0.729)
    ]
    # a terminal at step 4: the full window [2,3,4] and the partial ones [3,4] and [4] end without bootstrap
    out = as_rows(adder.push(steps(1, 4, [r[4]], terminated=[True])))
    assert out == [
        (2.0, round(3 + 0.9 * 4 + 0.81 * 5, 5), 5.0, True, False, 0.729),
        (3.0, round(4 + 0.9 * 5, 5), 5.0, True, False, 0.81),
        (4.0, 5.0, 5.0, True, False, 0.9),
    ]
    assert as_rows(adder.push(steps(1, 10, [7.0]))) == []  # the next episode starts an empty window


def test_n_step_truncation_bootstraps_and_keeps_short_windows():
    adder = NStepAdder(n=4, gamma=GAMMA)
    adder.push(steps(1, 0, [1.0]))
    out = as_rows(adder.push(steps(1, 1, [1.0], truncated=[True])))
    # a timeout: not terminal, so the target bootstraps from the final obs 2 with γ^m for m rewards
    assert out == [(0.0, 1.9, 2.0, False, True, 0.81), (1.0, 1.0, 2.0, False, True, 0.9)]


def test_n_step_windows_are_per_env():
    adder = NStepAdder(n=2, gamma=GAMMA)
    assert as_rows(adder.push(steps(2, 0, [1.0, 10.0], terminated=[False, True]))) == [
        (0.0, 10.0, 1.0, True, False, 0.9)
    ]  # env 1 ended after one step; env 0's window stays open
    out = as_rows(adder.push(steps(2, 1, [2.0, 20.0])))
    assert out == [(0.0, 1 + 0.9 * 2, 2.0, False, False, 0.81)]  # env 1 has a fresh window of one step
    out = as_rows(adder.push(steps(2, 2, [3.0, 30.0])))
    assert out == [(1.0, 2 + 0.9 * 3, 3.0, False, False, 0.81), (1.0, 20 + 0.9 * 30, 3.0, False, False, 0.81)]
    with pytest.raises(ValueError, match="2 envs"):
        adder.push(steps(3, 3, [0.0, 0.0, 0.0]))


def test_one_step_adder_passes_through_with_gamma():
    out = NStepAdder(n=1, gamma=GAMMA).push(steps(2, 0, [1.0, 2.0], terminated=[True, False]))
    assert as_rows(out) == [(0.0, 1.0, 1.0, True, False, 0.9), (0.0, 2.0, 1.0, False, False, 0.9)]


def test_n_step_state_round_trip_continues_identically():
    a = NStepAdder(n=3, gamma=GAMMA)
    a.push(steps(2, 0, [1.0, 2.0]))
    a.push(steps(2, 1, [3.0, 4.0], terminated=[False, True]))
    b = NStepAdder(n=3, gamma=GAMMA)
    b.load_state(roundtrip(a.state()))
    t = steps(2, 2, [5.0, 6.0], truncated=[True, False])
    assert as_rows(a.push(t)) == as_rows(b.push(t))
    fresh = NStepAdder(n=3, gamma=GAMMA)
    fresh.load_state(roundtrip(NStepAdder(n=3, gamma=GAMMA).state()))
    assert as_rows(fresh.push(steps(1, 0, [1.0], terminated=[True]))) == [(0.0, 1.0, 1.0, True, False, 0.9)]


# --- no replay ---------------------------------------------------------------------------


def test_latest_buffer_hands_each_transition_to_one_round():
    latest = LatestBuffer()
    assert latest.take() is None
    latest.add(steps(2, 0, [1.0, 2.0]))
    latest.add(steps(2, 1, [3.0, 4.0]))
    restored = LatestBuffer()
    restored.load_state(roundtrip(latest.state()))
    batch = latest.take()
    assert batch.reward_B.tolist() == [1.0, 2.0, 3.0, 4.0] and len(latest) == 0
    assert latest.take() is None
    assert restored.take().reward_B.tolist() == [1.0, 2.0, 3.0, 4.0]
