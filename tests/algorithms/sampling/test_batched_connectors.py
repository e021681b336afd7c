"""Batched env-runner connectors: the same episodes as RLlib's per-item pipelines, in RLlib's format."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from ray.rllib.core.columns import Columns
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner
from ray.rllib.utils.spaces.space_utils import clip_action, unsquash_action

from algorithms.sampling.batched_connectors import BatchedActionsToEnv, BatchedObservations
from algorithms.vtrace_ppo import VTracePPOConfig


class DictActionEnv(gym.Env):
    """Observations echo the env-side action, so any difference in ``ACTIONS_FOR_ENV`` shows up."""

    observation_space = gym.spaces.Box(-10.0, 10.0, (4,), np.float32)
    action_space = gym.spaces.Dict(
        {"steer": gym.spaces.Box(-2.0, 3.0, (2,), np.float32), "gear": gym.spaces.Discrete(3)}
    )

    def __init__(self, config=None) -> None:
        self._t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self.np_random.uniform(-1, 1, 4).astype(np.float32), {}

    def step(self, action):
        self._t += 1
        obs = np.array([*action["steer"], action["gear"], self._t / 10], np.float32)
        return obs, float(action["steer"].sum()), False, self._t >= 7, {}


def _runner(env, batched: bool, monkeypatch, **env_config) -> SingleAgentEnvRunner:
    monkeypatch.setattr(VTracePPOConfig, "_batched_connectors", lambda self, defaults_added: batched)
    config = (
        VTracePPOConfig()
        .environment(env, env_config=env_config)
        .env_runners(num_envs_per_env_runner=3, rollout_fragment_length=10)
        .training(normalize_observations=True)
        .rl_module(model_config={"actor_hiddens": [8], "critic_hiddens": [8]})
        .debugging(seed=3)
    )
    return SingleAgentEnvRunner(config=config, worker_index=1)


def _pipeline_names(runner: SingleAgentEnvRunner) -> tuple[list[str], list[str]]:
    return (
        [type(c).__name__ for c in runner._env_to_module.connectors],
        [type(c).__name__ for c in runner._module_to_env.connectors],
    )


@pytest.mark.parametrize("env", ["Pendulum-v1", "CartPole-v1", DictActionEnv], ids=["box", "discrete", "dict"])
def test_same_episodes_as_rllib_pipelines(env, monkeypatch):
    sampled = {}
    for batched in (True, False):
        runner = _runner(env, batched, monkeypatch)
        e2m, m2e = _pipeline_names(runner)
        assert ("BatchedObservations" in e2m) == batched and ("BatchedActionsToEnv" in m2e) == batched
        assert ("NormalizeAndClipActions" in m2e) != batched
        sampled[batched] = runner.sample(num_timesteps=60, random_actions=False)
        runner.stop()
    assert len(sampled[True]) == len(sampled[False])
    for fast, stock in zip(sampled[True], sampled[False], strict=True):
        assert len(fast) == len(stock)
        fast, stock = fast.get_state(), stock.get_state()
        for key in ("observations", "actions", "rewards", "extra_model_outputs"):
            np.testing.assert_equal(fast[key], stock[key], err_msg=key)


def test_custom_module_to_env_connector_keeps_rllib_pipeline():
    config = (
        VTracePPOConfig()
        .environment("Pendulum-v1")
        .env_runners(module_to_env_connector=lambda env, spaces=None: [])
        .rl_module(model_config={"actor_hiddens": [8], "critic_hiddens": [8]})
    )
    runner = SingleAgentEnvRunner(config=config, worker_index=1)
    e2m, m2e = _pipeline_names(runner)
    runner.stop()
    assert "BatchedObservations" in e2m
    assert "NormalizeAndClipActions" in m2e and "BatchedActionsToEnv" not in m2e


@pytest.mark.parametrize("normalize_actions, clip_actions", [(True, False), (False, True)])
def test_actions_for_env_as_rllib_unsquash_and_clip(normalize_actions, clip_actions):
    space = gym.spaces.Dict(
        {
            "box": gym.spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([1.0, 5.0], np.float32)),
            "unbounded": gym.spaces.Box(-np.inf, np.inf, (2,), np.float32),
            "ints": gym.spaces.Box(3, 9, (2,), np.int64),
            "discrete": gym.spaces.Discrete(4),
        }
    )
    connector = BatchedActionsToEnv(None, space, normalize_actions=normalize_actions, clip_actions=clip_actions)
    rng = np.random.default_rng(0)
    actions = {
        "box": rng.normal(0, 2, (16, 2)).astype(np.float32),
        "unbounded": rng.normal(0, 5, (16, 2)).astype(np.float32),
        "ints": rng.integers(0, 7, (16, 2)),
        "discrete": rng.integers(0, 4, 16),
    }
    out = connector(rl_module=None, batch={Columns.ACTIONS: actions}, episodes=[])
    expect = unsquash_action(actions, space) if normalize_actions else clip_action(actions, space)
    for key in actions:
        np.testing.assert_allclose(out[Columns.ACTIONS_FOR_ENV][key], expect[key], rtol=1e-6, err_msg=key)
        np.testing.assert_array_equal(out[Columns.ACTIONS][key], actions[key])


def test_observations_become_one_float32_batch():
    class Episode:
        def __init__(self, obs):
            self.obs = obs

        def get_observations(self, index):
            return self.obs[index]

    episodes = [Episode([np.zeros(3), np.full(3, i, np.float64)]) for i in range(4)]
    batch = BatchedObservations()(rl_module=None, batch={}, episodes=episodes)
    assert batch[Columns.OBS].dtype.is_floating_point and batch[Columns.OBS].shape == (4, 3)
    np.testing.assert_array_equal(batch[Columns.OBS][:, 0].numpy(), np.arange(4, dtype=np.float32))
