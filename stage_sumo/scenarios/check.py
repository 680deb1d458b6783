"""The geometry check of a map: what was drawn is what netconvert built, and the ego can drive it.

Any scenario gets the route, spawn and raster checks; a generated map also the family's:

- the ego route exists and joins up (RoadMap checks edges and connections, spawn and goal);
- every edge the generator lays out has the drawn lane count and lane width;
- on junction maps the conflict with the priority stream is found on the ego's lane path
  (the scripted drivers' gap acceptance and the safety measures rely on it), on the
  straight family there is none and each section turns as its drawn curvature says;
- the world's drivable raster holds every lane's centre line and its border with the next lane (within the
  raster, the corridor around the route).
"""

from __future__ import annotations

import math

import numpy as np

from stage_sumo.scenarios.generators import generator
from stage_sumo.sim.geometry import wrap_angle
from stage_sumo.sim.scenario import Scenario

LANE_SAMPLE_M = 1.0
END_MARGIN_M = 0.5
"""Lanes are sampled every metre, from this far after their start to this far before their end."""
WIDTH_TOLERANCE_M = 0.011
"""Widths are written with two decimals."""
HEADING_TOLERANCE_RAD = 0.05
HEADING_TOLERANCE_FRACTION = 0.08
"""A lane's heading change over its length matches the drawn curvature up to these: a lane beside the
centre line has a slightly different radius, and netconvert trims the ends at the nodes."""


def check_map(scenario: Scenario) -> list[str]:
    """Problems with a map's network (empty: it passes); the family checks for a generated one. Builds it if needed."""
    from stage_sumo.sim.junction import JunctionModel
    from stage_sumo.sim.lanes import LanePath
    from stage_sumo.sim.netbuild import build_network
    from stage_sumo.sim.roadmap import RoadMap
    from stage_sumo.errors import UserError

    try:
        roadmap = RoadMap(build_network(scenario), scenario)
    except UserError as err:
        return [f"ego route: {err}"]
    if not scenario.generated:  # a scenario of the user's own network: what holds for every map
        return _spawn_and_raster(roadmap)
    gen = generator(scenario.generated["family"])
    params = scenario.generated["parameters"]
    problems = []
    for edge, (lanes, width) in gen.lane_layout(params).items():
        got = roadmap.lanes_of_edge(edge)
        if len(got) != lanes:
            problems.append(f"edge {edge}: {len(got)} lanes built, {lanes} drawn")
        for lane in got:
            if abs(lane.width - width) > WIDTH_TOLERANCE_M:
                problems.append(f"lane {lane.id}: width {lane.width:.2f} m built, {width:.2f} m drawn")
    problems += _spawn_and_raster(roadmap)
    path = LanePath.build(roadmap, roadmap.default_lane_path())
    models = [JunctionModel(roadmap, path, a, b, scenario.ego.width_m) for a, b in path.junctions]
    conflicts = [(m, c) for m in models for c in m.conflicts]
    if gen.PRIORITY_STREAM is not None:
        streams = {roadmap.lanes[m.foe_paths[c.foe].lane_ids[0]].edge_id for m, c in conflicts}
        if gen.PRIORITY_STREAM not in streams:
            problems.append(f"no conflict area with the priority stream from {gen.PRIORITY_STREAM} on the ego's path "
                            f"(found: {sorted(streams) or 'none'})")
    else:
        if conflicts:
            problems.append(f"{len(conflicts)} conflict area(s) on a route without junctions")
        for edge, key in (("A2B", "first_curvature_per_m"), ("B2D", "second_curvature_per_m")):
            line = roadmap.lanes_of_edge(edge)[0].line
            turned = float(wrap_angle(line.heading_at(line.length - 1.0) - line.heading_at(1.0)))
            drawn = params[key] * (line.length - 2.0)
            if abs(turned - drawn) > HEADING_TOLERANCE_RAD + HEADING_TOLERANCE_FRACTION * abs(drawn):
                problems.append(f"edge {edge}: turns {math.degrees(turned):.1f} deg, the drawn curvature "
                                f"{params[key]:+.4f} 1/m turns {math.degrees(drawn):.1f} deg")
    return problems


def _spawn_and_raster(roadmap) -> list[str]:
    x, y, _ = roadmap.spawn_pose()
    problems = [] if roadmap.on_drivable(x, y) else ["the ego's spawn point is off the road"]
    return problems + _off_road_spots(roadmap)


def _off_road_spots(roadmap) -> list[str]:
    """Lanes whose centre line, or whose border with the next lane of the same road, the world's drivable
    raster misses (a car driving there, or changing lanes there, would be `off_road`)."""
    from stage_sumo.sim.geometry import Polyline
    from stage_sumo.sim.roadmap import DRIVABLE_BIT

    problems = []
    for lane in roadmap.lanes.values():
        if lane.internal:
            continue
        inner_border = lane is not roadmap.lanes_of_edge(lane.edge_id)[-1]
        for offset in (0.0, lane.width / 2) if inner_border else (0.0,):
            line = Polyline(lane.line.offset(offset))
            points = line.sample(np.arange(END_MARGIN_M, line.length - END_MARGIN_M, LANE_SAMPLE_M))
            points = points[roadmap.raster.covers(points[:, 0], points[:, 1])]  # the raster is the route's corridor
            holes = (roadmap.raster.lookup(points[:, 0], points[:, 1]) & DRIVABLE_BIT) == 0
            if holes.any():
                where = "centre line" if offset == 0.0 else "border with the next lane"
                problems.append(f"lane {lane.id}: {int(holes.sum())} off-road spot(s) on its {where}")
                break
    return problems
