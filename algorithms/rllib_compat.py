"""The one place Drover touches RLlib's private API (written against RLlib ``RLLIB_VERSION``).

RLlib's public subclassing API (``training()``, ``compute_loss_for_module``, ``build()``, connector
pieces, ``make_env``, ...) is used directly, with ``@override``. What is private lives here:

- ``PRIVATE_HOOKS``: the underscore methods Drover's subclasses override, with the parameters their
  overrides rely on. ``tests/algorithms/test_rllib_compat.py`` checks that each one still exists with
  that signature and that no Drover class overrides any other private RLlib name.
- ``PRIVATE_ATTRIBUTES``: the private attributes that RLlib classes assign to themselves and that Drover
  reads or writes, always through the accessors below (mixins for the classes that use them on every
  step, functions for the rest). The test checks that each is still assigned in its class' source and
  that no Drover module outside this one uses an RLlib private name.

Why each hook is private rather than a public one:

- ``Learner._create_iterator_if_necessary``: the only per-batch point *inside* IMPALA's learner thread
  with the batch in hand, before the first pass. π_prox (the policy at the start of this batch's
  update) and the policy lag must be taken there; a learner-connector piece would run in the driver
  thread before the batch is queued, while the learner thread is still training on older batches.
- ``TorchLearner._update``: one minibatch step, wrapped in IMPALA's model lock (see the learner).
- ``IMPALA._sample_and_get_connector_states``: where the Redis transport hands its samples to IMPALA.
- ``SingleAgentEnvRunner._sample`` / ``_make_on_episode_callback``: the batched sampling loop and the
  skipping of unregistered episode callbacks (``algorithms.sampling.env_runner``).
- ``RLModule._forward*``: RLlib's documented RLModule extension points (underscored by design).
- ``AlgorithmConfig._model_config_auto_includes``: keeps RLlib's catalog keys out of ``model_config``.
"""

from __future__ import annotations

import threading
from typing import Any

from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.algorithms.algorithm_config import AlgorithmConfig
from ray.rllib.algorithms.impala import impala_learner
from ray.rllib.algorithms.impala.impala import IMPALA
from ray.rllib.algorithms.impala.impala_learner import IMPALALearner
from ray.rllib.algorithms.impala.torch.vtrace_torch_v2 import make_time_major
from ray.rllib.connectors.env_to_module import MeanStdFilter
from ray.rllib.core.learner.learner import Learner
from ray.rllib.core.learner.learner_group import LearnerGroup
from ray.rllib.core.learner.torch.torch_learner import TorchLearner
from ray.rllib.core.rl_module.rl_module import RLModule
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

RLLIB_VERSION = "2.61"

# (class, hook) → the parameter names (in order) that Drover's override relies on; None: a property.
PRIVATE_HOOKS: dict[tuple[type, str], tuple[str, ...] | None] = {
    (IMPALA, "_sample_and_get_connector_states"): ("self",),
    (Learner, "_create_iterator_if_necessary"): (
        "self",
        "training_data",
        "num_total_minibatches",
        "num_epochs",
        "minibatch_size",
        "shuffle_batch_per_epoch",
        "kwargs",
    ),
    (TorchLearner, "_update"): ("self", "batch"),
    (TorchLearner, "_set_optimizer_lr"): ("optimizer", "lr"),  # a staticmethod
    (SingleAgentEnvRunner, "_sample"): (
        "self",
        "num_timesteps",
        "num_episodes",
        "explore",
        "random_actions",
        "force_reset",
    ),
    (SingleAgentEnvRunner, "_make_on_episode_callback"): ("self", "which", "idx", "episodes"),
    (RLModule, "_forward"): ("self", "batch", "kwargs"),
    (RLModule, "_forward_train"): ("self", "batch", "kwargs"),
    (RLModule, "_forward_exploration"): ("self", "batch", "kwargs"),
    (RLModule, "_forward_inference"): ("self", "batch", "kwargs"),
    (AlgorithmConfig, "_model_config_auto_includes"): None,
}

# Private methods Drover calls (class, name) → parameter names.
PRIVATE_METHODS: dict[tuple[type, str], tuple[str, ...]] = {
    (SingleAgentEnvRunner, "_reset_envs_and_episodes"): ("self", "explore"),
    (SingleAgentEnvRunner, "_try_env_step"): ("self", "actions"),
    (SingleAgentEnvRunner, "_new_episode"): ("self", "env_index", "episodes"),
    (SingleAgentEnvRunner, "_log_env_steps"): ("self", "metric", "num_steps"),
    (SingleAgentEnvRunner, "_increase_sampled_metrics"): ("self", "num_steps", "num_episodes_completed"),
    (MeanStdFilter, "_init_new_filters"): ("self",),
}

# Private attributes Drover reads or writes: the class that assigns them (``self.<name> = ...``) → names.
PRIVATE_ATTRIBUTES: dict[type, tuple[str, ...]] = {
    Learner: ("_weights_seq_no",),
    IMPALALearner: (
        "_learner_thread_in_queue",
        "_learner_thread",
        "_model_io_lock",
        "_num_updates_lock",
        "_num_updates",
        "_agg_event",
    ),
    SingleAgentEnvRunner: (
        "_weights_seq_no",
        "_cached_to_module",
        "_callbacks",
        "_done_episodes_for_metrics",
        "_env_to_module",
        "_module_to_env",
        "_needs_initial_reset",
        "_ongoing_episodes",
        "_ongoing_episodes_for_metrics",
        "_shared_data",
        "_metrics_num_env_steps_sampled",
    ),
    MeanStdFilter: ("_filters", "_update_stats"),
    AlgorithmConfig: ("_module_to_env_connector",),
    IMPALA: ("_env_runner_state_server",),
    LearnerGroup: ("_learner",),
}

# Module-level names of RLlib's internal modules that Drover uses.
INTERNAL_NAMES: dict[Any, tuple[str, ...]] = {
    impala_learner: ("BATCHES_PER_AGGREGATION",),
}

__all__ = ["make_time_major"]  # V-trace's [B·T] → [T, B] reshape, from RLlib's IMPALA internals


# --- the learner ------------------------------------------------------------------------------------
class IMPALALearnerInternals:
    """Mixin (before ``IMPALATorchLearner``) naming the parts of IMPALA's learner thread Drover uses."""

    _learner_thread_in_queue: Any
    _learner_thread: threading.Thread
    _model_io_lock: threading.RLock
    _num_updates_lock: threading.Lock
    _num_updates: int
    _agg_event: threading.Event
    _weights_seq_no: int
    _dropped_pending: int = 0  # Drover's: batches evicted from the in-queue, not yet counted

    def install_learner_thread_in_queue(self, queue: Any) -> None:
        """Use ``queue`` as the learner thread's in-queue (call before ``IMPALALearner.build``, which keeps
        an in-queue that already exists)."""
        self._learner_thread_in_queue = queue

    def learner_thread_alive(self) -> bool:
        """Whether IMPALA's learner thread still runs (an exception in the loss ends it silently)."""
        thread = getattr(self, "_learner_thread", None)
        return thread is None or thread.is_alive()

    @property
    def learner_thread_in_queue(self) -> Any:
        return self._learner_thread_in_queue

    @property
    def model_lock(self) -> threading.RLock:
        """IMPALA's re-entrant lock around the learner thread's state reads."""
        return self._model_io_lock

    @property
    def weights_seq_no(self) -> int:
        """The number of updates the weights have had (what runners tag their samples with)."""
        return self._weights_seq_no

    def replace_results_event(self, event: threading.Event) -> None:
        """The event ``IMPALALearner.update()`` waits on every ``broadcast_interval`` calls."""
        self._agg_event = event

    def count_dropped_batch(self) -> None:
        """Note a batch evicted from the in-queue (it will never reach the learner thread)."""
        with self._num_updates_lock:
            self._dropped_pending += 1

    def fold_dropped_batches(self) -> None:
        """In the learner thread, after an update and before IMPALA counts it: count the evicted batches
        toward the aggregation ``IMPALALearner.update()`` waits for (or that wait could never end), so
        the aggregation — metrics reduce, state to the driver, results event — stays the learner
        thread's own. IMPALA aggregates when its counter, after its own +1, *equals* the interval, so
        at most ``interval - 1 - counter`` are folded now; the rest wait for the next update."""
        with self._num_updates_lock:
            self._num_updates, self._dropped_pending = fold_dropped(
                self._num_updates, self._dropped_pending, impala_learner.BATCHES_PER_AGGREGATION
            )


def fold_dropped(num_updates: int, pending: int, per_aggregation: int) -> tuple[int, int]:
    """``(num_updates, pending)`` after counting as many pending drops as fit before the next update's +1."""
    room = max(per_aggregation - 1 - num_updates, 0)
    taken = min(pending, room)
    return num_updates + taken, pending - taken


def learner_weights_seq_no(learner: Learner) -> int:
    return learner._weights_seq_no


def set_learner_weights_seq_no(learner: Learner, seq_no: int) -> None:
    learner._weights_seq_no = seq_no


def local_learner(learner_group: LearnerGroup) -> Learner | None:
    """The driver's own learner (``num_learners=0``), else None."""
    return learner_group._learner


# --- the algorithm and its config -------------------------------------------------------------------
def env_runner_state_server(algo: Algorithm) -> Any:
    """IMPALA's ``EnvRunnerStateServer`` actor handle (runners pull weights from it), or None."""
    return getattr(algo, "_env_runner_state_server", None)


def custom_module_to_env_connector(config: AlgorithmConfig) -> Any:
    """The user's module-to-env connector builder (``env_runners(module_to_env_connector=...)``), or None."""
    return config._module_to_env_connector


def env_runner_weights_seq_no(runner: SingleAgentEnvRunner) -> int:
    return runner._weights_seq_no


# --- the env runner ---------------------------------------------------------------------------------
class EnvRunnerInternals:
    """Mixin (before ``SingleAgentEnvRunner``) naming the runner state and steps of RLlib's sample loop
    that ``VectorEnvRunner._sample`` re-runs in batched form (``single_agent_env_runner.py``)."""

    _weights_seq_no: int
    _cached_to_module: Any
    _callbacks: list
    _done_episodes_for_metrics: list
    _env_to_module: Any
    _module_to_env: Any
    _needs_initial_reset: bool
    _ongoing_episodes: list
    _ongoing_episodes_for_metrics: Any
    _shared_data: dict
    _metrics_num_env_steps_sampled: Any

    @property
    def weights_seq_no(self) -> int:
        return self._weights_seq_no

    @property
    def callback_objects(self) -> list:
        return self._callbacks

    @property
    def env_to_module(self) -> Any:
        return self._env_to_module

    @property
    def module_to_env(self) -> Any:
        return self._module_to_env

    @property
    def shared_data(self) -> dict:
        return self._shared_data

    @property
    def needs_initial_reset(self) -> bool:
        return self._needs_initial_reset

    @property
    def ongoing_episodes(self) -> list:
        return self._ongoing_episodes

    @ongoing_episodes.setter
    def ongoing_episodes(self, episodes: list) -> None:
        self._ongoing_episodes = episodes

    def take_cached_to_module(self) -> Any:
        """The module input the last step prepared (and clear it)."""
        batch, self._cached_to_module = self._cached_to_module, None
        return batch

    def cache_to_module(self, batch: Any) -> None:
        self._cached_to_module = batch

    def reset_envs_and_episodes(self, explore: bool) -> None:
        self._reset_envs_and_episodes(explore)

    def try_env_step(self, actions: Any) -> Any:
        """``env.step`` with RLlib's sub-env fault handling (``ENV_STEP_FAILURE`` on a failed step)."""
        return self._try_env_step(actions)

    def new_episode(self, env_index: int, episodes: list) -> None:
        self._new_episode(env_index, episodes)

    def record_sampled(self, done_episodes: list, ongoing_chunks: list, num_steps: int) -> None:
        """RLlib's end-of-sample bookkeeping: episodes kept for metrics, env-step counters."""
        self._done_episodes_for_metrics.extend(done_episodes)
        for chunk in ongoing_chunks:
            self._ongoing_episodes_for_metrics[chunk.id_].append(chunk)
        self._log_env_steps(metric=self._metrics_num_env_steps_sampled, num_steps=num_steps)
        self._increase_sampled_metrics(num_steps, len(done_episodes))


# --- the observation filter -------------------------------------------------------------------------
class MeanStdFilterInternals:
    """Mixin (before ``MeanStdFilter``) naming the connector's per-agent filters and its update flag."""

    _filters: dict | None
    _update_stats: bool

    def agent_filters(self) -> dict:
        """``{(agent, module): MeanStdFilter}``, created on first use as RLlib does."""
        if self._filters is None:
            self._init_new_filters()
        return self._filters  # type: ignore[return-value]

    @property
    def updates_stats(self) -> bool:
        return self._update_stats

    def freeze_stats(self) -> None:
        """Normalise with the statistics as they are, without taking in new observations (inference)."""
        self._update_stats = False
