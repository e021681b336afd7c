"""The rule-based reference driver for ``Driving-v0``: highway-env's IDM for speed keeping and MOBIL for
lane changes, acting through the env's own steering / throttle / brake (and turn-signal) action, so that
``drover evaluate --policy idm`` scores it with exactly the code that scores a trained policy.

It is privileged (it reads the simulator's state, not the lidar) and adapts to the road as the env's
traffic does: every acceleration of IDM is scaled by the friction μ.

- Longitudinal, IDM (Treiber et al. 2000), highway-env's ``IDMVehicle.acceleration``:
  ``a = a_max [1 − (v / v₀)^δ − (s*(v, Δv) / s)²]``, ``s* = s₀ + v T + v Δv / (2 √(a_max b))``, with
  ``v₀`` the speed limit, in the lane being steered to; while still beside the lane being left, also
  at most what keeps the ego 1 m behind that lane's leader (so it can pull out of a queue).
- Lateral, MOBIL (Kesting et al. 2007), once per ``LANE_CHANGE_DELAY``: change to a side lane when
  ``ã_c − a_c + p (ã_n − a_n + ã_o − a_o) > Δa_th`` and the new follower's ``ã_n ≥ −b_safe``
  (c: the ego, n / o: the new / old followers, ``~``: after the change). The turn signal is set
  ``SIGNAL_S`` before the steering starts and held until the ego is centred in the new lane.
- Steering: highway-env's lane-following cascade (``ControlledVehicle.steering_control``: lateral P →
  heading reference → heading P → bicycle steering angle), divided by the env's steering range.
- Pedestrians on the road are yielded to: a pedestrian stands, for IDM and MOBIL, in every lane it is
  still to cross (the ego may pass behind it, never in front).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from envs.driving import GRAVITY, DrivingEnv
from envs.driving_road import LANE_WIDTH, Pedestrian

SIGNAL_S = 1.0  # turn signal on this long before a lane change starts
LANE_CLEARANCE_M = 2.5  # lateral offset past which the old lane's leader no longer matters


class _Standing(Vehicle):
    """A pedestrian's future crossing point, as a standing obstacle for IDM."""

    def __init__(self, road: Any, x: float, lane: int) -> None:
        super().__init__(road, np.array([x, LANE_WIDTH * lane]), 0.0, 0.0)


class IdmMobilDriver:
    """Acts in one ``Driving-v0`` env (``env.unwrapped``); call :meth:`reset` after every ``env.reset``."""

    def __init__(self, env: DrivingEnv, stateless: bool = False, time_headway: float = IDMVehicle.TIME_WANTED) -> None:
        """``stateless``: no memory between steps (see :meth:`act`), for labelling a student's states;
        ``time_headway``: IDM's T (s)."""
        if not isinstance(env, DrivingEnv):
            raise ValueError(f"the idm policy drives Driving-v0 only, not {type(env).__name__}")
        self.env = env
        self.stateless = stateless
        self.time_headway = time_headway

    def reset(self) -> None:
        env, mu = self.env, self.env.friction
        self.ego = env.vehicle
        self.ego.target_speed = env.speed_limit  # v₀ for highway-env's IDM
        self.idm = IDMVehicle(env.road, self.ego.position, 0.0, 0.0, enable_lane_change=False)
        self.idm.TIME_WANTED = self.time_headway
        self.idm.COMFORT_ACC_MAX = IDMVehicle.COMFORT_ACC_MAX * mu
        self.idm.COMFORT_ACC_MIN = IDMVehicle.COMFORT_ACC_MIN * mu
        self.target = self.origin = self.lane(self.ego)
        self.signal_s = 0.0  # how long the signal for the pending change has been on
        self.timer = 0.0

    # --- the model -----------------------------------------------------------------------------
    def lane(self, vehicle: Vehicle) -> int:
        return int(np.clip(round(vehicle.position[1] / LANE_WIDTH), 0, self.env.lanes - 1))

    def neighbours(self, lane: int, of: Vehicle | None = None) -> tuple[Any, Any]:
        """(leader, follower) of ``of`` (default: the ego) in ``lane``, drivers changing into it included;
        pedestrians are left to :meth:`crossings`."""
        of = of or self.ego
        front, rear = self.env.road.neighbour_vehicles(of, ("0", "1", lane))
        front = None if isinstance(front, Pedestrian) else front
        x = of.position[0]
        for v in self.env.road.vehicles:
            if v is of or v is self.ego or getattr(v, "target_lane_index", (0, 0, lane))[2] != lane:
                continue
            if v.position[0] >= x and (front is None or v.position[0] < front.position[0]):
                front = v
            elif v.position[0] < x and (rear is None or v.position[0] > rear.position[0]):
                rear = v
        return front, rear

    def lane_accel(self, lane: int, leader: Any = None) -> float:
        """The ego's IDM acceleration in ``lane``: behind its leader and every pedestrian still to cross it
        (the leader may drive through a pedestrian: traffic–pedestrian contacts are not simulated)."""
        accel = self.accel(self.ego, leader)
        for crossing in self.crossings(lane):
            accel = min(accel, self.accel(self.ego, crossing))
        return accel

    def crossings(self, lane: int) -> list[Vehicle]:
        """Pedestrians still to cross ``lane``'s band (ahead of the ego, on the road): the driver yields."""
        env, ego = self.env, self.ego
        low, high = LANE_WIDTH * lane - LANE_WIDTH / 2 - 1.0, LANE_WIDTH * lane + LANE_WIDTH / 2 + 1.0
        out = []
        for obj in env.road.objects:
            if not isinstance(obj, Pedestrian) or obj.position[0] <= ego.position[0]:
                continue
            y = obj.position[1]
            if not env.road_edges[0] - 1.5 <= y <= env.road_edges[1] + 1.5:
                continue  # across, standing off the road
            far_side = env.road_edges[1] + 1.5 if np.sin(obj.heading) > 0 else env.road_edges[0] - 1.5
            if min(y, far_side) <= high and max(y, far_side) >= low:
                out.append(_Standing(env.road, float(obj.position[0]), lane))
        return out

    def accel(self, follower: Vehicle | None, leader: Vehicle | None) -> float:
        """IDM acceleration of ``follower`` behind ``leader`` (0 when there is no follower)."""
        if follower is None:
            return 0.0
        if isinstance(follower, Vehicle) and getattr(follower, "target_speed", None) is None:
            follower.target_speed = follower.speed
        return float(self.idm.acceleration(ego_vehicle=follower, front_vehicle=leader))

    def mobil(self, new_lane: int) -> bool:
        """MOBIL's incentive and safety criteria for a change to ``new_lane`` (see the module docstring)."""
        idm = IDMVehicle
        new_leader, new_follower = self.neighbours(new_lane)
        new_follower_after = self.accel(new_follower, self.ego)
        if new_follower_after < -idm.LANE_CHANGE_MAX_BRAKING_IMPOSED * self.env.friction:
            return False
        if new_leader is not None and new_leader.position[0] - self.ego.position[0] < self.ego.LENGTH + 1.0:
            return False
        if new_follower is not None and self.ego.position[0] - new_follower.position[0] < self.ego.LENGTH + 1.0:
            return False
        lane = self.lane(self.ego)
        old_leader, old_follower = self.neighbours(lane)
        gain = self.lane_accel(new_lane, new_leader) - self.lane_accel(lane, old_leader)
        gain += idm.POLITENESS * (
            new_follower_after
            - self.accel(new_follower, new_leader)
            + self.accel(old_follower, old_leader)
            - self.accel(old_follower, self.ego)
        )
        return gain > idm.LANE_CHANGE_MIN_ACC_GAIN

    # --- acting --------------------------------------------------------------------------------
    def act(self, clip: bool = True) -> Any:
        """The action for the current state (call once per env step: the lane-change timer and turn
        signal advance by ``dt``). ``clip=False``: throttle and brake unclipped, ``a ÷ (μ a_max)`` and
        ``−a ÷ (μ b_max)``, so that the one not in use is negative (a teacher's label, ``teacher="idm"``)."""
        env, ego, dt = self.env, self.ego, self.env.dt
        env.road.index_lanes()  # neighbour lists for the current positions (the env rebuilds them in its step)
        if self.stateless:
            return self._act_stateless(clip)
        lane, y = self.lane(ego), float(ego.position[1])
        self.timer += dt
        settled = self.target == lane and abs(y - LANE_WIDTH * lane) < 1.0
        if not settled:
            self.timer = 0.0  # the next decision comes LANE_CHANGE_DELAY after this change ends
        elif self.timer >= IDMVehicle.LANE_CHANGE_DELAY:
            self.timer = 0.0
            self.origin = lane
            self.target = next((s for s in (lane - 1, lane + 1) if 0 <= s < env.lanes and self.mobil(s)), lane)
        if self.target != lane and self.signal_s < SIGNAL_S and not self.mobil(self.target):
            self.target = lane  # the gap closed while signalling: cancel

        offset = LANE_WIDTH * self.target - y
        signal = int(np.sign(offset)) if abs(offset) > 1.0 else 0
        self.signal_s = self.signal_s + dt if signal else 0.0
        steer_lane = self.target if self.signal_s >= SIGNAL_S else lane

        accel = self.lane_accel(steer_lane, self.neighbours(steer_lane)[0])
        if steer_lane != self.origin and abs(y - LANE_WIDTH * self.origin) < LANE_CLEARANCE_M:
            leader = self.neighbours(self.origin)[0]  # still beside the lane being left
            if leader is not None:
                accel = min(accel, self._creep(leader))
        return self._action(self._steering(steer_lane), accel, signal, clip)

    def _act_stateless(self, clip: bool) -> Any:
        """What the driver does from this state alone: MOBIL every step from the lane the ego is in (no
        decision timer, no signal delay), steering to the lane it picks. A stateful driver's labels on
        states it did not drive to depend on what it decided earlier (a lane change the ego did not
        follow keeps its steering toward a lane the ego is not changing to), which no observation shows."""
        env, ego = self.env, self.ego
        lane = self.lane(ego)
        target = next((s for s in (lane - 1, lane + 1) if 0 <= s < env.lanes and self.mobil(s)), lane)
        accel = self.lane_accel(target, self.neighbours(target)[0])
        if target != lane:  # still in the lane being left: also behind its leader
            leader = self.neighbours(lane)[0]
            if leader is not None:
                accel = min(accel, self._creep(leader))
        return self._action(self._steering(target), accel, int(np.sign(target - lane)), clip)

    def _creep(self, leader: Vehicle) -> float:
        """IDM toward ``leader`` with the gap reduced to contact + 1 m: lets the ego pull out of a queue."""
        gap = max(leader.position[0] - self.ego.position[0] - self.ego.LENGTH, 0.1)
        v = self.ego.speed
        dv = v - float(leader.velocity[0])
        s_star = 1.0 + v * dv / (2 * np.sqrt(-self.idm.COMFORT_ACC_MAX * self.idm.COMFORT_ACC_MIN))
        return float(self.idm.COMFORT_ACC_MAX * (1 - (v / self.env.speed_limit) ** 4 - (max(s_star, 0.0) / gap) ** 2))

    def _steering(self, lane: int) -> float:
        """highway-env's lane-following steering angle δ [rad], as a fraction of the env's range."""
        ego, env = self.ego, self.env
        idm = self.idm
        idm.position, idm.heading, idm.speed = ego.position, ego.heading, ego.speed
        delta = float(idm.steering_control(("0", "1", lane)))
        v = max(ego.speed, 1e-3)
        delta_max = min(env.cfg["max_steering"], float(np.arctan(env.friction * GRAVITY * ego.LENGTH / v**2)))
        return float(np.clip(delta / delta_max, -1.0, 1.0))

    def _action(self, steering: float, accel: float, signal: int, clip: bool = True) -> Any:
        cfg, mu = self.env.cfg, self.env.friction
        throttle, brake = accel / (mu * cfg["max_acceleration"]), -accel / (mu * cfg["max_braking"])
        if clip:
            throttle, brake = float(np.clip(throttle, 0.0, 1.0)), float(np.clip(brake, 0.0, 1.0))
        controls = np.array([steering, throttle, brake], np.float32)
        if cfg["discrete_controls"]:
            return {"controls": controls, "turn_signal": signal + 1}
        return controls
