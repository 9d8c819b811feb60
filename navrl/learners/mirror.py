"""Mirror symmetry: learning from the left-right mirror image of each transition as well.

Many robot tasks look the same in a mirror. Flip the scene left to right and the mirrored
robot, taking the mirrored action (a left turn for a right turn), sees the mirrored
observation, earns the same reward and ends where the mirror image of the real robot ends.
A learner that knows the symmetry trains on the mirror image of a random half of every
batch: twice the data at no cost in env steps, and values and policies that treat left and
right alike (a Q-network that prefers turning left in one state and right in its mirror
image is wrong in one of them; such errors make a greedy policy turn back and forth).

The symmetry is plain data — index permutations and signs — that the env provides; the
learner knows nothing about the env.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from navrl.errors import ConfigError
from navrl.learners.replay import Batch


@dataclass(frozen=True)
class Mirror:
    """A mirror symmetry of an env, as index maps and signs on flat observations and actions.

    ``mirrored_obs[i] = obs_sign[i] * obs[obs_index[i]]``; a discrete action ``a`` mirrors to
    ``action_index[a]``, a continuous one (in the learner's [-1, 1]^A units) to
    ``action_sign * a``. Applying the mirror twice gives back what it started from.
    """

    obs_index: tuple[int, ...]
    obs_sign: tuple[float, ...]
    action_index: tuple[int, ...] | None = None
    action_sign: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        n = len(self.obs_index)
        if sorted(self.obs_index) != list(range(n)) or len(self.obs_sign) != n:
            raise ConfigError("mirror: obs_index must be a permutation with one sign per entry")
        if (self.action_index is None) == (self.action_sign is None):
            raise ConfigError("mirror: give action_index (discrete) or action_sign (continuous), not both")
        if self.action_index is not None and sorted(self.action_index) != list(range(len(self.action_index))):
            raise ConfigError("mirror: action_index must be a permutation of the actions")
        index = np.asarray(self.obs_index)
        sign = np.asarray(self.obs_sign)
        if not (np.array_equal(index[index], np.arange(n)) and np.all(sign[index] * sign == 1.0)):
            raise ConfigError("mirror: applying it twice must give back the observation")


class BatchMirror:
    """Mirrors a random half of each training batch (each transition with probability ½)."""

    def __init__(self, mirror: Mirror, device: torch.device) -> None:
        self.obs_index = torch.tensor(mirror.obs_index, dtype=torch.int64, device=device)
        self.obs_sign = torch.tensor(mirror.obs_sign, dtype=torch.float32, device=device)
        self.action_index = (
            None
            if mirror.action_index is None
            else torch.tensor(mirror.action_index, dtype=torch.int64, device=device)
        )
        self.action_sign = (
            None
            if mirror.action_sign is None
            else torch.tensor(mirror.action_sign, dtype=torch.float32, device=device)
        )

    def __call__(self, batch: Batch, rng: np.random.Generator) -> Batch:
        flip_B = torch.from_numpy(rng.random(len(batch.reward_B)) < 0.5).to(self.obs_sign.device)

        def obs(obs_BO: torch.Tensor) -> torch.Tensor:
            return torch.where(
                flip_B[:, None], obs_BO.index_select(1, self.obs_index) * self.obs_sign, obs_BO
            )

        if self.action_index is not None:
            action = torch.where(flip_B, self.action_index[batch.action_B], batch.action_B)
        else:
            assert self.action_sign is not None
            action = torch.where(flip_B[:, None], batch.action_B * self.action_sign, batch.action_B)
        return batch._replace(obs_BO=obs(batch.obs_BO), next_obs_BO=obs(batch.next_obs_BO), action_B=action)
