"""Generator of the `right_turn` family: a right turn from a minor road onto a priority road.

The main road runs west-east through the origin with `main_lanes` lanes each way; the minor
road's southern arm leaves the junction at `turn_angle_deg` from the eastern (target) arm,
its northern arm (four-way maps) continues it straight. The ego comes up the minor road and
may end its right turn in either of the two rightmost target lanes; the minor road's other
movements are listed too, because netconvert computes none for an edge that has some.
"""

from __future__ import annotations

from stage_sumo.scenarios.family import Choice, Integer, Real
from stage_sumo.scenarios.generators import MapSources
from stage_sumo.scenarios.plainxml import (Connection, Edge, Node, arm_end, connections_xml, edges_xml, kmh_to_mps,
                                           nodes_xml)

PARAMETERS = {
    "junction": Choice(("four_way", "t_junction")),
    "turn_angle_deg": Real(45.0, 135.0),
    "main_lanes": Integer(1, 4),
    "main_lane_width_m": Real(2.5, 5.0),
    "side_lane_width_m": Real(2.5, 5.0),
    "main_speed_kmh": Real(20.0, 90.0),
    "side_speed_kmh": Real(20.0, 90.0),
    "corner_radius_m": Real(1.0, 30.0),
    "approach_length_m": Real(50.0, 400.0),
    "arm_length_m": Real(150.0, 500.0),
    "from_left_vehicles_per_hour_per_lane": Real(0.0, 600.0),
    "from_right_vehicles_per_hour_per_lane": Real(0.0, 600.0),
}

SPAWN_BACK_M = 100.0
"""Road behind the ego's spawn point (as left_turn's)."""
GOAL_M = 80.0


def lane_layout(p: dict) -> dict[str, tuple[int, float]]:
    """Edge -> (lanes, lane width) the built network must have (the geometry check)."""
    main = (p["main_lanes"], p["main_lane_width_m"])
    return {"S2C": (1, p["side_lane_width_m"]), "C2E": main, "W2C": main, "E2C": main}


PRIORITY_STREAM = "W2C"
"""The conflict the ego must find: traffic from its left, which it merges into."""


def build(p: dict, name: str, traffic: dict) -> MapSources:
    four_way = p["junction"] == "four_way"
    south_deg = -p["turn_angle_deg"]
    n = p["main_lanes"]
    nodes = [Node("C", 0.0, 0.0, radius_m=p["corner_radius_m"]),
             Node("W", -p["arm_length_m"], 0.0, "dead_end"), Node("E", p["arm_length_m"], 0.0, "dead_end"),
             Node("S", *arm_end(south_deg, p["approach_length_m"] + SPAWN_BACK_M), "dead_end")]
    if four_way:
        nodes.append(Node("N", *arm_end(south_deg + 180.0, p["arm_length_m"]), "dead_end"))
    main = dict(lanes=n, speed_mps=kmh_to_mps(p["main_speed_kmh"]), lane_width_m=p["main_lane_width_m"], priority=3)
    side = dict(lanes=1, speed_mps=kmh_to_mps(p["side_speed_kmh"]), lane_width_m=p["side_lane_width_m"], priority=1)
    edges = [Edge("W2C", "W", "C", **main), Edge("C2E", "C", "E", **main), Edge("E2C", "E", "C", **main),
             Edge("C2W", "C", "W", **main), Edge("S2C", "S", "C", **side), Edge("C2S", "C", "S", **side)]
    if four_way:
        edges += [Edge("N2C", "N", "C", **side), Edge("C2N", "C", "N", **side)]
    connections = [Connection("S2C", "C2E", 0, lane) for lane in range(min(n, 2))]
    if four_way:
        connections.append(Connection("S2C", "C2N", 0, 0))
    connections.append(Connection("S2C", "C2W", 0, n - 1))
    flows = [
        {"id": "from_left", "route": ["W2C", "C2E"],
         "vehicles_per_hour": round(n * p["from_left_vehicles_per_hour_per_lane"], 2)},
        {"id": "from_right", "route": ["E2C", "C2W"],
         "vehicles_per_hour": round(n * p["from_right_vehicles_per_hour_per_lane"], 2)},
        {"id": "from_right_turning", "route": ["E2C", "C2S"], "vehicles_per_hour": 40.0},
    ]
    if four_way:
        flows.append({"id": "from_north", "route": ["N2C", "C2S"], "vehicles_per_hour": 40.0})
    shape = "four-way" if four_way else "T"
    scenario = {
        "name": name,
        "description": f"Right turn from a minor road onto a {n}-lane priority road ({shape} junction, "
                       f"{p['turn_angle_deg']:.0f} deg, corner radius {p['corner_radius_m']:.1f} m).",
        "network": {"sources": [f"{name}.nod.xml", f"{name}.edg.xml", f"{name}.con.xml"]},
        "episode_length_s": round(50.0 + p["approach_length_m"] / 5.0, 1),
        "ego": {"route": ["S2C", "C2E"], "depart_pos_m": SPAWN_BACK_M, "depart_lane": 0,
                "depart_speed_mps": [4.0, 8.0], "goal_pos_m": GOAL_M},
        "traffic": {"warmup_s": 20.0, **traffic, "flows": flows},
    }
    files = {
        f"{name}.nod.xml": nodes_xml(nodes, f"{shape} junction; main road west-east, minor road from the south at "
                                            f"{p['turn_angle_deg']:.2f} deg to the target arm"),
        f"{name}.edg.xml": edges_xml(edges, "main road priority 3, minor road priority 1"),
        f"{name}.con.xml": connections_xml(connections, "the minor road's movements (the right turn may end in "
                                                        "either of the two rightmost lanes)"),
    }
    return MapSources(files=files, scenario=scenario)
