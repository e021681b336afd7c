"""``BatchMeanStdFilter``: RLlib's ``MeanStdFilter`` connector with one statistics update per env step.

RLlib's connector pushes each sub-env's observation into its running statistics one at a time (two
Welford updates per observation, in Python). This subclass stacks the newest observation of every
episode and merges the whole batch at once with Chan et al.'s parallel update

    n' = n + m,   μ' = μ + (x̄ − μ) m / n',   S' = S + S_x + (x̄ − μ)² n m / n'

(``S`` the sum of squared deviations), which equals the sequential updates, then normalises the batch
with one array operation. The state (``RunningStat`` objects), checkpoints and the driver-side merge
across runners are RLlib's, unchanged. Structured (Dict/Tuple) observations use RLlib's path.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.connectors.env_to_module import MeanStdFilter
from ray.rllib.utils.annotations import override
from ray.rllib.utils.filter import RunningStat
from ray.rllib.utils.numpy import SMALL_NUMBER

from algorithms.rllib_compat import MeanStdFilterInternals


def batch_moments(x: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """``(m, x̄, S_x)`` of the rows of ``x`` ([m, *shape])."""
    mean = x.mean(axis=0)
    return x.shape[0], mean, np.square(x - mean).sum(axis=0)


def push_batch(rs: RunningStat, x: np.ndarray, moments: tuple[int, np.ndarray, np.ndarray] | None = None) -> None:
    """Add the rows of ``x`` ([m, *shape]) to ``rs`` as m sequential ``rs.push`` calls would."""
    m, batch_mean, batch_ssd = moments or batch_moments(x)
    if m == 0:
        return
    n = rs.num_pushes
    total = n + m
    delta = batch_mean - rs.mean_array
    new_mean = rs.mean_array + delta * (m / total)
    new_ssd = rs.sum_sq_diff_array + batch_ssd + delta**2 * (n * m / total)
    # ``push`` adds the same increments to the "delta since last merge" arrays.
    rs.mean_delta_array += new_mean - rs.mean_array
    rs.sum_sq_diff_delta_array += new_ssd - rs.sum_sq_diff_array
    rs.mean_array[...] = new_mean
    rs.sum_sq_diff_array[...] = new_ssd
    rs.num_pushes += m
    rs.num_pushes_delta += m


class BatchMeanStdFilter(MeanStdFilterInternals, MeanStdFilter):
    """Running mean/std observation normalisation, one batched update per env step."""

    def single_filter(self) -> Any:
        """The one ``MeanStdFilter`` of a single-agent, flat-Box observation space, else ``None``."""
        filters = self.agent_filters()
        filt = next(iter(filters.values())) if len(filters) == 1 else None
        return None if filt is None or filt.no_preprocessor or filt.shape is None else filt

    def normalize_batch(self, filt: Any, obs: np.ndarray) -> np.ndarray:
        """Push the rows of ``obs`` ([B, *shape], one newest observation per episode) into ``filt``'s
        statistics (when this filter updates them), then ``clip((x − μ) / (σ + ε), −c, c)`` per row."""
        dtype = obs.dtype
        finite = np.isfinite(obs).reshape(len(obs), -1).all(axis=1)
        if self.updates_stats and finite.any():
            rows = obs if finite.all() else obs[finite]  # a NaN/inf row would poison μ and σ for good
            moments = batch_moments(rows)
            push_batch(filt.running_stats, rows, moments)
            push_batch(filt.buffer, rows, moments)
        x = obs
        if filt.demean:
            x = x - filt.running_stats.mean
        if filt.destd:
            x = x / (filt.running_stats.std + SMALL_NUMBER)
        if filt.clip:
            x = np.clip(x, -filt.clip, filt.clip)
        if not finite.all():
            x = np.nan_to_num(x, nan=0.0, posinf=filt.clip or 0.0, neginf=-(filt.clip or 0.0))
        return x.astype(dtype)

    @override(ConnectorV2)
    def __call__(
        self, *, rl_module, batch: dict[str, Any], episodes: list, explore=None, persistent_data=None, **kwargs
    ) -> Any:
        filt = self.single_filter()  # several agents' filters, or structured spaces: RLlib's path
        sa_episodes = list(self.single_agent_episode_iterator(episodes))
        if filt is None or not sa_episodes:
            return super().__call__(
                rl_module=rl_module,
                batch=batch,
                episodes=episodes,
                explore=explore,
                persistent_data=persistent_data,
                **kwargs,
            )
        obs = np.stack([np.asarray(e.get_observations(indices=-1)) for e in sa_episodes])
        x = self.normalize_batch(filt, obs)
        for e, row in zip(sa_episodes, x, strict=True):
            e.set_observations(at_indices=-1, new_data=row)
            if e.observation_space is not self.observation_space:
                e.observation_space = self.observation_space
        return batch
