"""RedisEnvRunner: every sample() call's episodes become one message on the Redis queue."""

from __future__ import annotations

import pytest

from algorithms.transport.redis_env_runner import RedisEnvRunner
from algorithms.transport.redis_queue import RedisSampleQueue
from algorithms.vtrace_ppo import VTracePPOConfig
from tests.redis_server import RedisServer


@pytest.fixture()
def server():
    with RedisServer() as s:
        yield s


def _runner(url: str) -> RedisEnvRunner:
    config = (
        VTracePPOConfig()
        .environment("CartPole-v1")
        .env_runners(num_envs_per_env_runner=2, rollout_fragment_length=10)
        .training(sample_queue=url, redis_key_prefix="runner-test")
        .rl_module(model_config={"actor_hiddens": [8], "critic_hiddens": [8]})
    )
    assert config.env_runner_cls is RedisEnvRunner
    return RedisEnvRunner(config=config, worker_index=1)


def test_samples_arrive_in_redis(server):
    runner = _runner(server.url)
    queue = RedisSampleQueue(server.url, prefix="runner-test")
    try:
        assert runner.sample(random_actions=False) == [] and runner.sample(random_actions=False) == []
        messages = queue.pop_episodes(10)
        assert len(messages) == 2 and all(sum(len(e) for e in episodes) >= 20 for _, episodes in messages)
        assert runner.num_env_steps_dropped_by_queue == 0
    finally:
        runner.stop()
        queue.close()
