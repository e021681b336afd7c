"""The random state of a sampling process: captured, then restored, the same draws follow."""

from __future__ import annotations

import random

import gymnasium as gym
import numpy as np
import torch

from algorithms.sampling import rng_state


def _draws(envs) -> tuple:
    return (
        random.random(),
        float(np.random.rand()),
        float(torch.rand(1)),
        [float(env.unwrapped.np_random.random()) for env in envs],
    )


def test_restored_state_replays_the_same_draws():
    vec = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")] * 2)
    vec.reset(seed=3)
    envs = rng_state.sub_envs(vec)
    assert len(envs) == 2
    saved = rng_state.capture(envs)
    first = _draws(envs)
    assert _draws(envs) != first  # the streams move on
    assert rng_state.restore(saved, envs)
    assert _draws(envs) == first


def test_a_state_for_other_envs_is_not_applied():
    envs = rng_state.sub_envs(gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")] * 2))
    saved = rng_state.capture(envs[:1])
    assert not rng_state.restore(saved, envs)
    assert not rng_state.restore({**rng_state.capture(envs), "version": 99}, envs)
    assert not rng_state.restore(None, envs)
