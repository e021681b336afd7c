"""Spider-v0: spaces, determinism, reward decomposition, termination, walking, rendering."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the envs)
from envs.spider import OBS_SIZE, SpiderEnv


def test_passes_gymnasium_env_checker():
    check_env(SpiderEnv(), skip_render_check=True)


def test_spaces_and_dtypes():
    env = gym.make("Spider-v0")
    assert env.action_space.shape == (18,)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    assert env.observation_space.shape == (OBS_SIZE,) and OBS_SIZE >= 200
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    for _ in range(50):
        obs, *_ = env.step(env.action_space.sample())
        assert obs.dtype == np.float32 and env.observation_space.contains(obs)


def test_reset_is_deterministic_under_seed():
    a, b = gym.make("Spider-v0"), gym.make("Spider-v0")
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    np.testing.assert_array_equal(oa, ob)
    actions = np.random.default_rng(0).uniform(-1, 1, (100, 18))
    for act in actions:
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra[0], rb[0])
        assert ra[1] == rb[1]
    oc, _ = a.reset(seed=8)
    assert not np.array_equal(oa, oc)


def test_reward_terms_sum_to_reward():
    env = gym.make("Spider-v0", ctrl_cost_weight=0.3, contact_cost_weight=0.01)
    env.reset(seed=1)
    for _ in range(200):
        _, reward, _, _, info = env.step(env.action_space.sample())
        terms = info["reward_terms"]
        assert set(terms) == {"forward", "healthy", "ctrl", "contact"}
        assert reward == pytest.approx(sum(terms.values()), abs=1e-9)
    assert terms["ctrl"] < 0 and terms["healthy"] == 1.0


def test_contact_forces_are_observed_when_standing():
    env = SpiderEnv()
    env.reset(seed=0)
    for _ in range(100):
        obs, *_ = env.step(np.zeros(18))
    assert np.abs(obs[179:293]).sum() > 0.5  # feet touch the floor
    assert 0.25 < obs[0] < 0.4  # the neutral pose stands


def test_random_policy_does_not_explode():
    env = SpiderEnv(max_episode_steps=1000)
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(1000):
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 18))
        assert np.isfinite(obs).all() and np.isfinite(reward)
        assert np.abs(env.data.qvel).max() < 50
        if terminated or truncated:
            break
    assert truncated and not terminated


def test_terminates_when_fallen_or_flipped():
    env = SpiderEnv()
    env.reset(seed=0)
    env.data.qpos[2] = 0.1  # torso on the floor
    assert env.step(np.zeros(18))[2]
    env.reset(seed=0)
    env.data.qpos[2] = 0.5
    env.data.qpos[3:7] = [0.0, 1.0, 0.0, 0.0]  # upside down
    assert env.step(np.zeros(18))[2]


def test_truncates_at_max_episode_steps():
    env = gym.make("Spider-v0", max_episode_steps=25)
    env.reset(seed=0)
    for t in range(25):
        _, _, terminated, truncated, _ = env.step(np.zeros(18))
        assert not terminated
        assert truncated == (t == 24)


def test_tripod_gait_walks_forward():
    """An open-loop alternating-tripod gait moves the spider forward: the model can walk."""
    env = SpiderEnv()
    env.reset(seed=0)
    phi = np.radians(30 + 60 * np.arange(6))
    side, tripod = np.sign(np.sin(phi)), np.pi * (np.arange(6) % 2)
    steps = 1000
    for t in range(steps):
        phase = 2 * np.pi * 2.5 * t * env.dt + tripod
        action = np.stack([-np.sin(phase) * side, np.maximum(0, np.cos(phase)), np.zeros(6)], axis=1)
        _, _, terminated, _, info = env.step(action.ravel())
        assert not terminated
    assert info["x_position"] / (steps * env.dt) > 0.8  # m/s


def test_bad_config_key_names_the_key():
    with pytest.raises(ValueError, match="unknown env_config key 'helthy_reward'.*healthy_reward"):
        gym.make("Spider-v0", helthy_reward=2.0)


def test_renders_offscreen():
    env = gym.make("Spider-v0", render_mode="rgb_array", render_width=64, render_height=48)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8 and frame.std() > 5
    env.close()
