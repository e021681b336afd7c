"""The envs are registered by name with gymnasium and Ray, and RLlib env runners sample them."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs


def test_gymnasium_names():
    for name in envs.ENTRY_POINTS:
        assert name in gym.registry
        gym.make(name).close()


def test_make_env_rejects_unknown_names():
    with pytest.raises(ValueError, match="unknown env 'Spyder-v0'; allowed values: Spider-v0, Driving-v0"):
        envs.make_env("Spyder-v0")


def test_remote_worker_builds_envs_from_the_name_alone(ray_local):
    ray = ray_local

    @ray.remote
    def build(name: str, config: dict) -> tuple[tuple, float]:
        from ray.tune.registry import ENV_CREATOR, _global_registry

        env = _global_registry.get(ENV_CREATOR, name)(config)  # no `import envs` in this worker
        obs, _ = env.reset(seed=0)
        _, reward, *_ = env.step(env.action_space.sample())
        shape = obs.shape if isinstance(obs, np.ndarray) else tuple(sorted(obs))
        return shape, float(reward)

    spider_shape, _ = ray.get(build.remote("Spider-v0", {"max_episode_steps": 10}))
    assert spider_shape == (293,)
    driving_keys, _ = ray.get(build.remote("Driving-v0", {"camera": True}))
    assert driving_keys == ("camera", "ego", "lidar")
    with pytest.raises(ray.exceptions.RayTaskError, match="unknown env_config key 'nope'"):
        ray.get(build.remote("Spider-v0", {"nope": 1}))


@pytest.mark.parametrize(
    "name,env_config",
    [
        ("Spider-v0", {}),
        ("Driving-v0", {}),
        ("Driving-v0", {"discrete_controls": True, "camera": True, "camera_size": 16}),
    ],
)
def test_rllib_env_runner_samples(ray_local, name, env_config):
    ray = ray_local
    from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

    from algorithms import VTracePPOConfig

    config = (
        VTracePPOConfig()
        .environment(name, env_config=env_config)
        .env_runners(num_env_runners=1, num_envs_per_env_runner=2, rollout_fragment_length=50)
        .rl_module(model_config={"actor_hiddens": [16], "critic_hiddens": [16]})
    )
    runner = ray.remote(num_cpus=1)(SingleAgentEnvRunner).remote(config=config, worker_index=1)
    try:
        episodes = ray.get(runner.sample.remote(num_timesteps=200, random_actions=False))
        assert sum(len(e) for e in episodes) >= 200
        rewards = np.concatenate([np.asarray(e.get_rewards()) for e in episodes])
        assert np.isfinite(rewards).all()
    finally:
        ray.kill(runner)
