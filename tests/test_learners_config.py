"""Learner settings: invalid values and combinations fail at construction, naming the field."""

from __future__ import annotations

import pytest

from navrl.config import (
    DQNConfig,
    NetworkConfig,
    TD3Config,
    apply_overrides,
    field_docs,
    from_dict,
    to_dict,
)
from navrl.errors import ConfigError


@pytest.mark.parametrize(
    ("cls", "data", "message"),
    [
        (DQNConfig, {"replay": {"n_step": 0}}, "replay.n_step: must be >= 1, got 0"),
        (
            DQNConfig,
            {"replay": {"prioritized": {"alpha": 1.5}}},
            "replay.prioritized.alpha: must be in [0, 1]",
        ),
        (
            DQNConfig,
            {"replay": {"prioritized": {"alpha": -0.1}}},
            "replay.prioritized.alpha: must be in [0, 1]",
        ),
        (DQNConfig, {"replay": {"prioritized": {"beta_start": 2.0}}}, "replay.prioritized.beta_start"),
        (
            DQNConfig,
            {"replay": {"enabled": False, "prioritized": {"enabled": True}}},
            "prioritized replay needs replay",
        ),
        (DQNConfig, {"replay": {"capacity": 0}}, "replay.capacity: must be > 0"),
        (DQNConfig, {"gamma": 1.0}, "gamma: must be in [0, 1)"),
        (DQNConfig, {"loss": "l1"}, "loss: must be 'huber' or 'mse'"),
        (DQNConfig, {"target_update": "sometimes"}, "target_update: must be 'hard', 'soft' or 'none'"),
        (DQNConfig, {"target_update": "none"}, "double: double Q-learning needs a target network"),
        (DQNConfig, {"tau": 0.0}, "tau: must be in (0, 1]"),
        (DQNConfig, {"train_freq": 0}, "train_freq: must be > 0"),
        (DQNConfig, {"max_grad_norm": -1.0}, "max_grad_norm: must be > 0 or none"),
        (DQNConfig, {"epsilon": {"start": 1.5}}, "epsilon.start: must be <= 1"),
        (DQNConfig, {"epsilon": {"kind": "cosine"}}, "epsilon.kind: must be one of"),
        (
            DQNConfig,
            {"network": {"preset": "huge"}},
            "network.preset: must be one of 'shallow', 'deep', 'none'",
        ),
        (
            DQNConfig,
            {"network": {"preset": "deep", "hidden_sizes": [64]}},
            "network.hidden_sizes: set either",
        ),
        (
            DQNConfig,
            {"network": {"hidden_sizes": []}},
            "network.hidden_sizes: needs at least one hidden layer",
        ),
        (DQNConfig, {"network": {"activation": "gelu"}}, "network.activation"),
        (TD3Config, {"policy_delay": 0}, "policy_delay: must be >= 1"),
        (TD3Config, {"noise_clip": -0.5}, "noise_clip: must be >= 0"),
        (TD3Config, {"replay": {"enabled": False}}, "replay.enabled: TD3 learns off-policy from replay only"),
        (TD3Config, {"exploration_noise": {"decay_steps": 0}}, "exploration_noise.decay_steps: must be > 0"),
        (TD3Config, {"critic": {"hidden_sizes": [0]}}, "critic.hidden_sizes: widths must be > 0"),
    ],
)
def test_invalid_settings_fail_naming_the_field(cls, data, message):
    with pytest.raises(ConfigError) as error:
        from_dict(cls, data)
    assert message in str(error.value)


def test_defaults_follow_the_references():
    td3 = TD3Config()  # the TD3 navigation reference project
    assert (td3.tau, td3.gamma, td3.policy_noise, td3.noise_clip) == (0.005, 0.99, 0.2, 0.5)
    assert (td3.batch_size, td3.replay.capacity, td3.policy_delay) == (100, 1_000_000, 2)
    assert (td3.exploration_noise.start, td3.exploration_noise.end) == (1.0, 0.1)
    ddpg = from_dict(TD3Config, {"twin": False, "smoothing": False, "policy_delay": 1})
    assert not ddpg.twin and not ddpg.smoothing
    plain = from_dict(DQNConfig, {"replay": {"enabled": False}, "target_update": "none", "double": False})
    assert not plain.replay.enabled and plain.target_update == "none"  # plain gradient Q-learning


def test_settings_round_trip_override_and_document_themselves():
    cfg = apply_overrides(DQNConfig(), ["replay.n_step=3", "network.preset=shallow", "dueling=true"])
    assert cfg.replay.n_step == 3 and cfg.network.sizes == (256,) and cfg.dueling
    assert from_dict(DQNConfig, to_dict(cfg)) == cfg
    assert NetworkConfig().sizes == (256, 256)
    for cls in (DQNConfig, TD3Config):
        docs = field_docs(cls)
        assert set(docs) == set(cls.__dataclass_fields__), f"{cls.__name__} has a field without a docstring"


def test_a_preset_replaces_the_run_defaults_widths_but_not_widths_set_beside_it():
    from navrl.config import build_run_config

    cfg = build_run_config(options={"algo": "td3"}, overrides=["td3.critic.preset=deep"])
    assert cfg.td3.critic.sizes == (256, 256, 256) and cfg.td3.actor.sizes == (128, 128)
    toml_like = build_run_config(options={"algo": "td3"}, overrides=['td3.actor={preset="shallow"}'])
    assert toml_like.td3.actor.sizes == (256,)
    with pytest.raises(ConfigError, match="not both"):
        build_run_config(overrides=["dqn.network.preset=deep", "dqn.network.hidden_sizes=[64]"])
