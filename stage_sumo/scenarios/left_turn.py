"""Generator of the `left_turn` family: an unprotected left turn across oncoming priority traffic.

The main road runs west-east through the origin; the side road's northern arm leaves the
junction at `turn_angle_deg` from the ego's (western) approach arm, the southern arm (on
four-way maps) continues it straight. The ego starts `approach_length_m` before the junction
centre in the leftmost main-road lane, 100 m from the road's start, and turns left; the
straight-on oncoming flow has priority.
"""

from __future__ import annotations

from stage_sumo.scenarios.family import Choice, Integer, Real
from stage_sumo.scenarios.generators import MapSources
from stage_sumo.scenarios.plainxml import Edge, Node, arm_end, edges_xml, kmh_to_mps, nodes_xml

PARAMETERS = {
    "junction": Choice(("four_way", "t_junction")),
    "turn_angle_deg": Real(45.0, 135.0),
    "main_lanes": Integer(1, 4),
    "side_lanes": Integer(1, 3),
    "main_lane_width_m": Real(2.5, 5.0),
    "side_lane_width_m": Real(2.5, 5.0),
    "main_speed_kmh": Real(20.0, 90.0),
    "side_speed_kmh": Real(20.0, 90.0),
    "approach_length_m": Real(50.0, 400.0),
    "arm_length_m": Real(130.0, 500.0),
    "oncoming_vehicles_per_hour": Real(0.0, 1200.0),
    "cross_vehicles_per_hour": Real(0.0, 600.0),
}
"""Hard limits: below 50 m of approach the ego spawns inside the junction's influence; the exit arm
must hold the 60 m goal plus the junction."""

SPAWN_BACK_M = 100.0
"""Road behind the ego's spawn point: vehicles entering the network at full speed closer behind the
ego than this had to brake hard for it at its appearance (a conflict the ego did not cause)."""
GOAL_M = 60.0
"""Goal along the exit arm, from its start."""


def lane_layout(p: dict) -> dict[str, tuple[int, float]]:
    """Edge -> (lanes, lane width) the built network must have (the geometry check)."""
    main, side = (p["main_lanes"], p["main_lane_width_m"]), (p["side_lanes"], p["side_lane_width_m"])
    return {"W2C": main, "E2C": main, "C2W": main, "C2N": side, "N2C": side}


PRIORITY_STREAM = "E2C"
"""The conflict the ego must find: the oncoming road's movements."""


def build(p: dict, name: str, traffic: dict) -> MapSources:
    four_way = p["junction"] == "four_way"
    north_deg = 180.0 - p["turn_angle_deg"]
    nodes = [Node("C", 0.0, 0.0), Node("W", -(p["approach_length_m"] + SPAWN_BACK_M), 0.0, "dead_end"),
             Node("E", p["arm_length_m"], 0.0, "dead_end"), Node("N", *arm_end(north_deg, p["arm_length_m"]), "dead_end")]
    if four_way:
        nodes.append(Node("S", *arm_end(north_deg + 180.0, p["arm_length_m"]), "dead_end"))
    main = dict(lanes=p["main_lanes"], speed_mps=kmh_to_mps(p["main_speed_kmh"]),
                lane_width_m=p["main_lane_width_m"], priority=3)
    side = dict(lanes=p["side_lanes"], speed_mps=kmh_to_mps(p["side_speed_kmh"]),
                lane_width_m=p["side_lane_width_m"], priority=1)
    edges = [Edge("W2C", "W", "C", **main), Edge("C2E", "C", "E", **main), Edge("E2C", "E", "C", **main),
             Edge("C2W", "C", "W", **main), Edge("N2C", "N", "C", **side), Edge("C2N", "C", "N", **side)]
    if four_way:
        edges += [Edge("S2C", "S", "C", **side), Edge("C2S", "C", "S", **side)]
    cross = p["cross_vehicles_per_hour"]
    flows = [
        {"id": "oncoming", "route": ["E2C", "C2W"], "vehicles_per_hour": p["oncoming_vehicles_per_hour"]},
        {"id": "oncoming_right", "route": ["E2C", "C2N"], "vehicles_per_hour": 60.0},
        {"id": "ego_road", "route": ["W2C", "C2E"], "vehicles_per_hour": 120.0},
    ]
    if four_way:
        flows += [{"id": "cross_north", "route": ["N2C", "C2S"], "vehicles_per_hour": cross},
                  {"id": "cross_south", "route": ["S2C", "C2N"], "vehicles_per_hour": cross}]
    else:
        flows += [{"id": "side_left", "route": ["N2C", "C2E"], "vehicles_per_hour": cross},
                  {"id": "side_right", "route": ["N2C", "C2W"], "vehicles_per_hour": cross}]
    shape = "four-way" if four_way else "T"
    scenario = {
        "name": name,
        "description": f"Unprotected left turn at an unsignalised {shape} junction ({p['turn_angle_deg']:.0f} deg, "
                       f"{p['main_lanes']} main lane(s)); oncoming traffic has priority.",
        "network": {"sources": [f"{name}.nod.xml", f"{name}.edg.xml"]},
        # Room for a cautious driver to wait for a long gap after a long approach.
        "episode_length_s": round(60.0 + p["approach_length_m"] / 5.0, 1),
        "ego": {"route": ["W2C", "C2N"], "depart_pos_m": SPAWN_BACK_M, "depart_lane": p["main_lanes"] - 1,
                "depart_speed_mps": [5.0, 9.0], "goal_pos_m": GOAL_M},
        "traffic": {"warmup_s": 20.0, **traffic, "flows": flows},
    }
    files = {
        f"{name}.nod.xml": nodes_xml(nodes, f"{shape} junction; main road west-east, side road at "
                                            f"{p['turn_angle_deg']:.2f} deg to the ego's approach"),
        f"{name}.edg.xml": edges_xml(edges, "main road priority 3, side road priority 1"),
    }
    return MapSources(files=files, scenario=scenario)
