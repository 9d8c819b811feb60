"""Mirror augmentation: a random half of each batch replaced by its mirror image."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from navrl.errors import ConfigError
from navrl.learners.mirror import BatchMirror, Mirror
from navrl.learners.replay import Batch

# Observations (a, b, c, s): a and b swap sides, s changes sign; actions 0 and 1 swap, 2 stays.
DISCRETE = Mirror(obs_index=(1, 0, 2, 3), obs_sign=(1.0, 1.0, 1.0, -1.0), action_index=(1, 0, 2))


def batch(n: int, action: torch.Tensor) -> Batch:
    g = torch.Generator().manual_seed(0)
    return Batch(
        obs_BO=torch.randn(n, 4, generator=g),
        action_B=action,
        reward_B=torch.randn(n, generator=g),
        next_obs_BO=torch.randn(n, 4, generator=g),
        terminated_B=torch.zeros(n, dtype=torch.bool),
        truncated_B=torch.zeros(n, dtype=torch.bool),
        discount_B=torch.full((n,), 0.99),
        weight_B=None,
        index_B=torch.arange(n),
    )


def test_half_of_a_batch_is_mirrored_and_the_rest_kept():
    b = batch(2000, torch.randint(0, 3, (2000,), generator=torch.Generator().manual_seed(1)))
    out = BatchMirror(DISCRETE, torch.device("cpu"))(b, np.random.default_rng(0))
    kept = torch.all(out.obs_BO == b.obs_BO, dim=1)
    mirrored = ~kept
    assert 0.45 < mirrored.float().mean() < 0.55
    sign = torch.tensor([1.0, 1.0, 1.0, -1.0])
    assert torch.equal(out.obs_BO[mirrored], (b.obs_BO[:, [1, 0, 2, 3]] * sign)[mirrored])
    assert torch.equal(out.next_obs_BO[mirrored], (b.next_obs_BO[:, [1, 0, 2, 3]] * sign)[mirrored])
    assert torch.equal(out.next_obs_BO[kept], b.next_obs_BO[kept])  # the same transitions flip
    assert torch.equal(out.action_B[mirrored], torch.tensor([1, 0, 2])[b.action_B[mirrored]])
    assert torch.equal(out.action_B[kept], b.action_B[kept])
    assert torch.equal(out.reward_B, b.reward_B) and torch.equal(out.index_B, b.index_B)


def test_continuous_actions_mirror_by_sign():
    mirror = Mirror(obs_index=(1, 0, 2, 3), obs_sign=(1.0, 1.0, 1.0, -1.0), action_sign=(1.0, -1.0))
    b = batch(500, torch.rand(500, 2) * 2 - 1)
    out = BatchMirror(mirror, torch.device("cpu"))(b, np.random.default_rng(3))
    mirrored = ~torch.all(out.obs_BO == b.obs_BO, dim=1)
    assert torch.equal(out.action_B[mirrored], b.action_B[mirrored] * torch.tensor([1.0, -1.0]))
    assert torch.equal(out.action_B[~mirrored], b.action_B[~mirrored])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"obs_index": (0, 0), "obs_sign": (1.0, 1.0), "action_index": (0,)}, "permutation"),
        ({"obs_index": (1, 0), "obs_sign": (1.0, 1.0)}, "not both"),
        ({"obs_index": (1, 2, 0), "obs_sign": (1.0, 1.0, 1.0), "action_index": (0,)}, "twice"),
        ({"obs_index": (1, 0), "obs_sign": (1.0, -1.0), "action_index": (0,)}, "twice"),
    ],
)
def test_a_mirror_that_is_not_a_symmetry_is_refused(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        Mirror(**kwargs)
