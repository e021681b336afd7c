"""highway-env road pieces sped up for ``Driving-v0``: a straight multi-lane road along +x.

Stock highway-env spends most of a step in ``Road.neighbour_vehicles`` (a scan of every object per
query, O(N²) per step) and in ``RoadNetwork.get_closest_lane_index`` (a scan of every lane per
vehicle). On a straight road both have closed forms, so :class:`StraightRoad` caches one sorted list
per lane each step and :class:`StraightNetwork` rounds ``y / lane_width``. Collisions are checked
for the ego only (as highway-env's ``HighwayEnvFast`` does for its traffic), after a vectorised
distance filter. The IDM/MOBIL behaviour models and the bicycle kinematics are highway-env's own.
"""

from __future__ import annotations

import bisect

import numpy as np
from highway_env.road.lane import AbstractLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark, Obstacle

LANE_WIDTH = AbstractLane.DEFAULT_WIDTH  # 4 m; lane k is centred at y = 4 k


class StalledVehicle(Obstacle):
    """A broken-down car standing in a lane (solid, never moves)."""

    LENGTH = 5.0
    WIDTH = 2.0


class Pedestrian(Obstacle):
    """A pedestrian crossing the road at walking speed; moved by the env each step."""

    LENGTH = 0.6
    WIDTH = 0.6


class StraightNetwork(RoadNetwork):
    """Lane lookup in O(1): the lane whose centre line is nearest in y."""

    def get_closest_lane_index(self, position, heading=None):
        n = len(self.graph["0"]["1"])
        return "0", "1", int(min(max(round(position[1] / LANE_WIDTH), 0), n - 1))

    @classmethod
    def build(cls, lanes: int, speed_limit: float, length: float) -> StraightNetwork:
        net = cls()
        net.graph = RoadNetwork.straight_road_network(lanes, length=length, speed_limit=speed_limit).graph
        return net


class StraightRoad(Road):
    """``Road`` whose neighbour queries bisect per-lane lists rebuilt once per step."""

    ego: Vehicle | None = None

    def act(self) -> None:
        self.index_lanes()
        for vehicle in self.vehicles:
            vehicle.act()

    def step(self, dt: float) -> None:
        for vehicle in self.vehicles:
            vehicle.step(dt)
        ego = self.ego
        if ego is None:
            return
        others = [o for o in self.vehicles + self.objects if o is not ego]
        if not others:
            return
        positions = np.array([o.position for o in others])
        reach = ego.diagonal + np.array([o.diagonal for o in others]) + ego.speed * dt + 1.0
        near = np.nonzero(np.sum((positions - ego.position) ** 2, axis=1) < reach**2)[0]
        for i in near:
            ego.handle_collisions(others[i], dt)

    def index_lanes(self) -> None:
        """Rebuild the per-lane lists, sorted by x, that :meth:`neighbour_vehicles` bisects."""
        lanes = len(self.network.graph["0"]["1"])
        objs = [o for o in self.vehicles + self.objects if not isinstance(o, Landmark)]
        ys = np.array([o.position[1] for o in objs])
        xs = np.array([o.position[0] for o in objs])
        self._lanes = []
        for k in range(lanes):
            idx = np.nonzero(np.abs(ys - LANE_WIDTH * k) <= LANE_WIDTH / 2 + 1.0)[0]
            order = idx[np.argsort(xs[idx], kind="stable")]
            self._lanes.append((xs[order].tolist(), [objs[i] for i in order]))

    def neighbour_vehicles(self, vehicle, lane_index=None):
        """(front, rear) objects in ``lane_index`` (default: the vehicle's lane) around ``vehicle``."""
        lane_index = lane_index or vehicle.lane_index
        xs, objs = self._lanes[lane_index[2]]
        i = bisect.bisect_left(xs, vehicle.position[0])
        front = next((o for o in objs[i:] if o is not vehicle), None)
        rear = next((o for o in reversed(objs[:i]) if o is not vehicle), None)
        return front, rear
