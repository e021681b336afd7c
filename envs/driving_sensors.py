"""Vectorised sensors for ``Driving-v0``: a 2-D lidar, a radar's object list and a top-down grayscale camera.

Lidar: ``B`` beams at angles ``ψ_ego + 2π k / B`` (beam 0 points straight ahead, counter-clockwise).
Each beam is intersected with every object's oriented rectangle by the slab method in the box frame,
and with the two road edges ``y = y_left``, ``y = y_right``. Each beam also stands for its angular
sector ``|θ − 2π k / B| ≤ π / B``: an object whose centre lies in the sector is reported at its nearest
distance ``‖max(|o| − ½(l, w), 0)‖`` (``o``: the ego in the box frame) when that is nearer than the
object the beam hits and than the road edge on the way to the object's centre, as highway-env's
``LidarObservation`` marks an obstacle's centre sector. (The beam's own edge hit does not hide it: at a
shallow angle a beam meets an edge before an object on the road in front of that edge.) So an object narrower
than the gap between two beams (a pedestrian at 0.6 m is that beyond 12 m at 128 beams) is still seen at
any range. Per beam it returns the distance (``max_range`` when nothing), the closing speed
``−(v_obj − v_ego) · d̂`` of the object found (> 0 when approaching; 0 for road edges and misses), with
``d̂`` the beam's direction for a hit and the direction to the centre for a sector's object, and its
crossing speed ``(v_obj − v_ego) · n̂``, ``n̂`` = ``d̂`` turned +90° (toward the next beam): the motion
across the beam that a range and a closing speed alone show only over several scans (a pedestrian
walking into the ego's lane, a car drifting toward it).

Radar: one line of sight per object, from the ego to the object's centre; the object is seen when no
other object's box lies on that line before it. A road edge is paint, not a wall: a pedestrian about to
step off the kerb is seen, where the lidar's beams stop at the edge. (The lidar's sector holds one object
and places it at the beam's angle, up to half a sector off.) Each seen object is reported at its nearest
distance ``r``, its bearing ``θ`` to the heading, its closing and crossing speeds (as the lidar's, along the
line of sight) and its deceleration along that line, ``b = max(0, −a · d̂)``, ``a`` its acceleration as
the env tracks it from one step to the next. The demands below take either a scan (``θ_k = 2π k ÷ B``)
(a lidar's beams, at ``θ_k = 2π k ÷ B``, would do as well).

Braking demand: the deceleration needed to stop behind the nearest object in the ego's path, as a
fraction of the road's limit, the largest over the beams (or radar objects) ahead within ``half_width``
of the ego's centre line (``|r_k sin θ_k|``), with ``c_k`` the closing speed and ``g_k = r_k cos θ_k −
reach`` the gap along the ego's heading (at least 0.5 m): ``c_k² ÷ (2 g_k) ÷ (μ b_max)`` for an object
that keeps its speed (``c_k > 0``), and for one braking at ``b_k`` (radar), the least constant
deceleration that stays behind it, ``b_k + c_k² ÷ (2 g_k)`` if the gap is least while both still move
(``2 g_k b_k < c_k v_k``, ``v_k = v cos θ_k − c_k`` its speed), else ``v² ÷ (2 (g_k + v_k² ÷ (2 b_k)))``,
behind where it stops. 1 means full braking now. With ``path_angle = α`` the path runs at ``α`` to the
heading instead (``θ_k − α`` for ``θ_k``): ``α = −ψ`` reads the path along the road, where a lane change
straightens out.

Crossing demand: the same deceleration for the objects about to enter that path from the side (a
pedestrian walking into the lane, a car drifting into it), from one scan's ranges, closing and crossing
speeds. A beam's object sits at ``p = r_k d̂_k`` and moves at ``u = −v_k d̂_k + c_k n̂_k`` relative to the
ego (``c_k``: the crossing speed); one outside the path (``|p_y| ≥ half_width``) moving toward its centre
line at ``u_in = −sign(p_y) u_y > 0.2 m/s`` is in the path between ``t_in = (|p_y| − half_width) ÷ u_in``
and ``t_out = (|p_y| + half_width) ÷ u_in``. The ego reaches it at ``t_reach = g ÷ (−u_x)``, with ``g =
p_x − reach`` (at least 0.5 m); when ``[t_in, t_out]`` overlaps ``t_reach ± margin_s`` the demand is
``u_x² ÷ (2 g) ÷ (μ b_max)``, the largest over such beams; ``path_angle`` as for the braking demand.

Both demands also read a path beside the ego: ``path_offset = Δ`` shifts its centre line by ``Δ`` across it
(``p_y − Δ`` for ``p_y``), the lane a lane change is heading into (both demands) or the ego's own lane,
the one it drifts in, leaves or overshoots the centre of (the crossing demand). That path holds its place
while the ego moves across it at ``w`` (``path_drift``), so an object's speed toward it is ``u_y + w``: a
pedestrian walking into the target lane more slowly than the ego moves sideways draws away from the ego's
line now and still meets the ego in that lane.

Hold: an object in the path whose near end is within ``reach`` of the ego's centre and that is not
drawing away (``held``), from the objects' boxes as a short-range radar sees them (not the road edges):
the emergency brake holds a creeping ego behind it.

Side threats: the objects beside the ego now, their lengths overlapping along the road within 1 m
(``|Δx| < ½(l + l_o) + 1``), from their boxes as short-range corner radars see them (as for the hold),
whose lateral gap to the ego's side ``|Δy(t)| − ½(w + w_o)`` falls below ``gap`` at some ``t ∈ [0,
horizon]`` at the current relative velocity, while the gap closes (``sign(Δy) Δv_y < 0``) or while it is short
now: the side guard's trigger, one flag per side of the ego. Vehicles only (1 m wide or more): a pedestrian
crosses the whole path, so steering away from one's side can meet it (the emergency brake's to handle).

Camera: an ego-centred, world-aligned ``H × W`` raster (``resolution`` m per pixel): off-road 0, road
surface 0.25, lane lines 0.5, the ego 0.75, other objects 1.0, drawn with PIL.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

_BOX = np.array([[-0.5, -0.5], [-0.5, 0.5], [0.5, 0.5], [0.5, -0.5]])


def lidar(
    ego_xy: np.ndarray,
    ego_heading: float,
    ego_velocity: np.ndarray,
    positions: np.ndarray,
    headings: np.ndarray,
    lengths: np.ndarray,
    widths: np.ndarray,
    velocities: np.ndarray,
    road_edges: tuple[float, float],
    beams: int,
    max_range: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distances, closing speeds and crossing speeds, each ``[B]`` (see the module docstring)."""
    angles = ego_heading + np.arange(beams) * (2 * np.pi / beams)
    d = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # [B, 2]
    dist = _edge_distance(ego_xy[1], d, road_edges)
    closing = np.zeros(beams)
    crossing = np.zeros(beams)

    if len(positions):
        rel = positions - ego_xy
        keep = np.einsum("ij,ij->i", rel, rel) < (max_range + lengths) ** 2
        if keep.any():
            rel, h, hl, hw, vel = rel[keep], headings[keep], lengths[keep] / 2, widths[keep] / 2, velocities[keep]
            t_hit, ox, oy = _box_hits(d, rel, h, hl, hw)  # [B, N]
            j = np.argmin(t_hit, axis=1)
            t_obj = t_hit[np.arange(beams), j]  # the nearest object each beam hits (inf: none)
            obj_first = t_obj < dist
            dist = np.where(obj_first, t_obj, dist)
            rel_vel = vel[j] - ego_velocity  # [B, 2]
            closing = np.where(obj_first, -np.sum(rel_vel * d, axis=1), 0.0)
            crossing = np.where(obj_first, rel_vel[:, 1] * d[:, 0] - rel_vel[:, 0] * d[:, 1], 0.0)  # · (−d_y, d_x)

            # Sectors: each object at its nearest distance in the beam whose sector holds its centre.
            near = np.hypot(np.maximum(np.abs(ox) - hl, 0.0), np.maximum(np.abs(oy) - hw, 0.0))
            bearing = np.arctan2(rel[:, 1], rel[:, 0]) - ego_heading
            sector = np.round(bearing * beams / (2 * np.pi)).astype(int) % beams
            order = np.lexsort((near, sector))  # by sector, nearest first
            first = order[np.unique(sector[order], return_index=True)[1]]  # the nearest object per sector
            k = sector[first]
            to_centre = rel[first] / np.maximum(np.linalg.norm(rel[first], axis=1, keepdims=True), 1e-9)
            # hidden by what the beam hits first, or by a road edge crossed on the way to the object's centre
            nearer = near[first] < np.minimum(t_obj[k], _edge_distance(ego_xy[1], to_centre, road_edges))
            k, obj, to_centre = k[nearer], first[nearer], to_centre[nearer]
            dist[k] = near[obj]
            rel_vel = vel[obj] - ego_velocity
            closing[k] = -np.sum(rel_vel * to_centre, axis=1)
            crossing[k] = rel_vel[:, 1] * to_centre[:, 0] - rel_vel[:, 0] * to_centre[:, 1]

    miss = dist > max_range
    dist[miss] = max_range
    closing[miss] = 0.0
    crossing[miss] = 0.0
    return dist, closing, crossing


def _box_hits(
    directions: np.ndarray, rel: np.ndarray, headings: np.ndarray, half_lengths: np.ndarray, half_widths: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rays from the ego along ``directions`` ``[R, 2]`` against the oriented boxes centred at ``rel`` ``[N, 2]``
    (slab method in each box frame): the distance ``[R, N]`` at which each ray enters each box (inf: a miss;
    0 from inside), and the ego's origin in each box frame ``ox``, ``oy`` ``[N]``."""
    c, s = np.cos(headings), np.sin(headings)
    ox = -(rel[:, 0] * c + rel[:, 1] * s)
    oy = -(-rel[:, 0] * s + rel[:, 1] * c)
    dx = directions[:, :1] * c + directions[:, 1:] * s
    dy = -directions[:, :1] * s + directions[:, 1:] * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t1x, t2x = (-half_lengths - ox) / dx, (half_lengths - ox) / dx
        t1y, t2y = (-half_widths - oy) / dy, (half_widths - oy) / dy
    t_near = np.maximum(np.minimum(t1x, t2x), np.minimum(t1y, t2y))
    t_far = np.minimum(np.maximum(t1x, t2x), np.maximum(t1y, t2y))
    hit = t_far >= np.maximum(t_near, 0.0)
    return np.where(hit, np.maximum(t_near, 0.0), np.inf), ox, oy


def radar(
    ego_xy: np.ndarray,
    ego_heading: float,
    ego_velocity: np.ndarray,
    positions: np.ndarray,
    headings: np.ndarray,
    lengths: np.ndarray,
    widths: np.ndarray,
    velocities: np.ndarray,
    accelerations: np.ndarray,
    max_range: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The objects in the ego's line of sight, as a radar's object list: ``(dist, closing, crossing,
    bearing, braking)``, each ``[M]`` (see the module docstring)."""
    empty = np.zeros(0)
    if not len(positions):
        return empty, empty, empty, empty, empty
    rel = positions - ego_xy
    centre = np.maximum(np.linalg.norm(rel, axis=1), 1e-9)
    to_centre = rel / centre[:, None]
    t_hit, ox, oy = _box_hits(to_centre, rel, headings, lengths / 2, widths / 2)  # [N rays, N boxes]
    near = np.hypot(np.maximum(np.abs(ox) - lengths / 2, 0.0), np.maximum(np.abs(oy) - widths / 2, 0.0))
    own = np.diagonal(t_hit).copy()
    np.fill_diagonal(t_hit, np.inf)
    seen = (t_hit.min(axis=1) >= own) & (near <= max_range)  # a road edge is paint, not a wall
    rel_vel = velocities[seen] - ego_velocity
    to_centre = to_centre[seen]
    closing = -np.sum(rel_vel * to_centre, axis=1)
    crossing = rel_vel[:, 1] * to_centre[:, 0] - rel_vel[:, 0] * to_centre[:, 1]
    bearing = np.arctan2(rel[seen, 1], rel[seen, 0]) - ego_heading
    braking = np.maximum(-np.sum(accelerations[seen] * to_centre, axis=1), 0.0)
    return near[seen], closing, crossing, bearing, braking


def _edge_distance(y: float, directions: np.ndarray, road_edges: tuple[float, float]) -> np.ndarray:
    """Distance ``[B]`` along each direction (``[B, 2]``) from height ``y`` to the first road edge, the lines
    ``y = c``: ``t = (c − y) ÷ d_y`` for ``t > 0`` (inf: none)."""
    dist = np.full(len(directions), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for edge in road_edges:
            t = (edge - y) / directions[:, 1]
            dist = np.where((t > 0) & (t < dist), t, dist)
    return dist


def braking_demand(
    dist: np.ndarray,
    closing: np.ndarray,
    bearing: np.ndarray,
    mu_b_max: float,
    reach: float,
    half_width: float,
    path_angle: float = 0.0,
    braking: np.ndarray | None = None,
    speed: float = 0.0,
    path_offset: float = 0.0,
) -> float:
    """The braking demand (see the module docstring) of the objects at ``dist``, ``bearing`` (``[M]``, to the
    heading) closing at ``closing``, braking at ``braking`` along the line of sight (none: keeping their
    speed), the ego at ``speed``; clipped to [0, 5]."""
    theta = bearing - path_angle
    ahead = dist * np.cos(theta)
    b_lead = np.zeros(len(dist)) if braking is None else np.minimum(braking, mu_b_max)
    beside = dist * np.sin(theta) - path_offset
    in_path = (ahead > 0.0) & (np.abs(beside) < half_width) & ((closing > 0.0) | (b_lead > 0.0))
    if not in_path.any():
        return 0.0
    gap, c, b_lead = np.maximum(ahead[in_path] - reach, 0.5), closing[in_path], b_lead[in_path]
    v_lead = np.maximum(speed * np.cos(theta[in_path]) - c, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        # both still moving when the gap is least (t* = 2g ÷ c before the lead stops at v_l ÷ b_l)
        both_moving = (c > 0.0) & (2.0 * gap * b_lead < c * v_lead)
        behind_stop = np.where(b_lead > 0.0, speed**2 / (2.0 * (gap + v_lead**2 / (2.0 * b_lead))), 0.0)
    need = np.where(both_moving, b_lead + np.maximum(c, 0.0) ** 2 / (2.0 * gap), behind_stop)
    need = np.where(b_lead > 0.0, need, np.maximum(c, 0.0) ** 2 / (2.0 * gap))
    return float(np.clip(np.max(need) / mu_b_max, 0.0, 5.0))


def held(
    ego_xy: np.ndarray,
    ego_heading: float,
    ego_velocity: np.ndarray,
    positions: np.ndarray,
    lengths: np.ndarray,
    widths: np.ndarray,
    velocities: np.ndarray,
    reach: float,
    half_width: float,
) -> bool:
    """Whether an object (``[N]`` arrays; road edges are none) is in the ego's path within ``reach`` of its
    centre along its heading and not drawing away: the emergency brake's hold on a creeping ego, whose
    braking demand stays low however close it gets (``v²`` is small)."""
    if not len(positions):
        return False
    along = np.array([np.cos(ego_heading), np.sin(ego_heading)])
    rel = positions - ego_xy
    ahead, beside = rel @ along, rel @ np.array([-along[1], along[0]])
    closing = -(velocities - ego_velocity) @ along
    in_path = (ahead > 0.0) & (np.abs(beside) < half_width + widths / 2) & (ahead - lengths / 2 <= reach)
    return bool((in_path & (closing >= 0.0)).any())


def side_threats(
    ego_xy: np.ndarray,
    ego_velocity: np.ndarray,
    ego_size: tuple[float, float],
    positions: np.ndarray,
    lengths: np.ndarray,
    widths: np.ndarray,
    velocities: np.ndarray,
    gap: float,
    horizon_s: float,
    samples: int = 6,
) -> tuple[bool, bool]:
    """Whether an object (``[N]`` arrays, road frame: x along the road, +y to the ego's right) threatens the
    ego's side, ``(left, right)`` (see the module docstring): the side guard's trigger."""
    if not len(positions):
        return False, False
    t = np.linspace(0.0, horizon_s, samples)[:, None]
    rel, rel_v = positions - ego_xy, velocities - ego_velocity
    dy = rel[:, 1] + rel_v[:, 1] * t  # [T, N]
    beside = np.abs(rel[:, 0]) < (ego_size[0] + lengths) / 2.0 + 1.0  # now: one ahead is the brake's
    near = beside & (np.abs(dy) - (ego_size[1] + widths) / 2.0 < gap)
    side = np.sign(rel[:, 1])
    vehicle = widths >= 1.0  # a pedestrian walks across the ego's path: moving away from one may meet it
    threat = vehicle & near.any(axis=0) & ((side * rel_v[:, 1] < 0.0) | near[0])  # the gap closes or is short
    return bool((threat & (side < 0)).any()), bool((threat & (side > 0)).any())


def crossing_demand(
    dist: np.ndarray,
    closing: np.ndarray,
    crossing: np.ndarray,
    bearing: np.ndarray,
    mu_b_max: float,
    reach: float,
    half_width: float,
    margin_s: float = 1.0,
    path_angle: float = 0.0,
    path_offset: float = 0.0,
    path_drift: float = 0.0,
) -> float:
    """The crossing demand (see the module docstring) of the objects at ``dist``, ``bearing`` (``[M]``, to
    the heading) with closing and crossing speeds ``closing``, ``crossing``; clipped to [0, 5]."""
    theta = bearing - path_angle
    cos, sin = np.cos(theta), np.sin(theta)
    px, py = dist * cos, dist * sin - path_offset
    ux = -closing * cos - crossing * sin  # u = −v d̂ + c n̂, n̂ = (−sin θ, cos θ)
    uy = -closing * sin + crossing * cos + path_drift
    u_in = -np.sign(py) * uy
    gap = np.maximum(px - reach, 0.5)
    candidate = (px > 0.0) & (np.abs(py) >= half_width) & (u_in > 0.2) & (ux < 0.0)
    if not candidate.any():
        return 0.0
    u_in, gap, ux, side = u_in[candidate], gap[candidate], ux[candidate], np.abs(py[candidate])
    t_in, t_out, t_reach = (side - half_width) / u_in, (side + half_width) / u_in, gap / -ux
    conflict = (t_in <= t_reach + margin_s) & (t_out >= t_reach - margin_s)
    if not conflict.any():
        return 0.0
    return float(np.clip(np.max(ux[conflict] ** 2 / (2.0 * gap[conflict])) / mu_b_max, 0.0, 5.0))


def _corners(rel: np.ndarray, headings: np.ndarray, lengths: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """Corners ``[n, 4, 2]`` of oriented rectangles centred at ``rel``."""
    c, s = np.cos(headings)[:, None], np.sin(headings)[:, None]
    local = _BOX[None] * np.stack([lengths, widths], axis=1)[:, None, :]
    wx = local[..., 0] * c - local[..., 1] * s + rel[:, :1]
    wy = local[..., 0] * s + local[..., 1] * c + rel[:, 1:]
    return np.stack([wx, wy], axis=-1)


def camera(
    ego_xy: np.ndarray,
    ego_box: tuple[float, float, float],
    positions: np.ndarray,
    headings: np.ndarray,
    lengths: np.ndarray,
    widths: np.ndarray,
    lane_centres: np.ndarray,
    lane_width: float,
    size: int,
    resolution: float,
) -> np.ndarray:
    """Top-down ``[size, size]`` float32 image in [0, 1], rows = +y, columns = +x, ego at the centre.

    ``ego_box`` is the ego's (heading, length, width).
    """
    img = Image.new("L", (size, size), 0)
    draw = ImageDraw.Draw(img)
    half = lane_width / 2

    def row(y: float) -> float:
        return (y - ego_xy[1]) / resolution + size / 2

    draw.rectangle([0, row(lane_centres[0] - half), size, row(lane_centres[-1] + half)], fill=64)
    for y in np.r_[lane_centres - half, lane_centres[-1] + half]:
        draw.line([0, row(y), size, row(y)], fill=128)
    heading, length, width = ego_box
    ego = _corners(np.zeros((1, 2)), np.array([heading]), np.array([length]), np.array([width]))
    draw.polygon([tuple(p) for p in (ego[0] / resolution + size / 2).tolist()], fill=192)
    if len(positions):
        rel = positions - ego_xy
        view = size * resolution / 2 + 5.0
        vis = (np.abs(rel[:, 0]) < view) & (np.abs(rel[:, 1]) < view)
        pixels = _corners(rel[vis], headings[vis], lengths[vis], widths[vis]) / resolution + size / 2
        for poly in pixels.tolist():
            draw.polygon([tuple(p) for p in poly], fill=255)
    return np.asarray(img, dtype=np.float32) / 255.0
