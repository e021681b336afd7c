"""VTracePPOConfig: every knob validated with a one-line error; registered with Tune."""

from __future__ import annotations

import pytest

from algorithms import VTracePPO, VTracePPOConfig
from algorithms.transport.redis_env_runner import RedisEnvRunner
from algorithms.vtrace_ppo.settings import ADDED_TRAINING, BY_NAME, SETTINGS, markdown_table


def base() -> VTracePPOConfig:
    return VTracePPOConfig().environment("CartPole-v1")


def test_defaults_validate_and_use_our_classes():
    config = base()
    config.validate()
    from algorithms.vtrace_ppo.learner import VTracePPOTorchLearner
    from algorithms.vtrace_ppo.rl_module import ActorCriticModule

    assert config.get_default_learner_class() is VTracePPOTorchLearner
    assert config.get_default_rl_module_spec().module_class is ActorCriticModule
    assert config.algo_class is VTracePPO


@pytest.mark.parametrize(
    "training,match",
    [
        ({"num_epochs": 0}, "num_epochs = 0; allowed values"),
        ({"num_epochs": 99}, "num_epochs = 99"),
        ({"clip_param": -0.1}, "clip_param"),
        ({"lambda_": 1.5}, "lambda_ = 1.5"),
        ({"gamma": 2.0}, "gamma"),
        ({"vtrace_clip_c_threshold": 0.0}, "vtrace_clip_c_threshold"),
        ({"max_policy_lag": -1}, "max_policy_lag = -1"),
        ({"learner_queue_size": 0}, "learner_queue_size = 0"),
        ({"lr": 0.0}, "lr = 0.0"),
        ({"value_norm_beta": 2.0}, "value_norm_beta"),
        ({"normalize_values": "yes"}, "normalize_values = 'yes'; allowed values: True, False"),
        ({"minibatch_size": 100}, "minibatch_size.*100"),
        ({"shuffle_batch_per_epoch": True, "minibatch_size": None}, "minibatch_size = None; allowed values with"),
        ({"shuffle_batch_per_epoch": True, "minibatch_size": 10**6}, r"an int in \[1, train_batch_size_per_learner"),
        ({"_separate_vf_optimizer": True}, "_separate_vf_optimizer = True is not used by VTracePPO"),
        ({"entropy_coeff": -1.0}, "entropy_coeff"),
        ({"timeout_s_sampler_manager": 0.0}, "timeout_s_sampler_manager"),
    ],
)
def test_bad_values_name_the_setting(training, match):
    with pytest.raises(ValueError, match=match):
        base().training(**training).validate()


def test_bad_model_config_is_caught_at_validation():
    with pytest.raises(ValueError, match="unknown key 'hiddens'"):
        base().rl_module(model_config={"hiddens": [8]}).validate()


# A valid value other than the default for every setting ``training()`` adds.
NON_DEFAULT = {
    "lambda_": 0.9,
    "vtrace_clip_c_threshold": 0.9,
    "clip_param": 0.3,
    "tau": 0.5,
    "use_kl_loss": True,
    "kl_coeff": 0.5,
    "kl_target": 0.02,
    "kl_coeff_min": 1e-3,
    "kickstart_coeff": [[0, 1.0], [1000, 0.0]],
    "kickstart_shortfall_weights": [1.0, 1.0, 4.0],
    "normalize_advantages": False,
    "normalize_values": False,
    "value_norm_beta": 0.05,
    "max_policy_lag": 3,
    "learner_queue_full": "wait",
    "normalize_observations": True,
    "sample_queue": "redis://:secret@127.0.0.1:6379/0",
    "redis_queue_max_len": 8,
    "redis_max_payload_mb": 1.5,
    "redis_key_prefix": "exp-1",
    "weights_publish_interval_s": 2.0,
    "redis_password_file": "/run/secrets/redis",
    "redis_retry_s": 1.0,
    "max_consecutive_env_failures": 5,
}


def test_every_added_setting_reaches_the_config():
    assert set(NON_DEFAULT) == set(ADDED_TRAINING)
    config = base().training(**{k: v for k, v in NON_DEFAULT.items() if k != "kickstart_coeff"})
    config.validate()
    config.training(kickstart_coeff=NON_DEFAULT["kickstart_coeff"])  # not over Redis (test_kickstarting)
    for name, value in NON_DEFAULT.items():
        assert BY_NAME[name].default != value, name
        assert getattr(config, name) == value, name
    assert issubclass(config.env_runner_cls, RedisEnvRunner)


def test_defaults_come_from_the_settings():
    config = base()
    for setting in SETTINGS:
        assert getattr(config, setting.name) == setting.default, setting.name


# A value each checked setting must reject.
BAD = {
    "gamma": 1.5,
    "lambda_": -0.1,
    "vtrace_clip_rho_threshold": 0.0,
    "vtrace_clip_c_threshold": -1.0,
    "vtrace_clip_pg_rho_threshold": "x",
    "clip_param": 0.0,
    "tau": 0.0,
    "num_epochs": 1.5,
    "vf_loss_coeff": -1.0,
    "entropy_coeff": float("nan"),
    "use_kl_loss": 1,
    "kl_coeff": -0.1,
    "kl_target": 0.0,
    "kl_coeff_min": -1e-3,
    "kickstart_coeff": -1.0,
    "kickstart_shortfall_weights": [1.0, -4.0],
    "normalize_advantages": "no",
    "normalize_values": None,
    "value_norm_beta": 0.0,
    "lr": 2.0,
    "grad_clip": 0.0,
    "max_policy_lag": 1.5,
    "broadcast_interval": 0,
    "learner_queue_size": True,
    "learner_queue_full": "block",
    "shuffle_batch_per_epoch": "yes",
    "timeout_s_sampler_manager": 0.0,
    "train_batch_size_per_learner": 0,
    "normalize_observations": "yes",
    "sample_queue": 5,
    "redis_queue_max_len": 0,
    "redis_max_payload_mb": 0.0,
    "redis_key_prefix": "",
    "weights_publish_interval_s": -1.0,
    "redis_password_file": "",
    "redis_retry_s": -1.0,
    "max_consecutive_env_failures": 0,
}


@pytest.mark.parametrize("name", [s.name for s in SETTINGS if s.checked])
def test_each_checked_setting_rejects_a_bad_value_by_name(name):
    assert name in BAD, f"add a bad value for {name}"
    config = base()
    setattr(config, name, BAD[name])
    with pytest.raises(ValueError, match=rf"^{name} .*allowed values: "):
        config.validate()


def test_settings_table_lists_every_setting():
    table = markdown_table()
    for setting in SETTINGS:
        assert f"| `{setting.name}`" in table


def test_registered_with_tune():
    from ray.tune.registry import TRAINABLE_CLASS, _global_registry

    assert _global_registry.get(TRAINABLE_CLASS, "VTracePPO") is VTracePPO
