"""Kickstarting: the teacher's actions reach the train batch aligned with the observations, in the
module's action units, and the loss regresses the policy's mean on them."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.env.single_agent_episode import SingleAgentEpisode

from algorithms.vtrace_ppo import VTracePPOConfig
from algorithms.vtrace_ppo.kickstarting import MARGIN, TEACHER_ACTIONS, AddTeacherActions, kickstart_loss

SPACE = gym.spaces.Box(np.array([-1.0, 0.0, 0.0], np.float32), np.array([1.0, 1.0, 1.0], np.float32))


def test_labels_are_in_module_units_clipped_past_the_bounds_and_nan_where_missing():
    piece = AddTeacherActions(normalize_actions=True)
    infos = [{"teacher_action": [0.5, 0.25, -2.0]}, {}, {"teacher_action": [-1.0, 3.0, 1.0]}]
    rows = piece.labels(infos, SPACE)
    assert np.allclose(rows[0], [0.5, -0.5, -1.0 - MARGIN])  # 2 (a − low) ÷ (high − low) − 1, clipped
    assert np.isnan(rows[1]).all()
    assert np.allclose(rows[2], [-1.0, 1.0 + MARGIN, 1.0])
    assert np.allclose(AddTeacherActions(normalize_actions=False).labels(infos[:1], SPACE)[0], [0.5, 0.25, -2.0])
    with pytest.raises(ValueError, match="needs a 1-D Box action space"):
        piece.labels(infos, gym.spaces.Discrete(2))


def test_the_loss_weighs_labelled_steps_only():
    mean = torch.tensor([[0.0, 0.0], [1.0, 1.0], [5.0, 5.0]], requires_grad=True)
    labels = torch.tensor([[1.0, 0.0], [1.0, 3.0], [float("nan")] * 2])
    loss = kickstart_loss(mean, labels, torch.tensor([1.0, 1.0, 1.0]))
    assert float(loss.detach()) == pytest.approx((1.0 + 4.0) / 2)  # the unlabelled step counts for nothing
    loss.backward()
    assert torch.isfinite(mean.grad).all() and float(mean.grad[2].abs().sum()) == 0.0
    assert float(kickstart_loss(mean, labels, torch.tensor([0.0, 1.0, 1.0]))) == pytest.approx(4.0)


def test_shortfall_weights_weigh_a_mean_below_the_label_per_dimension():
    mean = torch.tensor([[0.0, 0.0], [2.0, 2.0]])
    labels = torch.tensor([[1.0, 1.0], [1.0, 1.0]])  # step 0 falls short in both dimensions, step 1 overshoots
    weights = torch.tensor([1.0, 1.0])
    assert float(kickstart_loss(mean, labels, weights)) == pytest.approx(2.0)
    loss = kickstart_loss(mean, labels, weights, shortfall_weights=[1.0, 4.0])
    assert float(loss) == pytest.approx(((1.0 + 4.0) + (1.0 + 1.0)) / 2)
    with pytest.raises(ValueError, match="kickstart_shortfall_weights = \\[1.0\\]; allowed values: 2 numbers"):
        kickstart_loss(mean, labels, weights, shortfall_weights=[1.0])


def _episode(n: int, labelled: bool, seed: int = 0) -> SingleAgentEpisode:
    rng = np.random.default_rng(seed)
    obs_space = gym.spaces.Box(-10.0, 10.0, (4,), np.float32)
    infos = [{"teacher_action": rng.uniform(-1, 1, 3).astype(np.float32)} if labelled else {} for _ in range(n + 1)]
    return SingleAgentEpisode(
        observations=[rng.standard_normal(4).astype(np.float32) for _ in range(n + 1)],
        infos=infos,
        actions=[SPACE.sample() for _ in range(n)],
        rewards=[0.0] * n,
        extra_model_outputs={
            Columns.ACTION_LOGP: [0.0] * n,
            Columns.ACTION_DIST_INPUTS: [np.zeros(6, np.float32) for _ in range(n)],
        },
        observation_space=obs_space,
        action_space=SPACE,
        len_lookback_buffer=0,
    )


def _learner(kickstart_coeff):
    config = (
        VTracePPOConfig()
        .environment(observation_space=gym.spaces.Box(-10.0, 10.0, (4,), np.float32), action_space=SPACE)
        .training(train_batch_size_per_learner=8, kickstart_coeff=kickstart_coeff)
        .env_runners(rollout_fragment_length=4)
        .rl_module(model_config={"actor_hiddens": [8], "critic_hiddens": [8]})
    )
    return config, config.build_learner()


def test_the_learner_pipeline_adds_the_column_aligned_with_the_observations():
    """Through the learner connector the config builds: one label per observation, row for row (IMPALA's
    appended bootstrap step, loss mask 0, repeats the last), and no column when kickstart_coeff is 0."""
    config, lrn = _learner([[0, 1.0], [100, 0.0]])
    episodes = [_episode(4, labelled=True, seed=1), _episode(4, labelled=True, seed=2)]
    expected = [np.stack([i["teacher_action"] for i in ep.get_infos(slice(0, len(ep) + 1))]) for ep in episodes]
    batch = lrn._learner_connector(rl_module=lrn.module, batch={}, episodes=episodes, shared_data={}, metrics=None)
    column = np.asarray(batch["default_policy"][TEACHER_ACTIONS])
    obs = np.asarray(batch["default_policy"][Columns.OBS])
    assert column.shape == (obs.shape[0], 3) == (10, 3)  # 2 × (4 steps + the bootstrap step)
    want = np.clip(2.0 * (np.concatenate(expected) - SPACE.low) / (SPACE.high - SPACE.low) - 1.0, -1.5, 1.5)
    assert np.allclose(column, want, atol=1e-6)
    assert np.allclose(obs, np.concatenate([ep.get_observations(slice(0, 5)) for ep in episodes]))
    assert np.asarray(batch["default_policy"][Columns.LOSS_MASK]).tolist() == [1, 1, 1, 1, 0] * 2

    unlabelled = lrn._learner_connector(
        rl_module=lrn.module, batch={}, episodes=[_episode(4, labelled=False)], shared_data={}, metrics=None
    )
    assert np.isnan(np.asarray(unlabelled["default_policy"][TEACHER_ACTIONS])).all()

    _, plain = _learner(0.0)
    batch = plain._learner_connector(rl_module=plain.module, batch={}, episodes=episodes, shared_data={}, metrics=None)
    assert TEACHER_ACTIONS not in batch["default_policy"]


def test_kickstarting_over_redis_is_refused():
    """Redis messages carry no infos: the teacher's actions would never reach the learner."""
    config = VTracePPOConfig().environment("Pendulum-v1").training(kickstart_coeff=1.0)
    config.training(sample_queue="redis://127.0.0.1:6379/0")
    with pytest.raises(ValueError, match="kickstart_coeff needs sample_queue = 'ray'"):
        config.validate()
