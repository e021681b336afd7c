"""The Driving-v0 lidar: beams cast against oriented boxes, each beam's sector catching what the beams miss,
the braking and crossing demands read off a scan, the emergency brake's hold and the side guard's threats."""

from __future__ import annotations

import numpy as np
import pytest

from envs.driving_sensors import braking_demand, crossing_demand, held, lidar, radar, side_threats

BEAMS, RANGE = 128, 200.0
FAR_EDGES = (-1000.0, 1000.0)  # road edges out of range: only the objects are seen
BEAM_ANGLES = np.arange(BEAMS) * (2 * np.pi / BEAMS)  # a scan's bearings, for the demands read off it


def scan(positions, sizes, velocities=None, ego_velocity=(0.0, 0.0), heading=0.0):
    positions = np.array(positions, dtype=float)
    sizes = np.array(sizes, dtype=float)
    velocities = np.zeros_like(positions) if velocities is None else np.array(velocities, dtype=float)
    return lidar(
        np.zeros(2),
        heading,
        np.array(ego_velocity, dtype=float),
        positions,
        np.zeros(len(positions)),
        sizes[:, 0],
        sizes[:, 1],
        velocities,
        FAR_EDGES,
        BEAMS,
        RANGE,
    )


def bearing(k: int) -> float:
    return 2 * np.pi * k / BEAMS


def test_a_pedestrian_between_two_beams_is_seen_in_its_sector_at_its_nearest_distance():
    # 3.5° is between beam 1 (2.8°) and beam 2 (5.6°), in beam 1's sector; at 60 m the beams pass it 0.7 m and
    # 2.2 m to either side of a 0.6 m pedestrian, so no beam hits it.
    angle = np.deg2rad(3.5)
    centre = 60.0 * np.array([np.cos(angle), np.sin(angle)])
    dist, closing, _ = scan([centre], [(0.6, 0.6)], ego_velocity=(20.0, 0.0))
    seen = np.flatnonzero(dist < RANGE)
    assert seen.tolist() == [1]
    expected = np.hypot(centre[0] - 0.3, centre[1] - 0.3)  # the box's nearest corner (axis-aligned box)
    assert dist[1] == pytest.approx(expected, rel=1e-6)
    assert closing[1] == pytest.approx(20.0 * np.cos(angle), rel=1e-6)  # standing, the ego driving at it


def test_a_beam_hit_nearer_than_the_sector_object_wins():
    # An 8 m wide box dead ahead (its centre in beam 0's sector), its rear face at 30 m, across beams −2..2, and
    # a pedestrian behind it in beam 2's sector: beam 2 reports the box it hits, not the pedestrian.
    truck = (32.5, 0.0)
    angle = bearing(2)
    pedestrian = 80.0 * np.array([np.cos(angle), np.sin(angle)])
    dist, _, _ = scan([truck, pedestrian], [(5.0, 8.0), (0.6, 0.6)])
    assert dist[2] == pytest.approx(30.0 / np.cos(angle), rel=1e-6)


@pytest.mark.parametrize(("lateral", "seen"), [(-5.5, True), (-7.2, False)])
def test_a_road_edge_hides_a_sector_object_only_if_it_lies_beyond_that_edge(lateral, seen):
    # The road edge 6 m to one side. Beam 126 (−5.6°) meets it at 61 m, before a pedestrian at 67 m in its
    # sector: one on the road (5.5 m across) is in front of the edge on the way to it and is seen there;
    # one on the shoulder (7.2 m across) is behind it and is not.
    centre = np.array([67.0, lateral])
    dist, _, _ = lidar(
        np.zeros(2),
        0.0,
        np.zeros(2),
        centre[None],
        np.zeros(1),
        np.full(1, 0.6),
        np.full(1, 0.6),
        np.zeros((1, 2)),
        (-6.0, 1000.0),
        BEAMS,
        RANGE,
    )
    edge_hit = 6.0 / np.sin(-bearing(126))
    assert edge_hit == pytest.approx(61.2, abs=0.1)
    expected = np.hypot(centre[0] - 0.3, abs(centre[1]) - 0.3)
    assert dist[126] == pytest.approx(expected if seen else edge_hit, rel=1e-6)


def test_each_sector_reports_its_nearest_object_with_that_objects_closing_speed():
    angle = np.deg2rad(-3.0)  # beam 127's sector (−2.8°), between beams
    direction = np.array([np.cos(angle), np.sin(angle)])
    dist, closing, _ = scan(
        [50.0 * direction, 90.0 * direction + np.array([0.0, 0.0])],
        [(0.6, 0.6), (0.6, 0.6)],
        velocities=[(-5.0, 0.0), (0.0, 0.0)],
    )
    assert np.flatnonzero(dist < RANGE).tolist() == [BEAMS - 1]
    assert dist[BEAMS - 1] < 50.0 and closing[BEAMS - 1] == pytest.approx(5.0 * np.cos(angle), rel=1e-6)


def test_sectors_turn_with_the_ego():
    # The ego heading 90°: an object straight "north" is in beam 0's sector.
    dist, _, _ = scan([(0.7, 70.0)], [(0.6, 0.6)], heading=np.pi / 2)
    assert dist[0] < RANGE and np.count_nonzero(dist < RANGE) == 1


@pytest.mark.parametrize("lateral", [1.2, -1.2])
def test_an_object_crossing_a_beam_reports_its_speed_across_it(lateral):
    # A wide box dead ahead walking sideways at 1.2 m/s (hit by beam 0 itself), and a pedestrian in beam 3's
    # sector doing the same: the closing speed shows only the ego's approach, the crossing speed their walk
    # (+ toward the next beam, counter-clockwise).
    angle = bearing(3) + np.deg2rad(0.5)
    pedestrian = 80.0 * np.array([np.cos(angle), np.sin(angle)])
    dist, closing, crossing = scan(
        [(40.0, 0.0), pedestrian], [(1.0, 4.0), (0.6, 0.6)], velocities=[(0.0, lateral)] * 2, ego_velocity=(20.0, 0.0)
    )
    assert dist[0] == pytest.approx(39.5) and closing[0] == pytest.approx(20.0)
    assert crossing[0] == pytest.approx(lateral)
    to_centre = pedestrian / np.linalg.norm(pedestrian)
    assert crossing[3] == pytest.approx(lateral * to_centre[0] + 20.0 * to_centre[1], rel=1e-6)
    misses = dist >= RANGE
    assert misses.any() and not crossing[misses].any()


def radar_objects(positions, sizes, velocities=None, accelerations=None, ego_velocity=(0.0, 0.0)):
    positions = np.array(positions, dtype=float)
    sizes = np.array(sizes, dtype=float)
    velocities = np.zeros_like(positions) if velocities is None else np.array(velocities, dtype=float)
    accelerations = np.zeros_like(positions) if accelerations is None else np.array(accelerations, dtype=float)
    ego_velocity = np.array(ego_velocity, dtype=float)
    args = (positions, np.zeros(len(positions)), sizes[:, 0], sizes[:, 1], velocities)
    return radar(np.zeros(2), 0.0, ego_velocity, *args, accelerations, RANGE)


def test_the_radar_sees_a_pedestrian_in_a_lidar_sector_a_nearer_car_holds():
    # A car 42 m ahead, 1.6 m aside (its centre in beam 1's sector, hit by beam 1), and a pedestrian 75 m ahead,
    # 5 m aside, 2.3 m clear of the car's line of sight: the lidar's sector holds only the car; the radar, one
    # line of sight per object, sees both, each at its own bearing.
    car, pedestrian = (42.0, 1.6), (75.0, 5.0)
    dist, _, _ = scan([car, pedestrian], [(5.0, 2.0), (0.6, 0.6)])
    sector = round(np.arctan2(5.0, 75.0) / bearing(1))
    assert sector == round(np.arctan2(1.6, 42.0) / bearing(1)) == 1 and dist[1] < 42.0
    assert np.count_nonzero(dist < RANGE) <= 2 and not (np.abs(dist - 74.7) < 0.5).any()
    r_dist, closing, _, r_bearing, _ = radar_objects([car, pedestrian], [(5.0, 2.0), (0.6, 0.6)], ego_velocity=(20, 0))
    assert len(r_dist) == 2 and r_bearing[1] == pytest.approx(np.arctan2(5.0, 75.0))
    assert closing[1] == pytest.approx(20.0 * np.cos(r_bearing[1]))


def test_the_radar_does_not_see_through_a_truck_but_sees_a_pedestrian_waiting_past_the_road_edge():
    # The road's edges 6 m to each side: the lidar's beams stop at them; the radar is not stopped by paint.
    truck, behind, kerb = (30.0, 0.0), (80.0, 1.0), (60.0, -7.0)
    sizes = [(10.0, 3.0), (0.6, 0.6), (0.6, 0.6)]
    r_dist, _, _, r_bearing, _ = radar_objects([truck, behind, kerb], sizes)
    assert r_dist[0] == 25.0 and len(r_dist) == 2  # the truck's rear face; the pedestrian behind it hidden
    assert r_bearing[1] == pytest.approx(np.arctan2(-7.0, 60.0))
    one = np.full(1, 0.6)
    dist, _, _ = lidar(np.zeros(2), 0.0, np.zeros(2), np.array([kerb]), np.zeros(1), one, one, np.zeros((1, 2)),
                       (-6.0, 6.0), BEAMS, RANGE)  # fmt: skip
    toward = round(np.arctan2(kerb[1], kerb[0]) / bearing(1)) % BEAMS
    assert dist[toward] == pytest.approx(6.0 / np.sin(-bearing(toward)))  # the beam toward it ends at the edge


def _gap_after_braking(gap: float, v: float, v_lead: float, b_lead: float, b: float, dt: float = 1e-3) -> float:
    """The least gap while the ego brakes at ``b`` behind a lead braking at ``b_lead`` (both to a standstill)."""
    least = gap
    while v > 0.0:
        v_lead = max(v_lead - b_lead * dt, 0.0)
        v = max(v - b * dt, 0.0)
        gap += (v_lead - v) * dt
        least = min(least, gap)
    return least


@pytest.mark.parametrize(
    ("gap", "v", "v_lead", "b_lead"),
    [(20.0, 20.0, 20.0, 6.0), (20.0, 25.0, 20.0, 2.0), (30.0, 20.0, 5.0, 4.0), (8.0, 15.0, 17.0, 7.0)],
)
def test_braking_demand_with_a_braking_lead_is_the_least_deceleration_that_stays_behind_it(gap, v, v_lead, b_lead):
    # The lead dead ahead, ``gap`` beyond the reach; one radar object. Braking at the demand leaves a gap of
    # about 0 (the least that stays clear); 3 % less closes it.
    mu_b_max, reach = 8.0, 3.5
    dist, closing = np.array([gap + reach]), np.array([v - v_lead])
    args = (dist, closing, np.zeros(1), mu_b_max, reach, 1.6)
    demand = braking_demand(*args, braking=np.array([b_lead]), speed=v)
    need = demand * mu_b_max
    assert 0.0 < need < mu_b_max
    assert _gap_after_braking(gap, v, v_lead, b_lead, need) == pytest.approx(0.0, abs=0.05)
    assert _gap_after_braking(gap, v, v_lead, b_lead, 0.97 * need) < -0.05
    # a lead that keeps its speed: the closing speed's own demand, as from a lidar scan
    still = braking_demand(*args, braking=np.zeros(1), speed=v)
    assert still == pytest.approx(max(v - v_lead, 0.0) ** 2 / (2 * gap) / mu_b_max)


def _seen_at(rel: np.ndarray, u: np.ndarray, heading: float) -> tuple[np.ndarray, ...]:
    """One object as the radar reports it (distance to its centre, closing and crossing speeds, bearing to the
    heading), at ``rel`` moving at ``u`` relative to the ego, both in the road's frame; the ego at ``heading``."""
    c, s = np.cos(heading), np.sin(heading)
    p_ego = np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]])  # the ego's frame
    u_ego = np.array([c * u[0] + s * u[1], -s * u[0] + c * u[1]])
    r, theta = np.hypot(*p_ego), np.arctan2(p_ego[1], p_ego[0])
    d, n = np.array([np.cos(theta), np.sin(theta)]), np.array([-np.sin(theta), np.cos(theta)])
    return np.array([r]), np.array([-u_ego @ d]), np.array([u_ego @ n]), np.array([theta])


def test_crossing_demand_along_the_road_sees_a_pedestrian_walking_into_the_lane_a_turned_heading_leaves():
    # Mid lane change at 20 m/s, the heading 0.2 rad toward a pedestrian 40 m down the road, 4 m to that side,
    # walking at 1.4 m/s into the ego's lane. Off the heading's line it lies on the other side and walks away
    # from it; along the road it walks into the path as the ego gets there.
    heading, mu_b_max, reach, half_width = 0.2, 8.0, 3.5, 1.6
    c, s = np.cos(heading), np.sin(heading)
    scan_ = _seen_at(np.array([40.0, 4.0]), np.array([-20.0 * c, -1.4 - 20.0 * s]), heading)
    assert scan_[0][0] * np.sin(scan_[3][0]) < -half_width  # on the other side of the heading's line
    assert crossing_demand(*scan_, mu_b_max, reach, half_width) == 0.0
    along_road = crossing_demand(*scan_, mu_b_max, reach, half_width, path_angle=-heading)
    assert along_road == pytest.approx((20.0 * c) ** 2 / (2 * (40.0 - reach)) / mu_b_max, rel=1e-6)


def test_the_demands_along_the_target_lane_see_a_pedestrian_a_lane_change_outruns_sideways():
    # Moving into the next lane at 21 m/s, the heading 0.15 rad, 1.35 m short of that lane's centre; a
    # pedestrian 33 m down the road, 2.2 m to the side the ego leaves, walks after it at 1.5 m/s. The ego moves
    # sideways faster (3.1 m/s), so along the heading and along the road it draws away. The target lane holds
    # its place: the pedestrian is in it from (3.55 − 1.6) ÷ 1.5 = 1.3 s, when the ego gets there.
    heading, mu_b_max, reach, half_width, offset = 0.15, 0.99 * 8.0, 3.5, 1.6, 1.35
    ego_v = 21.0 * np.array([np.cos(heading), np.sin(heading)])
    scan_ = _seen_at(np.array([33.0, -2.2]), np.array([0.0, 1.5]) - ego_v, heading)
    assert crossing_demand(*scan_, mu_b_max, reach, half_width) == 0.0
    assert crossing_demand(*scan_, mu_b_max, reach, half_width, path_angle=-heading) == 0.0
    target = crossing_demand(*scan_, mu_b_max, reach, half_width, 1.0, -heading, offset, ego_v[1])
    assert target == pytest.approx(ego_v[0] ** 2 / (2 * (33.0 - reach)) / mu_b_max, rel=1e-6)
    assert target > 0.7  # the emergency brake's θ
    # the path's own motion matters: a target lane that moved with the ego would see it draw away too
    assert crossing_demand(*scan_, mu_b_max, reach, half_width, 1.0, -heading, offset) == 0.0


def test_braking_demand_along_the_target_lane_sees_a_stalled_car_in_it():
    mu_b_max, reach, half_width = 0.8 * 8.0, 3.5, 1.6
    dist, closing, _ = scan([(50.0, 3.3)], [(5.0, 2.0)], ego_velocity=np.array([20.0, 0.0]))
    assert braking_demand(dist, closing, BEAM_ANGLES, mu_b_max, reach, half_width) == 0.0
    need = braking_demand(dist, closing, BEAM_ANGLES, mu_b_max, reach, half_width, path_offset=3.3)
    assert need == pytest.approx(20.0**2 / (2 * (47.5 - reach)) / mu_b_max, rel=0.02)


def _one_beam_scan(k: int, r: float, u: np.ndarray, beams: int = BEAMS) -> tuple[np.ndarray, ...]:
    """A scan with one object on beam ``k`` at range ``r`` moving at ``u`` (ego frame) relative to the ego."""
    theta = 2 * np.pi * k / beams
    d, n = np.array([np.cos(theta), np.sin(theta)]), np.array([-np.sin(theta), np.cos(theta)])
    dist, closing, crossing = np.full(beams, 200.0), np.zeros(beams), np.zeros(beams)
    dist[k], closing[k], crossing[k] = r, -u @ d, u @ n
    return dist, closing, crossing


def test_crossing_demand_is_the_deceleration_to_stop_before_an_object_walking_into_the_path():
    mu_b_max, reach, half_width = 0.6 * 8.0, 3.5, 1.6
    theta = 2 * np.pi * 2 / BEAMS
    px, py = 40 * np.cos(theta), 40 * np.sin(theta)  # 39.8 m ahead, 3.9 m to the left
    walking_in = _one_beam_scan(2, 40.0, np.array([-20.0, -1.4]))  # ego at 20 m/s, pedestrian at 1.4 m/s
    # in the path from (py − 1.6) / 1.4 = 1.7 s to 3.9 s; the ego gets there at (px − 3.5) / 20 = 1.8 s
    need = 20.0**2 / (2 * (px - reach)) / mu_b_max
    assert crossing_demand(*walking_in, BEAM_ANGLES, mu_b_max, reach, half_width) == pytest.approx(need, rel=1e-9)
    not_yet = braking_demand(walking_in[0], walking_in[1], BEAM_ANGLES, mu_b_max, reach, half_width)
    assert not_yet == 0.0  # not in the path yet
    walking_away = _one_beam_scan(2, 40.0, np.array([-20.0, 1.4]))
    standing = _one_beam_scan(2, 40.0, np.array([-20.0, 0.0]))  # a stalled car in the next lane
    too_far = _one_beam_scan(10, 40.0, np.array([-20.0, -1.4]))  # 18.8 m aside: in the path after 12 s
    late = _one_beam_scan(2, 40.0, np.array([-5.0, -1.4]))  # the ego at 5 m/s: it has crossed before the ego comes
    for other in (walking_away, standing, too_far, late):
        assert crossing_demand(*other, BEAM_ANGLES, mu_b_max, reach, half_width) == 0.0
    assert py > half_width


def test_braking_demand_along_the_road_sees_a_car_in_the_lane_that_a_turned_heading_misses():
    # Mid lane change: the heading 0.1 rad off the road, a stalled car 50 m down the ego's lane is 5 m off the
    # heading's line; read along the road (path_angle = −ψ) it is in the path.
    heading, mu_b_max, reach, half_width = 0.1, 0.8 * 8.0, 3.5, 1.6
    ego_velocity = 20.0 * np.array([np.cos(heading), np.sin(heading)])
    dist, closing, _ = scan([(50.0, 0.0)], [(5.0, 2.0)], ego_velocity=ego_velocity, heading=heading)
    assert braking_demand(dist, closing, BEAM_ANGLES, mu_b_max, reach, half_width) == 0.0
    need = (20.0 * np.cos(heading)) ** 2 / (2 * (47.5 - reach)) / mu_b_max  # to its rear, 47.5 m down the road
    along_road = braking_demand(dist, closing, BEAM_ANGLES, mu_b_max, reach, half_width, path_angle=-heading)
    assert along_road == pytest.approx(need, rel=0.02)


@pytest.mark.parametrize(
    ("position", "velocity", "ego_speed", "expected"),
    [
        ((5.5, 0.0), (0.0, 0.0), 0.5, True),  # a stalled car 0.5 m ahead of the bumper, the ego creeping
        ((5.5, 0.0), (0.0, 0.0), 0.0, True),  # the same, both standing
        ((5.5, 0.0), (2.0, 0.0), 0.5, False),  # a car pulling away
        ((5.5, 4.0), (0.0, 0.0), 0.5, False),  # beside, in the next lane
        ((7.5, 0.0), (0.0, 0.0), 0.5, False),  # 2.5 m ahead of the bumper: beyond the reach
        ((-6.0, 0.0), (0.0, 0.0), 0.5, False),  # behind
    ],
)
def test_the_hold_takes_an_object_in_the_path_within_the_reach_not_drawing_away(
    position, velocity, ego_speed, expected
):
    reach, half_width = 3.5, 1.6  # the env's: half the ego's 5 m length + 1 m; half a lane − 0.4 m
    positions, velocities = np.array([position]), np.array([velocity])
    sizes = np.array([5.0]), np.array([2.0])
    ego_velocity = np.array([ego_speed, 0.0])
    assert held(np.zeros(2), 0.0, ego_velocity, positions, *sizes, velocities, reach, half_width) is expected
    turned = np.array([[-position[1], position[0]]])  # the same, the ego heading +90°
    vel_turned = np.array([[-velocity[1], velocity[0]]])
    assert held(np.zeros(2), np.pi / 2, ego_velocity[::-1], turned, *sizes, vel_turned, reach, half_width) is expected


@pytest.mark.parametrize(
    ("position", "velocity", "width", "expected"),
    [
        ((0.0, 4.0), (0.0, -1.8), 2.0, (False, True)),  # beside on the right (+y), drifting in: 0.2 m in 1 s
        ((0.0, -4.0), (0.0, 1.8), 2.0, (True, False)),  # the same on the left
        ((0.0, 4.0), (0.0, -0.5), 2.0, (False, False)),  # drifting in, but 1.5 m apart in 1 s
        ((0.0, 2.3), (0.0, 0.0), 2.0, (False, True)),  # 0.3 m apart already, not closing
        ((0.0, 4.0), (0.0, 1.5), 2.0, (False, False)),  # drawing away
        ((10.0, 4.0), (-10.0, -1.5), 2.0, (False, False)),  # ahead now: the brake's, not the guard's
        ((5.5, 4.0), (0.0, -1.8), 2.0, (False, True)),  # its rear 0.5 m short of the ego's front: beside
        ((0.0, 2.0), (0.0, -1.5), 0.6, (False, False)),  # a pedestrian walking in: the brake's
    ],
)
def test_side_threats_are_vehicles_beside_the_ego_whose_gap_closes_below_the_guards(
    position, velocity, width, expected
):
    positions, velocities = np.array([position]), np.array([velocity])
    size = (np.array([5.0 if width > 1.0 else 0.6]), np.array([width]))
    got = side_threats(np.zeros(2), np.zeros(2), (5.0, 2.0), positions, *size, velocities, 0.5, 1.0)
    assert got == expected
