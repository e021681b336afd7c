"""``VectorEnvRunner``: RLlib's ``SingleAgentEnvRunner`` without per-step costs that do no work.

Sampling gives RLlib's episodes (same connectors' results, exploration, metrics, fault tolerance);
three things that cost time on every vector step and change nothing are skipped:

- **The info round trip.** gymnasium's ``SyncVectorEnv`` merges the sub-envs' info dicts into one dict
  of arrays (``_add_info``: per key an array plus a ``_key`` mask, recursively for nested dicts), and
  RLlib's runner splits it straight back into one dict per sub-env (``DictInfoToList``), which is what
  its episodes store. ``ListInfoSyncVectorEnv`` keeps the list of per-env dicts as the sub-envs return
  them and ``ListInfos`` hands it over unchanged: ``infos[i]`` is sub-env ``i``'s own info dict.
  Only for the plain ``SyncVectorEnv`` with next-step autoreset (RLlib's mode, where every step and reset gives
  exactly one info dict per sub-env); other vector envs keep RLlib's wrapper.
- **Episode callbacks nobody registered.** RLlib builds a keyword dict and dispatches
  ``on_episode_step`` for every sub-env on every step, also when every callback is RLlib's no-op; the
  runner skips a callback only where no callback object overrides it and no callback function is set.
- **The observation round trip through the episodes.** With the batched env-to-module pipeline
  (``[BatchMeanStdFilter,] BatchedObservations``) RLlib's loop writes each sub-env's raw observation
  into its episode, the pipeline reads them all back, normalises the batch, writes every row again and
  stacks them for the module (plus two sums over the episodes' lengths and a timer per piece; the
  connector timers are not logged on this path).
  ``_sample`` normalises the vector env's observation batch once, appends row ``i`` to episode ``i``
  and hands the same batch to the module: RLlib's loop otherwise, for ``num_timesteps`` sampling with
  the module's actions (whole episodes, random actions and other pipelines use RLlib's ``_sample``).

Every vector step also goes through ``FiniteEnvOutputs`` (NaN/inf observation and reward entries → 0,
counted), and each sub-env of a ``SyncVectorEnv`` sits in a ``RestartingSubEnv`` (a sub-env whose
``step()`` raises is rebuilt alone, that step a truncation; RLlib would recreate them all and drop the
call's steps; with ``restart_failed_sub_environments``). A runner in its own Ray actor process also
calls ``gc.freeze()`` once set up: the objects the imports and set-up made (torch, Ray, MuJoCo) leave
the collector's generations, so a full collection scans only what sampling made. What each of these is
worth: ``docs/performance-notes.md``.
"""

from __future__ import annotations

import gc
from typing import Any

import numpy as np
import ray
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorWrapper
from gymnasium.wrappers.vector import DictInfoToList
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.core.columns import Columns
from ray.rllib.env.env_runner import ENV_STEP_FAILURE, NUM_ENV_STEP_FAILURES_LIFETIME
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner
from ray.rllib.env.single_agent_episode import SingleAgentEpisode
from ray.rllib.utils.annotations import override
from ray.rllib.utils.metrics import RLMODULE_INFERENCE_TIMER, WEIGHTS_SEQ_NO
from ray.rllib.utils.spaces.space_utils import unbatch

from algorithms.rllib_compat import EnvRunnerInternals
from algorithms.sampling import rng_state
from algorithms.sampling.batched_connectors import BatchedObservations
from algorithms.sampling.finite_env_outputs import FiniteEnvOutputs
from algorithms.sampling.observation_filter import BatchMeanStdFilter
from algorithms.sampling.sub_env_restarts import RestartingSubEnv, install

_PER_ENV_INFOS = "drover_per_env_infos"


class ListInfoSyncVectorEnv(SyncVectorEnv):
    """``SyncVectorEnv`` whose ``infos`` is ``{_PER_ENV_INFOS: [info_0, …, info_{n−1}]}``."""

    def _add_info(self, vector_infos: dict[str, Any], env_info: dict[str, Any], env_num: int) -> dict[str, Any]:
        per_env = vector_infos.get(_PER_ENV_INFOS)
        if per_env is None:
            per_env = vector_infos[_PER_ENV_INFOS] = [{} for _ in range(self.num_envs)]
        per_env[env_num] = env_info
        return vector_infos


class ListInfos(VectorWrapper):
    """Returns a ``ListInfoSyncVectorEnv``'s per-env info dicts as the list RLlib's runner expects."""

    def _infos(self, infos: dict[str, Any]) -> list[dict[str, Any]]:
        per_env = infos.get(_PER_ENV_INFOS)
        return per_env if per_env is not None else [{} for _ in range(self.num_envs)]

    @override(VectorWrapper)
    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        obs, rewards, terminateds, truncateds, infos = self.env.step(actions)
        return obs, rewards, terminateds, truncateds, self._infos(infos)

    @override(VectorWrapper)
    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None) -> tuple[Any, list[dict[str, Any]]]:
        obs, infos = self.env.reset(seed=seed, options=options)
        return obs, self._infos(infos)


def in_ray_actor() -> bool:
    """Whether this code runs inside a Ray actor (a process of its own), not in a driver."""
    return ray.is_initialized() and ray.get_runtime_context().get_actor_id() is not None


class VectorEnvRunner(EnvRunnerInternals, SingleAgentEnvRunner):
    """``SingleAgentEnvRunner`` with per-env infos kept as lists, unregistered callbacks skipped and the
    batched observation step done in place."""

    def __init__(self, *, config, **kwargs) -> None:
        self.consecutive_env_failures = 0  # failed env steps since the last good one (make_env runs in init)
        self.non_finite_before = 0  # repaired steps of guards replaced by make_env
        self.sub_envs: list[RestartingSubEnv] = []
        self.sub_env_failures_before = 0  # failed steps of sub-envs replaced by make_env
        self._sub_env_failures_logged = 0
        super().__init__(config=config, **kwargs)
        if self.worker_index and in_ray_actor():  # a remote runner (index ≥ 1), not the algorithm's local one
            gc.freeze()

    @override(SingleAgentEnvRunner)
    def make_env(self) -> None:
        super().make_env()
        vec = self.env.env if isinstance(self.env, DictInfoToList) else None
        guard: FiniteEnvOutputs | None = None
        if type(vec) is SyncVectorEnv and vec.autoreset_mode == AutoresetMode.NEXT_STEP:
            # The vector env RLlib built (and passed to ``on_environment_created``) stays the same
            # object; its class becomes the subclass that only overrides ``_add_info``.
            vec.__class__ = ListInfoSyncVectorEnv
            guard = FiniteEnvOutputs(vec)
            self.env = ListInfos(guard)
        elif isinstance(self.env, DictInfoToList):
            guard = self.env.env = FiniteEnvOutputs(self.env.env)
        self.sub_env_failures_before += sum(e.num_failures for e in self.sub_envs)
        restart = self.config.restart_failed_sub_environments
        self.sub_envs = install(vec) if restart and isinstance(vec, SyncVectorEnv) else []
        old = getattr(self, "guard", None)  # make_env again (a failed env recreated): keep the count
        self.non_finite_before += old.num_non_finite_steps if old is not None else 0
        self.guard = guard
        self._non_finite_logged = getattr(self, "_non_finite_logged", 0)
        self._episode_callbacks: dict[str, bool] = {}

    def get_rng_state(self) -> dict[str, Any]:
        """This process's and its sub-envs' random state (``algorithms.sampling.rng_state``)."""
        return rng_state.capture(rng_state.sub_envs(getattr(self, "env", None)))

    def set_rng_state(self, state: dict[str, Any] | None) -> bool:
        return rng_state.restore(state, rng_state.sub_envs(getattr(self, "env", None)))

    @override(SingleAgentEnvRunner)
    def get_metrics(self) -> Any:
        guard = getattr(self, "guard", None)
        if guard is not None:
            total = self.non_finite_before + guard.num_non_finite_steps
            new = total - self._non_finite_logged
            self._non_finite_logged = total
            self.metrics.log_value("num_env_steps_non_finite", new, reduce="lifetime_sum")
        if self.sub_envs:
            failures = self.sub_env_failures_before + sum(e.num_failures for e in self.sub_envs)
            self.metrics.log_value(
                NUM_ENV_STEP_FAILURES_LIFETIME, failures - self._sub_env_failures_logged, reduce="lifetime_sum"
            )
            self._sub_env_failures_logged = failures
            in_a_row = max(e.consecutive_failures for e in self.sub_envs)
            self.metrics.log_value("num_env_step_failures_consecutive", in_a_row, reduce="max")
        return super().get_metrics()

    def _episode_callback_registered(self, which: str) -> bool:
        """Whether a callback object overrides ``which`` or a ``callbacks_<which>`` function is set."""
        registered = self._episode_callbacks.get(which)
        if registered is None:
            default = getattr(RLlibCallback, which)
            overridden = any(getattr(type(c), which, default) is not default for c in self.callback_objects)
            registered = overridden or bool(getattr(self.config, f"callbacks_{which}"))
            self._episode_callbacks[which] = registered
        return registered

    @override(SingleAgentEnvRunner)
    def _make_on_episode_callback(self, which: str, idx: int, episodes: list) -> None:
        if self._episode_callback_registered(which):
            super()._make_on_episode_callback(which, idx, episodes)

    # --- the batched env-to-module step -------------------------------------------------------
    def _batched_env_to_module(self) -> tuple[bool, BatchMeanStdFilter | None]:
        """Whether the env-to-module pipeline is exactly ``[BatchMeanStdFilter,] BatchedObservations``
        (what ``VTracePPOConfig`` builds for one agent, a flat Box and an ``ActorCriticModule``) on a
        ``ListInfos`` vector env; with it, the filter when there is one."""
        pieces = list(getattr(self.env_to_module, "connectors", None) or [])
        kinds = [type(c) for c in pieces]
        if not isinstance(self.env, ListInfos) or kinds not in (
            [BatchedObservations],
            [BatchMeanStdFilter, BatchedObservations],
        ):
            return False, None
        if len(pieces) == 1:
            return True, None
        return (True, pieces[0]) if pieces[0].single_filter() is not None else (False, None)

    @override(SingleAgentEnvRunner)
    def _sample(
        self,
        *,
        num_timesteps: int | None = None,
        num_episodes: int | None = None,
        explore: bool,
        random_actions: bool = False,
        force_reset: bool = False,
    ) -> list[SingleAgentEpisode]:
        """RLlib's ``_sample`` for ``num_timesteps`` with the batched env-to-module pipeline done in
        place: the vector env's observation batch ``o`` ([n_envs, d]) is normalised once,
        ``x = clip((o − μ) / (σ + ε), −c, c)`` (the filter's statistics first take in the rows of ``o``,
        as ``BatchMeanStdFilter`` does), row ``i`` of ``x`` goes into episode ``i`` as its observation
        and ``x`` is the module's next input. RLlib's pipeline writes every episode's raw observation,
        reads them back, normalises them and writes them again, which is the same result; every other
        case (episodes, random actions, other pipelines) is RLlib's ``_sample``."""
        batched, obs_filter = self._batched_env_to_module()
        if num_timesteps is None or num_episodes is not None or random_actions or not batched or self.module is None:
            return super()._sample(
                num_timesteps=num_timesteps,
                num_episodes=num_episodes,
                explore=explore,
                random_actions=random_actions,
                force_reset=force_reset,
            )
        filt = obs_filter.single_filter() if obs_filter is not None else None
        obs_space = obs_filter.observation_space if obs_filter is not None else None
        if force_reset or self.needs_initial_reset:
            self.reset_envs_and_episodes(explore)
        callbacks = {
            w: self._episode_callback_registered(w) for w in ("on_episode_start", "on_episode_step", "on_episode_end")
        }
        episodes = self.ongoing_episodes
        done_episodes: list[SingleAgentEpisode] = []
        ts = 0
        while ts < num_timesteps:
            to_module = self.take_cached_to_module()
            with self.metrics.log_time(RLMODULE_INFERENCE_TIMER):
                if explore:
                    runners = self.config.num_env_runners or 1
                    t = (self.num_env_steps_sampled_lifetime // runners + ts) * runners
                    to_env = self.module.forward_exploration(to_module, t=t)
                else:
                    to_env = self.module.forward_inference(to_module)
            to_env = self.module_to_env(
                rl_module=self.module, batch=to_env, episodes=episodes, explore=explore, shared_data=self.shared_data
            )
            actions = to_env.pop(Columns.ACTIONS)
            actions_for_env = to_env.pop(Columns.ACTIONS_FOR_ENV, actions)
            results = self.try_env_step(actions_for_env)
            if results == ENV_STEP_FAILURE:  # RLlib recreated the envs; this call's steps are discarded
                self.consecutive_env_failures += 1
                self.metrics.log_value("num_env_step_failures_consecutive", self.consecutive_env_failures, reduce="max")
                if self.consecutive_env_failures >= self.config.max_consecutive_env_failures:
                    # Persistent: return nothing; the driver sees the count and ends the run.
                    self.reset_envs_and_episodes(explore)
                    return []
                ts = 0
                self.reset_envs_and_episodes(explore)
                episodes = self.ongoing_episodes
                continue
            self.consecutive_env_failures = 0
            raw_obs, rewards, terminateds, truncateds, infos = results
            x = np.asarray(raw_obs) if filt is None else obs_filter.normalize_batch(filt, np.asarray(raw_obs))
            observations = list(x)
            actions = list(actions) if isinstance(actions, np.ndarray) else unbatch(actions)
            extra = {
                k: list(v) if isinstance(v, np.ndarray) else [v[i] for i in range(self.num_envs)]
                for k, v in to_env.items()
            }
            started: set[int] = set()
            seq_no = self.weights_seq_no
            for i in range(self.num_envs):
                episode = episodes[i]
                if not episode.is_reset:  # sub-env i was reset by this step (next-step autoreset)
                    episode.add_env_reset(observation=observations[i], infos=infos[i])
                    if obs_space is not None:
                        episode.observation_space = obs_space
                    started.add(i)
                    continue
                ts += 1
                outputs = {k: v[i] for k, v in extra.items()}
                outputs[WEIGHTS_SEQ_NO] = seq_no
                episode.add_env_step(
                    observation=observations[i],
                    action=actions[i],
                    reward=rewards[i],
                    infos=infos[i],
                    terminated=terminateds[i],
                    truncated=truncateds[i],
                    extra_model_outputs=outputs,
                )
            self.cache_to_module({Columns.OBS: torch.from_numpy(x.astype(np.float32, copy=False))})
            for i in range(self.num_envs):
                if i in started:
                    if callbacks["on_episode_start"]:
                        self._make_on_episode_callback("on_episode_start", i, episodes)
                elif callbacks["on_episode_step"]:
                    self._make_on_episode_callback("on_episode_step", i, episodes)
                if episodes[i].is_done:
                    if callbacks["on_episode_end"]:
                        self._make_on_episode_callback("on_episode_end", i, episodes)
                    done_episodes.append(episodes[i].to_numpy() if self.episodes_to_numpy else episodes[i])
                    self.new_episode(i, episodes)
        return self._finish_sample(done_episodes, ts)

    def _finish_sample(self, done_episodes: list[SingleAgentEpisode], ts: int) -> list[SingleAgentEpisode]:
        """The end of RLlib's ``_sample`` for ``num_timesteps``: cut the ongoing episodes (their chunks
        are returned, the continuations go on sampling) and count the steps."""
        ongoing_episodes = self.ongoing_episodes
        continuations = [e.cut(len_lookback_buffer=self.config.episode_lookback_horizon) for e in ongoing_episodes]
        chunks = [e for e in ongoing_episodes if e.t != 0]
        for chunk in chunks:
            chunk.validate()
        self.record_sampled(done_episodes, chunks, ts)
        self.ongoing_episodes = continuations
        return done_episodes + [e.to_numpy() if self.episodes_to_numpy else e for e in chunks]
