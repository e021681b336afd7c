"""Driving-v0's traffic: TrafficVehicle drives bit-for-bit as highway-env's IDMVehicle, and faster."""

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

    # Interleaved and the best of ten each, so that a burst of load on the machine slows both alike.
    stock, ours = [], []
    for _ in range(10):
        stock.append(seconds(lambda v: IDMVehicle.act(v)))
        ours.append(seconds(lambda v: v.act()))
    assert min(ours) < 0.8 * min(stock), (min(ours), min(stock))
