"""SUMO plain-XML sources (nodes, edges, connections) written from plain Python values, byte for byte stable.

Numbers are written with fixed decimals, attributes in a fixed order, so the same
parameters always give the same bytes (and so the same netconvert cache key).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Node:
    id: str
    x: float
    y: float
    type: str = "priority"
    radius_m: float | None = None
    """Turning radius of the junction's corners (netconvert's default when None)."""


@dataclass(frozen=True)
class Edge:
    id: str
    start: str
    end: str
    lanes: int
    speed_mps: float
    lane_width_m: float
    priority: int
    shape: tuple[tuple[float, float], ...] = ()
    """Centre-line points from start to end node (a straight line when empty)."""


@dataclass(frozen=True)
class Connection:
    start: str
    end: str
    from_lane: int
    to_lane: int


def _num(value: float) -> str:
    text = f"{value:.2f}"
    return "0.00" if text == "-0.00" else text


def nodes_xml(nodes: list[Node], comment: str) -> str:
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', f"<!-- {comment} -->", "<nodes>"]
    for n in nodes:
        radius = "" if n.radius_m is None else f' radius="{_num(n.radius_m)}"'
        lines.append(f'    <node id="{n.id}" x="{_num(n.x)}" y="{_num(n.y)}" type="{n.type}"{radius}/>')
    return "\n".join(lines + ["</nodes>", ""])


def edges_xml(edges: list[Edge], comment: str) -> str:
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', f"<!-- {comment} -->", "<edges>"]
    for e in edges:
        shape = "" if not e.shape else ' shape="' + " ".join(f"{_num(x)},{_num(y)}" for x, y in e.shape) + '"'
        lines.append(f'    <edge id="{e.id}" from="{e.start}" to="{e.end}" priority="{e.priority}" '
                     f'numLanes="{e.lanes}" speed="{_num(e.speed_mps)}" width="{_num(e.lane_width_m)}"{shape}/>')
    return "\n".join(lines + ["</edges>", ""])


def connections_xml(connections: list[Connection], comment: str) -> str:
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', f"<!-- {comment} -->", "<connections>"]
    for c in connections:
        lines.append(f'    <connection from="{c.start}" to="{c.end}" fromLane="{c.from_lane}" toLane="{c.to_lane}"/>')
    return "\n".join(lines + ["</connections>", ""])


def arm_end(direction_deg: float, length_m: float) -> tuple[float, float]:
    """The end of a straight arm leaving the origin in `direction_deg` (0 = east, counter-clockwise)."""
    a = math.radians(direction_deg)
    return length_m * math.cos(a), length_m * math.sin(a)


def kmh_to_mps(speed_kmh: float) -> float:
    return speed_kmh / 3.6
