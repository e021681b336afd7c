"""Driving-v0: spaces, determinism, reward decomposition, scenarios, termination, speed."""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the envs)
from envs.driving import DEFAULT_REWARD_WEIGHTS, DrivingEnv, Pedestrian, StalledVehicle
from envs.driving_road import LANE_WIDTH


@pytest.mark.parametrize("config", [{}, {"camera": True, "discrete_controls": True}])
def test_passes_gymnasium_env_checker(config):
    check_env(DrivingEnv(**config), skip_render_check=True)


def test_camera_without_lidar():
    env = gym.make("Driving-v0", camera=True, camera_size=16, lidar=False)
    assert set(env.observation_space.spaces) == {"camera", "ego"}
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs) and set(obs) == {"camera", "ego"}


def test_spaces_default_and_with_camera_and_signals():
    env = gym.make("Driving-v0")
    assert set(env.observation_space.spaces) == {"lidar", "ego"}
    assert env.action_space.shape == (3,)
    env = gym.make("Driving-v0", camera=True, camera_size=32, camera_stack=3, discrete_controls=True, lidar_beams=16)
    assert env.observation_space["camera"].shape == (3, 32, 32)
    assert env.observation_space["lidar"].shape == (16, 2)
    assert set(env.action_space.spaces) == {"controls", "turn_signal"}
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        assert env.observation_space.contains(obs)
        assert all(v.dtype == np.float32 for v in obs.values())
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()


def _rollout(env, seed, steps=60):
    obs, info = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs["lidar"].copy(), info["scenario"]]
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        out += [obs["lidar"].copy(), obs["ego"].copy(), reward]
        if terminated or truncated:
            break
    return out


def test_reset_is_deterministic_under_seed():
    a, b = _rollout(gym.make("Driving-v0"), 11), _rollout(gym.make("Driving-v0"), 11)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y
    c = _rollout(gym.make("Driving-v0"), 12)
    assert a[1] != c[1]  # another seed draws another scenario


def test_scenarios_are_procedural():
    env = DrivingEnv()
    seen = [env.reset(seed=s)[1]["scenario"] for s in range(20)]
    keys = ("lanes_count", "speed_limit", "friction", "sensor_noise", "traffic_density", "traffic")
    for key in (*keys, "stalled_vehicles", "pedestrians"):
        assert len({round(float(sc[key]), 6) for sc in seen}) > 1, key
    assert {sc["lanes_count"] for sc in seen} <= {2, 3, 4}
    env = DrivingEnv(lanes_count=3, speed_limit=25.0, stalled_vehicles=2, pedestrians=1)
    sc = env.reset(seed=0)[1]["scenario"]
    assert sc["lanes_count"] == 3 and sc["speed_limit"] == 25.0
    kinds = [type(o) for o in env.road.objects]
    assert kinds.count(StalledVehicle) == 2 and kinds.count(Pedestrian) == 1


def test_reward_terms_sum_to_reward_and_use_weights():
    weights = {**DEFAULT_REWARD_WEIGHTS, "progress": 2.0, "jerk": 0.5}
    env = gym.make("Driving-v0", reward_weights=weights, discrete_controls=True)
    env.reset(seed=2)
    for _ in range(100):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        terms = info["reward_terms"]
        assert set(terms) == set(DEFAULT_REWARD_WEIGHTS)
        assert reward == pytest.approx(sum(terms.values()), abs=1e-9)
        if terminated or truncated:
            env.reset()
    assert terms["jerk"] <= 0


def test_pedestrians_cross_the_road():
    env = DrivingEnv(pedestrians=1, stalled_vehicles=0, traffic_density=0.0)
    env.reset(seed=0)
    ped = next(o for o in env.road.objects if isinstance(o, Pedestrian))
    y0 = ped.position[1]
    for _ in range(20):
        env.step(np.array([0.0, 0.0, 1.0]))
    assert abs(ped.position[1] - y0) > 1.0


def test_collision_terminates_with_large_penalty_and_says_what_was_hit():
    env = DrivingEnv(traffic_density=0.0, stalled_vehicles=0, pedestrians=0, lanes_count=2, speed_limit=30.0)
    env.reset(seed=0)
    ego = env.vehicle
    env.road.objects.append(StalledVehicle(env.road, ego.position + np.array([15.0, 0.0]), 0.0, 0.0))
    for _ in range(50):
        _, reward, terminated, _, info = env.step(np.array([0.0, 1.0, 0.0]))
        assert info["hit"] is None or terminated
        if terminated:
            break
    assert terminated and info["crashed"] and info["hit"] == "stalled car/front"
    assert info["reward_terms"]["collision"] == -DEFAULT_REWARD_WEIGHTS["collision"]


def test_leaving_the_road_is_penalised_then_terminal():
    env = DrivingEnv(traffic_density=0.0, stalled_vehicles=0, pedestrians=0)
    env.reset(seed=1)
    penalised = False
    for _ in range(200):
        _, _, terminated, _, info = env.step(np.array([1.0, 0.3, 0.0]))
        penalised |= info["reward_terms"]["offroad"] < 0
        if terminated:
            break
    assert penalised and terminated and not info["crashed"]
    assert info["reward_terms"]["road_departure"] == -DEFAULT_REWARD_WEIGHTS["road_departure"]


def test_headway_costs_closing_in_on_the_leader_and_nothing_on_an_empty_lane():
    weights = {"headway": 1.0}
    env = DrivingEnv(
        traffic_density=0.0, stalled_vehicles=0, pedestrians=0, lanes_count=2, speed_limit=30.0, reward_weights=weights
    )
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.0, 0.0, 0.0]))
    assert info["reward_terms"]["headway"] == 0.0
    ego = env.vehicle
    env.road.objects.append(StalledVehicle(env.road, ego.position + np.array([15.0, 0.0]), 0.0, 0.0))
    _, _, _, _, info = env.step(np.array([0.0, 0.0, 0.0]))
    gap = env.road.objects[-1].position[0] - ego.position[0] - ego.LENGTH  # both 5 m long
    expected = -max(0.0, 1.0 - gap / ego.speed)
    assert expected < -0.1 and info["reward_terms"]["headway"] == pytest.approx(expected)


def rss_distance(v: float, v_front: float, mu: float, env: DrivingEnv, ego_braking: float = 1.0) -> float:
    """RSS's safe longitudinal distance, written out independently of the env's helper: the leader brakes
    at the road's limit, the ego at ``ego_braking`` of it."""
    rho, a, b = 0.5, mu * env.cfg["max_acceleration"], mu * env.cfg["max_braking"]
    return max(0.0, v * rho + a * rho**2 / 2 + (v + rho * a) ** 2 / (2 * ego_braking * b) - v_front**2 / (2 * b))


@pytest.mark.parametrize("friction", [0.5, 1.0])
def test_safe_distance_costs_a_gap_below_the_rss_distance_and_grows_as_grip_falls(friction):
    env = DrivingEnv(traffic_density=0.0, stalled_vehicles=0, pedestrians=0, lanes_count=2, friction=friction)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.0, 0.0, 0.0]))
    assert info["reward_terms"]["safe_distance"] == 0.0  # nobody ahead
    ego = env.vehicle
    env.road.objects.append(StalledVehicle(env.road, ego.position + np.array([40.0, 0.0]), 0.0, 0.0))
    _, _, _, _, info = env.step(np.array([0.0, 0.0, 0.0]))
    gap = env.road.objects[-1].position[0] - ego.position[0] - ego.LENGTH
    expected = -max(0.0, 1.0 - gap / rss_distance(ego.speed, 0.0, friction, env))
    assert expected < 0.0 and info["reward_terms"]["safe_distance"] == pytest.approx(expected)
    assert env.observation_space.contains(env._observe()) and env._observe()["ego"][5] == pytest.approx(friction)


def test_safe_distance_is_free_behind_a_leader_at_the_same_speed_beyond_the_response_gap():
    env = DrivingEnv(traffic_density=0.0, stalled_vehicles=0, pedestrians=0, lanes_count=2, friction=1.0)
    env.reset(seed=0)
    ego = env.vehicle
    need = rss_distance(ego.speed, ego.speed, 1.0, env)
    assert need < ego.speed  # under a 1 s headway: following at the same speed is cheap
    leader = StalledVehicle(env.road, ego.position + np.array([need + 10.0, 0.0]), 0.0, ego.speed)
    env.road.objects.append(leader)
    gap, rss = env._rss_distance()
    assert rss == pytest.approx(need) and gap > rss


@pytest.mark.parametrize("v_front", [0.0, 1.0])  # a stalled car; a leader at the ego's speed (× ego.speed)
def test_rss_ego_braking_lengthens_the_safe_distance_by_the_ego_braking_less_than_the_leader(v_front):
    by_braking = {
        f: DrivingEnv(traffic_density=0.0, stalled_vehicles=0, pedestrians=0, friction=0.8, rss_ego_braking=f)
        for f in (1.0, 0.7)
    }
    need = {}
    for f, env in by_braking.items():
        env.reset(seed=0)
        ego = env.vehicle
        leader = StalledVehicle(env.road, ego.position + np.array([120.0, 0.0]), 0.0, v_front * ego.speed)
        env.road.objects.append(leader)
        need[f] = env._rss_distance()[1]
        assert need[f] == pytest.approx(rss_distance(ego.speed, v_front * ego.speed, 0.8, env, f))
    assert need[0.7] > need[1.0] * (1.4 if v_front else 1.2)
    with pytest.raises(ValueError, match="rss_ego_braking"):
        DrivingEnv(rss_ego_braking=0.0)


def test_safe_distance_sees_the_leader_of_the_lane_the_ego_is_moving_into():
    env = DrivingEnv(traffic_density=0.0, stalled_vehicles=0, pedestrians=0, lanes_count=2, friction=1.0)
    env.reset(seed=0)
    ego = env.vehicle
    ego.position = np.array([ego.position[0], 1.9])  # lane 0 (centred at y = 0) by rounding, 1.9 m towards lane 1
    stalled = StalledVehicle(env.road, np.array([ego.position[0] + 30.0, 4.0]), 0.0, 0.0)  # lane 1's centre
    env.road.objects.append(stalled)
    gap, rss = env._rss_distance()
    assert gap == pytest.approx(30.0 - ego.LENGTH) and rss > gap  # 2.1 m off the ego's line: in its path
    ego.position = np.array([ego.position[0], -1.2])  # 5.2 m away, beyond half a lane + 1 m
    assert env._rss_distance() == (float("inf"), 0.0)


def test_side_clearance_costs_squeezing_past_an_object_and_nothing_for_a_pass_in_the_next_lane():
    env = DrivingEnv(
        traffic_density=0.0, stalled_vehicles=0, pedestrians=0, lanes_count=2, reward_weights={"side_clearance": 1.0}
    )
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.0, 0.0, 0.0]))
    assert info["reward_terms"]["side_clearance"] == 0.0  # nobody beside
    ego = env.vehicle
    x, y = float(ego.position[0]), float(ego.position[1])
    beside = StalledVehicle(env.road, np.array([x + 1.0, y + 4.0]), 0.0, 0.0)  # the next lane's centre
    env.road.objects.append(beside)
    assert env._side_gap() == pytest.approx(2.0)  # 4 m between centres, two cars 2 m wide
    assert env._reward_terms(x, 0.0, 0.0, 0, env.dt)["side_clearance"] == 0.0
    beside.position = np.array([x - 2.0, y + 2.6])  # 0.6 m side to side
    assert env._reward_terms(x, 0.0, 0.0, 0, env.dt)["side_clearance"] == pytest.approx(-(1.0 - 0.6 / 1.0))
    beside.position = np.array([x + 6.0, y + 2.6])  # ahead of the ego's nose: not beside
    assert env._side_gap() == float("inf")


def test_stalled_vehicles_start_beyond_the_braking_distance():
    for seed in range(30):
        env = DrivingEnv(stalled_vehicles=2, friction=(0.5, 0.6), speed_limit=35.0)
        env.reset(seed=seed)
        ego = env.vehicle
        braking = ego.speed**2 / (2 * env.friction * env.cfg["max_braking"])
        for car in (o for o in env.road.objects if isinstance(o, StalledVehicle)):
            assert car.position[0] - ego.position[0] >= braking + 30.0


def test_arrival_terminates():
    env = DrivingEnv(traffic_density=0.0, stalled_vehicles=0, pedestrians=0, destination_m=60.0)
    env.reset(seed=0)
    for _ in range(100):
        _, _, terminated, _, info = env.step(np.array([0.0, 1.0, 0.0]))
        if terminated:
            break
    assert info["arrived"] and info["reward_terms"]["arrival"] > 0


def test_unsignalled_lane_change_is_penalised_only_without_signal():
    def change_lane(signal: int) -> float:
        env = DrivingEnv(
            discrete_controls=True,
            traffic_density=0.0,
            stalled_vehicles=0,
            pedestrians=0,
            lanes_count=4,
            speed_limit=20.0,
        )
        env.reset(seed=0)
        env.vehicle.position[1] = 4.0  # lane 1 of 0..3
        env.ego_lane = 1
        total = 0.0
        for _ in range(40):
            _, _, _, _, info = env.step({"controls": np.array([0.5, 0.3, 0.0]), "turn_signal": signal})
            total += info["reward_terms"]["unsignalled_lane_change"]
        return total

    assert change_lane(signal=1) < 0  # no signal, steering right: penalised
    assert change_lane(signal=2) == 0  # right signal: fine


def test_bad_config_keys_name_the_key():
    with pytest.raises(ValueError, match="unknown env_config key 'lane_count'"):
        gym.make("Driving-v0", lane_count=3)
    with pytest.raises(ValueError, match="reward_weights.*unknown env_config key 'colision'"):
        gym.make("Driving-v0", reward_weights={"colision": 1.0})
    with pytest.raises(ValueError, match="'friction'.*out of range"):
        gym.make("Driving-v0", friction=(0.5, 9.0))


def test_default_config_steps_fast():
    env = gym.make("Driving-v0")
    env.reset(seed=0)
    env.action_space.seed(0)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < 2.0:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        steps += 1
        if terminated or truncated:
            env.reset()
    # bench/env_speed.py measures ~470 steps/s on one core; the goal is 300. Allow for a loaded CI box.
    assert steps / (time.perf_counter() - start) > 150


def test_renders_rgb_array():
    env = gym.make("Driving-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.std() > 1
    env.close()


def test_lidar_crossing_speed_adds_a_third_entry_per_beam():
    env = gym.make("Driving-v0", lidar_crossing_speed=True, lidar_beams=32)
    assert env.observation_space["lidar"].shape == (32, 3)
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        assert env.observation_space.contains(obs)
        obs, *_ = env.step(env.action_space.sample())
    with pytest.raises(ValueError, match="lidar_crossing_speed"):
        gym.make("Driving-v0", lidar_crossing_speed="yes")


def _empty_road(**demand: bool) -> tuple[DrivingEnv, Any]:
    """An empty road at μ = 0.6 without sensor noise, ``ego`` with one demand entry; (env, ego) after a reset."""
    env = DrivingEnv(traffic_density=0.0, stalled_vehicles=0, pedestrians=0, friction=0.6, sensor_noise=0.0, **demand)
    assert env.observation_space["ego"].shape == (10,)
    env.reset(seed=0)
    return env, env.vehicle


def test_braking_demand_is_the_deceleration_to_stop_behind_a_stalled_car_ahead_over_the_roads_limit():
    env, ego = _empty_road(braking_demand=True)
    beside = StalledVehicle(env.road, ego.position + np.array([30.0, 4.0]), 0.0, 0.0)  # the next lane
    env.road.objects.append(beside)
    obs, *_ = env.step(np.zeros(3))
    assert obs["ego"][-1] == 0.0  # nothing in the ego's path
    env.road.objects.append(StalledVehicle(env.road, ego.position + np.array([60.0, 0.0]), 0.0, 0.0))
    obs, *_ = env.step(np.zeros(3))
    gap = env.road.objects[-1].position[0] - ego.position[0] - ego.LENGTH  # both 5 m long
    need = ego.speed**2 / (2.0 * (gap - 1.0)) / (0.6 * env.cfg["max_braking"])  # the feature keeps 1 m
    assert 0.5 < need < 2.0 and obs["ego"][-1] == pytest.approx(need, rel=1e-3)
    assert env.observation_space.contains(obs)


def test_the_demands_and_the_emergency_brake_come_from_the_radar_with_or_without_the_lidar():
    def full_throttle_at_a_stalled_car(**sensors: Any) -> tuple[list[float], list[bool]]:
        env = DrivingEnv(
            traffic_density=0.0,
            stalled_vehicles=0,
            pedestrians=0,
            friction=0.6,
            sensor_noise=0.0,
            braking_demand=True,
            emergency_braking=0.7,
            **sensors,
        )
        env.reset(seed=0)
        env.road.objects.append(StalledVehicle(env.road, env.vehicle.position + np.array([80.0, 0.0]), 0.0, 0.0))
        demands, brakes = [], []
        for _ in range(30):
            obs, _, _, _, info = env.step(np.array([0.0, 1.0, 0.0]))
            demands.append(float(obs["ego"][-1]))
            brakes.append(info["emergency_braking"])
        return demands, brakes

    with_lidar = full_throttle_at_a_stalled_car()
    assert max(with_lidar[0]) > 0.7 and any(with_lidar[1])
    assert full_throttle_at_a_stalled_car(lidar=False, camera=True, camera_size=16) == with_lidar


# at 2.2 m/s on μ = 1 the braking demand, whose gap is at least 0.5 m, stays below θ = 0.7 however close
@pytest.mark.parametrize(("speed", "gap"), [(0.5, 0.5), (2.2, 1.0)])
def test_emergency_braking_holds_a_creeping_ego_behind_an_object_within_a_metre(speed: float, gap: float):
    env = DrivingEnv(
        traffic_density=0.0, stalled_vehicles=0, pedestrians=0, friction=1.0, sensor_noise=0.0, emergency_braking=0.7
    )
    env.reset(seed=0)
    ego = env.vehicle
    ego.speed = speed
    car = StalledVehicle(env.road, ego.position + np.array([ego.LENGTH + gap, 0.0]), 0.0, 0.0)
    env.road.objects.append(car)
    env.step(np.zeros(3))  # a scan with the car in it
    for _ in range(20):
        _, _, terminated, _, info = env.step(np.array([0.0, 1.0, 0.0]))
        assert info["emergency_braking"] and not terminated
    assert ego.speed == 0.0
    car.position = ego.position + np.array([ego.LENGTH + 3.0, 0.0])  # 3 m apart: free to move up
    env.step(np.zeros(3))
    _, _, _, _, info = env.step(np.array([0.0, 1.0, 0.0]))
    assert not info["emergency_braking"] and ego.speed > 0.0


def _full_throttle_at_a_stalled_car(**config: Any) -> tuple[list[dict], Any]:
    """Full throttle, no brake, at a stalled car ahead in the ego's lane; the infos until the episode ends."""
    env = DrivingEnv(traffic_density=0.0, stalled_vehicles=0, pedestrians=0, friction=0.6, sensor_noise=0.0, **config)
    env.reset(seed=0)
    ego = env.vehicle
    stop_m = ego.speed**2 / (2.0 * 0.6 * env.cfg["max_braking"])
    env.road.objects.append(StalledVehicle(env.road, ego.position + np.array([2.0 * stop_m + 30.0, 0.0]), 0.0, 0.0))
    infos, done = [], False
    while not done:
        _, _, terminated, truncated, info = env.step(np.array([0.0, 1.0, 0.0]))
        infos.append(info)
        done = terminated or truncated
    return infos, ego


def test_emergency_braking_stops_a_car_driven_at_a_stalled_one_and_holds_it():
    infos, _ = _full_throttle_at_a_stalled_car()
    assert infos[-1]["hit"] == "stalled car/front" and not any(i["emergency_braking"] for i in infos)
    infos, ego = _full_throttle_at_a_stalled_car(emergency_braking=0.5, reward_weights={"emergency_braking": 2.0})
    assert not any(i["crashed"] for i in infos) and infos[-1]["speed"] == 0.0
    assert all(i["reward_terms"]["emergency_braking"] == -2.0 * i["emergency_braking"] for i in infos)
    assert infos[-1]["emergency_braking"]  # held behind the car: the throttle is still full
    with pytest.raises(ValueError, match="emergency_braking"):
        DrivingEnv(emergency_braking=0.0)


def test_emergency_braking_reads_the_path_along_the_road_in_a_lane_change():
    # The heading 0.1 rad toward the next lane, a stalled car down the ego's own lane where stopping takes 0.9 of
    # the limit: off the heading's line by 4 m or more, in the road's path.
    env = DrivingEnv(
        traffic_density=0.0, stalled_vehicles=0, pedestrians=0, friction=1.0, sensor_noise=0.0, emergency_braking=0.7
    )
    env.reset(seed=0)
    ego = env.vehicle
    ego.heading, ego.speed = (0.1 if ego.position[1] < LANE_WIDTH / 2 else -0.1), 25.0
    stop_m = ego.speed**2 / (2.0 * env.cfg["max_braking"])  # 39 m
    env.road.objects.append(StalledVehicle(env.road, ego.position + np.array([stop_m / 0.9 + 8.5, 0.0]), 0.0, 0.0))
    env.step(np.zeros(3))  # a scan with the car in it
    _, _, _, _, info = env.step(np.array([0.0, 1.0, 0.0]))
    assert info["emergency_braking"] and ego.speed < 24.5  # braking at the demand (0.89), not accelerating


def test_crossing_demand_in_ego_sees_a_pedestrian_walking_toward_the_lane():
    env, ego = _empty_road(crossing_demand=True)
    side = 4.0 if ego.position[1] < LANE_WIDTH else -4.0
    toward = -np.pi / 2 if side > 0 else np.pi / 2
    walker = Pedestrian(env.road, ego.position + np.array([ego.speed * 1.5, side]), toward, 1.4)
    env.road.objects.append(walker)
    obs, *_ = env.step(np.zeros(3))
    assert obs["ego"][-1] > 0.2 and env.observation_space.contains(obs)
    walker.heading = -toward  # walking away from the lane
    obs, *_ = env.step(np.zeros(3))
    assert obs["ego"][-1] == 0.0


def _steer_into_a_car_beside(steps: int = 40, **config: Any) -> tuple[list[dict], DrivingEnv]:
    """Full steering toward a car driving beside the ego in the next lane at the ego's speed; the infos."""
    from highway_env.vehicle.kinematics import Vehicle

    env = DrivingEnv(lanes_count=2, traffic_density=0.0, stalled_vehicles=0, pedestrians=0, sensor_noise=0.0, **config)
    env.reset(seed=0)
    ego = env.vehicle
    toward = 1.0 if ego.position[1] < LANE_WIDTH / 2 else -1.0  # +y is the ego's right
    env.road.vehicles.append(Vehicle(env.road, ego.position + np.array([0.0, toward * LANE_WIDTH]), 0.0, ego.speed))
    env.step(np.zeros(3))  # the guard's first look
    infos = []
    for _ in range(steps):
        _, _, terminated, _, info = env.step(np.array([toward, 0.3, 0.0]))
        infos.append(info)
        if terminated:
            break
    return infos, env


def test_side_guard_keeps_an_ego_steering_into_a_car_beside_it_off_that_car():
    infos, _ = _steer_into_a_car_beside()
    assert infos[-1]["hit"] == "car/side" and not any(i["side_guard"] for i in infos)
    infos, env = _steer_into_a_car_beside(side_guard=0.5)
    assert not any(i["crashed"] for i in infos) and sum(i["side_guard"] for i in infos) > 10
    assert env._side_gap() > 0.2 and not env._off_road_by()
    toward = 1.0 if env.vehicle.position[1] < LANE_WIDTH / 2 else -1.0
    _, _, _, _, info = env.step(np.array([-toward, 0.3, 0.0]))  # steering away harder is the driver's own
    assert not info["side_guard"]
    with pytest.raises(ValueError, match="side_guard"):
        DrivingEnv(side_guard=0.0)


def _changing_lanes(y: float, heading: float, **config: Any) -> DrivingEnv:
    """An empty 3-lane road at μ = 0.99 without sensor noise, the ego at ``y`` and ``heading`` at 21 m/s."""
    env = DrivingEnv(
        lanes_count=3, traffic_density=0.0, stalled_vehicles=0, pedestrians=0, friction=0.99, sensor_noise=0.0, **config
    )
    env.reset(seed=0)
    env.vehicle.position[1], env.vehicle.heading, env.vehicle.speed = y, heading, 21.0
    return env


@pytest.mark.parametrize(
    ("y", "heading", "offset"),
    [
        (0.05, 0.1, LANE_WIDTH - 0.05),  # setting off to the right: the next lane's centre
        (4.5, -0.1, -0.5),  # drifting back left to its own lane's centre
        (8.2, 0.1, -0.2),  # the rightmost lane has none beyond it
        (0.05, 0.02, 0.0),  # 0.4 m/s sideways: a wobble, no lane change
    ],
)
def test_the_target_lane_is_the_next_lane_centre_the_sideways_motion_heads_for(y, heading, offset):
    assert _changing_lanes(y, heading)._target_lane_offset() == pytest.approx(offset, abs=1e-9)


def test_the_emergency_brake_stops_a_lane_change_into_a_pedestrian_walking_into_that_lane():
    # A held-out crash of the shipped policy: mid lane change the ego moved sideways faster than a pedestrian
    # walking after it into the target lane, so along the heading and the road it seemed to draw away.
    env = _changing_lanes(2.65, 0.15, emergency_braking=0.7, crossing_demand=True)
    env.road.objects.append(Pedestrian(env.road, env.vehicle.position + np.array([33.0, -2.2]), np.pi / 2, 1.5))
    obs, *_ = env.step(np.array([0.0, 0.5, 0.0]))
    assert env.demand > 0.7 and obs["ego"][-1] > 0.7  # the crossing demand along that lane
    _, _, _, _, info = env.step(np.array([0.0, 0.5, 0.0]))
    assert info["emergency_braking"]


@pytest.mark.parametrize(
    ("y", "heading", "offset"),
    [
        (LANE_WIDTH + 0.37, 0.15, -0.37),  # overshooting lane 1's centre on the way to lane 2: still lane 1's
        (1.5 * LANE_WIDTH + 0.1, 0.15, LANE_WIDTH / 2 - 0.1),  # past halfway: lane 2's
        (2 * LANE_WIDTH + 1.0, 0.0, -1.0),  # beyond the rightmost lane's centre: that lane's
    ],
)
def test_the_own_lane_is_the_nearest_lane_centre(y, heading, offset):
    assert _changing_lanes(y, heading)._own_lane_offset() == pytest.approx(offset, abs=1e-9)


@pytest.mark.parametrize("own_lane", [True, False])
def test_the_emergency_brake_stops_a_lane_change_past_a_pedestrian_walking_into_the_lane_it_leaves(
    own_lane: bool, monkeypatch: pytest.MonkeyPatch
):
    # A validation crash of the shipped policy: it moved on past its lane's centre toward the next lane faster
    # than a pedestrian walked after it into the lane it was leaving; along the heading, the road and the next
    # lane the pedestrian drew away. Read along its own lane, held in place, it walks into the ego's path.
    env = _changing_lanes(4.37, 0.15, emergency_braking=0.7, crossing_demand=True)
    if not own_lane:
        monkeypatch.setattr(env, "_own_lane_offset", lambda: 0.0)
    env.road.objects.append(Pedestrian(env.road, env.vehicle.position + np.array([20.0, -3.0]), np.pi / 2, 1.0))
    obs, *_ = env.step(np.array([0.0, 0.5, 0.0]))
    assert (env.demand > 0.7 and obs["ego"][-1] > 0.7) == own_lane
