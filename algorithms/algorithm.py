"""``VTracePPO``: RLlib's IMPALA data flow (asynchronous env runners → sample queue → learner queue →
V-trace PPO learner → weight broadcast) and a restore that puts the checkpointed connector state
(observation filter) and weights into every remote env runner and the env-runner state server. The
driver does not spin: ``VTracePPOConfig`` requires ``timeout_s_sampler_manager > 0``, so ``ray.wait``
on in-flight samples blocks when none is ready.

Sample queue back-ends (``sample_queue``):

- ``"ray"``: each runner's ``sample()`` result stays in Ray's object store; the refs go to the
  learner's bounded drop-oldest in-queue (``algorithms.sample_queue``).
- ``redis://...``: runners (``RedisEnvRunner``) push their samples onto a bounded Redis list, where
  external actors (``app/external_actor.py``) push theirs too; the algorithm pops whatever is there
  each training step, decodes it (``algorithms.trajectory_codec``) and hands it to the same learner
  path: to the driver's own learner by reference (``InProcessEpisodes``), to remote learners as object
  refs. The newest weights and connector states are published to Redis for the external actors.
"""

from __future__ import annotations

import time
from typing import Any

import ray
from ray.rllib.algorithms.impala.impala import IMPALA
from ray.rllib.core import (
    COMPONENT_ENV_TO_MODULE_CONNECTOR,
    COMPONENT_LEARNER,
    COMPONENT_MODULE_TO_ENV_CONNECTOR,
    COMPONENT_RL_MODULE,
    DEFAULT_MODULE_ID,
)
from ray.rllib.utils.metrics import WEIGHTS_SEQ_NO

from algorithms.config import VTracePPOConfig
from algorithms.learner import InProcessEpisodes
from algorithms.redis_env_runner import queue_from_config, runner_spec
from algorithms.trajectory_codec import encode_weights


class VTracePPO(IMPALA):
    """Asynchronous actor-learner PPO with V-trace off-policy correction; see ``algorithms.config``."""

    @classmethod
    def get_default_config(cls) -> VTracePPOConfig:
        return VTracePPOConfig()

    def setup(self, config) -> None:
        super().setup(config)
        self._redis = queue_from_config(self.config) if self.config.sample_queue != "ray" else None
        self._published = (-1, 0.0)  # (weights version, time) of the last publication to Redis

    # --- Redis sample queue -----------------------------------------------------------------------
    def _sample_and_get_connector_states(self):
        refs, states, runner_metrics, indices = super()._sample_and_get_connector_states()
        if self._redis is None:
            return refs, states, runner_metrics, indices
        # Runners returned empty lists (their samples went to Redis); train on what Redis holds.
        message_steps = self.config.num_envs_per_env_runner * self.config.get_rollout_fragment_length()
        max_messages = 2 * max(1, self.config.total_train_batch_size // message_steps)
        rejected_before = sum(self._redis.rejected.values())
        messages = self._redis.pop_episodes(max_messages)
        # The driver's own learner takes the decoded episodes by reference; remote learners get refs.
        local = self.config.num_learners == 0 and self.config.num_aggregator_actors_per_learner == 0
        refs = [InProcessEpisodes(episodes) if local else ray.put(episodes) for _, episodes in messages]
        steps = sum(len(e) for _, episodes in messages for e in episodes)
        external = sum(len(e) for header, episodes in messages if not str(header["source"]).startswith("env_runner")
                       for e in episodes)  # fmt: skip
        log = self.metrics.log_value
        log(("sample_queue", "num_env_steps_received"), steps, reduce="lifetime_sum")
        log(("sample_queue", "num_env_steps_received_external"), external, reduce="lifetime_sum")
        log(("sample_queue", "num_messages_rejected"), sum(self._redis.rejected.values()) - rejected_before,
            reduce="lifetime_sum")  # fmt: skip
        log(("sample_queue", "depth"), self._redis.depth_at_last_pop, window=1)
        log(("sample_queue", "num_env_steps_dropped"), self._redis.dropped_steps_at_last_pop, window=1)
        return refs, states, runner_metrics, indices

    def training_step(self) -> None:
        super().training_step()
        # RLlib's LearnerGroup drops a batch for the remote learners that already hold
        # ``max_requests_in_flight_per_learner`` requests (a lifetime count; 0 for the driver's own learner).
        dropped = self.learner_group.get_stats()["learner_group_ts_dropped_lifetime"]
        self.metrics.log_value(("learner_group", "num_env_steps_dropped"), dropped, window=1)
        if self._redis is not None:
            self._publish_weights()

    def _publish_weights(self) -> None:
        """Put the newest weights and connector states under the versioned Redis key (rate-limited)."""
        version, when = self._published
        if time.monotonic() - when < self.config.weights_publish_interval_s:
            return
        state = self.learner_group.get_state(
            components=COMPONENT_LEARNER + "/" + COMPONENT_RL_MODULE, inference_only=True
        )[COMPONENT_LEARNER]
        new_version = int(state.get(WEIGHTS_SEQ_NO, 0))
        if new_version <= version:
            return
        connectors = self._connector_states()
        weights = state[COMPONENT_RL_MODULE][DEFAULT_MODULE_ID]
        self._redis.publish_weights(new_version, encode_weights(new_version, weights, connectors,
                                                                runner_spec(self.config)))  # fmt: skip
        self._published = (new_version, time.monotonic())

    def _connector_states(self) -> dict[str, Any]:
        """The merged env-to-module / module-to-env connector states (e.g. observation-filter statistics)."""
        if self.env_runner is not None:
            return self.env_runner.get_state(components=[COMPONENT_ENV_TO_MODULE_CONNECTOR,
                                                          COMPONENT_MODULE_TO_ENV_CONNECTOR])  # fmt: skip
        return {
            COMPONENT_ENV_TO_MODULE_CONNECTOR: self.env_to_module_connector.get_state(),
            COMPONENT_MODULE_TO_ENV_CONNECTOR: self.module_to_env_connector.get_state(),
        }

    def cleanup(self) -> None:
        if getattr(self, "_redis", None) is not None:
            self._redis.close()
        super().cleanup()

    def restore_from_path(self, path, *args, **kwargs) -> None:
        super().restore_from_path(path, *args, **kwargs)
        self.push_restored_state_to_env_runners()

    def set_state(self, state: dict[str, Any]) -> None:
        super().set_state(state)
        self.push_restored_state_to_env_runners()

    def push_restored_state_to_env_runners(self) -> None:
        """Make the restored connector state and weights win over anything the runners hold.

        Runners apply a pulled state only when its ``WEIGHTS_SEQ_NO`` is newer than theirs, and the
        state server may still hold the pre-restore state. So the restored state gets a sequence
        number above every one seen (the learners continue from it), goes to the state server, and is
        set on every remote runner with a blocking call (fire-and-forget calls can be skipped).
        """
        group = self.env_runner_group
        if group is None or group.num_remote_env_runners() == 0:
            return
        state = self._connector_states()
        learner_state = self.learner_group.get_state(
            components=COMPONENT_LEARNER + "/" + COMPONENT_RL_MODULE, inference_only=True
        )[COMPONENT_LEARNER]
        server = getattr(self, "_env_runner_state_server", None)
        seen = [learner_state.get(WEIGHTS_SEQ_NO, 0)]
        seen += group.foreach_env_runner(lambda runner: runner._weights_seq_no, local_env_runner=False)
        if server is not None:
            seen.append(ray.get(server.get_version.remote()))
        seq_no = max(seen) + 1
        self.learner_group.foreach_learner(lambda learner, s=seq_no: setattr(learner, "_weights_seq_no", s))
        state[COMPONENT_RL_MODULE] = learner_state[COMPONENT_RL_MODULE]
        state[WEIGHTS_SEQ_NO] = seq_no
        if server is not None:
            ray.get(server.push.remote(state))
        group.foreach_env_runner(lambda runner, s=state: runner.set_state(s), local_env_runner=False)
