"""``FiniteEnvOutputs``: a vector-env wrapper that keeps NaN and ±inf from the simulator out of training.

A flaky simulator now and then returns a non-finite observation or reward. One such value reaching the
observation filter, the value targets or the loss would poison the run for good, so the runner checks
every vector step: each non-finite entry of an observation (any Box leaf of a Dict/Tuple space) or a
reward is replaced by 0, and the steps so repaired are counted (``num_env_steps_non_finite``, reported
with the runner's metrics). The learner has guards of its own (a non-finite batch or gradient skips its
update); this one keeps the episode going with a finite value in its place.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import VectorWrapper


def _repair(x: Any, bad: np.ndarray) -> Any:
    """``x`` (an array [n_envs, ...] or a dict/tuple of them) with non-finite entries set to 0; marks the
    sub-envs that had one in ``bad``."""
    if isinstance(x, dict):
        return {k: _repair(v, bad) for k, v in x.items()}
    if isinstance(x, tuple):
        return tuple(_repair(v, bad) for v in x)
    a = np.asarray(x)
    if a.dtype.kind != "f":
        return x
    finite = np.isfinite(a)
    if finite.all():
        return x
    bad |= ~finite.reshape(len(a), -1).all(axis=1)
    return np.where(finite, a, 0).astype(a.dtype)


class FiniteEnvOutputs(VectorWrapper):
    """Non-finite observation and reward entries → 0, counted in ``num_non_finite_steps``."""

    def __init__(self, env: Any) -> None:
        super().__init__(env)
        self.num_non_finite_steps = 0

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, Any]:
        obs, rewards, terminateds, truncateds, infos = self.env.step(actions)
        bad = np.zeros(self.num_envs, dtype=bool)
        obs = _repair(obs, bad)
        rewards = _repair(np.asarray(rewards, dtype=np.float64), bad)
        self.num_non_finite_steps += int(bad.sum())
        return obs, rewards, terminateds, truncateds, infos

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None) -> tuple[Any, Any]:
        obs, infos = self.env.reset(seed=seed, options=options)
        bad = np.zeros(self.num_envs, dtype=bool)
        obs = _repair(obs, bad)
        self.num_non_finite_steps += int(bad.sum())
        return obs, infos
