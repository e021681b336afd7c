"""``RedisEnvRunner``: the ``VectorEnvRunner`` (RLlib's ``SingleAgentEnvRunner``) that pushes what it
samples onto the Redis queue.

Sampling is unchanged (same env loop, connectors, exploration and metrics); each ``sample()`` call's
episode chunks become one ``drover.trajectories`` message and ``sample()`` returns no episodes, so
nothing goes through Ray's object store. Weights still arrive through RLlib's env-runner state server.

When Redis is unreachable (after ``redis_retry_s`` of retries) or a message is over
``redis_max_payload_mb``, the chunks go to the learner through Ray instead (``sample()`` returns them;
counted in ``num_env_steps_sent_via_ray``): an outage slows nothing down and loses nothing, and the next
``sample()`` tries Redis again.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import ray
from ray.rllib.core import COMPONENT_RL_MODULE
from ray.rllib.env.env_runner import EnvRunner
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner
from ray.rllib.utils.annotations import override

from algorithms.sampling.env_runner import VectorEnvRunner
from algorithms.transport.redis_queue import RedisSampleQueue
from algorithms.transport.trajectory_codec import encode_episodes

logger = logging.getLogger(__name__)


class RedisEnvRunner(VectorEnvRunner):
    """Env runner whose samples go to ``config.sample_queue`` (a ``redis://`` URL)."""

    def __init__(self, *, config, **kwargs) -> None:
        super().__init__(config=config, **kwargs)
        self._queue = RedisSampleQueue.from_config(config)
        self.num_env_steps_dropped_by_queue = 0
        self._last_warning = 0.0

    @override(SingleAgentEnvRunner)
    def sample(self, *args, **kwargs) -> list:
        episodes = super().sample(*args, **kwargs)
        if not episodes:
            return []
        steps = sum(len(e) for e in episodes)
        payload = encode_episodes(episodes, self.weights_seq_no, source=f"env_runner_{self.worker_index}")
        try:
            self.num_env_steps_dropped_by_queue += self._queue.push(payload, steps)
            return []
        except (ConnectionError, ValueError, self._queue.redis_errors) as err:  # down, or over the size limit
            self.metrics.log_value("num_env_steps_sent_via_ray", steps, reduce="lifetime_sum")
            if time.monotonic() - self._last_warning > 30:
                logger.warning("Redis push failed (%s); sending samples through Ray meanwhile", err)
                self._last_warning = time.monotonic()
            return episodes

    @override(EnvRunner)
    def sample_get_state_and_metrics(self) -> tuple[Any, Any, Any]:
        """RLlib's, with ``None`` in place of an empty episode list: the algorithm hands only what came
        through Ray (a Redis outage's fallback) to the learners."""
        episodes = self.sample()
        states = self.get_state(not_components=COMPONENT_RL_MODULE)
        return (ray.put(episodes) if episodes else None), states, self.get_metrics()

    @override(SingleAgentEnvRunner)
    def stop(self) -> None:
        self._queue.close()
        super().stop()
