"""Experience replay: a preallocated numpy ring buffer, prioritized replay on a sum tree, n-step returns.

Shape suffixes: N envs (or transitions added at once), B batch, O flat observation, K n-step window.

A stored transition is ``(obs, action, reward, next_obs, terminated, truncated, discount)`` where
``reward`` is the discounted sum of up to n rewards and ``discount`` is γ^m for the m rewards summed.
The TD target is ``reward + discount * (1 - terminated) * V(next_obs)``: a timeout (truncated) still
bootstraps from ``next_obs``, a terminal state does not.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import torch

from navrl.errors import NavrlError


class Transitions(NamedTuple):
    """Transitions as numpy arrays with a leading dimension N (what goes into a buffer)."""

    obs: np.ndarray
    """float32 (N, O)."""
    action: np.ndarray
    """int64 (N,) for discrete actions, float32 (N, A) for continuous ones."""
    reward: np.ndarray
    """float32 (N,): the (n-step discounted) reward."""
    next_obs: np.ndarray
    """float32 (N, O): the observation after the last summed step (the final one at an episode end)."""
    terminated: np.ndarray
    """bool (N,): next_obs is terminal, so the target does not bootstrap."""
    truncated: np.ndarray
    """bool (N,): the episode was cut by a time limit at next_obs (the target still bootstraps)."""
    discount: np.ndarray
    """float32 (N,): γ^m, m the number of rewards summed into reward."""


class Batch(NamedTuple):
    """A training batch as tensors."""

    obs_BO: torch.Tensor
    action_B: torch.Tensor
    """int64 (B,) for discrete actions, float32 (B, A) for continuous ones."""
    reward_B: torch.Tensor
    next_obs_BO: torch.Tensor
    terminated_B: torch.Tensor
    truncated_B: torch.Tensor
    discount_B: torch.Tensor
    weight_B: torch.Tensor | None
    """Importance-sampling weights (prioritized replay), None when sampling is uniform."""
    index_B: torch.Tensor
    """int64 (B,): the buffer slots, for priority updates."""


def _tensors(arrays: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.ascontiguousarray(v).copy()) for k, v in arrays.items()}


class ReplayBuffer:
    """A ring buffer of transitions in preallocated numpy arrays with explicit dtypes; uniform sampling.

    Everything but the action lives in one float32 table, a row per transition (obs, next_obs,
    reward, discount, terminated, truncated), so that a batch is two gathers instead of seven:
    the per-call cost of indexing and of turning arrays into tensors is most of the cost of
    sampling. ``obs``, ``next_obs``, ... are column views of that table.
    """

    _FIELDS = Transitions._fields
    _FLAGS = ("terminated", "truncated")

    def __init__(
        self,
        *,
        capacity: int,
        obs_size: int,
        action_shape: tuple[int, ...],
        action_dtype: type[np.generic],
        device: torch.device | str = "cpu",
    ) -> None:
        self.capacity = capacity
        self.device = torch.device(device)
        self.obs_size = obs_size
        # np.zeros maps pages lazily: a large buffer costs memory only as it fills.
        self._table = np.zeros((capacity, 2 * obs_size + 4), np.float32)
        o = obs_size
        self.obs = self._table[:, :o]
        self.next_obs = self._table[:, o : 2 * o]
        self.reward = self._table[:, 2 * o]
        self.discount = self._table[:, 2 * o + 1]
        self.terminated = self._table[:, 2 * o + 2]
        """1.0 where terminated (a column of the float table)."""
        self.truncated = self._table[:, 2 * o + 3]
        self.action = np.zeros((capacity, *action_shape), action_dtype)
        self.pos = 0
        """The slot the next transition is written to."""
        self.size = 0
        """Transitions held."""

    def __len__(self) -> int:
        return self.size

    def add(self, t: Transitions) -> np.ndarray:
        """Write N transitions (overwriting the oldest); return the int64 (N,) slots written."""
        n = len(t.reward)
        if self.pos + n <= self.capacity:  # the common case: a slice, cheaper than fancy indexing
            index = slice(self.pos, self.pos + n)
        else:
            index = (self.pos + np.arange(n)) % self.capacity
        for name in self._FIELDS:
            getattr(self, name)[index] = getattr(t, name)
        slots = np.arange(self.pos, self.pos + n) % self.capacity
        self.pos = int((self.pos + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)
        return slots

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """``batch_size`` transitions drawn uniformly with replacement."""
        return self.batch(rng.integers(0, self.size, batch_size), None)

    def batch(self, index_B: np.ndarray, weight_B: np.ndarray | None) -> Batch:
        """The transitions in slots ``index_B`` as a Batch of tensors on the buffer's device."""

        def tensor(array: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(array).to(self.device, non_blocking=True)

        rows_BC = tensor(self._table.take(index_B, axis=0))
        o = self.obs_size
        return Batch(
            obs_BO=rows_BC[:, :o],
            action_B=tensor(self.action.take(index_B, axis=0)),
            reward_B=rows_BC[:, 2 * o],
            next_obs_BO=rows_BC[:, o : 2 * o],
            terminated_B=rows_BC[:, 2 * o + 2] != 0,
            truncated_B=rows_BC[:, 2 * o + 3] != 0,
            discount_B=rows_BC[:, 2 * o + 1],
            weight_B=None if weight_B is None else tensor(weight_B.astype(np.float32)),
            index_B=tensor(np.asarray(index_B, np.int64)),
        )

    def state(self) -> dict[str, Any]:
        """Contents and pointers as tensors (only the filled slots)."""
        arrays = {name: getattr(self, name)[: self.size] for name in self._FIELDS}
        for name in self._FLAGS:
            arrays[name] = arrays[name] != 0
        return {"pos": self.pos, "size": self.size, "capacity": self.capacity, **_tensors(arrays)}

    def add_saved(self, state: dict[str, Any]) -> int:
        """Add the transitions of another buffer's :meth:`state`, oldest first (only the newest
        ``capacity`` when they do not all fit); returns how many were added."""
        size, pos = int(state["size"]), int(state["pos"])
        if size == 0:
            return 0
        order = np.arange(size) if size < int(state["capacity"]) else (pos + np.arange(size)) % size
        order = order[-self.capacity :]
        self.add(Transitions(*(state[name].numpy()[order] for name in self._FIELDS)))
        return len(order)

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state` returned."""
        if state["capacity"] != self.capacity:
            raise NavrlError(
                f"replay.capacity is {self.capacity} but the saved state has {state['capacity']}; "
                "resume with the capacity the run started with"
            )
        self.pos, self.size = int(state["pos"]), int(state["size"])
        for name in self._FIELDS:
            getattr(self, name)[: self.size] = state[name].numpy()


class SumTree:
    """A binary tree over ``capacity`` leaf values keeping subtree sums and minima (float64).

    Every internal node is recomputed from its two children, never updated by deltas, so the
    tree holds no rounding drift and is a pure function of its leaves.
    """

    def __init__(self, capacity: int) -> None:
        self.leaves = 1 << max(0, (capacity - 1).bit_length())
        self.depth = self.leaves.bit_length() - 1
        self._sum = np.zeros(2 * self.leaves, np.float64)
        self._min = np.full(2 * self.leaves, np.inf, np.float64)

    @property
    def total(self) -> float:
        return float(self._sum[1])

    @property
    def min(self) -> float:
        return float(self._min[1])

    def __getitem__(self, index: np.ndarray) -> np.ndarray:
        return self._sum[np.asarray(index) + self.leaves]

    def set(self, index: np.ndarray, value: np.ndarray) -> None:
        """Set leaves ``index`` to ``value`` (a repeated index keeps its last value)."""
        node = np.asarray(index, np.int64) + self.leaves
        self._sum[node] = value
        self._min[node] = value
        for _ in range(self.depth):
            node = node // 2  # repeated parents compute the same value twice: harmless
            left, right = 2 * node, 2 * node + 1
            self._sum[node] = self._sum[left] + self._sum[right]
            self._min[node] = np.minimum(self._min[left], self._min[right])

    def find(self, prefix_B: np.ndarray) -> np.ndarray:
        """For each prefix sum u in [0, total), the leaf i with sum(leaves[:i]) <= u < sum(leaves[:i+1])."""
        u_B = np.array(prefix_B, np.float64)
        node_B = np.ones(len(u_B), np.int64)
        for _ in range(self.depth):
            left_B = 2 * node_B
            left_sum_B = self._sum[left_B]
            # Rounding can leave u just above a subtree's sum: never step into an empty right subtree.
            right_B = (u_B >= left_sum_B) & (self._sum[left_B + 1] > 0)
            u_B -= np.where(right_B, left_sum_B, 0.0)
            node_B = left_B + right_B
        return node_B - self.leaves


class PrioritizedReplayBuffer(ReplayBuffer):
    """Proportional prioritized replay (Schaul et al. 2016): P(i) = p_i^α / Σ p^α, p_i = |δ_i| + ε.

    New transitions get the largest priority seen so far, so each is replayed at least once soon.
    Importance weights w_i = (N P(i))^-β are divided by the largest possible weight (from the
    smallest priority in the buffer), so they lie in (0, 1].
    """

    def __init__(self, *, alpha: float, epsilon: float, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.alpha = alpha
        self.epsilon = epsilon
        self.tree = SumTree(self.capacity)
        self.max_priority = 1.0
        """The largest |δ| + ε seen (before the exponent α)."""

    def add(self, t: Transitions) -> np.ndarray:
        index = super().add(t)
        self.tree.set(index, np.full(len(index), self.max_priority**self.alpha))
        return index

    def sample(self, batch_size: int, rng: np.random.Generator, *, beta: float = 1.0) -> Batch:
        """Stratified sampling: one draw from each of ``batch_size`` equal slices of the total priority."""
        total = self.tree.total
        u_B = (np.arange(batch_size) + rng.random(batch_size)) * (total / batch_size)
        index_B = self.tree.find(u_B)
        # w_i / max w = (P(i) / P_min)^-β; N cancels.
        weight_B = (self.tree[index_B] / self.tree.min) ** -beta
        return self.batch(index_B, weight_B)

    def update_priorities(self, index_B: np.ndarray, td_abs_B: np.ndarray) -> None:
        """Set the priorities of the sampled slots from their new absolute TD errors."""
        priority_B = np.asarray(td_abs_B, np.float64) + self.epsilon
        self.max_priority = max(self.max_priority, float(priority_B.max()))
        self.tree.set(index_B, priority_B**self.alpha)

    def state(self) -> dict[str, Any]:
        priorities = self.tree[np.arange(self.size)]
        return {
            **super().state(),
            "priorities": torch.from_numpy(priorities),
            "max_priority": self.max_priority,
        }

    def load_state(self, state: dict[str, Any]) -> None:
        super().load_state(state)
        self.tree = SumTree(self.capacity)
        self.tree.set(np.arange(self.size), state["priorities"].numpy())
        self.max_priority = float(state["max_priority"])


class LatestBuffer:
    """No replay: hands each transition to exactly one training round, then forgets it."""

    def __init__(self, device: torch.device | str = "cpu") -> None:
        self.device = torch.device(device)
        self._pending: list[Transitions] = []

    def __len__(self) -> int:
        return sum(len(t.reward) for t in self._pending)

    def add(self, t: Transitions) -> None:
        self._pending.append(t)

    def take(self) -> Batch | None:
        """All transitions added since the last take as one batch (None if there are none)."""
        if not self._pending:
            return None
        arrays = _concat(self._pending)
        self._pending = []

        def tensor(array: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(array).to(self.device)

        n = len(arrays.reward)
        return Batch(
            *(tensor(a) for a in arrays), weight_B=None, index_B=torch.full((n,), -1, dtype=torch.int64)
        )

    def state(self) -> dict[str, Any]:
        if not self._pending:
            return {"n": 0}
        return {"n": len(self), **_tensors(_concat(self._pending)._asdict())}

    def load_state(self, state: dict[str, Any]) -> None:
        self._pending = []
        if state["n"]:
            self._pending.append(Transitions(**{k: state[k].numpy().copy() for k in Transitions._fields}))


def make_replay(
    config: Any,
    *,
    obs_size: int,
    action_shape: tuple[int, ...],
    action_dtype: Any,
    device: torch.device,
    allow_disabled: bool = True,
) -> ReplayBuffer | LatestBuffer:
    """The buffer a learner's ``replay`` settings ask for: uniform, prioritized, or (when
    ``enabled`` is false and the learner allows it) only the latest transitions."""
    shape = {
        "capacity": config.capacity,
        "obs_size": obs_size,
        "action_shape": action_shape,
        "device": device,
    }
    if allow_disabled and not config.enabled:
        return LatestBuffer(device)
    if config.prioritized.enabled:
        per = config.prioritized
        return PrioritizedReplayBuffer(
            alpha=per.alpha, epsilon=per.epsilon, action_dtype=action_dtype, **shape
        )
    return ReplayBuffer(action_dtype=action_dtype, **shape)


def env_transitions(
    obs: np.ndarray,
    action: np.ndarray,
    reward: np.ndarray,
    next_obs: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    *,
    obs_size: int,
    action_shape: tuple[int, ...],
    action_dtype: Any,
) -> Transitions:
    """One step of N envs as single-step transitions (the NStepAdder sums them into n-step ones)."""
    n = len(np.atleast_1d(reward))
    return Transitions(
        obs=np.asarray(obs, np.float32).reshape(n, obs_size),
        action=np.asarray(action, action_dtype).reshape(n, *action_shape),
        reward=np.asarray(reward, np.float32).reshape(n),
        next_obs=np.asarray(next_obs, np.float32).reshape(n, obs_size),
        terminated=np.asarray(terminated, np.bool_).reshape(n),
        truncated=np.asarray(truncated, np.bool_).reshape(n),
        discount=np.zeros(n, np.float32),
    )


def rounds_due(step: int, *, learning_starts: int, train_freq: int) -> int:
    """Training rounds due after ``step`` env transitions: round k (k = 1, 2, ...) is due once
    learning_starts + k * train_freq transitions are observed."""
    return max(0, (step - learning_starts) // train_freq)


def draw_batch(
    buffer: ReplayBuffer,
    batch_size: int,
    rng: np.random.Generator,
    *,
    beta: float,
    mirror: Callable[[Batch, np.random.Generator], Batch] | None,
) -> Batch:
    """A training batch: prioritized (importance weights at ``beta``) or uniform, as the buffer
    is, then left-right mirrored in part when the learner has a mirror."""
    if isinstance(buffer, PrioritizedReplayBuffer):
        batch = buffer.sample(batch_size, rng, beta=beta)
    else:
        batch = buffer.sample(batch_size, rng)
    return batch if mirror is None else mirror(batch, rng)


def replay_bytes(config: Any, *, obs_size: int, action_shape: tuple[int, ...], action_dtype: Any) -> int:
    """Bytes :func:`make_replay`'s buffer holds when full: one float32 row of obs, next obs,
    reward, discount and flags per transition (see ReplayBuffer), the actions, and with
    prioritized replay the sum and min trees (float64 leaves and their parents)."""
    row = (2 * obs_size + 4) * 4 + np.dtype(action_dtype).itemsize * math.prod(action_shape)
    if config.prioritized.enabled:
        row += 4 * 8
    return config.capacity * row


def _concat(parts: list[Transitions]) -> Transitions:
    if len(parts) == 1:
        return parts[0]
    return Transitions(*(np.concatenate(arrays) for arrays in zip(*parts, strict=True)))


class NStepAdder:
    """Turns each env's 1-step transitions into n-step ones, one window per env.

    A window emits ``(obs_t, a_t, Σ_{k<n} γ^k r_{t+k}, obs_{t+n}, ...)`` once it holds n steps; at an
    episode end (terminated or truncated) every open window of that env is emitted with the
    rewards it has, the final observation and the end flags, and discount γ^m for its m rewards.
    """

    def __init__(self, *, n: int, gamma: float) -> None:
        self.n = n
        self.gamma = gamma
        self._powers_K = gamma ** np.arange(n, dtype=np.float64)
        self._obs_NKO: np.ndarray | None = None
        self._action_NK: np.ndarray | None = None
        self._reward_NK: np.ndarray | None = None
        self._len_N: np.ndarray | None = None

    def _allocate(self, t: Transitions) -> None:
        n_envs = len(t.reward)
        self._obs_NKO = np.zeros((n_envs, self.n, *t.obs.shape[1:]), np.float32)
        self._action_NK = np.zeros((n_envs, self.n, *t.action.shape[1:]), t.action.dtype)
        self._reward_NK = np.zeros((n_envs, self.n), np.float64)
        self._len_N = np.zeros(n_envs, np.int64)

    def push(self, t: Transitions) -> Transitions:
        """Add one step of N envs (``t.discount`` is ignored); return the transitions completed."""
        if self.n == 1:
            return t._replace(discount=np.full(len(t.reward), self.gamma, np.float32))
        if self._len_N is None:
            self._allocate(t)
        assert self._obs_NKO is not None and self._action_NK is not None and self._reward_NK is not None
        if len(t.reward) != len(self._len_N):
            raise ValueError(f"n-step windows are kept for {len(self._len_N)} envs, got {len(t.reward)}")
        env_N = np.arange(len(self._len_N))
        self._obs_NKO[env_N, self._len_N] = t.obs
        self._action_NK[env_N, self._len_N] = t.action
        self._reward_NK[env_N, self._len_N] = t.reward
        self._len_N += 1
        out: list[Transitions] = []

        full = np.flatnonzero(self._len_N == self.n)
        if full.size:
            out.append(
                Transitions(
                    obs=self._obs_NKO[full, 0].copy(),
                    action=self._action_NK[full, 0].copy(),
                    reward=(self._reward_NK[full] @ self._powers_K).astype(np.float32),
                    next_obs=t.next_obs[full],
                    terminated=t.terminated[full],
                    truncated=t.truncated[full],
                    discount=np.full(full.size, self.gamma**self.n, np.float32),
                )
            )
            self._obs_NKO[full, :-1] = self._obs_NKO[full, 1:]
            self._action_NK[full, :-1] = self._action_NK[full, 1:]
            self._reward_NK[full, :-1] = self._reward_NK[full, 1:]
            self._len_N[full] -= 1

        for i in np.flatnonzero(t.terminated | t.truncated):
            m = int(self._len_N[i])
            if m == 0:
                continue
            # Window j sums rewards j..m-1: R_j = Σ_{k=j}^{m-1} γ^{k-j} r_k.
            returns = np.array([self._reward_NK[i, j:m] @ self._powers_K[: m - j] for j in range(m)])
            out.append(
                Transitions(
                    obs=self._obs_NKO[i, :m].copy(),
                    action=self._action_NK[i, :m].copy(),
                    reward=returns.astype(np.float32),
                    next_obs=np.repeat(t.next_obs[i : i + 1], m, axis=0),
                    terminated=np.full(m, t.terminated[i]),
                    truncated=np.full(m, t.truncated[i]),
                    discount=(self.gamma ** np.arange(m, 0, -1, dtype=np.float64)).astype(np.float32),
                )
            )
            self._len_N[i] = 0

        if not out:
            return _empty_like(t)
        return _concat(out)

    def state(self) -> dict[str, Any]:
        if self._len_N is None:
            return {"n_envs": 0}
        arrays = {
            "obs": self._obs_NKO,
            "action": self._action_NK,
            "reward": self._reward_NK,
            "len": self._len_N,
        }
        return {"n_envs": len(self._len_N), **_tensors(arrays)}  # type: ignore[arg-type]

    def load_state(self, state: dict[str, Any]) -> None:
        if not state["n_envs"]:
            self._obs_NKO = self._action_NK = self._reward_NK = self._len_N = None
            return
        self._obs_NKO = state["obs"].numpy().copy()
        self._action_NK = state["action"].numpy().copy()
        self._reward_NK = state["reward"].numpy().copy()
        self._len_N = state["len"].numpy().copy()


def _empty_like(t: Transitions) -> Transitions:
    return Transitions(*(a[:0] for a in t))
