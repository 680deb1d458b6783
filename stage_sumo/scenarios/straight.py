"""Generator of the `straight` family: a multi-lane road of two constant-curvature sections.

Each section is a straight line (curvature 0), or an arc of radius 1/|curvature| bending
left (+) or right (-); two sections make straights, single bends and S-bends. The ego
drives both in the rightmost lane behind two slow leaders; the lanes to its left carry
faster traffic, and two-way maps have an opposite carriageway (its own edges, laid out by
netconvert on the other side of the shared centre line).
"""

from __future__ import annotations

import math

from stage_sumo.scenarios.family import Choice, Integer, Real
from stage_sumo.scenarios.generators import MapSources
from stage_sumo.scenarios.plainxml import Edge, Node, edges_xml, kmh_to_mps, nodes_xml

PARAMETERS = {
    "lanes": Integer(2, 5),
    "two_way": Choice((True, False)),
    "opposite_lanes": Integer(1, 3),
    "lane_width_m": Real(2.5, 5.0),
    "speed_kmh": Real(30.0, 100.0),
    "first_curvature_per_m": Real(-0.01, 0.01, decimals=4),
    "second_curvature_per_m": Real(-0.01, 0.01, decimals=4),
    "first_length_m": Real(200.0, 600.0),
    "second_length_m": Real(200.0, 600.0),
    "passing_vehicles_per_hour": Real(0.0, 1200.0),
    "opposite_vehicles_per_hour": Real(0.0, 1500.0),
    "slow_leader_speed_factor": Real(0.3, 0.9),
}
"""Hard limits: a radius under 100 m (|curvature| > 0.01) is a different road class; a section under 200 m
leaves no room to overtake."""

SHAPE_STEP_M = 5.0
DEPART_M = 100.0
"""The ego's spawn, metres along the road: traffic entering at the road's start has settled into its lanes
by then (40 m, as the fixed map, had fresh passing vehicles closing in on the ego's first lane change)."""
GOAL_BEFORE_END_M = 60.0


def arc(x: float, y: float, heading: float, curvature: float, length: float) -> list[tuple[float, float]]:
    """Points every SHAPE_STEP_M along a constant-curvature curve (exact, not integrated)."""
    count = max(2, int(math.ceil(length / SHAPE_STEP_M)) + 1)
    points = []
    for i in range(count):
        s = length * i / (count - 1)
        if abs(curvature) < 1e-9:
            points.append((x + s * math.cos(heading), y + s * math.sin(heading)))
        else:
            h = heading + curvature * s
            points.append((x + (math.sin(h) - math.sin(heading)) / curvature,
                           y - (math.cos(h) - math.cos(heading)) / curvature))
    return points


def lane_layout(p: dict) -> dict[str, tuple[int, float]]:
    """Edge -> (lanes, lane width) the built network must have (the geometry check)."""
    layout = {"A2B": (p["lanes"], p["lane_width_m"]), "B2D": (p["lanes"], p["lane_width_m"])}
    if p["two_way"]:
        layout.update({"D2B": (p["opposite_lanes"], p["lane_width_m"]), "B2A": (p["opposite_lanes"], p["lane_width_m"])})
    return layout


PRIORITY_STREAM = None
"""No junction: the route must have no conflict at all."""


def build(p: dict, name: str, traffic: dict) -> MapSources:
    first = arc(0.0, 0.0, 0.0, p["first_curvature_per_m"], p["first_length_m"])
    heading_b = p["first_curvature_per_m"] * p["first_length_m"]
    second = arc(*first[-1], heading_b, p["second_curvature_per_m"], p["second_length_m"])
    (ax, ay), (bx, by), (dx, dy) = first[0], first[-1], second[-1]
    nodes = [Node("A", ax, ay, "dead_end"), Node("B", bx, by), Node("D", dx, dy, "dead_end")]
    road = dict(speed_mps=kmh_to_mps(p["speed_kmh"]), lane_width_m=p["lane_width_m"], priority=2)
    edges = [Edge("A2B", "A", "B", lanes=p["lanes"], shape=tuple(first), **road),
             Edge("B2D", "B", "D", lanes=p["lanes"], shape=tuple(second), **road)]
    two_way = bool(p["two_way"])
    if two_way:
        edges += [Edge("D2B", "D", "B", lanes=p["opposite_lanes"], shape=tuple(second[::-1]), **road),
                  Edge("B2A", "B", "A", lanes=p["opposite_lanes"], shape=tuple(first[::-1]), **road)]
    flows = [{"id": f"passing_{lane}", "route": ["A2B", "B2D"], "lane": lane,
              "vehicles_per_hour": p["passing_vehicles_per_hour"]} for lane in range(1, p["lanes"])]
    if two_way:
        flows.append({"id": "opposite", "route": ["D2B", "B2A"], "vehicles_per_hour": p["opposite_vehicles_per_hour"]})
    factor = p["slow_leader_speed_factor"]
    leaders = [{"lane": 0, "ahead_m": [25.0, 45.0], "speed_factor": [factor, round(factor + 0.04, 2)]},
               {"lane": 0, "ahead_m": [110.0, 170.0], "speed_factor": [factor, round(factor + 0.04, 2)]}]
    route_m = p["first_length_m"] + p["second_length_m"] - DEPART_M - GOAL_BEFORE_END_M
    speed = kmh_to_mps(p["speed_kmh"])
    scenario = {
        "name": name,
        "description": f"{p['lanes']}-lane {'two-way' if two_way else 'one-way'} road with slower vehicles ahead "
                       f"(curvature {p['first_curvature_per_m']:+.4f} / {p['second_curvature_per_m']:+.4f} 1/m).",
        "network": {"sources": [f"{name}.nod.xml", f"{name}.edg.xml"]},
        # Long enough to follow the slowest leader all the way, with a margin.
        "episode_length_s": round(route_m / (factor * speed) + 15.0, 1),
        "ego": {"route": ["A2B", "B2D"], "depart_pos_m": DEPART_M, "depart_lane": 0,
                "depart_speed_mps": [round(0.55 * speed, 1), round(0.8 * speed, 1)],
                "goal_pos_m": round(p["second_length_m"] - GOAL_BEFORE_END_M, 2)},
        "traffic": {"warmup_s": 12.0, "speed_factor": {"mean": 1.0, "std": 0.08, "min": 0.8, "max": 1.15},
                    **traffic, "flows": flows, "slow_leaders": leaders},
    }
    files = {
        f"{name}.nod.xml": nodes_xml(nodes, "two road sections A-B-D"),
        f"{name}.edg.xml": edges_xml(edges, f"{p['lanes']} lanes in the ego's direction"
                                            + (f", {p['opposite_lanes']} opposite" if two_way else ", one-way")),
    }
    return MapSources(files=files, scenario=scenario)
