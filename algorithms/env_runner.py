"""``VectorEnvRunner``: RLlib's ``SingleAgentEnvRunner`` without two per-step costs that do no work.

Sampling is RLlib's (same loop, connectors, episodes, exploration, metrics, fault tolerance); two
things that cost time on every vector step and change nothing are skipped:

- **The info round trip.** gymnasium's ``SyncVectorEnv`` merges the sub-envs' info dicts into one dict
  of arrays (``_add_info``: per key an array plus a ``_key`` mask, recursively for nested dicts), and
  RLlib's runner splits it straight back into one dict per sub-env (``DictInfoToList``), which is what
  its episodes store. ``ListInfoSyncVectorEnv`` keeps the list of per-env dicts as the sub-envs return
  them and ``ListInfos`` hands it over unchanged: ``infos[i]`` is sub-env ``i``'s own info dict.
  On Spider-v0 (nested reward terms) ``DictInfoToList`` alone took ~6 % of the runner's time. Only for the
  plain ``SyncVectorEnv`` with next-step autoreset (RLlib's mode, where every step and reset gives
  exactly one info dict per sub-env); other vector envs keep RLlib's wrapper.
- **Episode callbacks nobody registered.** RLlib builds a keyword dict and dispatches
  ``on_episode_step`` for every sub-env on every step, also when every callback is RLlib's no-op; the
  runner skips a callback only where no callback object overrides it and no callback function is set.

A runner in its own Ray actor process also calls ``gc.freeze()`` once set up: the ~450k objects the
imports and set-up made (torch, Ray, MuJoCo) leave the collector's generations, so a full collection
scans only what sampling made (Spider-v0, 32 envs, measured alone: full collections 1.5 % of the
runner's time before, 0.3 % after).
"""

from __future__ import annotations

import gc
from typing import Any

import numpy as np
import ray
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorWrapper
from gymnasium.wrappers.vector import DictInfoToList
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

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

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        obs, rewards, terminateds, truncateds, infos = self.env.step(actions)
        return obs, rewards, terminateds, truncateds, self._infos(infos)

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None) -> tuple[Any, list[dict[str, Any]]]:
        obs, infos = self.env.reset(seed=seed, options=options)
        return obs, self._infos(infos)


def in_ray_actor() -> bool:
    """Whether this code runs inside a Ray actor (a process of its own), not in a driver."""
    return ray.is_initialized() and ray.get_runtime_context().get_actor_id() is not None


class VectorEnvRunner(SingleAgentEnvRunner):
    """``SingleAgentEnvRunner`` with per-env infos kept as lists and unregistered callbacks skipped."""

    def __init__(self, *, config, **kwargs) -> None:
        super().__init__(config=config, **kwargs)
        if self.worker_index and in_ray_actor():  # a remote runner (index ≥ 1), not the algorithm's local one
            gc.freeze()

    def make_env(self) -> None:
        super().make_env()
        vec = self.env.env if isinstance(self.env, DictInfoToList) else None
        if type(vec) is SyncVectorEnv and vec.autoreset_mode == AutoresetMode.NEXT_STEP:
            # The vector env RLlib built (and passed to ``on_environment_created``) stays the same
            # object; its class becomes the subclass that only overrides ``_add_info``.
            vec.__class__ = ListInfoSyncVectorEnv
            self.env = ListInfos(vec)
        self._episode_callbacks: dict[str, bool] = {}

    def _make_on_episode_callback(self, which: str, idx: int, episodes: list) -> None:
        registered = self._episode_callbacks.get(which)
        if registered is None:
            default = getattr(RLlibCallback, which)
            overridden = any(getattr(type(c), which, default) is not default for c in self._callbacks)
            registered = overridden or bool(getattr(self.config, f"callbacks_{which}"))
            self._episode_callbacks[which] = registered
        if registered:
            super()._make_on_episode_callback(which, idx, episodes)
