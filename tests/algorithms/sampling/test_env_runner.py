"""VectorEnvRunner: RLlib's episodes, per-env infos without the dict-of-arrays round trip, callbacks kept."""

from __future__ import annotations

import gc

import gymnasium as gym
import numpy as np
import pytest
import ray
from gymnasium.wrappers.vector import DictInfoToList
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.connectors.env_to_module import MeanStdFilter
from ray.rllib.env import single_agent_env_runner
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

from algorithms.sampling.env_runner import ListInfos, VectorEnvRunner
from algorithms.vtrace_ppo import VTracePPOConfig


class InfoEnv(gym.Env):
    """Episodes of random length with nested, mixed-type infos and a key only on the last step."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self, config=None) -> None:
        self._t = 0

    def _info(self) -> dict:
        terms = {"speed": float(self._t) / 3, "cost": np.float32(-self._t)}
        return {"terms": terms, "t": self._t, "tag": f"t{self._t}"}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self.np_random.uniform(-1, 1, 3).astype(np.float32), self._info()

    def step(self, action):
        self._t += 1
        terminated = bool(self.np_random.random() < 0.15)
        info = self._info() | ({"fell": True} if terminated else {})
        obs = np.clip(np.array([*action, self._t / 10], np.float32), -1, 1)
        return obs, float(action.sum()), terminated, self._t >= 9, info


def _config(env=InfoEnv) -> VTracePPOConfig:
    return (
        VTracePPOConfig()
        .environment(env)
        .env_runners(num_envs_per_env_runner=4, rollout_fragment_length=25)
        .training(normalize_observations=True)
        .rl_module(model_config={"actor_hiddens": [8], "critic_hiddens": [8]})
        .debugging(seed=3)
    )


def _infos_equal(a, b) -> bool:
    if isinstance(a, dict) or isinstance(b, dict):
        return (
            isinstance(a, dict)
            and isinstance(b, dict)
            and a.keys() == b.keys()
            and all(_infos_equal(a[k], b[k]) for k in a)
        )
    return a == b


def test_is_the_default_runner():
    assert _config().env_runner_cls is VectorEnvRunner


@pytest.mark.parametrize("env", [InfoEnv, "Spider-v0"], ids=["nested-infos", "spider"])
def test_same_episodes_as_single_agent_env_runner(env):
    import envs  # noqa: F401  (registers Spider-v0)

    sampled, filters = {}, {}
    for cls in (VectorEnvRunner, SingleAgentEnvRunner):
        runner = cls(config=_config(env), worker_index=1)
        assert isinstance(runner.env, ListInfos if cls is VectorEnvRunner else DictInfoToList)
        sampled[cls] = [e for _ in range(3) for e in runner.sample(random_actions=False)]
        filters[cls] = runner._env_to_module.get_state()
        runner.stop()
    fast, stock = sampled[VectorEnvRunner], sampled[SingleAgentEnvRunner]
    np.testing.assert_equal(filters[VectorEnvRunner], filters[SingleAgentEnvRunner])  # observation statistics
    assert len(fast) == len(stock) and (env is not InfoEnv or any(e.is_terminated for e in fast))
    for f, s in zip(fast, stock, strict=True):
        assert (len(f), f.is_terminated, f.is_truncated) == (len(s), s.is_terminated, s.is_truncated)
        assert f.observation_space == s.observation_space
        fs, ss = f.get_state(), s.get_state()
        for key in ("observations", "actions", "rewards", "extra_model_outputs"):
            np.testing.assert_equal(fs[key], ss[key], err_msg=key)
        f_infos, s_infos = f.get_infos(), s.get_infos()
        assert len(f_infos) == len(s_infos) and all(map(_infos_equal, f_infos, s_infos))
    last_infos = [e.get_infos(-1) for e in fast if e.is_terminated]
    assert all(info["fell"] is True for info in last_infos)


def test_batched_sampling_replaces_rllibs_loop(monkeypatch):
    """With the batched env-to-module pipeline ``sample()`` does not go through RLlib's ``_sample``
    (which the test above compares it with); random actions and whole episodes still do."""
    runner = VectorEnvRunner(config=_config(), worker_index=1)
    assert runner._batched_env_to_module()[0]
    rllib_calls = []
    real = SingleAgentEnvRunner._sample
    monkeypatch.setattr(SingleAgentEnvRunner, "_sample", lambda self, **kw: rllib_calls.append(kw) or real(self, **kw))
    try:
        assert sum(len(e) for e in runner.sample(random_actions=False)) == 100 and not rllib_calls
        runner.sample(num_episodes=2, random_actions=False)  # resets the envs, and so does the next call
        runner.sample(random_actions=True)
        assert [(c["num_episodes"], c["random_actions"]) for c in rllib_calls] == [(2, False), (None, True)]
    finally:
        runner.stop()


def test_other_env_to_module_pipelines_keep_rllibs_loop():
    config = _config().env_runners(env_to_module_connector=lambda env, spaces=None, device=None: MeanStdFilter())
    runner = VectorEnvRunner(config=config.training(normalize_observations=False), worker_index=1)
    try:
        assert not runner._batched_env_to_module()[0]
        assert sum(len(e) for e in runner.sample(num_timesteps=20, random_actions=False)) >= 20
    finally:
        runner.stop()


class _CountingCallback(RLlibCallback):
    episodes_ended = 0

    def on_episode_end(self, *, episode, **kwargs) -> None:
        type(self).episodes_ended += 1


def test_registered_episode_callbacks_still_run():
    steps = []
    config = _config().callbacks(_CountingCallback, on_episode_step=lambda *, episode, **kw: steps.append(1))
    runner = VectorEnvRunner(config=config, worker_index=1)
    _CountingCallback.episodes_ended = 0
    episodes = runner.sample(num_timesteps=200, random_actions=False)
    runner.stop()
    done = sum(e.is_done for e in episodes)
    assert done > 0 and _CountingCallback.episodes_ended == done
    assert len(steps) == sum(len(e) for e in episodes)  # one on_episode_step per env step


def test_unregistered_episode_callbacks_are_skipped(monkeypatch):
    calls = []
    real = single_agent_env_runner.make_callback
    monkeypatch.setattr(
        single_agent_env_runner, "make_callback", lambda which, **kw: (calls.append(which), real(which, **kw))
    )
    runner = VectorEnvRunner(config=_config(), worker_index=1)
    runner.sample(num_timesteps=100, random_actions=False)
    runner.stop()
    assert calls and not any(which.startswith("on_episode_") for which in calls)


def test_other_vector_envs_keep_rllib_info_wrapper():
    config = _config("CartPole-v1").env_runners(num_envs_per_env_runner=2, gym_env_vectorize_mode="async")
    runner = VectorEnvRunner(config=config, worker_index=1)
    try:
        assert isinstance(runner.env, DictInfoToList)
        assert sum(len(e) for e in runner.sample(num_timesteps=20, random_actions=False)) >= 20
    finally:
        runner.stop()


def test_a_runner_in_its_own_actor_freezes_its_set_up_objects(ray_local):
    config = _config("CartPole-v1")
    frozen_here = gc.get_freeze_count()
    VectorEnvRunner(config=config, worker_index=1).stop()
    assert gc.get_freeze_count() == frozen_here  # not in a driver (or this test process)
    actor = ray.remote(num_cpus=0)(VectorEnvRunner).remote(config=config, worker_index=1)
    try:
        assert ray.get(actor.apply.remote(lambda runner: gc.get_freeze_count())) > 10_000
        assert ray.get(actor.apply.remote(lambda runner: len(runner.sample(random_actions=False)))) > 0
    finally:
        ray.kill(actor)
