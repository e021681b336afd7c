"""The env-to-module pipeline merges the runners' connector states by connector name: a stateless
piece in front of the observation filter (``FlattenObservations`` for Dict observations) no longer
takes the filter's statistics."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from ray.rllib.env import INPUT_ENV_SINGLE_SPACES
from ray.rllib.env.single_agent_episode import SingleAgentEpisode

import envs  # noqa: F401  (registers Driving-v0)
from algorithms import VTracePPOConfig
from algorithms.sampling.connector_pipeline import NamedMergeEnvToModulePipeline


def _pipeline(env):
    config = VTracePPOConfig().environment("Driving-v0").training(normalize_observations=True)
    return config.build_env_to_module_connector(
        spaces={INPUT_ENV_SINGLE_SPACES: (env.observation_space, env.action_space)}
    )


def _pushes(state: dict) -> int:
    (agent,) = state["BatchMeanStdFilter"].values()
    return agent["running_stats"][0]["num_pushes"]


def test_filter_statistics_of_dict_observations_are_merged():
    env = gym.make("Driving-v0")
    runner, driver = _pipeline(env), _pipeline(env)
    assert isinstance(driver, NamedMergeEnvToModulePipeline)
    assert [type(c).__name__ for c in driver.connectors][:2] == ["FlattenObservations", "BatchMeanStdFilter"]
    for seed in range(5):  # the runner's filter takes in five observations
        obs, _ = env.reset(seed=seed)
        episode = SingleAgentEpisode(observations=[obs], observation_space=env.observation_space)
        runner(episodes=[episode], rl_module=None, explore=True, shared_data={})
    assert _pushes(runner.get_state()) == 5
    driver.merge_states([runner.get_state()])
    assert _pushes(driver.get_state()) == 5
    assert np.isfinite(np.asarray(driver.get_state()["BatchMeanStdFilter"][None]["shape"])).all()
