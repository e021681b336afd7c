"""``RedisEnvRunner``: the ``VectorEnvRunner`` (RLlib's ``SingleAgentEnvRunner``) that pushes what it samples
onto the Redis queue.

Sampling is unchanged (same env loop, connectors, exploration and metrics); each ``sample()`` call's
episode chunks become one ``drover.trajectories`` message and ``sample()`` returns no episodes, so
nothing goes through Ray's object store. Weights still arrive through RLlib's env-runner state server.
"""

from __future__ import annotations

from typing import Any

from algorithms.env_runner import VectorEnvRunner
from algorithms.redis_queue import RedisSampleQueue
from algorithms.trajectory_codec import encode_episodes

# The settings an env runner outside Ray needs to sample exactly like the runners inside it.
RUNNER_TRAINING_KEYS = ("normalize_observations", "gamma")


def runner_spec(config) -> dict[str, Any]:
    """What an external actor needs to rebuild the env, connectors and RLModule (JSON-able)."""
    return {
        "env": config.env,
        "env_config": dict(config.env_config),
        "model_config": dict(config.model_config or {}),
        "num_envs_per_env_runner": config.num_envs_per_env_runner,
        "rollout_fragment_length": config.get_rollout_fragment_length(),
        "training": {k: getattr(config, k) for k in RUNNER_TRAINING_KEYS},
        "seed": config.seed,
    }


def config_from_runner_spec(spec: dict[str, Any], num_envs: int | None = None):
    """A local (``num_env_runners=0``) ``VTracePPOConfig`` matching ``runner_spec``."""
    from algorithms.config import VTracePPOConfig

    return (
        VTracePPOConfig()
        .environment(spec["env"], env_config=spec["env_config"])
        .env_runners(
            num_env_runners=0,
            num_envs_per_env_runner=num_envs or spec["num_envs_per_env_runner"],
            rollout_fragment_length=spec["rollout_fragment_length"],
        )  # fmt: skip
        .training(**spec["training"])
        .rl_module(model_config=spec["model_config"])
    )


def queue_from_config(config) -> RedisSampleQueue:
    return RedisSampleQueue(
        config.sample_queue,
        prefix=config.redis_key_prefix,
        max_len=config.redis_queue_max_len,
        max_payload_bytes=int(config.redis_max_payload_mb * 2**20),
    )


class RedisEnvRunner(VectorEnvRunner):
    """Env runner whose samples go to ``config.sample_queue`` (a ``redis://`` URL)."""

    def __init__(self, *, config, **kwargs) -> None:
        super().__init__(config=config, **kwargs)
        self._queue = queue_from_config(config)
        self.num_env_steps_dropped_by_queue = 0

    def sample(self, *args, **kwargs) -> list:
        episodes = super().sample(*args, **kwargs)
        if episodes:
            steps = sum(len(e) for e in episodes)
            payload = encode_episodes(episodes, self._weights_seq_no, source=f"env_runner_{self.worker_index}")
            self.num_env_steps_dropped_by_queue += self._queue.push(payload, steps)
        return []

    def stop(self) -> None:
        self._queue.close()
        super().stop()
