"""``VTracePPOConfig`` and ``VTracePPO``: RLlib IMPALA's asynchronous data flow with a V-trace PPO learner.

Data flow (as IMPALA's): env runners sample with the weights they hold → their ``sample()`` results
(Ray object refs, or Redis messages) → the learner's bounded drop-oldest in-queue → the V-trace PPO
learner thread (``algorithms.vtrace_ppo.learner``) → weights broadcast every ``broadcast_interval``
updates. The driver does not spin: ``timeout_s_sampler_manager > 0`` makes ``ray.wait`` on in-flight
samples block when none is ready. A restore puts the checkpointed connector state (observation
filter) and weights into every remote env runner and the env-runner state server.

Transports (``sample_queue``):

- ``"ray"``: each runner's ``sample()`` result stays in Ray's object store; the refs go to the learner.
- ``redis://...``: runners (``RedisEnvRunner``) push their samples onto a bounded Redis list, where
  external actors (``app/external_actor.py``) push theirs too; each training step pops whatever is
  there, decodes it (``algorithms.transport.trajectory_codec``) and hands it to the same learner path:
  to the driver's own learner by reference (``InProcessEpisodes``), to remote learners as object refs.
  The newest weights and connector states are published to Redis for the external actors.

Every setting is defined once in ``algorithms.vtrace_ppo.settings`` (defaults, allowed values, docs).
Settings IMPALA/RLlib accept that this algorithm does not use (the old API stack's optimiser and
replay options, a separate value optimiser) are rejected with an error rather than ignored.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import gymnasium as gym
import ray
from ray.rllib.algorithms.algorithm_config import AlgorithmConfig, NotProvided
from ray.rllib.algorithms.impala.impala import IMPALA, IMPALAConfig
from ray.rllib.connectors.env_to_module import EnvToModulePipeline, FlattenObservations
from ray.rllib.connectors.learner import AddColumnsFromEpisodesToTrainBatch
from ray.rllib.core import (
    COMPONENT_ENV_TO_MODULE_CONNECTOR,
    COMPONENT_LEARNER,
    COMPONENT_MODULE_TO_ENV_CONNECTOR,
    COMPONENT_RL_MODULE,
    DEFAULT_MODULE_ID,
)
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.utils.annotations import override
from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, WEIGHTS_SEQ_NO
from ray.tune.registry import register_trainable

from algorithms.rllib_compat import (
    custom_module_to_env_connector,
    env_runner_state_server,
    env_runner_weights_seq_no,
    local_learner,
    set_learner_weights_seq_no,
)
from algorithms.sampling import rng_state
from algorithms.sampling.batched_connectors import (
    ENV_TO_MODULE_DEFAULTS,
    MODULE_TO_ENV_DEFAULTS,
    BatchedActionsToEnv,
    BatchedObservations,
)
from algorithms.sampling.connector_pipeline import NamedMergeEnvToModulePipeline
from algorithms.sampling.env_runner import VectorEnvRunner
from algorithms.sampling.observation_filter import BatchMeanStdFilter
from algorithms.transport import connector_state
from algorithms.transport.redis_env_runner import RedisEnvRunner
from algorithms.transport.redis_queue import RedisSampleQueue, check_redis_url
from algorithms.transport.runner_spec import runner_spec
from algorithms.transport.trajectory_codec import EpisodeSpec, encode_weights
from algorithms.vtrace_ppo.kickstarting import AddTeacherActions
from algorithms.vtrace_ppo.learner import InProcessEpisodes, VTracePPOTorchLearner
from algorithms.vtrace_ppo.rl_module import ActorCriticModule, validate_model_config
from algorithms.vtrace_ppo.settings import ADDED_TRAINING, SETTINGS, UNUSED_INHERITED

RNG_STATE = "drover_rng_state"  # the algorithm state's key for the random state of driver and runners

logger = logging.getLogger(__name__)


class VTracePPOConfig(IMPALAConfig):
    """Config for :class:`VTracePPO`; every setting it adds or changes: ``algorithms.vtrace_ppo.settings``."""

    def __init__(self, algo_class: type | None = None) -> None:
        super().__init__(algo_class=algo_class or VTracePPO)
        self.env_runner_cls = VectorEnvRunner
        for setting in SETTINGS:
            setattr(self, setting.name, setting.default)

    @override(IMPALAConfig)
    def training(self, **kwargs: Any) -> VTracePPOConfig:
        """IMPALA's ``training()`` plus the settings of ``algorithms.vtrace_ppo.settings.ADDED_TRAINING``."""
        added = {name: kwargs.pop(name) for name in ADDED_TRAINING if name in kwargs}
        super().training(**kwargs)
        for name, value in added.items():
            if value is not NotProvided:
                setattr(self, name, value)
        if added.get("sample_queue", NotProvided) is not NotProvided:
            if self.sample_queue != "ray":
                self.env_runner_cls = RedisEnvRunner
            elif self.env_runner_cls is RedisEnvRunner:
                self.env_runner_cls = VectorEnvRunner
        return self

    @override(IMPALAConfig)
    def validate(self) -> None:
        if self.shuffle_batch_per_epoch is True:
            # IMPALA's check wants minibatches of whole rows; single shuffled steps need none (checked below).
            minibatch_size, self.minibatch_size = self.minibatch_size, None
            try:
                super().validate()
            finally:
                self.minibatch_size = minibatch_size
        else:
            super().validate()
        for setting in SETTINGS:
            error = setting.error(getattr(self, setting.name))
            if error is not None:
                if setting.name == "sample_queue":  # never echo a URL: it may hold a password
                    kind = type(self.sample_queue).__name__
                    error = f"sample_queue is a {kind}; allowed values: {setting.allowed_text}"
                raise ValueError(error)
        if self.kickstart_coeff != 0.0 and self.sample_queue != "ray":
            raise ValueError(
                "kickstart_coeff needs sample_queue = 'ray': Redis messages carry no infos, so no teacher actions"
            )
        T = self.get_rollout_fragment_length() if self.rollout_fragment_length != "auto" else None
        if self.shuffle_batch_per_epoch:
            if not (
                isinstance(self.minibatch_size, int)
                and not isinstance(self.minibatch_size, bool)
                and 1 <= self.minibatch_size <= self.train_batch_size_per_learner
            ):
                raise ValueError(
                    f"minibatch_size = {self.minibatch_size!r}; allowed values with shuffle_batch_per_epoch: an "
                    f"int in [1, train_batch_size_per_learner ({self.train_batch_size_per_learner})]"
                )
        elif self.minibatch_size is not None and not (
            isinstance(self.minibatch_size, int)
            and T
            and self.minibatch_size % T == 0
            and self.minibatch_size <= self.train_batch_size_per_learner
        ):
            raise ValueError(
                f"minibatch_size = {self.minibatch_size!r}; allowed values: None (whole batch per pass) or a "
                f"multiple of rollout_fragment_length ({self.rollout_fragment_length}) up to "
                f"train_batch_size_per_learner ({self.train_batch_size_per_learner})"
            )
        if self.grad_clip is not None and self.grad_clip_by != "global_norm":
            raise ValueError(f"grad_clip_by = {self.grad_clip_by!r}; allowed values: 'global_norm'")
        for name, default in UNUSED_INHERITED.items():
            if getattr(self, name) != default:
                raise ValueError(f"{name} = {getattr(self, name)!r} is not used by VTracePPO; leave it at {default!r}")
        if self.sample_queue != "ray":
            check_redis_url(self.sample_queue, self.redis_password_file)
            if not (isinstance(self.env_runner_cls, type) and issubclass(self.env_runner_cls, RedisEnvRunner)):
                raise ValueError(
                    "sample_queue is a Redis URL: env_runner_cls must be a RedisEnvRunner (set it with "
                    ".training(sample_queue=...))"
                )
        if self.is_multi_agent:
            raise ValueError("multi-agent setups are not supported by VTracePPO; allowed: a single module")
        validate_model_config(dict(self.model_config or {}))

    @override(AlgorithmConfig)
    def build_env_to_module_connector(self, env=None, spaces=None, device=None):
        """RLlib's pipeline, preceded by ``FlattenObservations`` (any observation but a 1-D Box) and, with
        ``normalize_observations``, a ``MeanStdFilter`` (its statistics are part of the checkpoint);
        RLlib's per-item default pieces become ``BatchedObservations`` (``algorithms.sampling``)."""
        pipeline = super().build_env_to_module_connector(env=env, spaces=spaces, device=device)
        if self._batched_connectors(self.add_default_connectors_to_env_to_module_pipeline):
            for name in ENV_TO_MODULE_DEFAULTS:
                pipeline.remove(name)
            pipeline.append(BatchedObservations())
        if self.normalize_observations:
            pipeline.prepend(BatchMeanStdFilter())
        obs_space = pipeline.input_observation_space
        if not (isinstance(obs_space, gym.spaces.Box) and len(obs_space.shape) == 1):
            pipeline.prepend(FlattenObservations())  # Dict/Tuple, N-D Box, Discrete: one flat vector
        if type(pipeline) is EnvToModulePipeline:  # states merged by connector name (see the class)
            pipeline.__class__ = NamedMergeEnvToModulePipeline
        return pipeline

    @override(AlgorithmConfig)
    def build_module_to_env_connector(self, env=None, spaces=None):
        """RLlib's pipeline, its per-item default pieces after ``GetActions`` replaced by
        ``BatchedActionsToEnv``; custom module-to-env connectors keep RLlib's pipeline."""
        pipeline = super().build_module_to_env_connector(env=env, spaces=spaces)
        custom = custom_module_to_env_connector(self)
        if self._batched_connectors(self.add_default_connectors_to_module_to_env_pipeline) and custom is None:
            for name in MODULE_TO_ENV_DEFAULTS:
                pipeline.remove(name)
            pipeline.append(
                BatchedActionsToEnv(normalize_actions=self.normalize_actions, clip_actions=self.clip_actions)
            )
        return pipeline

    @override(IMPALAConfig)
    def build_learner_connector(self, input_observation_space, input_action_space, device=None):
        """IMPALA's pipeline; with ``kickstart_coeff`` on, ``AddTeacherActions`` after RLlib's columns
        (``algorithms.vtrace_ppo.kickstarting``)."""
        pipeline = super().build_learner_connector(input_observation_space, input_action_space, device)
        if self.kickstart_coeff != 0.0:
            piece = AddTeacherActions(
                input_observation_space, input_action_space, normalize_actions=self.normalize_actions
            )
            if AddColumnsFromEpisodesToTrainBatch in [type(c) for c in pipeline.connectors]:
                pipeline.insert_after(AddColumnsFromEpisodesToTrainBatch, piece)
            else:
                pipeline.prepend(piece)
        return pipeline

    def _batched_connectors(self, defaults_added: bool) -> bool:
        """Batched pieces fit where RLlib's defaults are used, with one agent and a stateless module
        (``ActorCriticModule``: no time axis, no recurrent state)."""
        module_class = self.get_rl_module_spec().module_class
        return (
            defaults_added
            and not self.is_multi_agent
            and isinstance(module_class, type)
            and issubclass(module_class, ActorCriticModule)
        )

    @override(IMPALAConfig)
    def get_default_learner_class(self):
        return VTracePPOTorchLearner

    @override(IMPALAConfig)
    def get_default_rl_module_spec(self) -> RLModuleSpec:
        return RLModuleSpec(module_class=ActorCriticModule)

    @property
    @override(AlgorithmConfig)
    def _model_config_auto_includes(self) -> dict[str, Any]:
        return {}


class EnvFailingError(RuntimeError):
    """An env fails persistently (``max_consecutive_env_failures`` failed steps in a row)."""


class LearnerFailedError(RuntimeError):
    """A learner stopped training: its thread died or its actor is gone."""


class VTracePPO(IMPALA):
    """Asynchronous actor-learner PPO with V-trace off-policy correction; see the module docstring."""

    @classmethod
    @override(IMPALA)
    def get_default_config(cls) -> VTracePPOConfig:
        return VTracePPOConfig()

    @override(IMPALA)
    def setup(self, config) -> None:
        super().setup(config)
        self._redis = RedisSampleQueue.from_config(self.config) if self.config.sample_queue != "ray" else None
        if self._redis is not None:
            observation_space, action_space = self.env_runner_group.get_spaces()[DEFAULT_MODULE_ID]
            self._redis.episode_spec = EpisodeSpec.from_spaces(observation_space, action_space)
        self._published = (-1, 0.0)  # (weights version, time) of the last publication to Redis

    # --- Redis transport --------------------------------------------------------------------------
    @override(IMPALA)
    def _sample_and_get_connector_states(self):
        if self.config.num_env_runners > 0 and self.env_runner_group.num_healthy_remote_workers() == 0:
            # Every remote runner is down (killed, or its node lost): RLlib would sample on the driver's
            # local runner, which has no env, and end the run. Wait for the restart instead (RLlib
            # restores failed runners before each training step; a restored runner pulls the current
            # weights and connector state from the state server before it samples).
            time.sleep(0.2)
            self.metrics.log_value("num_training_steps_without_runners", 1, reduce="lifetime_sum")
            return [], [], [], set()
        refs, states, runner_metrics, indices = super()._sample_and_get_connector_states()
        if self._redis is None:
            return refs, states, runner_metrics, indices
        # Runners returned empty lists (their samples went to Redis); train on what Redis holds.
        message_steps = self.config.num_envs_per_env_runner * self.config.get_rollout_fragment_length()
        max_messages = 2 * max(1, self.config.total_train_batch_size // message_steps)
        rejected_before = sum(self._redis.rejected.values())
        try:
            messages = self._redis.pop_episodes(max_messages)
            outage = 0
        except (ConnectionError, self._redis.redis_errors) as err:  # the runners send through Ray meanwhile
            messages, outage = [], 1
            logger.warning("Redis pop failed (%s); training on what comes through Ray", err)
        # The driver's own learner takes the decoded episodes by reference; remote learners get refs.
        local = self.config.num_learners == 0 and self.config.num_aggregator_actors_per_learner == 0
        via_ray = [r for r in refs if r is not None]  # runners' fallback during an outage
        refs = via_ray + [InProcessEpisodes(episodes) if local else ray.put(episodes) for _, episodes in messages]
        steps = sum(len(e) for _, episodes in messages for e in episodes)
        external = sum(
            len(e)
            for header, episodes in messages
            if not str(header["source"]).startswith("env_runner")
            for e in episodes
        )
        rejected = sum(self._redis.rejected.values()) - rejected_before
        log = self.metrics.log_value
        log(("sample_queue", "num_env_steps_received"), steps, reduce="lifetime_sum")
        log(("sample_queue", "num_env_steps_received_external"), external, reduce="lifetime_sum")
        log(("sample_queue", "num_messages_rejected"), rejected, reduce="lifetime_sum")
        log(("sample_queue", "num_failed_pops"), outage, reduce="lifetime_sum")
        log(("sample_queue", "depth"), self._redis.depth_at_last_pop, window=1)
        log(("sample_queue", "num_env_steps_dropped"), self._redis.dropped_steps_at_last_pop, window=1)
        return refs, states, runner_metrics, indices

    @override(IMPALA)
    def training_step(self) -> None:
        super().training_step()
        failures = self.metrics.peek((ENV_RUNNER_RESULTS, "num_env_step_failures_consecutive"), default=0)
        if failures and failures >= self.config.max_consecutive_env_failures:
            raise EnvFailingError(
                f"env {self.config.env!r} failed {int(failures)} steps in a row in an env runner (each time "
                "rebuilt); the env runner's log has the traceback"
            )
        self._check_learners()
        # RLlib's LearnerGroup drops a batch for the remote learners that already hold
        # ``max_requests_in_flight_per_learner`` requests (a lifetime count; 0 for the driver's own learner).
        dropped = self.learner_group.get_stats()["learner_group_ts_dropped_lifetime"]
        self.metrics.log_value(("learner_group", "num_env_steps_dropped"), dropped, window=1)
        if self._redis is not None:
            try:
                self._publish_weights()
            except (ConnectionError, self._redis.redis_errors) as err:  # next time; runners use the state server
                logger.warning("Redis weights publication failed (%s)", err)

    def _check_learners(self) -> None:
        """LearnerFailedError when a learner's thread has died (an exception in the loss: sampling would go
        on and nothing train) or a remote learner no longer answers (the others would wait for it in
        their gradient all-reduce)."""
        learner = local_learner(self.learner_group)
        if learner is not None:
            if not learner.learner_thread_alive():
                raise LearnerFailedError("the learner thread died (its traceback is in the driver's log)")
            return
        results = self.learner_group.foreach_learner(
            lambda lrn: lrn.learner_thread_alive(), healthy_only=False, timeout_seconds=60
        )
        for i, r in enumerate(results):
            if not r.ok:
                raise LearnerFailedError(f"learner {i} does not answer ({type(r.get()).__name__})")
            if not r.get():
                raise LearnerFailedError(f"learner {i}'s thread died (its traceback is in that learner's log)")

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
        weights = state[COMPONENT_RL_MODULE][DEFAULT_MODULE_ID]
        connectors = connector_state.to_wire(self._connector_states())
        payload = encode_weights(new_version, weights, connectors, runner_spec(self.config))
        self._redis.publish_weights(new_version, payload)
        self._published = (new_version, time.monotonic())

    def _connector_states(self) -> dict[str, Any]:
        """The merged env-to-module / module-to-env connector states (e.g. observation-filter statistics)."""
        if self.env_runner is not None:
            return self.env_runner.get_state(
                components=[COMPONENT_ENV_TO_MODULE_CONNECTOR, COMPONENT_MODULE_TO_ENV_CONNECTOR]
            )
        return {
            COMPONENT_ENV_TO_MODULE_CONNECTOR: self.env_to_module_connector.get_state(),
            COMPONENT_MODULE_TO_ENV_CONNECTOR: self.module_to_env_connector.get_state(),
        }

    @override(IMPALA)
    def cleanup(self) -> None:
        if getattr(self, "_redis", None) is not None:
            self._redis.close()
        super().cleanup()

    # --- save and restore ---------------------------------------------------------------------------
    @override(IMPALA)
    def get_state(self, components=None, *, not_components=None, **kwargs) -> dict[str, Any]:
        """RLlib's state plus ``RNG_STATE``: the driver's and every remote runner's random state (by
        runner index), so that a resumed run does not replay the random streams of its start."""
        state = super().get_state(components, not_components=not_components, **kwargs)
        if _asked_for(RNG_STATE, components, not_components):
            runners: dict[int, Any] = {}
            group = self.env_runner_group
            if group is not None and group.num_remote_env_runners() > 0:
                runners = dict(group.foreach_env_runner(_runner_rng_state, local_env_runner=False))
            state[RNG_STATE] = {"driver": rng_state.capture([]), "env_runners": runners}
        return state

    @override(IMPALA)
    def set_state(self, state: dict[str, Any]) -> None:
        """Also the last step of ``restore_from_path`` (RLlib's restores the components, then calls
        this with the algorithm's own state), so a restore pushes to the runners once."""
        super().set_state(state)
        self.push_restored_state_to_env_runners()
        saved = state.get(RNG_STATE)
        if saved:
            rng_state.restore(saved["driver"], [])
            group = self.env_runner_group
            if group is not None and group.num_remote_env_runners() > 0:
                runners = saved["env_runners"]
                group.foreach_env_runner(lambda r, s=runners: _set_runner_rng_state(r, s), local_env_runner=False)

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
        server = env_runner_state_server(self)
        seen = [learner_state.get(WEIGHTS_SEQ_NO, 0)]
        seen += group.foreach_env_runner(env_runner_weights_seq_no, local_env_runner=False)
        if server is not None:
            seen.append(ray.get(server.get_version.remote()))
        seq_no = max(seen) + 1
        self.learner_group.foreach_learner(lambda learner, s=seq_no: set_learner_weights_seq_no(learner, s))
        state[COMPONENT_RL_MODULE] = learner_state[COMPONENT_RL_MODULE]
        state[WEIGHTS_SEQ_NO] = seq_no
        if server is not None:
            ray.get(server.push.remote(state))
        group.foreach_env_runner(lambda runner, s=state: runner.set_state(s), local_env_runner=False)


def _asked_for(name: str, components: Any, not_components: Any) -> bool:
    """Whether a ``get_state(components, not_components=...)`` call wants the top-level state ``name``."""

    def names(c: Any) -> set[str]:
        return {c} if isinstance(c, str) else set(c or ())

    return (components is None or name in names(components)) and name not in names(not_components)


def _runner_rng_state(runner: Any) -> tuple[int, Any]:
    get = getattr(runner, "get_rng_state", None)  # a user's own env_runner_cls may not have it
    return runner.worker_index, get() if get is not None else None


def _set_runner_rng_state(runner: Any, states: dict[int, Any]) -> None:
    if hasattr(runner, "set_rng_state"):
        runner.set_rng_state(states.get(runner.worker_index))


register_trainable("VTracePPO", VTracePPO)
