"""``VTracePPOConfig``: IMPALA's asynchronous data flow with a V-trace-corrected PPO learner.

Hyper-parameters, named as in the papers (IMPALA: Espeholt et al. 2018; PPO: Schulman et al. 2017):

==============================  =========  ==========================================================
setting                         default    meaning
==============================  =========  ==========================================================
``gamma``                       0.99       discount γ
``lambda_``                     1.0        V-trace λ: ``c_t = λ min(c̄, ρ_t)`` (used, unlike APPO)
``vtrace_clip_rho_threshold``   1.0        ρ̄, truncation of the value-target IS weights
``vtrace_clip_c_threshold``     1.0        c̄, truncation of the trace coefficients
``vtrace_clip_pg_rho_threshold``1.0        ρ̄_pg, truncation of the policy-gradient IS weights
``clip_param``                  0.2        PPO ε: ratio ``π_θ / π_prox`` clipped to ``[1 − ε, 1 + ε]``
``num_epochs``                  2          passes over each train batch (at most 32)
``minibatch_size``              None       rows per gradient step (a multiple of the rollout length)
``vf_loss_coeff``               0.5        c_V
``entropy_coeff``               0.0        c_H, a float or a schedule ``[[t0, v0], [t1, v1], ...]``
``use_kl_loss``                 False      add ``β KL(μ ‖ π_θ)``; β adapts toward ``kl_target``
``kl_coeff`` / ``kl_target``    0.2/0.01   initial β / target KL
``normalize_advantages``        True       standardise ``A^pg`` per batch
``normalize_values``            True       PopArt value-target normalisation (``value_norm_beta``)
``value_norm_beta``             0.01       PopArt statistics' step size β
``grad_clip``                   0.5        global-norm gradient clipping (``None``: off)
``max_policy_lag``              None       drop steps sampled more than this many updates ago
``broadcast_interval``          1          learner updates between weight broadcasts
``learner_queue_size``          1          bounded learner in-queue (drop-oldest, counted): the newest batch waits
``timeout_s_sampler_manager``   0.02       driver blocks up to this long when no sample is ready
``normalize_observations``      False      running mean/std observation filter (checkpointed)
``sample_queue``                "ray"      "ray": episodes travel as Ray object refs; or
                                           ``redis://:PASSWORD@HOST:PORT/DB``: through Redis
``redis_queue_max_len``         64         Redis list bound in messages (one per ``sample()`` call)
``redis_max_payload_mb``        64         larger messages are rejected (and counted)
``redis_key_prefix``            "drover"   Redis key namespace of this experiment
``weights_publish_interval_s``  0.5        at most one weights publication to Redis per interval
==============================  =========  ==========================================================

Settings IMPALA/RLlib accept that this algorithm does not use (the old API stack's optimiser and
replay options, a separate value optimiser) are rejected with an error rather than ignored.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from ray.rllib.algorithms.algorithm_config import NotProvided
from ray.rllib.algorithms.impala.impala import IMPALAConfig
from ray.rllib.connectors.env_to_module import FlattenObservations
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from algorithms.actor_critic_module import ActorCriticModule, validate_model_config
from algorithms.batched_connectors import (
    ENV_TO_MODULE_DEFAULTS,
    MODULE_TO_ENV_DEFAULTS,
    BatchedActionsToEnv,
    BatchedObservations,
)
from algorithms.observation_filter import BatchMeanStdFilter

MAX_NUM_EPOCHS = 32

# Settings VTracePPO adds to IMPALA's, with their defaults.
_NEW_SETTINGS: dict[str, Any] = {
    "vtrace_clip_c_threshold": 1.0,
    "clip_param": 0.2,
    "use_kl_loss": False,
    "kl_coeff": 0.2,
    "kl_target": 0.01,
    "normalize_advantages": True,
    "normalize_values": True,
    "value_norm_beta": 0.01,
    "max_policy_lag": None,
    "normalize_observations": False,
    "sample_queue": "ray",
    "redis_queue_max_len": 64,
    "redis_max_payload_mb": 64.0,
    "redis_key_prefix": "drover",
    "weights_publish_interval_s": 0.5,
}

# Inherited settings this algorithm does not use: their defaults are the only accepted values.
_UNUSED_INHERITED = {
    "_separate_vf_optimizer": False,
    "replay_proportion": 0.0,
    "replay_buffer_num_slots": 0,
    "minibatch_buffer_size": 1,
    "num_multi_gpu_tower_stacks": 1,
    "opt_type": "adam",
    "decay": 0.99,
    "momentum": 0.0,
    "epsilon": 0.1,
    "_lr_vf": 0.0005,
    "learner_queue_timeout": 300,
    # Shuffling rows between passes would break the time-major trajectory layout V-trace needs.
    "shuffle_batch_per_epoch": False,
}


class VTracePPOConfig(IMPALAConfig):
    """Config for :class:`algorithms.algorithm.VTracePPO`; see the module docstring for every knob."""

    def __init__(self, algo_class: type | None = None) -> None:
        from algorithms.algorithm import VTracePPO
        from algorithms.env_runner import VectorEnvRunner

        super().__init__(algo_class=algo_class or VTracePPO)
        self.env_runner_cls = VectorEnvRunner
        for name, value in _NEW_SETTINGS.items():
            setattr(self, name, value)
        self.lambda_ = 1.0
        self.num_epochs = 2
        self.minibatch_size = None
        self.entropy_coeff = 0.0
        self.grad_clip = 0.5
        self.lr = 3e-4
        self.learner_queue_size = 1
        self.num_env_runners = 1
        self.num_learners = 0
        self.rollout_fragment_length = 64
        self.train_batch_size_per_learner = 1024
        self.min_time_s_per_iteration = 1
        self.num_gpu_loader_threads = 1
        self.timeout_s_sampler_manager = 0.02
        # Runners pick up the newest weights before each sample; the driver does not wait for them.
        self.max_requests_in_flight_per_env_runner = 1

    def training(
        self,
        *,
        vtrace_clip_c_threshold: float = NotProvided,
        clip_param: float = NotProvided,
        use_kl_loss: bool = NotProvided,
        kl_coeff: float = NotProvided,
        kl_target: float = NotProvided,
        normalize_advantages: bool = NotProvided,
        normalize_values: bool = NotProvided,
        value_norm_beta: float = NotProvided,
        max_policy_lag: int | None = NotProvided,
        normalize_observations: bool = NotProvided,
        sample_queue: str = NotProvided,
        redis_queue_max_len: int = NotProvided,
        redis_max_payload_mb: float = NotProvided,
        redis_key_prefix: str = NotProvided,
        weights_publish_interval_s: float = NotProvided,
        lambda_: float = NotProvided,
        **kwargs: Any,
    ) -> VTracePPOConfig:
        super().training(**kwargs)
        given = dict(locals())
        for name in (*_NEW_SETTINGS, "lambda_"):
            if given[name] is not NotProvided:
                setattr(self, name, given[name])
        if sample_queue is not NotProvided:
            from algorithms.env_runner import VectorEnvRunner
            from algorithms.redis_env_runner import RedisEnvRunner

            if sample_queue != "ray":
                self.env_runner_cls = RedisEnvRunner
            elif self.env_runner_cls is RedisEnvRunner:
                self.env_runner_cls = VectorEnvRunner
        return self

    def validate(self) -> None:
        super().validate()
        self._check_range("gamma", self.gamma, 0.0, 1.0)
        self._check_range("lambda_", self.lambda_, 0.0, 1.0)
        for name in ("vtrace_clip_rho_threshold", "vtrace_clip_c_threshold", "vtrace_clip_pg_rho_threshold"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                self._value_error(f"{name} = {value!r}; allowed values: None or a float > 0")
        self._check_range("clip_param", self.clip_param, 1e-6, 10.0)
        self._check_range("vf_loss_coeff", self.vf_loss_coeff, 0.0, 1e6)
        self._check_range("kl_coeff", self.kl_coeff, 0.0, 1e6)
        self._check_range("kl_target", self.kl_target, 1e-9, 1e3)
        self._check_range("value_norm_beta", self.value_norm_beta, 1e-9, 1.0)
        # 0 (IMPALA's default) makes ray.wait return at once and the driver spin on a full core.
        self._check_range("timeout_s_sampler_manager", self.timeout_s_sampler_manager, 1e-3, 10.0)
        if isinstance(self.lr, (int, float)):
            self._check_range("lr", self.lr, 1e-12, 1.0)
        if isinstance(self.entropy_coeff, (int, float)):
            self._check_range("entropy_coeff", self.entropy_coeff, 0.0, 1e3)
        if not (isinstance(self.num_epochs, int) and 1 <= self.num_epochs <= MAX_NUM_EPOCHS):
            self._value_error(f"num_epochs = {self.num_epochs!r}; allowed values: an int in [1, {MAX_NUM_EPOCHS}]")
        T = self.get_rollout_fragment_length() if self.rollout_fragment_length != "auto" else None
        if self.minibatch_size is not None and not (
            isinstance(self.minibatch_size, int) and T and self.minibatch_size % T == 0
            and self.minibatch_size <= self.train_batch_size_per_learner
        ):  # fmt: skip
            self._value_error(
                f"minibatch_size = {self.minibatch_size!r}; allowed values: None (whole batch per pass) or a "
                f"multiple of rollout_fragment_length ({self.rollout_fragment_length}) up to "
                f"train_batch_size_per_learner ({self.train_batch_size_per_learner})"
            )
        if self.max_policy_lag is not None and not (isinstance(self.max_policy_lag, int) and self.max_policy_lag >= 0):
            self._value_error(f"max_policy_lag = {self.max_policy_lag!r}; allowed values: None or an int >= 0")
        if not (isinstance(self.learner_queue_size, int) and self.learner_queue_size >= 1):
            self._value_error(f"learner_queue_size = {self.learner_queue_size!r}; allowed values: an int >= 1")
        if not (isinstance(self.broadcast_interval, int) and 1 <= self.broadcast_interval):
            self._value_error(f"broadcast_interval = {self.broadcast_interval!r}; allowed values: an int >= 1")
        if self.grad_clip is not None and self.grad_clip_by != "global_norm":
            self._value_error(f"grad_clip_by = {self.grad_clip_by!r}; allowed values: 'global_norm'")
        for name in ("use_kl_loss", "normalize_advantages", "normalize_values", "normalize_observations"):
            if not isinstance(getattr(self, name), bool):
                self._value_error(f"{name} = {getattr(self, name)!r}; allowed values: True, False")
        for name, default in _UNUSED_INHERITED.items():
            if getattr(self, name) != default:
                self._value_error(f"{name} = {getattr(self, name)!r} is not used by VTracePPO; leave it at {default!r}")
        self._validate_sample_queue()
        if self.is_multi_agent:
            self._value_error("multi-agent setups are not supported by VTracePPO; allowed: a single module")
        validate_model_config(dict(self.model_config or {}))

    def _validate_sample_queue(self) -> None:
        from algorithms.redis_env_runner import RedisEnvRunner
        from algorithms.redis_queue import check_redis_url

        if not isinstance(self.sample_queue, str):
            self._value_error(
                f"sample_queue = {self.sample_queue!r}; allowed values: 'ray' or redis://:PASSWORD@HOST:PORT/DB"
            )
        if self.sample_queue != "ray":
            try:
                check_redis_url(self.sample_queue)
            except ValueError as err:
                self._value_error(str(err))
            if not (isinstance(self.env_runner_cls, type) and issubclass(self.env_runner_cls, RedisEnvRunner)):
                self._value_error("sample_queue is a Redis URL: env_runner_cls must be a RedisEnvRunner (set it with "
                                  ".training(sample_queue=...))")  # fmt: skip
        if not (isinstance(self.redis_queue_max_len, int) and self.redis_queue_max_len >= 1):
            self._value_error(f"redis_queue_max_len = {self.redis_queue_max_len!r}; allowed values: an int >= 1")
        self._check_range("redis_max_payload_mb", self.redis_max_payload_mb, 0.001, 512.0)
        self._check_range("weights_publish_interval_s", self.weights_publish_interval_s, 0.0, 3600.0)
        if not (isinstance(self.redis_key_prefix, str) and self.redis_key_prefix):
            self._value_error(f"redis_key_prefix = {self.redis_key_prefix!r}; allowed values: a non-empty string")

    def _check_range(self, name: str, value: Any, low: float, high: float) -> None:
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not (low <= value <= high):
            self._value_error(f"{name} = {value!r}; allowed values: a number in [{low}, {high}]")

    def build_env_to_module_connector(self, env=None, spaces=None, device=None):
        """RLlib's pipeline, preceded by ``FlattenObservations`` (Dict/Tuple observations) and, with
        ``normalize_observations``, a ``MeanStdFilter`` (its statistics are part of the checkpoint);
        RLlib's per-item default pieces become ``BatchedObservations`` (``algorithms.batched_connectors``)."""
        pipeline = super().build_env_to_module_connector(env=env, spaces=spaces, device=device)
        if self._batched_connectors(self.add_default_connectors_to_env_to_module_pipeline):
            for name in ENV_TO_MODULE_DEFAULTS:
                pipeline.remove(name)
            pipeline.append(BatchedObservations())
        if self.normalize_observations:
            pipeline.prepend(BatchMeanStdFilter())
        obs_space = pipeline.input_observation_space
        if isinstance(obs_space, (gym.spaces.Dict, gym.spaces.Tuple)):
            pipeline.prepend(FlattenObservations())
        return pipeline

    def build_module_to_env_connector(self, env=None, spaces=None):
        """RLlib's pipeline, its per-item default pieces after ``GetActions`` replaced by
        ``BatchedActionsToEnv``; custom module-to-env connectors keep RLlib's pipeline."""
        pipeline = super().build_module_to_env_connector(env=env, spaces=spaces)
        if self._batched_connectors(self.add_default_connectors_to_module_to_env_pipeline) and (
            self._module_to_env_connector is None
        ):
            for name in MODULE_TO_ENV_DEFAULTS:
                pipeline.remove(name)
            pipeline.append(BatchedActionsToEnv(normalize_actions=self.normalize_actions,
                                                clip_actions=self.clip_actions))  # fmt: skip
        return pipeline

    def _batched_connectors(self, defaults_added: bool) -> bool:
        """Batched pieces fit where RLlib's defaults are used, with one agent and a stateless module
        (``ActorCriticModule``: no time axis, no recurrent state)."""
        module_class = self.get_rl_module_spec().module_class
        return (defaults_added and not self.is_multi_agent and isinstance(module_class, type)
                and issubclass(module_class, ActorCriticModule))  # fmt: skip

    def get_default_learner_class(self):
        from algorithms.learner import VTracePPOTorchLearner

        return VTracePPOTorchLearner

    def get_default_rl_module_spec(self) -> RLModuleSpec:
        return RLModuleSpec(module_class=ActorCriticModule)

    @property
    def _model_config_auto_includes(self) -> dict[str, Any]:
        return {}
