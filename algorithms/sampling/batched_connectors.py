"""Connector pieces that handle the env runner's whole vector of sub-envs as one batch.

RLlib's default env-runner pipelines move every sub-env's data item by item: the env-to-module side
gathers each episode's newest observation into per-episode lists and batches them again
(``AddObservationsFromEpisodesToBatch`` … ``BatchIndividualItems``, ``NumpyToTensor``); the
module-to-env side splits the module's batched output into per-episode items, unsquashes each action
and stacks them back (``TensorToNumpy`` … ``NormalizeAndClipActions``, ``ListifyDataForVectorEnv``).
With a single agent and a stateless RLModule (no time axis, no recurrent state) the data stays one
batch, row ``i`` = sub-env ``i``, from the observations to the env's actions, so these two pieces do
the same in a few array operations:

- ``BatchedObservations``: ``obs[i] = episodes[i].observations[-1]``, one ``[B, …]`` tensor;
- ``BatchedActionsToEnv``: tensors → numpy and, for Box leaves ``[low, high]``,

      a_env = clip(low + (a + 1) (high − low) / 2, low, high)      (``normalize_actions``)
      a_env = clip(a, low, high)                                   (``clip_actions``)

  as RLlib's ``unsquash_action`` / ``clip_action``; integer Box leaves are shifted by ``low``.

The output has RLlib's format: ``ACTIONS`` / ``ACTIONS_FOR_ENV`` batched (as ``ListifyDataForVectorEnv``
leaves them) and every other column indexable by sub-env. ``VTracePPOConfig`` swaps them in for
RLlib's default pieces; custom connectors keep RLlib's pipelines.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
import tree
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.core.columns import Columns
from ray.rllib.utils.annotations import override
from ray.rllib.utils.spaces.space_utils import get_base_struct_from_space

# RLlib's default pieces that the batched ones replace, by pipeline.
ENV_TO_MODULE_DEFAULTS = (
    "AddObservationsFromEpisodesToBatch",
    "AddTimeDimToBatchAndZeroPad",
    "AddStatesFromEpisodesToBatch",
    "BatchIndividualItems",
    "NumpyToTensor",
)
MODULE_TO_ENV_DEFAULTS = (
    "TensorToNumpy",
    "UnBatchToIndividualItems",
    "RemoveSingleTsTimeRankFromBatch",
    "NormalizeAndClipActions",
    "ListifyDataForVectorEnv",
)


class BatchedObservations(ConnectorV2):
    """``batch[OBS]``: the newest observation of every episode, stacked into one float tensor."""

    @override(ConnectorV2)
    def __call__(
        self, *, rl_module, batch: dict[str, Any], episodes: list, explore=None, shared_data=None, **kwargs
    ) -> Any:
        if Columns.OBS not in batch:
            obs = np.stack([np.asarray(e.get_observations(-1)) for e in episodes])
            batch[Columns.OBS] = torch.from_numpy(obs.astype(np.float32, copy=False))
        return batch


class _Bounds:
    """A Box leaf's bounds (a plain object, so that ``tree`` treats it as one leaf)."""

    def __init__(self, space: gym.spaces.Box) -> None:
        self.low, self.high = np.asarray(space.low), np.asarray(space.high)
        self.bounded = bool(np.all(space.bounded_below) and np.all(space.bounded_above))


def _bounds(space: gym.Space) -> _Bounds | None:
    return _Bounds(space) if isinstance(space, gym.spaces.Box) else None


def _to_numpy(x: Any) -> Any:
    return x.numpy() if isinstance(x, torch.Tensor) else x


class BatchedActionsToEnv(ConnectorV2):
    """Module output → numpy, plus ``ACTIONS_FOR_ENV`` (unsquashed or clipped) for the whole batch."""

    def __init__(
        self,
        input_observation_space=None,
        input_action_space=None,
        *,
        normalize_actions: bool = True,
        clip_actions: bool = False,
        **kwargs,
    ) -> None:
        self._bounds: Any = None
        super().__init__(input_observation_space, input_action_space, **kwargs)
        self.normalize_actions = normalize_actions
        self.clip_actions = clip_actions

    @override(ConnectorV2)
    def recompute_output_action_space(self, input_observation_space: gym.Space, input_action_space: gym.Space):
        if input_action_space is not None:
            self._bounds = tree.map_structure(_bounds, get_base_struct_from_space(input_action_space))
        return input_action_space

    def _to_env(self, action: np.ndarray, bounds: _Bounds | None) -> np.ndarray:
        if bounds is None:  # Discrete leaves go to the env as sampled
            return action
        low, high = bounds.low, bounds.high
        if not self.normalize_actions:
            return np.clip(action, low, high)
        if not bounds.bounded:  # as RLlib: unbounded Boxes are left alone
            return action
        if low.dtype in (np.float32, np.float64):
            return np.clip(low + (action + 1.0) * (high - low) / 2.0, low, high)
        return low + action if np.issubdtype(low.dtype, np.integer) else action

    @override(ConnectorV2)
    def __call__(
        self, *, rl_module, batch: dict[str, Any], episodes: list, explore=None, shared_data=None, **kwargs
    ) -> Any:
        batch = {
            k: v.numpy() if isinstance(v, torch.Tensor) else tree.map_structure(_to_numpy, v) for k, v in batch.items()
        }
        if self.normalize_actions or self.clip_actions:
            actions, bounds = batch[Columns.ACTIONS], self._bounds
            if bounds is None or isinstance(bounds, _Bounds):  # a single Discrete or Box space
                batch[Columns.ACTIONS_FOR_ENV] = self._to_env(actions, bounds)
            else:
                batch[Columns.ACTIONS_FOR_ENV] = tree.map_structure(self._to_env, actions, bounds)
        return batch
