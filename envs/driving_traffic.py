"""``Driving-v0``'s traffic: highway-env's IDM/MOBIL driver without ``np.clip`` on single floats.

highway-env's ``IDMVehicle`` clips single floats with ``np.clip``, which goes through NumPy's array
dispatch (microseconds per call, seven calls per vehicle per step). :class:`TrafficVehicle` overrides
the three methods that do so with the same code and NumPy's clip written out in Python (the same
double, signed zeros and NaN included); NumPy's own ufuncs stay for the rest (``np.arcsin``,
``np.power``: NumPy may dispatch them to other implementations than libm's on some CPUs). So a
scenario's trajectories are bit-identical to stock highway-env's on any machine
(``tests/envs/test_driving_traffic.py`` compares them; MOBIL's one added check below aside):

- IDM (Treiber et al. 2000): ``a = a_max [1 − (v / v₀)^δ − (s*(v, Δv) / s)²]``,
  ``s* = s₀ + v T + v Δv / (2 √(a_max b))`` (``desired_gap``, unchanged);
- the lane-keeping steering of ``ControlledVehicle.steering_control`` (lateral P-control → heading
  reference → heading P-control → steering angle of the kinematic bicycle).

MOBIL (``change_lane_policy``, ``mobil``) is inherited, with one check before it (``mobil``): a driver
does not move into the ego's lane, the ego the nearest ahead of it there, while the ego is beside it
(their lengths overlapping within 1 m) or when IDM would then brake harder than
``LANE_CHANGE_MAX_BRAKING_IMPOSED`` behind the ego (highway-env checks that only for vehicles on a route).
Stock MOBIL checks only the new follower, and IDM's gap runs centre to centre: a driver braking for a
pedestrian or a stalled car right ahead of it swerved into an ego beside it within 0.2 s. The drivers
among themselves drive as stock (they do not collide with each other), and so the trajectories are the
same as stock highway-env's until that check first refuses a change.
"""

from __future__ import annotations

import numpy as np
from highway_env import utils
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle


def _clip(x: float, low: float, high: float) -> float:
    """``np.clip`` for one float, to the bit: ``x < low ? low : x``, then ``y > high ? high : y``
    (a bound equal to ``x`` keeps ``x``, so ``-0.0`` stays ``-0.0``; NaN passes through)."""
    y = low if x < low else x
    return high if y > high else y


class TrafficVehicle(IDMVehicle):
    """An ``IDMVehicle`` whose ``act``, ``acceleration`` and ``steering_control`` clip floats in plain Python."""

    def act(self, action: dict | str | None = None) -> None:
        """IDM for the acceleration (the lower of the current and the target lane's while changing
        lanes), MOBIL for the lane, lane-keeping for the steering; ``IDMVehicle.act``'s order."""
        if self.crashed:
            return
        self.follow_road()
        if self.enable_lane_change:
            self.change_lane_policy()
        limit = self.MAX_STEERING_ANGLE
        steering = _clip(self.steering_control(self.target_lane_index), -limit, limit)
        front, rear = self.road.neighbour_vehicles(self, self.lane_index)
        acceleration = self.acceleration(ego_vehicle=self, front_vehicle=front, rear_vehicle=rear)
        if self.lane_index != self.target_lane_index:
            front, rear = self.road.neighbour_vehicles(self, self.target_lane_index)
            target_lane = self.acceleration(ego_vehicle=self, front_vehicle=front, rear_vehicle=rear)
            acceleration = min(acceleration, target_lane)
        Vehicle.act(self, {"steering": steering, "acceleration": _clip(acceleration, -self.ACC_MAX, self.ACC_MAX)})

    def mobil(self, lane_index: tuple[str, str, int]) -> bool:
        """MOBIL (``IDMVehicle.mobil``), and no change into the ego's lane with the ego the nearest ahead there
        while it is beside this driver or when IDM behind it would brake harder than
        ``LANE_CHANGE_MAX_BRAKING_IMPOSED``."""
        ego = getattr(self.road, "ego", None)
        if ego is not None:
            ahead, _ = self.road.neighbour_vehicles(self, lane_index)
            if ahead is ego:
                beside = self.lane_distance_to(ego) < (self.LENGTH + ego.LENGTH) / 2 + 1.0
                if beside or self.acceleration(self, ego) < -self.LANE_CHANGE_MAX_BRAKING_IMPOSED:
                    return False
        return super().mobil(lane_index)

    def acceleration(
        self, ego_vehicle: Vehicle | None, front_vehicle: Vehicle | None = None, rear_vehicle: Vehicle | None = None
    ) -> float:
        """IDM: ``a_max [1 − (v / v₀)^δ]``, minus ``a_max (s* / s)²`` behind ``front_vehicle``."""
        if not ego_vehicle or not isinstance(ego_vehicle, Vehicle):
            return 0
        target_speed = getattr(ego_vehicle, "target_speed", 0)
        if ego_vehicle.lane and ego_vehicle.lane.speed_limit is not None:
            target_speed = _clip(target_speed, 0, ego_vehicle.lane.speed_limit)
        acceleration = self.COMFORT_ACC_MAX * (
            1 - np.power(max(ego_vehicle.speed, 0) / abs(utils.not_zero(target_speed)), self.DELTA)
        )
        if front_vehicle:
            d = ego_vehicle.lane_distance_to(front_vehicle)
            gap = self.desired_gap(ego_vehicle, front_vehicle)
            acceleration -= self.COMFORT_ACC_MAX * np.power(gap / utils.not_zero(d), 2)
        return acceleration

    def steering_control(self, target_lane_index: tuple[str, str, int]) -> float:
        """Lateral offset → lateral speed → heading reference → heading rate → steering angle
        (``ControlledVehicle.steering_control``)."""
        lane = self.road.network.get_lane(target_lane_index)
        longitudinal, lateral = lane.local_coordinates(self.position)
        future_heading = lane.heading_at(longitudinal + self.speed * self.TAU_PURSUIT)
        lateral_speed_command = -self.KP_LATERAL * lateral
        heading_command = np.arcsin(_clip(lateral_speed_command / utils.not_zero(self.speed), -1, 1))
        heading_ref = future_heading + _clip(heading_command, -np.pi / 4, np.pi / 4)
        heading_rate_command = self.KP_HEADING * utils.wrap_to_pi(heading_ref - self.heading)
        slip_angle = np.arcsin(_clip(self.LENGTH / 2 / utils.not_zero(self.speed) * heading_rate_command, -1, 1))
        steering_angle = np.arctan(2 * np.tan(slip_angle))
        return float(_clip(steering_angle, -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE))
