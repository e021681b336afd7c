"""A CartPole with a flaky simulator: now and then a NaN observation entry, an infinite reward, or an
exception from ``step()`` (each with its own probability, seeded per env)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class FlakyCartPole(gym.Wrapper):
    def __init__(self, config: dict | None = None) -> None:
        super().__init__(gym.make("CartPole-v1"))
        config = config or {}
        self.nan_obs = config.get("nan_obs", 0.0)
        self.inf_reward = config.get("inf_reward", 0.0)
        self.raise_prob = config.get("raise", 0.0)
        self.rng = np.random.default_rng(config.get("seed"))

    def step(self, action):
        if self.rng.random() < self.raise_prob:
            raise RuntimeError("simulator crashed")
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.rng.random() < self.nan_obs:
            obs = obs.copy()
            obs[self.rng.integers(len(obs))] = np.nan
        if self.rng.random() < self.inf_reward:
            reward = float("inf")
        return obs, reward, terminated, truncated, info


def make(env_config: dict) -> FlakyCartPole:
    """The creator ``drover train --env tests.algorithms.flaky_env:make`` calls (``bench/soak.py``)."""
    return FlakyCartPole(dict(env_config))
