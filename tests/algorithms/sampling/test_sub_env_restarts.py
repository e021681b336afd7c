"""RestartingSubEnv: a sub-env that raises is rebuilt alone; the other sub-envs' episodes go on."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from algorithms.sampling.env_runner import VectorEnvRunner
from algorithms.sampling.sub_env_restarts import FAILURE_INFO, RESET_ATTEMPTS, RestartingSubEnv
from algorithms.vtrace_ppo import VTracePPOConfig

HORIZON = 50


class CountingEnv(gym.Env):
    """obs = [steps since reset]; truncated after ``HORIZON`` steps; ``step()`` raises with probability
    ``raise`` (own RNG) or on the steps listed in ``fail_on`` (counted over the env's life)."""

    observation_space = gym.spaces.Box(0.0, float(HORIZON), (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, config: dict | None = None) -> None:
        config = config or {}
        self.raise_p = config.get("raise", 0.0)
        self.fail_on = set(config.get("fail_on", ()))
        self.fail_reset = config.get("fail_reset", False)
        self.rng = np.random.default_rng(config.get("seed"))
        self.t = 0
        self.life_steps = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if self.fail_reset:
            raise RuntimeError("reset crashed")
        self.t = 0
        return np.array([0.0], np.float32), {}

    def step(self, action):
        self.life_steps += 1
        if self.life_steps in self.fail_on or self.rng.random() < self.raise_p:
            raise RuntimeError("simulator crashed")
        self.t += 1
        return np.array([self.t], np.float32), 1.0, False, self.t >= HORIZON, {}


def _vector(configs: list[dict]) -> SyncVectorEnv:
    from algorithms.sampling.sub_env_restarts import install

    vec = SyncVectorEnv([lambda c=c: CountingEnv(c) for c in configs], autoreset_mode=AutoresetMode.NEXT_STEP)
    install(vec)
    return vec


def test_a_failed_step_truncates_that_sub_env_only_and_rebuilds_it():
    vec = _vector([{}, {"fail_on": [3]}, {}])
    failing = vec.envs[1]
    original = failing.env
    vec.reset(seed=0)
    for _ in range(2):
        vec.step(np.zeros(3, np.int64))
    obs, rewards, terminated, truncated, infos = vec.step(np.zeros(3, np.int64))  # sub-env 1's 3rd step raises
    assert obs[:, 0].tolist() == [3.0, 2.0, 3.0]  # sub-env 1 keeps its last observation
    assert truncated.tolist() == [False, True, False] and not terminated.any()
    assert rewards.tolist() == [1.0, 0.0, 1.0]
    assert infos[FAILURE_INFO].tolist() == [False, True, False]
    assert failing.env is not original and failing.num_failures == 1 and failing.consecutive_failures == 1
    obs, *_ = vec.step(np.zeros(3, np.int64))  # next-step autoreset: the fresh env starts its episode
    assert obs[:, 0].tolist() == [4.0, 0.0, 4.0]
    vec.step(np.zeros(3, np.int64))
    assert failing.consecutive_failures == 0  # a good step ends the run of failures
    assert [e.num_failures for e in vec.envs] == [0, 1, 0]


def test_failures_in_a_row_are_counted_until_a_step_succeeds():
    vec = _vector([{"raise": 1.0}])
    vec.reset(seed=0)
    for _ in range(6):  # fail, reset, fail, reset, ...
        vec.step(np.zeros(1, np.int64))
    assert vec.envs[0].consecutive_failures == 3 and vec.envs[0].num_failures == 3


def test_a_reset_that_keeps_failing_is_passed_on_after_fresh_envs():
    made = []

    def make():
        made.append(CountingEnv({"fail_reset": True}))
        return made[-1]

    env = RestartingSubEnv(make(), make)
    with pytest.raises(RuntimeError, match="reset crashed"):
        env.reset()
    assert len(made) == RESET_ATTEMPTS  # the first env and RESET_ATTEMPTS - 1 fresh ones
    assert env.num_failures == RESET_ATTEMPTS - 1


def _runner(env_config: dict, num_envs: int = 8, restart: bool = True) -> VectorEnvRunner:
    config = (
        VTracePPOConfig()
        .environment(CountingEnv, env_config=env_config)
        .env_runners(num_envs_per_env_runner=num_envs, rollout_fragment_length=50)
        .fault_tolerance(restart_failed_sub_environments=restart)
        .rl_module(model_config={"actor_hiddens": [8], "critic_hiddens": [8]})
        .debugging(seed=0)
    )
    return VectorEnvRunner(config=config, worker_index=1)


def test_a_runner_keeps_the_other_sub_envs_episodes_and_its_steps():
    """5 % failed steps per sub-env, 8 sub-envs: RLlib's recreation of all sub-envs would end every episode
    after ≈ 3 steps (1 / (1 − 0.95⁸)) and drop the ``sample()`` call's steps; here episodes last as long as
    their own sub-env does (E[min(Geometric(0.05), 50)] ≈ 18.5) and every step is returned."""
    runner = _runner({"raise": 0.05})
    try:
        chunks = [e for _ in range(250) for e in runner.sample(num_timesteps=40, random_actions=False)]
        assert sum(len(e) for e in chunks) >= 250 * 40
        lengths: dict[str, int] = {}
        for chunk in chunks:  # an episode's chunks share its id
            lengths[chunk.id_] = lengths.get(chunk.id_, 0) + len(chunk)
        started = {e.id_ for e in chunks if e.t_started == 0}
        finished = [e for e in chunks if e.is_done and e.id_ in started]
        failed = [e for e in finished if e.get_infos(-1).get(FAILURE_INFO)]
        assert failed and all(e.is_truncated and not e.is_terminated for e in failed)
        mean_length = np.mean([lengths[e.id_] for e in finished])
        assert mean_length > 12, mean_length
        metrics = runner.get_metrics()
        assert metrics["num_env_step_failures"] == sum(e.num_failures for e in runner.sub_envs) > 100
        assert metrics["num_env_step_failures_consecutive"] < 5
    finally:
        runner.stop()


def test_a_persistently_failing_sub_env_reports_its_failures_in_a_row():
    runner = _runner({"raise": 1.0}, num_envs=2)
    try:
        runner.sample(num_timesteps=100, random_actions=False)
        assert runner.get_metrics()["num_env_step_failures_consecutive"] >= 20
    finally:
        runner.stop()


def test_without_restarts_rllibs_behaviour_stays():
    runner = _runner({"raise": 0.05}, restart=False)
    try:
        assert runner.sub_envs == []
        with pytest.raises(RuntimeError):
            runner.sample(num_timesteps=2000, random_actions=False)
    finally:
        runner.stop()
