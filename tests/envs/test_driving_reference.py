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


@pytest.mark.parametrize("headway", [1.5, 1.0])
def test_the_teacher_labels_are_the_stateless_drivers_actions_with_throttle_and_brake_unclipped(headway: float):
    """``teacher="idm"``: every reset and non-final step's info holds what the stateless driver (with IDM's
    time headway at ``teacher_time_headway``) would do in the new state; acting on the labels (clipped to
    the action space) drives exactly as that driver itself does, and the unclipped throttle or brake is
    negative while the other pedal is in use."""
    kw = {**HAZARDS, "duration_s": 10.0}
    env = gym.make("Driving-v0", **kw)
    labelled = gym.make("Driving-v0", teacher="idm", teacher_time_headway=headway, **kw)
    driver = IdmMobilDriver(env.unwrapped, stateless=True, time_headway=headway)
    env.reset(seed=3)
    driver.reset()
    _, info = labelled.reset(seed=3)
    low, high = labelled.action_space.low, labelled.action_space.high
    done, steps, both_pedals = False, 0, 0
    while not done:
        label = info["teacher_action"]
        action = driver.act()
        assert np.allclose(np.clip(label, low, high), action, atol=1e-6)
        both_pedals += int(label[1] > 0 and label[2] > 0)
        _, reward, terminated, truncated, info = labelled.step(np.clip(label, low, high))
        _, reward_ref, *_ = env.step(action)
        assert reward == pytest.approx(reward_ref)
        done, steps = terminated or truncated, steps + 1
        assert ("teacher_action" in info) != done  # no label after the last step
    assert steps == 100 and both_pedals == 0


def test_the_stateless_driver_drives_safely_and_its_labels_depend_on_the_state_alone():
    """The teacher's driver has no memory: on hazards it collides in none of 20 episodes, and a fresh
    driver labels every state as the one that drove there."""
    env = gym.make("Driving-v0", **HAZARDS)
    driver, fresh = IdmMobilDriver(env.unwrapped, stateless=True), IdmMobilDriver(env.unwrapped, stateless=True)
    crashes, distance = 0, []
    for seed in range(20):
        env.reset(seed=seed)
        driver.reset()
        done = False
        while not done:
            action = driver.act()
            fresh.reset()
            assert np.array_equal(fresh.act(), action)
            _, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        crashes += int(info["crashed"])
        distance.append(info["distance"])
    assert crashes == 0 and np.mean(distance) > 300.0


def test_the_teacher_setting_is_checked():
    with pytest.raises(ValueError, match="'teacher' = 'mpc'; allowed values"):
        gym.make("Driving-v0", teacher="mpc")
    with pytest.raises(ValueError, match="needs discrete_controls=False"):
        gym.make("Driving-v0", teacher="idm", discrete_controls=True)
    with pytest.raises(ValueError, match="'teacher_time_headway' = 0.1 is out of range"):
        gym.make("Driving-v0", teacher="idm", teacher_time_headway=0.1)
    _, info = gym.make("Driving-v0").reset(seed=0)
    assert "teacher_action" not in info  # off by default
