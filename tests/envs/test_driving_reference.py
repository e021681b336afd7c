"""The IDM/MOBIL reference driver on Driving-v0: safe and lawful where that is easy, signals before
every lane change, yields to hazards."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers Driving-v0)
from envs.driving_reference import SIGNAL_S, IdmMobilDriver

EASY = {"lanes_count": 2, "traffic_density": 0.3, "stalled_vehicles": 0, "pedestrians": 0, "duration_s": 20.0}
HAZARDS = {"stalled_vehicles": 2, "pedestrians": 1, "duration_s": 30.0}


def _drive(env_config: dict, episodes: int) -> dict:
    env = gym.make("Driving-v0", discrete_controls=True, **env_config)
    driver = IdmMobilDriver(env.unwrapped)
    out = {"crashes": 0, "changes": 0, "signalled": 0, "max_speed_fraction": 0.0, "unsignalled": 0, "distance": []}
    for seed in range(episodes):
        env.reset(seed=seed)
        driver.reset()
        lane, signal_steps, done = None, 0, False
        while not done:
            action = driver.act()
            signal = action["turn_signal"] - 1
            _, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            if lane is not None and info["lane"] != lane:
                out["changes"] += 1
                held = signal_steps * env.unwrapped.dt >= SIGNAL_S - 1e-9
                out["signalled"] += int(held and signal == np.sign(info["lane"] - lane))
            signal_steps = signal_steps + 1 if signal else 0
            lane = info["lane"]
            out["max_speed_fraction"] = max(out["max_speed_fraction"], info["speed"] / info["speed_limit"])
            out["unsignalled"] += int(info["unsignalled_lane_change"])
        out["crashes"] += int(info["crashed"])
        out["distance"].append(info["distance"])
    env.close()
    return out


def test_easy_roads_are_driven_safely_within_the_limit_signalling_every_change():
    """2 lanes, light traffic, no stalled cars: < 1 % of 50 episodes collide (none), the speed never
    exceeds the limit, and every lane change had its signal on for SIGNAL_S before it."""
    run = _drive(EASY, episodes=50)
    assert run["crashes"] == 0
    assert run["max_speed_fraction"] <= 1.0 + 1e-6
    assert run["changes"] > 0 and run["signalled"] == run["changes"] and run["unsignalled"] == 0
    assert np.mean(run["distance"]) > 0.8 * 20.0 * 20.0  # moving: ≥ 80 % of the lowest limit (20 m/s)


def test_stalled_cars_and_pedestrians_are_passed_or_yielded_to():
    run = _drive(HAZARDS, episodes=20)
    assert run["crashes"] == 0
    assert run["signalled"] == run["changes"] > 0
    assert np.mean(run["distance"]) > 300.0  # it gets past the stalled cars


def test_only_driving_is_driven():
    with pytest.raises(ValueError, match="Driving-v0 only"):
        IdmMobilDriver(gym.make("CartPole-v1").unwrapped)
