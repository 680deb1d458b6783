"""Lane paths for scripted drivers: chains of SUMO lanes as one polyline, plus where vehicles are on them.

A scripted driver never steers towards "the route" in the abstract: it follows
one concrete chain of lanes (a lane of each route edge and the internal lanes
that join them), because that chain decides which lane it turns into and which
vehicles are in front of it. Changing lanes means switching to another chain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stage_sumo.sim.geometry import wrap_angle
from stage_sumo.sim.lanes import LanePath, project_points
from stage_sumo.sim.roadmap import RoadMap


class NoRouteFromLane(ValueError):
    """The route cannot be driven on from this lane without a lane change (on a real network, say, a
    straight-only lane beside the turning lane): no lane to change into, for a driver or the shield."""


def route_lane_path(roadmap: RoadMap, start_lane: str, preferred_index: dict[str, int] | None = None) -> LanePath:
    """The lane chain from `start_lane` to the end of the route.

    At each junction the connection into the next route edge whose target lane
    index is closest to `preferred_index[edge]` is taken (default: the same
    index as the current lane), which is how a driver picks its turning lane.
    """
    preferred_index = preferred_index or {}
    route = list(roadmap.route_edges)
    lane = roadmap.lanes[start_lane]
    ids = [start_lane]
    k = route.index(lane.edge_id)
    current = start_lane
    for next_edge in route[k + 1:]:
        chains = [c for c in roadmap.lane_successors(current, next_edge) if c]
        if not chains:
            raise NoRouteFromLane(f"lane {current} does not connect to {next_edge}")
        rest = tuple(route[route.index(next_edge) + 1:])
        # Where a road widens, keep to lanes from which the rest of the route can be driven without a lane change.
        chains = [c for c in chains if _reaches(roadmap, c[-1], rest)] or chains
        want = preferred_index.get(next_edge, roadmap.lanes[current].index)
        chain = min(chains, key=lambda c: (abs(_index_of(c[-1]) - want), _index_of(c[-1])))
        ids.extend(chain)
        current = chain[-1]
    return LanePath.build(roadmap, ids)


def feeding_lanes(roadmap: RoadMap, lane_id: str) -> list[str]:
    """The lane of the previous route edge, and the internal lanes after it, that lead into `lane_id`.

    [] on the route's first edge. A vehicle there is already behind whoever moves into
    `lane_id` near its start, so the rear gap of a lane change must see it.
    """
    route = list(roadmap.route_edges)
    edge = roadmap.lanes[lane_id].edge_id
    if edge not in route or route.index(edge) == 0:
        return []
    index = roadmap.lanes[lane_id].index
    options = [[lane.id, *chain[:-1]] for lane in roadmap.lanes_of_edge(route[route.index(edge) - 1])
               for chain in roadmap.lane_successors(lane.id, edge) if chain and chain[-1] == lane_id]
    if not options:
        return []
    return min(options, key=lambda c: abs(roadmap.lanes[c[0]].index - index))


def _reaches(roadmap: RoadMap, lane_id: str, rest: tuple[str, ...]) -> bool:
    """Whether lane connections lead from `lane_id` through every edge of `rest` in turn."""
    if not rest:
        return True
    return any(_reaches(roadmap, chain[-1], rest[1:]) for chain in roadmap.lane_successors(lane_id, rest[0]) if chain)


def _index_of(lane_id: str) -> int:
    return int(lane_id.rsplit("_", 1)[1])


@dataclass
class PathVehicles:
    """Other vehicles seen along a path: arc length of their centre, lateral offset, speed along the path."""

    index: np.ndarray
    """Positions in the traffic snapshot."""
    s: np.ndarray
    lateral: np.ndarray
    along_speed: np.ndarray
    half_extent_across: np.ndarray
    """Half of each vehicle's footprint measured across the path (m)."""
    half_extent_along: np.ndarray
    aligned: np.ndarray
    """True where the vehicle drives in the path's direction (within 45 degrees)."""


def vehicles_on_path(path: LanePath, traffic, ego_width_m: float, margin_m: float = 0.3,
                     near: np.ndarray | None = None) -> PathVehicles:
    """Vehicles whose footprint reaches into the corridor the ego sweeps along `path`.

    Crossing vehicles count too (with their speed projected on the path), so a
    vehicle that stands across the ego's way is an obstacle and not invisible.
    """
    n = len(traffic)
    idx = np.arange(n) if near is None else np.flatnonzero(near)
    if n == 0 or len(idx) == 0:
        z = np.zeros(0)
        return PathVehicles(np.zeros(0, dtype=int), z, z, z, z, z, np.zeros(0, dtype=bool))
    s, lateral, direction, _ = project_points(path.line, traffic.x[idx], traffic.y[idx])
    rel = wrap_angle(traffic.heading[idx] - direction)
    c, sn = np.abs(np.cos(rel)), np.abs(np.sin(rel))
    across = c * traffic.width[idx] / 2 + sn * traffic.length[idx] / 2
    along = c * traffic.length[idx] / 2 + sn * traffic.width[idx] / 2
    inside = np.abs(lateral) < ego_width_m / 2 + across + margin_m
    # Projections clamped to the path's ends are not on the path.
    inside &= (s > 1e-3) & (s < path.length - 1e-3)
    keep = np.flatnonzero(inside)
    return PathVehicles(index=idx[keep], s=s[keep], lateral=lateral[keep],
                        along_speed=np.maximum(traffic.speed[idx][keep] * np.cos(rel[keep]), 0.0),
                        half_extent_across=across[keep], half_extent_along=along[keep],
                        aligned=(np.cos(rel[keep]) > math.cos(math.radians(45.0))))


def lane_neighbours(pv: PathVehicles, s_ego: float, aligned_only: bool = True) -> tuple[int | None, int | None]:
    """Positions in `pv` of the nearest vehicle ahead of and behind arc length s_ego (None if none)."""
    mask = pv.aligned if aligned_only else np.ones(len(pv.s), dtype=bool)
    ahead = np.flatnonzero(mask & (pv.s >= s_ego))
    behind = np.flatnonzero(mask & (pv.s < s_ego))
    front = int(ahead[np.argmin(pv.s[ahead])]) if len(ahead) else None
    rear = int(behind[np.argmax(pv.s[behind])]) if len(behind) else None
    return front, rear
