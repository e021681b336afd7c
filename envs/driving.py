"""``Driving-v0``: highway driving with lidar (and optionally a camera), continuous controls and a
weighted multi-objective reward, on highway-env's road, kinematics and IDM/MOBIL traffic.

Scenario (drawn at every reset from the ``*_range``-style config entries; a scalar fixes a value):
lane count, traffic density (``round(density · 3 · lanes)`` other drivers), each driver's
aggressiveness α ∈ [0, 1] (IDM time headway 2.0 − 1.2α s, gap 10 − 3α m, comfort acceleration
(2 + 2α) μ m/s², MOBIL politeness 0.5 (1 − α)), speed limit, road friction μ (scales everyone's
achievable acceleration and braking, and the ego's lateral grip), lidar noise, stalled vehicles
(placed beyond the ego's braking distance from its start speed on that road, plus 30 m, so braking alone
can always avoid one) and pedestrians crossing at walking speed. Drivers left 80 m behind reappear 250–350 m ahead.

Observation (``gymnasium.spaces.Dict``; all float32):
- ``lidar`` ``[beams, 2]`` (unless ``lidar=False``): per beam (beam 0 straight ahead, counter-clockwise)
  the distance to the first object or road edge ÷ ``lidar_range`` ∈ [0, 1], and the closing speed of the
  object hit ÷ 50 m/s ∈ [−1, 1] (> 0: approaching). Distances carry Gaussian noise of std ``sensor_noise`` (relative).
  With ``lidar_crossing_speed=True`` a third entry per beam (``[beams, 3]``): the object's speed across
  the beam ÷ 50 m/s ∈ [−1, 1] (> 0: toward the next beam, counter-clockwise).
- ``ego`` ``[9]`` (``[10]`` with ``discrete_controls``): speed ÷ 40, speed limit ÷ 40, sin and cos of
  the heading relative to the road, lateral offset from the lane centre ÷ 2 m, the road friction μ (a
  traction-control estimate: braking distance scales with 1/μ, so a policy blind to it cannot know how far
  ahead to brake), last steering, throttle, brake (∈ [−1, 1] / [0, 1]), and the last turn signal (−1 left,
  0 none, +1 right); then, read off the car's radar (``envs.driving_sensors.radar``: one line of sight
  per object, with or without the lidar), the braking demand (``braking_demand=True``: the deceleration
  that stops the ego behind the nearest object in its path, braking or not, ÷ the road's limit) and the
  crossing demand (``crossing_demand=True``: the same for objects about to walk or drift into the path,
  read along the heading, along the road, along the lane the ego is nearest (its own, held in place while
  the ego drifts or moves out of it) and, in a lane change (moving sideways faster than
  ``LANE_CHANGE_SPEED``), along the lane it heads for; both in ``envs.driving_sensors``).
- ``camera`` ``[camera_stack, camera_size, camera_size]`` (only with ``camera=True``): the last
  frames of an ego-centred top-down grayscale raster (``envs.driving_sensors.camera``).

Action: ``Box(3)`` = (steering ∈ [−1, 1], throttle ∈ [0, 1], brake ∈ [0, 1]). Steering maps to the
front-wheel angle ``δ = steering · min(max_steering, atan(μ g L / v²))`` (the grip limit keeps the
lateral acceleration below μg); acceleration = μ (throttle · max_acceleration − brake · max_braking),
never below standstill. With ``discrete_controls=True`` the action is ``Dict(controls=Box(3),
turn_signal=Discrete(3))`` with turn_signal 0 = left, 1 = none, 2 = right (+y is right).

Emergency brake (``emergency_braking=θ``, off by default), as a car's AEB acts under its driver: when the
largest of the last radar list's braking and crossing demands (the ones in ``ego``, computed either way)
and the braking demands along the road (the path a lane change straightens into: the same list read with
the road's direction for the heading) and along the lane a lane change heads for is at least θ, the
throttle is cut and the brake is at least min(demand, 1), which stops the ego 1 m short of the object.
Below ``HOLD_SPEED`` it also brakes fully while an object in the path is within that metre and not drawing away
(``envs.driving_sensors.held``): a creeping ego's demand stays low however close it gets (its gap is at
least 0.5 m, so below about √(θ μ b_max) it never reaches θ).
``info["emergency_braking"]`` marks the steps where it overrides the driver (cuts a throttle or raises a
brake), as the ``emergency_braking`` reward term does; ``ego`` shows the controls applied.

Side guard (``side_guard=g`` m, off by default), as a car's blind-spot steering assist: when a vehicle
beside the ego (their lengths overlapping) will be within ``g`` of its side within 1 s, at the current
relative velocities, while that gap closes or is short already (``envs.driving_sensors.side_threats``),
the front-wheel angle is at least the one that steers the ego away from it at 0.5 m/s
(``DrivingEnv._side_guard``; holding its line when both sides are threatened). ``info["side_guard"]``
marks the steps where it overrides the driver; ``ego`` shows the steering applied.

Reward: ``Σ_k w_k · term_k`` over ``reward_weights``, each weighted term in ``info["reward_terms"]``:
``progress`` Δx ÷ (speed limit · dt) (≈ 1 per step at the limit), ``arrival`` 1 on reaching the
destination, ``collision`` −1 (terminal), ``road_departure`` −1 on leaving the road by more than 2 m
(terminal: into the barrier), ``offroad`` −1 per step off the road, ``safe_distance``
−max(0, 1 − gap ÷ d_RSS) with gap the bumper-to-bumper distance to the leader on the ego's line (car,
stalled car or pedestrian within half a lane + 1 m of the ego's centre, also while changing lanes) and
d_RSS the safe longitudinal distance of RSS (Shalev-Shwartz et al. 2017, Def. 1) on this road's friction,
the ego braking at ``rss_ego_braking`` of the road's limit (``DrivingEnv._rss_distance``),
``side_clearance`` −max(0, 1 − g ÷ 1 m) with g the side-to-side gap to the nearest object beside the ego
(their lengths overlap along the road; weight 0 by default),
``headway`` −max(0, 1 − h ÷ 1 s) with h the time headway (gap ÷ own speed, at least 1 m/s; weight 0 by
default), ``speeding`` −max(0, v ÷ limit − 1),
``unsignalled_lane_change`` −1 per lane change without the matching signal (only with
``discrete_controls``), ``emergency_braking`` −1 per step the emergency brake overrides the driver
(weight 0 by default), and the unstable-manoeuvre costs ``jerk`` −(ȧ ÷ 10 m/s³)²,
``steering_rate`` −(δ̇ ÷ 0.5 rad/s)², ``lateral_accel`` −(a_lat ÷ g)².

Weights: a crash (collision or road departure) costs 200, of the order of a whole episode's progress
(800 m at the limit is 230–400 steps of ≈ 1): with 20 (the first weighting) racing and crashing late
scored like driving carefully. The dense part of the same signal is ``safe_distance``, paid while the
gap is shorter than the ego needs to stop behind its leader: a time headway (``headway``, the earlier
default) asks for the same gap behind a stalled car as behind a car at the ego's own speed, and the
trained agents' crashes were mostly into standing objects (docs/benchmarks.md has the breakdown). The
lidar reaches 200 m because stopping from 35 m/s at μ = 0.5 takes 153 m.

Speed/fidelity trade-off: one highway-env physics step per action at ``policy_frequency`` = 10 Hz
(stock highway-env integrates at 15 Hz with 1–5 Hz decisions); at 35 m/s a car moves 3.5 m per
step, less than a car length, so collisions do not tunnel. Collisions are checked for the ego only
(traffic–traffic contacts are not simulated, as in highway-env's ``highway-fast-v0``).

Teacher (``teacher="idm"``, off by default): every reset and non-final step's info also holds
``info["teacher_action"]``, what the IDM/MOBIL reference driver without memory
(``envs.driving_reference``, ``stateless=True``; privileged: it reads the simulator's state) would do in
the new state, throttle and brake unclipped, with IDM's time headway T at ``teacher_time_headway``
(IDM's 1.5 s by default); the policy's observation is unchanged. VTracePPO's
``kickstart_coeff`` trains on it (``algorithms.vtrace_ppo.kickstarting``).

Termination: collision, leaving the road by more than 2 m, or arrival; truncation at ``duration_s``.
A crash's ``info["hit"]`` says what was hit and where (``DrivingEnv._hit``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from envs.config import check_choice, check_range, resolve_config
from envs.driving_road import LANE_WIDTH, Pedestrian, StalledVehicle, StraightNetwork, StraightRoad
from envs.driving_sensors import braking_demand, camera, crossing_demand, held, lidar, radar, side_threats
from envs.driving_traffic import TrafficVehicle

ENV_NAME = "Driving-v0"
GRAVITY = 9.81

DEFAULT_REWARD_WEIGHTS: dict[str, float] = {
    "progress": 1.0,
    "arrival": 10.0,
    "collision": 200.0,
    "road_departure": 200.0,
    "offroad": 2.0,
    "headway": 0.0,
    "safe_distance": 1.0,
    "side_clearance": 0.0,
    "speeding": 2.0,  # > progress's 1.0: above the limit each m/s costs more than it earns
    "unsignalled_lane_change": 0.5,
    "emergency_braking": 0.0,
    "jerk": 0.02,
    "steering_rate": 0.05,
    "lateral_accel": 0.1,
}

DEFAULT_CONFIG: dict[str, Any] = {
    "lanes_count": (2, 4),
    "traffic_density": (0.5, 1.5),
    "aggressiveness": (0.0, 1.0),
    "speed_limit": (20.0, 35.0),
    "friction": (0.5, 1.0),
    "sensor_noise": (0.0, 0.05),
    "stalled_vehicles": (0, 2),
    "pedestrians": (0, 1),
    "destination_m": 800.0,
    "duration_s": 40.0,
    "policy_frequency": 10,
    "lidar": True,
    "lidar_beams": 128,  # 2.8° per beam and sector (envs.driving_sensors)
    "lidar_range": 200.0,
    "lidar_crossing_speed": False,
    "braking_demand": False,
    "crossing_demand": False,
    "emergency_braking": None,
    "side_guard": None,
    "camera": False,
    "camera_size": 64,
    "camera_stack": 4,
    "camera_resolution": 0.75,
    "discrete_controls": False,
    "teacher": None,
    "teacher_time_headway": 1.5,
    "max_steering": 0.3,
    "max_acceleration": 3.0,
    "max_braking": 8.0,
    "rss_ego_braking": 1.0,
    "reward_weights": DEFAULT_REWARD_WEIGHTS,
}

# config key -> (low, high, integer) bounds for each end of a range
_RANGES = {
    "lanes_count": (1, 6, True),
    "traffic_density": (0.0, 5.0, False),
    "aggressiveness": (0.0, 1.0, False),
    "speed_limit": (5.0, 40.0, False),
    "friction": (0.1, 1.5, False),
    "sensor_noise": (0.0, 1.0, False),
    "stalled_vehicles": (0, 10, True),
    "pedestrians": (0, 10, True),
}
EGO_SIZE = 9
TEACHER_ACTION = "teacher_action"  # info key of the teacher's action (``teacher="idm"``)
RSS_RESPONSE_S = 0.5  # ρ: the response time the safe_distance term allows before braking
LANE_CHANGE_SPEED = 1.0  # m/s across the road: above it the demands also read the lane the ego heads for
HOLD_SPEED = 3.0  # m/s: below it the emergency brake also holds the ego behind an object within 1 m
SIDE_GUARD_HORIZON_S = 1.0  # how far ahead the side guard extrapolates the gaps beside the ego
SIDE_GUARD_AWAY_SPEED = 0.5  # m/s: the lateral speed at which it steers the ego away from a threat
SIDE_GUARD_RESPONSE_S = 0.5  # the time it gives the ego to turn to the heading of that speed
SIDE_CLEARANCE_M = 1.0  # the side_clearance term's free gap: passing in the next lane's centre leaves 2 m


def _as_range(key: str, value: Any) -> tuple[float, float]:
    low, high = (value, value) if np.isscalar(value) else tuple(value)
    lo_ok, hi_ok, _ = _RANGES[key]
    check_range(ENV_NAME, key, low, lo_ok, hi_ok)
    check_range(ENV_NAME, key, high, low, hi_ok)
    return low, high


class DrivingEnv(AbstractEnv):
    """See the module docstring for scenario, spaces, reward and termination."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, **config: Any) -> None:
        cfg = resolve_config(ENV_NAME, DEFAULT_CONFIG, config)
        cfg["reward_weights"] = resolve_config(
            f"{ENV_NAME} reward_weights", DEFAULT_REWARD_WEIGHTS, dict(cfg["reward_weights"])
        )
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"{ENV_NAME}: render_mode {render_mode!r}; allowed values: None, 'rgb_array'")
        self._ranges = {key: _as_range(key, cfg[key]) for key in _RANGES}
        check_choice(ENV_NAME, "camera", cfg["camera"], (True, False))
        check_choice(ENV_NAME, "lidar", cfg["lidar"], (True, False))
        check_choice(ENV_NAME, "lidar_crossing_speed", cfg["lidar_crossing_speed"], (True, False))
        for key in ("braking_demand", "crossing_demand"):
            check_choice(ENV_NAME, key, cfg[key], (True, False))
        if cfg["emergency_braking"] is not None:
            check_range(ENV_NAME, "emergency_braking", cfg["emergency_braking"], 0.05, 5.0)
        if cfg["side_guard"] is not None:
            check_range(ENV_NAME, "side_guard", cfg["side_guard"], 0.1, 3.0)
        check_choice(ENV_NAME, "discrete_controls", cfg["discrete_controls"], (True, False))
        check_choice(ENV_NAME, "teacher", cfg["teacher"], (None, "idm"))
        if cfg["teacher"] is not None and cfg["discrete_controls"]:
            raise ValueError(f"{ENV_NAME}: teacher {cfg['teacher']!r} needs discrete_controls=False (a Box action)")
        check_range(ENV_NAME, "teacher_time_headway", cfg["teacher_time_headway"], 0.5, 3.0)
        check_range(ENV_NAME, "policy_frequency", cfg["policy_frequency"], 1, 100)
        check_range(ENV_NAME, "lidar_beams", cfg["lidar_beams"], 4, 1024)
        check_range(ENV_NAME, "camera_size", cfg["camera_size"], 8, 512)
        check_range(ENV_NAME, "camera_stack", cfg["camera_stack"], 1, 16)
        check_range(ENV_NAME, "duration_s", cfg["duration_s"], 1.0, 3600.0)
        check_range(ENV_NAME, "rss_ego_braking", cfg["rss_ego_braking"], 0.05, 1.0)
        self.cfg = cfg
        self.dt = 1.0 / cfg["policy_frequency"]
        hz = cfg["policy_frequency"]
        super().__init__(
            config={"simulation_frequency": hz, "policy_frequency": hz, "offscreen_rendering": True},
            render_mode=render_mode,
        )

    # --- spaces --------------------------------------------------------------------------------
    def define_spaces(self) -> None:
        if self.observation_space is not None:
            return
        cfg = self.cfg
        ego_size = EGO_SIZE + int(cfg["discrete_controls"]) + int(cfg["braking_demand"]) + int(cfg["crossing_demand"])
        obs = {"ego": gym.spaces.Box(-5.0, 5.0, (ego_size,), np.float32)}
        if cfg["lidar"]:
            low = [0.0, -1.0, -1.0] if cfg["lidar_crossing_speed"] else [0.0, -1.0]
            obs["lidar"] = gym.spaces.Box(
                np.tile(low, (cfg["lidar_beams"], 1)).astype(np.float32),
                np.ones((cfg["lidar_beams"], len(low)), np.float32),
            )
        if cfg["camera"]:
            shape = (cfg["camera_stack"], cfg["camera_size"], cfg["camera_size"])
            obs["camera"] = gym.spaces.Box(0.0, 1.0, shape, np.float32)
        self.observation_space = gym.spaces.Dict(obs)
        controls = gym.spaces.Box(np.array([-1, 0, 0], np.float32), np.array([1, 1, 1], np.float32))
        if cfg["discrete_controls"]:
            self.action_space = gym.spaces.Dict({"controls": controls, "turn_signal": gym.spaces.Discrete(3)})
        else:
            self.action_space = controls

    # --- scenario ------------------------------------------------------------------------------
    def _draw(self, key: str) -> float:
        low, high = self._ranges[key]
        if _RANGES[key][2]:
            return int(self.np_random.integers(low, high + 1))
        return float(self.np_random.uniform(low, high))

    def _reset(self) -> None:
        cfg = self.cfg
        self.radar_rng = np.random.Generator(self.np_random.bit_generator.jumped())  # the scenario's draws as before
        self.last_velocities: dict[int, np.ndarray] = {}  # the radar's tracks: id(object) -> velocity
        self.lanes = self._draw("lanes_count")
        self.density = self._draw("traffic_density")
        self.speed_limit = self._draw("speed_limit")
        self.friction = self._draw("friction")
        self.noise = self._draw("sensor_noise")
        road_length = cfg["destination_m"] + 1000.0
        self.road = StraightRoad(
            network=StraightNetwork.build(self.lanes, self.speed_limit, road_length), np_random=self.np_random
        )
        self.lane_centres = LANE_WIDTH * np.arange(self.lanes, dtype=float)
        self.road_edges = (-LANE_WIDTH / 2, self.lane_centres[-1] + LANE_WIDTH / 2)

        lane = int(self.np_random.integers(self.lanes))
        speed = self.speed_limit * float(self.np_random.uniform(0.6, 0.9))
        ego = Vehicle(self.road, np.array([50.0, LANE_WIDTH * lane]), 0.0, speed)
        ego.action = {"steering": 0.0, "acceleration": 0.0}
        self.road.ego = ego
        self.road.vehicles.append(ego)
        self.controlled_vehicles = [ego]
        self.start_x = float(ego.position[0])

        n_traffic = round(self.density * 3 * self.lanes)
        for _ in range(n_traffic):
            self._spawn_driver(ego.position[0] - 60.0, ego.position[0] + 250.0)
        braking_m = speed**2 / (2.0 * self.friction * cfg["max_braking"])
        for _ in range(self._draw("stalled_vehicles")):
            nearest = min(max(60.0, braking_m + 30.0), cfg["destination_m"])
            x = ego.position[0] + float(self.np_random.uniform(nearest, cfg["destination_m"]))
            lane_k = int(self.np_random.integers(self.lanes))
            self.road.objects.append(StalledVehicle(self.road, np.array([x, LANE_WIDTH * lane_k]), 0.0, 0.0))
        for _ in range(self._draw("pedestrians")):
            x = ego.position[0] + float(self.np_random.uniform(80.0, 400.0))
            from_left = bool(self.np_random.integers(2))
            y = self.road_edges[0] - 1.2 if from_left else self.road_edges[1] + 1.2
            heading = np.pi / 2 if from_left else -np.pi / 2
            self.road.objects.append(
                Pedestrian(self.road, np.array([x, y]), heading, float(self.np_random.uniform(0.8, 1.6)))
            )

        self.last_controls = np.zeros(3)
        self.last_signal = 0
        self.demand, self.held, self.threats = 0.0, False, (False, False)
        self.last_accel = 0.0
        self.last_steering = 0.0
        self.ego_lane = lane
        self.frames = None

    def _free(self, x: float, lane: int) -> bool:
        return all(
            abs(v.position[0] - x) > 12.0 or abs(v.position[1] - LANE_WIDTH * lane) > 1.0 for v in self.road.vehicles
        )

    def _spawn_driver(self, x_low: float, x_high: float, driver: IDMVehicle | None = None) -> None:
        """Place a new driver (or move ``driver``) at a free spot in [x_low, x_high]."""
        for _ in range(10):
            x = float(self.np_random.uniform(x_low, x_high))
            lane = int(self.np_random.integers(self.lanes))
            if self._free(x, lane):
                break
        else:
            return
        alpha = self._draw("aggressiveness")
        speed = self.speed_limit * float(self.np_random.uniform(0.6, 0.95))
        position = np.array([x, LANE_WIDTH * lane])
        if driver is None:
            target_speed = self.speed_limit * (0.8 + 0.2 * alpha)
            driver = TrafficVehicle(self.road, position, 0.0, speed, target_speed=target_speed)
            driver.check_collisions = False
            self.road.vehicles.append(driver)
        else:
            driver.position, driver.heading, driver.speed = position, 0.0, speed
            driver.target_lane_index = ("0", "1", lane)
            driver.on_state_update()
        mu = self.friction
        driver.TIME_WANTED = 2.0 - 1.2 * alpha
        driver.DISTANCE_WANTED = 10.0 - 3.0 * alpha
        driver.COMFORT_ACC_MAX = (2.0 + 2.0 * alpha) * mu
        driver.COMFORT_ACC_MIN = -(4.0 + 2.0 * alpha) * mu
        driver.ACC_MAX = 6.0 * mu
        driver.POLITENESS = 0.5 * (1.0 - alpha)
        driver.LANE_CHANGE_MIN_ACC_GAIN = 0.4 - 0.3 * alpha
        driver.DELTA = float(self.np_random.uniform(*IDMVehicle.DELTA_RANGE))

    # --- gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        gym.Env.reset(self, seed=seed)
        self.time = 0.0
        self.steps = 0
        self._reset()
        info: dict[str, Any] = {"scenario": self.scenario()}
        if self.cfg["teacher"] is not None:
            from envs.driving_reference import IdmMobilDriver  # it imports this module

            self._teacher = IdmMobilDriver(self, stateless=True, time_headway=self.cfg["teacher_time_headway"])
            self._teacher.reset()
            info[TEACHER_ACTION] = self._teacher_action()
        return self._observe(), info

    def scenario(self) -> dict[str, float]:
        """The parameters drawn for this episode."""
        return {
            "lanes_count": self.lanes,
            "speed_limit": self.speed_limit,
            "friction": self.friction,
            "sensor_noise": self.noise,
            "traffic_density": self.density,
            "traffic": len(self.road.vehicles) - 1,
            "stalled_vehicles": sum(isinstance(o, StalledVehicle) for o in self.road.objects),
            "pedestrians": sum(isinstance(o, Pedestrian) for o in self.road.objects),
        }

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        cfg = self.cfg
        if cfg["discrete_controls"]:
            controls, signal = np.asarray(action["controls"], dtype=float), int(action["turn_signal"]) - 1
        else:
            controls, signal = np.asarray(action, dtype=float), 0
        steer = float(np.clip(controls[0], -1.0, 1.0))
        throttle, brake = (float(np.clip(c, 0.0, 1.0)) for c in controls[1:3])
        threshold, emergency = cfg["emergency_braking"], False
        if threshold is not None and (self.held or self.demand >= threshold):  # no throttle, at least the demand
            needed = 1.0 if self.held else min(self.demand, 1.0)
            emergency = throttle > 0.0 or brake < needed  # it overrides the driver
            throttle, brake = 0.0, max(brake, needed)

        ego, dt, mu = self.vehicle, self.dt, self.friction
        v = max(ego.speed, 1e-3)
        delta_max = min(cfg["max_steering"], float(np.arctan(mu * GRAVITY * ego.LENGTH / v**2)))
        delta = steer * delta_max
        guarded = cfg["side_guard"] is not None and any(self.threats)
        if guarded:  # steers at least as far from a threatened side as the guard asks
            delta, guarded = self._side_guard(delta, delta_max)
            steer = delta / delta_max
        accel = mu * (throttle * cfg["max_acceleration"] - brake * cfg["max_braking"])
        accel = max(accel, -ego.speed / dt)  # brakes stop the car, they do not reverse it
        ego.act({"steering": delta, "acceleration": accel})

        x_before = float(ego.position[0])
        self.road.act()
        self.road.step(dt)
        for driver in self.road.vehicles:  # IDM's gap term brakes below zero at standstill: queue, never reverse
            driver.speed = max(driver.speed, 0.0)
        self._move_pedestrians(dt)
        self._recycle_traffic()
        self.time += dt
        self.steps += 1

        terms_raw = self._reward_terms(x_before, delta, accel, signal, dt)
        terms_raw["emergency_braking"] = -float(emergency)
        weights = cfg["reward_weights"]
        terms = {k: weights[k] * terms_raw[k] for k in weights}
        reward = float(sum(terms.values()))

        jerk = (accel - self.last_accel) / dt
        self.last_controls = np.array([steer, throttle, brake])
        self.last_signal = signal
        self.last_accel, self.last_steering = accel, delta
        arrived = terms_raw["arrival"] > 0
        terminated = bool(ego.crashed or self._off_road_by() > 2.0 or arrived)
        truncated = bool(self.time >= cfg["duration_s"] - 1e-9 and not terminated)
        info = {
            "reward_terms": terms,
            "speed": float(ego.speed),
            "speed_limit": self.speed_limit,
            "jerk": jerk,
            "crashed": bool(ego.crashed),
            "hit": self._hit() if ego.crashed else None,
            "offroad": bool(self._off_road_by() > 0.0),
            "arrived": bool(arrived),
            "speeding": bool(ego.speed > self.speed_limit),
            "unsignalled_lane_change": bool(terms_raw["unsignalled_lane_change"] < 0),
            "distance": float(ego.position[0]) - self.start_x,
            "lane": self.ego_lane,
            "turn_signal": signal,
            "emergency_braking": emergency,
            "side_guard": guarded,
        }
        if self.cfg["teacher"] is not None and not (terminated or truncated):
            info[TEACHER_ACTION] = self._teacher_action()
        return self._observe(), reward, terminated, truncated, info

    def _teacher_action(self) -> np.ndarray:
        """The teacher's action for the current state, throttle and brake unclipped (``IdmMobilDriver.act``)."""
        return np.asarray(self._teacher.act(clip=False), np.float32)

    def _side_guard(self, delta: float, delta_max: float) -> tuple[float, bool]:
        """The front-wheel angle under the side guard and whether it overrides the driver's ``delta``: the
        angle ``δ_g = (ψ* − ψ) L ÷ (v T)`` that turns the ego within ``T = SIDE_GUARD_RESPONSE_S`` to the
        heading ``ψ* = asin(±SIDE_GUARD_AWAY_SPEED ÷ v)`` that moves it away from the threatened side (0,
        holding its line, when both are threatened or the road edge is within 1.5 m on the other), from
        ψ̇ ≈ v δ ÷ L (highway-env's bicycle model, small angles); the driver keeps any angle that turns
        away harder."""
        ego, (left, right) = self.vehicle, self.threats
        away = float(left) - float(right)  # +1: toward +y, the ego's right
        y = float(ego.position[1])
        if (away > 0 and y > self.road_edges[1] - 1.5) or (away < 0 and y < self.road_edges[0] + 1.5):
            away = 0.0
        v = max(float(ego.speed), 1.0)
        target = float(np.arcsin(np.clip(away * SIDE_GUARD_AWAY_SPEED / v, -0.5, 0.5)))
        needed = (target - ego.heading) * ego.LENGTH / (v * SIDE_GUARD_RESPONSE_S)
        needed = float(np.clip(needed, -delta_max, delta_max))
        guarded = max(delta, needed) if away > 0 else min(delta, needed) if away < 0 else needed
        return guarded, abs(guarded - delta) > 1e-9

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        return super().render()

    # --- dynamics helpers ----------------------------------------------------------------------
    def _move_pedestrians(self, dt: float) -> None:
        for obj in self.road.objects:
            if isinstance(obj, Pedestrian) and self.road_edges[0] - 1.5 <= obj.position[1] <= self.road_edges[1] + 1.5:
                obj.position = obj.position + obj.speed * dt * np.array([np.cos(obj.heading), np.sin(obj.heading)])

    def _recycle_traffic(self) -> None:
        ego_x = self.vehicle.position[0]
        for driver in self.road.vehicles:
            if driver is not self.vehicle and driver.position[0] < ego_x - 80.0:
                self._spawn_driver(ego_x + 250.0, ego_x + 350.0, driver)

    def _leader(self) -> tuple[Any, float] | None:
        """The nearest object ahead on the ego's own line (car, stalled car or pedestrian whose centre lies
        within half a lane + 1 m of the ego's, wherever the ego is between lanes) and the bumper-to-bumper gap."""
        ego = self.vehicle
        x, y = float(ego.position[0]), float(ego.position[1])
        ahead = [
            o
            for o in self.road.vehicles + self.road.objects
            if o is not ego and o.position[0] > x and abs(o.position[1] - y) <= LANE_WIDTH / 2 + 1.0
        ]
        if not ahead:
            return None
        front = min(ahead, key=lambda o: o.position[0])
        return front, max(float(front.position[0]) - x - (ego.LENGTH + front.LENGTH) / 2.0, 0.0)

    def _time_headway(self) -> float:
        """Gap to the leader ÷ the ego's speed (at least 1 m/s); inf if none."""
        leader = self._leader()
        return float("inf") if leader is None else leader[1] / max(float(self.vehicle.speed), 1.0)

    def _rss_distance(self) -> tuple[float, float]:
        """(gap, RSS safe distance) to the leader; (inf, 0) if none. The safe longitudinal distance of RSS
        (Shalev-Shwartz et al. 2017, Def. 1) on this road, the leader braking at β_max = μ·b_max and the ego
        at β_min = ``rss_ego_braking`` · β_max:
        ``d = [v ρ + ½ a ρ² + (v + ρ a)² ÷ (2 β_min) − v_f² ÷ (2 β_max)]₊``, ρ = ``RSS_RESPONSE_S``, a = μ·a_max."""
        leader = self._leader()
        if leader is None:
            return float("inf"), 0.0
        front, gap = leader
        mu, rho = self.friction, RSS_RESPONSE_S
        v, v_front = float(self.vehicle.speed), max(float(getattr(front, "speed", 0.0)), 0.0)
        if isinstance(front, Pedestrian):
            v_front = 0.0  # crossing, not moving along the lane
        a, b_max = mu * self.cfg["max_acceleration"], mu * self.cfg["max_braking"]
        b_min = self.cfg["rss_ego_braking"] * b_max
        d = v * rho + 0.5 * a * rho**2 + (v + rho * a) ** 2 / (2.0 * b_min) - v_front**2 / (2.0 * b_max)
        return gap, max(d, 0.0)

    def _hit(self) -> str:
        """What the ego crashed into, ``"KIND/SIDE"``: KIND car, stalled car or pedestrian; SIDE where it
        was, in the ego's frame: front, rear or side (beside the ego's length)."""
        ego = self.vehicle
        others = [o for o in self.road.vehicles + self.road.objects if o is not ego]
        # highway-env marks both parties of an overlap, but only the ego of a predicted one (its ``impact``)
        hit = [o for o in others if o.crashed] or others
        other = min(hit, key=lambda o: float(np.linalg.norm(o.position - ego.position)))
        kind = {StalledVehicle: "stalled car", Pedestrian: "pedestrian"}.get(type(other), "car")
        along = float(np.dot(other.position - ego.position, [np.cos(ego.heading), np.sin(ego.heading)]))
        reach = (ego.LENGTH + other.LENGTH) / 2.0 - 0.5
        return f"{kind}/{'front' if along > reach else 'rear' if along < -reach else 'side'}"

    def _side_gap(self) -> float:
        """The smallest lateral gap (m, side to side) to an object beside the ego, one whose length overlaps
        the ego's along the road; inf if none."""
        ego = self.vehicle
        gaps = [
            abs(float(o.position[1] - ego.position[1])) - (ego.WIDTH + o.WIDTH) / 2.0
            for o in self.road.vehicles + self.road.objects
            if o is not ego and abs(float(o.position[0] - ego.position[0])) < (ego.LENGTH + o.LENGTH) / 2.0
        ]
        return max(min(gaps), 0.0) if gaps else float("inf")

    def _off_road_by(self) -> float:
        y = self.vehicle.position[1]
        return max(self.road_edges[0] - y, y - self.road_edges[1], 0.0)

    def _reward_terms(self, x_before: float, delta: float, accel: float, signal: int, dt: float) -> dict[str, float]:
        ego = self.vehicle
        lane = int(np.clip(round(ego.position[1] / LANE_WIDTH), 0, self.lanes - 1))
        lane_change = lane - self.ego_lane
        self.ego_lane = lane
        unsignalled = self.cfg["discrete_controls"] and lane_change != 0 and np.sign(lane_change) != signal
        lateral = ego.speed**2 * np.tan(delta) / ego.LENGTH
        gap, rss = self._rss_distance()
        return {
            "progress": (float(ego.position[0]) - x_before) / (self.speed_limit * dt),
            "arrival": float(float(ego.position[0]) - self.start_x >= self.cfg["destination_m"]),
            "collision": -float(ego.crashed),
            "road_departure": -float(self._off_road_by() > 2.0),
            "offroad": -float(self._off_road_by() > 0.0),
            "headway": -max(0.0, 1.0 - self._time_headway() / 1.0),
            "safe_distance": -max(0.0, 1.0 - gap / rss) if rss > 0.0 else 0.0,
            "side_clearance": -max(0.0, 1.0 - self._side_gap() / SIDE_CLEARANCE_M),
            "speeding": -max(0.0, ego.speed / self.speed_limit - 1.0),
            "unsignalled_lane_change": -float(unsignalled),
            "jerk": -((((accel - self.last_accel) / dt) / 10.0) ** 2),
            "steering_rate": -((((delta - self.last_steering) / dt) / 0.5) ** 2),
            "lateral_accel": -(float(lateral / GRAVITY) ** 2),
        }

    # --- observation ---------------------------------------------------------------------------
    def _objects(self) -> tuple[np.ndarray, ...]:
        """The other objects' centres, headings, lengths, widths, velocities and accelerations (``[N, 2]``,
        tracked from the last call's velocities, 0 for an object new to it)."""
        others = [o for o in self.road.vehicles + self.road.objects if o is not self.vehicle]
        if not others:
            empty = np.zeros((0,))
            return np.zeros((0, 2)), empty, empty, empty, np.zeros((0, 2)), np.zeros((0, 2))
        pos = np.array([o.position for o in others])
        heading = np.array([o.heading for o in others])
        length = np.array([o.LENGTH for o in others])
        width = np.array([o.WIDTH for o in others])
        vel = np.array([o.velocity for o in others])
        last = np.array([self.last_velocities.get(id(o), v) for o, v in zip(others, vel, strict=True)])
        self.last_velocities = {id(o): v for o, v in zip(others, vel, strict=True)}
        return pos, heading, length, width, vel, (vel - last) / self.dt

    def _observe(self) -> dict[str, np.ndarray]:
        cfg, ego = self.cfg, self.vehicle
        pos, heading, length, width, vel, accel = self._objects()

        lane = int(np.clip(round(ego.position[1] / LANE_WIDTH), 0, self.lanes - 1))
        ego_obs = [
            ego.speed / 40.0,
            self.speed_limit / 40.0,
            np.sin(ego.heading),
            np.cos(ego.heading),
            (ego.position[1] - LANE_WIDTH * lane) / (LANE_WIDTH / 2),
            self.friction,
            *self.last_controls,
        ]
        if cfg["discrete_controls"]:
            ego_obs.append(self.last_signal)
        obs: dict[str, np.ndarray] = {}
        if cfg["lidar"]:
            dist, closing, crossing = lidar(
                ego.position,
                ego.heading,
                ego.velocity,
                pos,
                heading,
                length,
                width,
                vel,
                self.road_edges,
                cfg["lidar_beams"],
                cfg["lidar_range"],
            )
            if self.noise > 0:
                dist = dist * (1.0 + self.noise * self.np_random.standard_normal(dist.shape))
            scaled = [np.clip(dist / cfg["lidar_range"], 0.0, 1.0), np.clip(closing / 50.0, -1.0, 1.0)]
            if cfg["lidar_crossing_speed"]:
                scaled.append(np.clip(crossing / 50.0, -1.0, 1.0))
            obs["lidar"] = np.stack(scaled, 1).astype(np.float32)
        if cfg["braking_demand"] or cfg["crossing_demand"] or cfg["emergency_braking"] is not None:
            ahead, entering = self._demands(pos, heading, length, width, vel, accel)
            ego_obs += [ahead] * cfg["braking_demand"] + [entering] * cfg["crossing_demand"]
        if cfg["side_guard"] is not None:  # what the side guard acts on at the next step
            self.threats = side_threats(
                ego.position,
                ego.velocity,
                (ego.LENGTH, ego.WIDTH),
                pos,
                length,
                width,
                vel,
                cfg["side_guard"],
                SIDE_GUARD_HORIZON_S,
            )
        obs = {"ego": np.clip(np.array(ego_obs), -5.0, 5.0).astype(np.float32), **obs}  # ego first, as before
        if cfg["camera"]:
            frame = camera(
                ego.position,
                (ego.heading, ego.LENGTH, ego.WIDTH),
                pos,
                heading,
                length,
                width,
                self.lane_centres,
                LANE_WIDTH,
                cfg["camera_size"],
                cfg["camera_resolution"],
            )
            if self.frames is None:
                self.frames = np.repeat(frame[None], cfg["camera_stack"], axis=0)
            else:
                self.frames = np.concatenate([self.frames[1:], frame[None]], axis=0)
            obs["camera"] = self.frames.copy()
        return obs

    def _own_lane_offset(self) -> float:
        """Across the road, from the ego to the centre of the lane it is nearest (its own lane, which a
        sideways drift or a lane change not yet halfway still overlaps)."""
        y = float(self.vehicle.position[1])
        return float(np.clip(round(y / LANE_WIDTH), 0, self.lanes - 1) * LANE_WIDTH - y)

    def _target_lane_offset(self) -> float:
        """Across the road, from the ego to the centre of the lane its sideways motion heads for (the next
        centre in that direction, its own when it drifts back to it), while it moves sideways faster than
        ``LANE_CHANGE_SPEED``; else 0."""
        y, lateral = float(self.vehicle.position[1]), float(self.vehicle.velocity[1])
        if abs(lateral) < LANE_CHANGE_SPEED:
            return 0.0
        lane = np.ceil(y / LANE_WIDTH) if lateral > 0.0 else np.floor(y / LANE_WIDTH)
        return float(np.clip(lane, 0, self.lanes - 1) * LANE_WIDTH - y)

    def _demands(
        self,
        pos: np.ndarray,
        heading: np.ndarray,
        length: np.ndarray,
        width: np.ndarray,
        vel: np.ndarray,
        accel: np.ndarray,
    ) -> tuple[float, float]:
        """The braking demand along the heading and the crossing demand along the heading, the road, the ego's
        own lane or the lane a lane change heads for, of the radar's object list (``envs.driving_sensors``);
        with the emergency brake, also what it acts on at the next step: the largest of those and the braking
        demands along the road and the lane a lane change heads for (``self.demand``), and the hold."""
        cfg, ego = self.cfg, self.vehicle
        dist, closing, crossing, bearing, braking = radar(
            ego.position,
            ego.heading,
            ego.velocity,
            pos,
            heading,
            length,
            width,
            vel,
            accel,
            cfg["lidar_range"],
        )
        if self.noise > 0:
            dist = dist * (1.0 + self.noise * self.radar_rng.standard_normal(dist.shape))
        mu_b_max, reach, half_width = self.friction * cfg["max_braking"], ego.LENGTH / 2 + 1.0, LANE_WIDTH / 2 - 0.4
        speed, road = float(ego.speed), -float(ego.heading)  # the road's direction, to the heading

        def brake(path_angle: float, offset: float = 0.0) -> float:
            return braking_demand(
                dist, closing, bearing, mu_b_max, reach, half_width, path_angle, braking, speed, path_offset=offset
            )

        def cross(path_angle: float, offset: float = 0.0, drift: float = 0.0) -> float:
            return crossing_demand(
                dist, closing, crossing, bearing, mu_b_max, reach, half_width, 1.0, path_angle, offset, drift
            )

        ahead, entering = brake(0.0), max(cross(0.0), cross(road))
        lateral, own, target = float(ego.velocity[1]), self._own_lane_offset(), self._target_lane_offset()
        lanes = [offset for offset in dict.fromkeys((own, target)) if offset]  # held in place as the ego moves
        entering = max([entering, *(cross(road, offset, lateral) for offset in lanes)])
        if cfg["emergency_braking"] is not None:
            self.demand = max(ahead, brake(road), brake(road, target) if target else 0.0, entering)
            self.held = ego.speed < HOLD_SPEED and held(
                ego.position, ego.heading, ego.velocity, pos, length, width, vel, reach, half_width
            )
        return ahead, entering
