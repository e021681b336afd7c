"""Driving-v0's traffic: TrafficVehicle drives bit-for-bit as highway-env's IDMVehicle, and faster; MOBIL does
not move a driver into the ego's lane beside the ego."""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
import pytest
from highway_env.vehicle.behavior import IDMVehicle

import envs.driving
from envs.driving import DrivingEnv
from envs.driving_reference import IdmMobilDriver
from envs.driving_road import LANE_WIDTH, Pedestrian
from envs.driving_traffic import TrafficVehicle, _clip

DENSE = {"lanes_count": 3, "traffic_density": 2.0, "duration_s": 40.0}  # many drivers, many lane changes


def test_clip_is_numpys_to_the_bit():
    values = [-0.0, 0.0, 0.5, -1.0, 1.0, 2.0, -2.0, 1e-300, math.inf, -math.inf, math.nan, np.float64(-0.0)]
    for x, (low, high) in itertools.product(values, [(0.0, 1.0), (-1.0, 1.0), (-0.0, 0.0), (0.0, -0.0), (0, 1)]):
        ours, numpys = _clip(x, low, high), float(np.clip(x, low, high))
        same_nan = math.isnan(ours) and math.isnan(numpys)
        assert same_nan or (ours == numpys and math.copysign(1, ours) == math.copysign(1, numpys))


def _trace(seed: int, config: dict) -> tuple[list, int]:
    """Every step's observation, reward and flags, and every driver's state, with the reference driver as
    the ego; and how many lane changes the traffic began."""
    env = DrivingEnv(discrete_controls=True, **config)
    obs, _ = env.reset(seed=seed)
    ego = IdmMobilDriver(env)
    ego.reset()
    trace, changes, done = [obs], 0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(ego.act())
        done = terminated or truncated
        drivers = [v for v in env.road.vehicles if v is not env.vehicle]
        changes += sum(v.lane_index != v.target_lane_index for v in drivers)
        state = [(*v.position, v.heading, v.speed, v.target_lane_index) for v in drivers]
        trace.append((obs, reward, terminated, truncated, state))
    return trace, changes


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    return a == b or (a != a and b != b)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_traffic_trajectories_are_identical_to_highway_envs_idm(seed, monkeypatch):
    ours, changes = _trace(seed, DENSE)
    monkeypatch.setattr(envs.driving, "TrafficVehicle", IDMVehicle)
    stock, _ = _trace(seed, DENSE)
    assert len(ours) > 100 and changes > 0  # long enough, and MOBIL changed lanes
    assert _same(ours, stock)


def test_traffic_acts_faster_than_highway_envs_idm():
    env = DrivingEnv(**DENSE)
    env.reset(seed=0)
    drivers = [v for v in env.road.vehicles if v is not env.vehicle]
    assert drivers and all(type(v) is TrafficVehicle for v in drivers)
    env.road.index_lanes()

    def seconds(act) -> float:
        start = time.perf_counter()
        for _ in range(20):
            for v in drivers:
                act(v)
        return time.perf_counter() - start

    # Interleaved and the best of thirty each, so that a burst of load on the machine (a Ray test in the other
    # pytest worker) slows both alike. Sharing the cores with that worker shrinks the margin, and by different
    # amounts from run to run, so the bound is the claim itself: ours takes less time than the stock driver.
    stock, ours = [], []
    for _ in range(30):
        stock.append(seconds(lambda v: IDMVehicle.act(v)))
        ours.append(seconds(lambda v: v.act()))
    assert min(ours) < min(stock), (min(ours), min(stock))


def _driver_behind_a_pedestrian(ego_ahead_m: float, ego_speed: float) -> tuple[TrafficVehicle, tuple]:
    """A driver at 9 m/s 3 m behind a pedestrian standing in its lane, the ego in the next lane ``ego_ahead_m``
    ahead of it (centre to centre) at ``ego_speed``; the driver and the ego's lane index."""
    env = DrivingEnv(lanes_count=2, traffic_density=0.0, stalled_vehicles=0, pedestrians=0, sensor_noise=0.0)
    env.reset(seed=0)
    ego = env.vehicle
    ego.speed = ego_speed
    other = 1 - ego.lane_index[2]
    at = ego.position + np.array([-ego_ahead_m, (other - ego.lane_index[2]) * LANE_WIDTH])
    driver = TrafficVehicle(env.road, at, 0.0, 9.0, target_speed=25.0)
    env.road.vehicles.append(driver)
    env.road.objects.append(Pedestrian(env.road, at + np.array([3.0, 0.0]), np.pi / 2, 0.0))
    env.road.index_lanes()
    return driver, ego.lane_index


@pytest.mark.parametrize(
    ("ego_ahead_m", "ego_speed", "changes"),
    [
        (1.5, 20.0, False),  # beside, and IDM would brake hard behind it
        (2.9, 30.0, False),  # beside, drawing away fast enough that IDM would not brake
        (40.0, 20.0, True),  # room behind the ego: the change is made
    ],
)
def test_traffic_does_not_change_lanes_into_the_ego_beside_it_as_highway_envs_mobil_does(
    ego_ahead_m: float, ego_speed: float, changes: bool
):
    driver, ego_lane = _driver_behind_a_pedestrian(ego_ahead_m, ego_speed)
    assert IDMVehicle.mobil(driver, ego_lane)  # stock MOBIL checks only the new follower
    assert driver.mobil(ego_lane) is changes
