"""``RedisEnvRunner``: the ``VectorEnvRunner`` (RLlib's ``SingleAgentEnvRunner``) that pushes what it
samples onto the Redis queue.

Sampling is unchanged (same env loop, connectors, exploration and metrics); each ``sample()`` call's
episode chunks become one ``drover.trajectories`` message and ``sample()`` returns no episodes, so
nothing goes through Ray's object store. Weights still arrive through RLlib's env-runner state server.
"""

from __future__ import annotations

from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner
from ray.rllib.utils.annotations import override

from algorithms.sampling.env_runner import VectorEnvRunner
from algorithms.transport.redis_queue import RedisSampleQueue
from algorithms.transport.trajectory_codec import encode_episodes


class RedisEnvRunner(VectorEnvRunner):
    """Env runner whose samples go to ``config.sample_queue`` (a ``redis://`` URL)."""

    def __init__(self, *, config, **kwargs) -> None:
        super().__init__(config=config, **kwargs)
        self._queue = RedisSampleQueue.from_config(config)
        self.num_env_steps_dropped_by_queue = 0

    @override(SingleAgentEnvRunner)
    def sample(self, *args, **kwargs) -> list:
        episodes = super().sample(*args, **kwargs)
        if episodes:
            steps = sum(len(e) for e in episodes)
            payload = encode_episodes(episodes, self.weights_seq_no, source=f"env_runner_{self.worker_index}")
            self.num_env_steps_dropped_by_queue += self._queue.push(payload, steps)
        return []

    @override(SingleAgentEnvRunner)
    def stop(self) -> None:
        self._queue.close()
        super().stop()
