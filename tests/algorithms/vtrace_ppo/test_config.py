"""VTracePPOConfig: every knob validated with a one-line error; registered with Tune."""

from __future__ import annotations

import pytest

from algorithms import VTracePPO, VTracePPOConfig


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


def test_every_new_knob_reaches_the_config():
    config = base().training(
        vtrace_clip_c_threshold=0.9,
        clip_param=0.3,
        use_kl_loss=True,
        kl_coeff=0.5,
        kl_target=0.02,
        normalize_advantages=False,
        normalize_values=False,
        value_norm_beta=0.05,
        max_policy_lag=3,
        normalize_observations=True,
        lambda_=0.9,
    )
    config.validate()
    assert (config.vtrace_clip_c_threshold, config.clip_param, config.kl_coeff, config.lambda_) == (0.9, 0.3, 0.5, 0.9)
    assert config.use_kl_loss and not config.normalize_values and config.max_policy_lag == 3


def test_registered_with_tune():
    from ray.tune.registry import TRAINABLE_CLASS, _global_registry

    assert _global_registry.get(TRAINABLE_CLASS, "VTracePPO") is VTracePPO
