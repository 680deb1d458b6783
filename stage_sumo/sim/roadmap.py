"""The road network as the ego sees it: lanes, the route, and rasters of the map.

Read once per scenario from the built `.net.xml` (sumolib), then queried every
step without SUMO: which lane the ego is in, its offset from the lane centre,
its progress along the route, and the static bird's-eye layers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw
from scipy.spatial import cKDTree

from stage_sumo.errors import UserError
from stage_sumo.sim.geometry import Polyline
from stage_sumo.sim.kernels import match_segment, opposing_segment
from stage_sumo.sim.netfiles import check_route_file, is_lefthand, read_net
from stage_sumo.sim.scenario import Scenario

CAR_CLASS = "passenger"
"""The SUMO vehicle class of the ego: only lanes that allow it are road (drivable, spawnable, drawn)."""
CORRIDOR_MARGIN_M = 170.0
"""Car lanes are kept if some point of them is within this distance of the ego's reference path:
the traffic subscription's 150 m radius (`WorldConfig.context_range_m`) around an ego anywhere on
its route, plus 20 m for an ego off its lane centre. Every vehicle the world sees is then on a
kept lane, and the lanes of a city far from the route are never built."""
CORRIDOR_SAMPLE_M = 5.0
"""Spacing of the points along the route and along each lane used to measure the corridor distance."""
RASTER_RESOLUTION_M = 0.25
"""Metres per pixel of the world rasters; the BEV samples them at 0.5 m/px."""
RASTER_MARGIN_M = 60.0
"""The raster covers the reference path's bounding box grown by this much (and no more than the
kept lanes): the BEV (32 m ahead) and the lidar (50 m) of an ego near its route stay inside it."""
MARKING_WIDTH_M = 0.5


@dataclass
class Lane:
    id: str
    edge_id: str
    index: int
    width: float
    speed_limit: float
    internal: bool
    line: Polyline


@dataclass
class LaneMatch:
    """Where the ego is relative to the lane it is in."""

    lane: Lane | None
    lateral: float = 0.0
    heading_error: float = 0.0


DRIVABLE_BIT, MARKING_BIT, ROUTE_BIT = 1, 2, 4


@dataclass
class WorldRaster:
    """Static map layers in world coordinates, packed as bits of one uint8 image (row 0 = max y).

    One gather per query serves all layers, which keeps the BEV and lidar cheap.
    The border pixels are always empty (the raster has a margin), so indices are clipped.
    """

    x0: float
    y1: float
    resolution: float
    layers: np.ndarray  # uint8 [H, W]: DRIVABLE_BIT | MARKING_BIT | ROUTE_BIT

    def lookup(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Packed layer bits at world points (nearest pixel).

        A point outside the raster reads its nearest border pixel, which is always empty: the
        raster covers the route's corridor, and a query beyond it is off the road.
        """
        h, w = self.layers.shape
        col = np.minimum(np.maximum(((x - self.x0) * (1.0 / self.resolution)).astype(np.int64), 0), w - 1)
        row = np.minimum(np.maximum(((self.y1 - y) * (1.0 / self.resolution)).astype(np.int64), 0), h - 1)
        return self.layers.reshape(-1)[row * w + col]

    def bits_at(self, x: float, y: float) -> int:
        """Scalar version of `lookup` (0 outside the raster)."""
        h, w = self.layers.shape
        col = int((x - self.x0) / self.resolution)
        row = int((self.y1 - y) / self.resolution)
        if 0 <= row < h and 0 <= col < w:
            return int(self.layers[row, col])
        return 0

    def covers(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Where world points lie inside the raster (its empty border excluded): the route's corridor."""
        h, w = self.layers.shape
        col = (np.asarray(x) - self.x0) / self.resolution
        row = (self.y1 - np.asarray(y)) / self.resolution
        return (col >= 1) & (col < w - 1) & (row >= 1) & (row < h - 1)

    def layer(self, bit: int) -> np.ndarray:
        return (self.layers & bit) > 0


def _into_car_lane(conn, edge_id: str) -> bool:
    """Whether a sumolib connection leads into a car lane of `edge_id` (not its bus or bike lane)."""
    return conn.getTo().getID() == edge_id and conn.getToLane().allows(CAR_CLASS)


class RoadMap:
    """The car lanes of one network near the ego's route, plus the route through them.

    Only lanes that allow passenger cars count (sidewalks, bike and tram lanes are not road), and
    only those within `CORRIDOR_MARGIN_M` of the ego's route are kept: the map, its raster and
    every per-step query scale with the route, not with the city (see `CORRIDOR_MARGIN_M`).
    """

    def __init__(self, net_file: Path, scenario: Scenario, net=None):
        self.net_file = Path(net_file)
        self.scenario = scenario
        self._net = net = net if net is not None else read_net(self.net_file)
        self.lefthand = is_lefthand(self.net_file)
        """Left-hand traffic: SUMO numbers the lanes from the left; every side here is by position, not index."""
        self._check_route(scenario.ego.route, "ego.route")
        self._check_depart()
        for i, flow in enumerate(scenario.traffic.flows):
            self._check_route(flow.route, f"traffic.flows[{i}].route")
            if flow.lane is not None:
                self._check_lane(flow.route[0], flow.lane, f"traffic.flows[{i}].lane")
        for i, leader in enumerate(scenario.traffic.slow_leaders):
            self._check_lane(scenario.ego.route[0], leader.lane, f"traffic.slow_leaders[{i}].lane")
        for route_file in scenario.route_files:
            check_route_file(route_file, net.hasEdge, self.net_file.name)
        self.route_edges = tuple(scenario.ego.route)
        self.lanes: dict[str, Lane] = {}
        route_ids = self._route_lane_ids()
        for lane in self._car_lanes(lambda edge: edge.getID() in self.route_edges or any(
                l.getID() in route_ids for l in edge.getLanes())):
            self._add_lane(lane)
        self.route_lane_ids = frozenset(i for i in route_ids if i in self.lanes)
        self.reference = self._reference_path()
        self.start_s = self._start_s()
        self.goal_s = self._goal_s()
        self._add_corridor()
        self._build_segment_index()

    @property
    def net(self):
        """The sumolib network (connections, right of way) for the road's other queries (`sim.junction`)."""
        return self._net

    # -- lanes ------------------------------------------------------------
    def _car_lanes(self, keep_edge):
        for edge in self._net.getEdges(withInternal=True):
            if keep_edge(edge):
                yield from (lane for lane in edge.getLanes() if lane.allows(CAR_CLASS))

    def _add_lane(self, lane) -> None:
        shape = np.array(lane.getShape(), dtype=np.float64)
        if len(shape) < 2 or np.linalg.norm(shape[-1] - shape[0]) < 1e-6 and len(shape) == 2:
            return  # zero-length internal lanes (straight-through nodes) have no geometry
        edge = lane.getEdge()
        self.lanes[lane.getID()] = Lane(
            id=lane.getID(), edge_id=edge.getID(), index=lane.getIndex(), width=lane.getWidth(),
            speed_limit=lane.getSpeed(), internal=edge.getFunction() == "internal", line=Polyline(shape))

    def _add_corridor(self) -> None:
        """Every other car lane within `CORRIDOR_MARGIN_M` of the route, and the junctions they meet at."""
        ref = self.reference.sample(np.arange(0.0, self.reference.length + CORRIDOR_SAMPLE_M, CORRIDOR_SAMPLE_M))
        lo, hi = ref.min(axis=0) - CORRIDOR_MARGIN_M, ref.max(axis=0) + CORRIDOR_MARGIN_M
        tree = cKDTree(ref)
        reach = CORRIDOR_MARGIN_M + CORRIDOR_SAMPLE_M  # sampling the route every 5 m misses at most half of that
        for edge in self._net.getEdges(withInternal=True):
            lanes = [lane for lane in edge.getLanes() if lane.allows(CAR_CLASS) and lane.getID() not in self.lanes]
            for lane in lanes:  # all of an edge's car lanes or none: a road is never cut lengthwise
                shape = np.array(lane.getShape(), dtype=np.float64).reshape(-1, 2)
                if not len(shape) or (shape.min(axis=0) > hi).any() or (shape.max(axis=0) < lo).any():
                    continue
                if np.isfinite(tree.query(_densify(shape, CORRIDOR_SAMPLE_M), distance_upper_bound=reach)[0]).any():
                    for kept in lanes:
                        self._add_lane(kept)
                    break
        edges = {lane.edge_id for lane in self.lanes.values() if not lane.internal}
        nodes = {n for e in edges for n in (self._net.getEdge(e).getFromNode(), self._net.getEdge(e).getToNode())}
        self.junction_shapes = [np.array(n.getShape()) for n in sorted(nodes, key=lambda n: n.getID())
                                if len(n.getShape()) >= 3]
        self.walking_areas = [np.array(lane.getShape()) for edge in self._net.getEdges(withInternal=True)
                              if edge.getFunction() == "walkingarea" and edge.getToNode() in nodes
                              for lane in edge.getLanes() if len(lane.getShape()) >= 3]
        """Sidewalk corners inside the junctions: erased from the drivable raster after the junction shapes."""

    # -- validation -------------------------------------------------------
    def _check_route(self, route: tuple[str, ...], where: str) -> None:
        net = self._net
        for e in route:
            if not net.hasEdge(e):
                raise UserError(f"{self.scenario.where(where)}: edge '{e}' is not in the network {self.net_file.name}")
            if not any(lane.allows(CAR_CLASS) for lane in net.getEdge(e).getLanes()):
                raise UserError(f"{self.scenario.where(where)}: edge '{e}' has no lane that allows passenger cars")
        for a, b in zip(route, route[1:]):
            conns = net.getEdge(a).getConnections(net.getEdge(b))
            if not any(c.getFromLane().allows(CAR_CLASS) and c.getToLane().allows(CAR_CLASS) for c in conns):
                raise UserError(f"{self.scenario.where(where)}: no connection for cars from '{a}' to '{b}'")

    def _check_lane(self, edge_id: str, index: int, where: str) -> None:
        lanes = self._net.getEdge(edge_id).getLanes()
        cars = [lane.getIndex() for lane in lanes if lane.allows(CAR_CLASS)]
        if not 0 <= index < len(lanes):
            raise UserError(f"{self.scenario.where(where)}: edge '{edge_id}' has lanes 0..{len(lanes) - 1}, got {index} "
                            f"(car lanes: {', '.join(map(str, cars))})")
        if index not in cars:
            allowed = " ".join(sorted(lanes[index].getPermissions())) or "nothing"
            raise UserError(f"{self.scenario.where(where)}: lane {index} of edge '{edge_id}' does not allow passenger cars "
                            f"(it allows: {allowed}); car lanes: {', '.join(map(str, cars))}")

    def _check_depart(self) -> None:
        ego = self.scenario.ego
        first = ego.route[0]
        self._check_lane(first, ego.depart_lane, "ego.depart_lane")
        length = self._net.getEdge(first).getLane(ego.depart_lane).getLength()
        if not 0.0 <= ego.depart_pos_m <= length - ego.length_m:
            raise UserError(f"{self.scenario.where('ego.depart_pos_m')}: {ego.depart_pos_m:g} m is not on edge '{first}' "
                            f"(lane {ego.depart_lane} is {length:.1f} m long; the ego needs {ego.length_m:g} m)")
        last_len = max(l.getLength() for l in self._net.getEdge(ego.route[-1]).getLanes())
        if not 0.0 <= ego.goal_pos_m <= last_len:
            raise UserError(f"{self.scenario.where('ego.goal_pos_m')}: {ego.goal_pos_m:g} m is not on edge "
                            f"'{ego.route[-1]}' ({last_len:.1f} m long)")

    # -- route --------------------------------------------------------------
    def _route_lane_ids(self) -> set[str]:
        """Every car lane of the route's edges and every internal lane joining consecutive route edges."""
        ids = set()
        for e in self.route_edges:
            ids.update(l.getID() for l in self._net.getEdge(e).getLanes() if l.allows(CAR_CLASS))
        for a, b in zip(self.route_edges, self.route_edges[1:]):
            for conn in self._net.getEdge(a).getConnections(self._net.getEdge(b)):
                if conn.getFromLane().allows(CAR_CLASS):
                    ids.update(self._via_chain(conn))
        return ids

    def _via_chain(self, conn) -> list[str]:
        chain = []
        via = conn.getViaLaneID()
        while via:
            chain.append(via)
            nxt = [c for c in self._net.getLane(via).getOutgoing()]
            via = nxt[0].getViaLaneID() if nxt and nxt[0].getViaLaneID() else ""
        return chain

    def default_lane_path(self) -> list[str]:
        """Lane ids from the depart lane to the last edge, keeping to the lowest lane index that connects."""
        lane = self._net.getEdge(self.route_edges[0]).getLane(self.scenario.ego.depart_lane)
        path = [lane.getID()]
        for nxt_edge in self.route_edges[1:]:
            conns = [c for c in lane.getOutgoing() if _into_car_lane(c, nxt_edge)]
            if not conns:  # change lane on this edge to one that connects
                edge = lane.getEdge()
                conns = [c for l in edge.getLanes() if l.allows(CAR_CLASS)
                         for c in l.getOutgoing() if _into_car_lane(c, nxt_edge)]
            if not conns:  # e.g. only a bus or bike lane of the next edge is connected
                raise UserError(f"scenario '{self.scenario.name}': ego.route: no car lane of '{edge.getID()}' leads "
                                f"into a car lane of '{nxt_edge}'")
            conn = min(conns, key=lambda c: c.getToLane().getIndex())
            path.extend(self._via_chain(conn))
            lane = conn.getToLane()
            path.append(lane.getID())
        return [i for i in path if i in self.lanes]

    def _reference_path(self) -> Polyline:
        pts = [self.lanes[i].line.points for i in self.default_lane_path() if i in self.lanes]
        return Polyline(np.concatenate(pts))

    def lane_path_line(self, lane_ids: list[str]) -> Polyline:
        return Polyline(np.concatenate([self.lanes[i].line.points for i in lane_ids]))

    def _edge_start_s(self, edge_id: str) -> float:
        first_lane = next(i for i in self.default_lane_path() if self.lanes[i].edge_id == edge_id)
        p = self.lanes[first_lane].line.points[0]
        return self.reference.project(*p).s

    def _start_s(self) -> float:
        return self._edge_start_s(self.route_edges[0]) + self.scenario.ego.depart_pos_m

    def _goal_s(self) -> float:
        goal = self._edge_start_s(self.route_edges[-1]) + self.scenario.ego.goal_pos_m
        if goal > self.reference.length - 1.0 or goal <= self.start_s:
            raise UserError(f"scenario '{self.scenario.name}': ego.goal_pos_m / depart_pos_m put the goal outside the route")
        return goal

    @property
    def route_length(self) -> float:
        """Metres from spawn to goal along the reference path."""
        return self.goal_s - self.start_s

    def spawn_pose(self) -> tuple[float, float, float]:
        """Centre (x, y) and heading of the ego at its spawn point."""
        lane = self._net.getEdge(self.route_edges[0]).getLane(self.scenario.ego.depart_lane)
        line = self.lanes[lane.getID()].line
        s = min(self.scenario.ego.depart_pos_m, line.length - 1.0)
        x, y = line.sample([s])[0]
        return float(x), float(y), line.heading_at(s)

    # -- per-step queries ---------------------------------------------------
    def _build_segment_index(self) -> None:
        a, b, owner = [], [], []
        self._lane_list = list(self.lanes.values())
        for k, lane in enumerate(self._lane_list):
            pts = lane.line.points
            a.append(pts[:-1]); b.append(pts[1:]); owner.append(np.full(len(pts) - 1, k))
        self._seg_a = np.concatenate(a)
        d = np.concatenate(b) - self._seg_a
        self._seg_len = np.linalg.norm(d, axis=1)
        self._seg_dir = d / self._seg_len[:, None]
        self._seg_heading = np.arctan2(self._seg_dir[:, 1], self._seg_dir[:, 0])
        self._seg_owner = np.concatenate(owner)
        self._seg_half_width = np.array([self._lane_list[k].width / 2 for k in self._seg_owner])
        self._seg_on_route = np.array([self._lane_list[k].id in self.route_lane_ids for k in self._seg_owner])
        self._seg_match_width = self._seg_half_width + 0.25  # a point this close to a centre line is in the lane
        self._seg_internal = np.array([self._lane_list[k].internal for k in self._seg_owner], dtype=bool)
        self._segment_arrays = tuple(np.ascontiguousarray(a) for a in (
            self._seg_a[:, 0], self._seg_a[:, 1], self._seg_dir[:, 0], self._seg_dir[:, 1], self._seg_len))
        """Segment starts (x, y), directions (x, y) and lengths: the compiled scans' arguments."""

    def match_lane(self, x: float, y: float, heading: float) -> LaneMatch:
        """The lane containing (x, y) whose direction agrees with the heading; route lanes win ties.

        One compiled scan over every lane segment (`kernels.match_segment`): within a segment's half width
        + 0.25 m of its centre line and within 90° of its direction; route lanes first, then the nearest
        centre line."""
        i, lateral, error = match_segment(float(x), float(y), float(heading), *self._segment_arrays,
                                          self._seg_heading, self._seg_match_width, self._seg_on_route)
        if i < 0:
            return LaneMatch(None)
        return LaneMatch(self._lane_list[self._seg_owner[i]], float(lateral), float(error))

    def opposing_lane(self, x: float, y: float, heading: float, max_angle_rad: float) -> tuple[Lane, float] | None:
        """The normal lane under (x, y) that runs against the heading (more than `max_angle_rad` apart), if any.

        None when the point is on no normal lane, or when some lane under it (a junction's
        internal lanes included) agrees with the heading: inside a junction many lanes
        cross, and only the one being driven counts. Returns the lane and the angle (rad).
        (One compiled scan, `kernels.opposing_segment`.)
        """
        i, angle = opposing_segment(float(x), float(y), float(heading), float(max_angle_rad), *self._segment_arrays,
                                    self._seg_heading, self._seg_half_width, self._seg_internal)
        if i < 0:
            return None
        return self._lane_list[self._seg_owner[i]], float(angle)

    def lanes_of_edge(self, edge_id: str) -> list[Lane]:
        """Car lanes of an edge, rightmost first (a sidewalk is not one of them; in a left-hand network the
        highest lane index first)."""
        return self._edge_lanes.get(edge_id, [])

    def neighbour_lane(self, lane: Lane, side: int) -> Lane | None:
        """The car lane beside `lane` on its edge, to the left (side +1) or right (-1); None at the road's edge.

        By position among the edge's car lanes, not by SUMO lane index: on a real network lane 0 is often a
        sidewalk (or a bus lane), and the car lanes beside each other need not have adjacent indices."""
        lanes = self.lanes_of_edge(lane.edge_id)
        k = next((i for i, other in enumerate(lanes) if other is lane), None)
        if k is None or not 0 <= k + side < len(lanes):
            return None
        return lanes[k + side]

    def road_borders(self, lane: Lane) -> tuple[float, float]:
        """Distances (m) from a normal lane's centre line to its road's left and right borders: the outer
        sides of the edge's leftmost and rightmost car lanes (a sidewalk beyond them is not road)."""
        lanes = self.lanes_of_edge(lane.edge_id)
        k = next(i for i, other in enumerate(lanes) if other is lane)
        right = sum(other.width for other in lanes[:k]) + lane.width / 2
        left = sum(other.width for other in lanes[k + 1:]) + lane.width / 2
        return left, right

    @cached_property
    def _edge_lanes(self) -> dict[str, list[Lane]]:
        by_edge: dict[str, list[Lane]] = {}
        for lane in self.lanes.values():
            by_edge.setdefault(lane.edge_id, []).append(lane)
        return {e: sorted(ls, key=lambda l: l.index, reverse=self.lefthand) for e, ls in by_edge.items()}

    def lanes_ahead(self, lane_id: str) -> list[str]:
        """The lane and, for an internal lane, the internal lanes after it up to the normal lane it leads to."""
        chain = [lane_id]
        while self.lanes[chain[-1]].internal and len(chain) < 8:
            nxt = [c.getToLane().getID() for c in self._net.getLane(chain[-1]).getOutgoing()]
            nxt = [i for i in nxt if i in self.lanes]
            if len(nxt) != 1:
                break
            chain.append(nxt[0])
        return chain

    def lane_successors(self, lane_id: str, next_edge: str) -> list[list[str]]:
        """Lane-id chains (internal lanes + the target lane) from `lane_id` into `next_edge`."""
        lane = self._net.getLane(lane_id)
        chains = [self._via_chain(c) + [c.getToLane().getID()] for c in lane.getOutgoing() if c.getTo().getID() == next_edge]
        # Zero-length internal lanes (straight-through nodes) have no geometry: leave them out.
        return [[i for i in chain if i in self.lanes] for chain in chains]

    # -- rasters ------------------------------------------------------------
    @cached_property
    def raster(self) -> WorldRaster:
        pts = np.concatenate([l.line.points for l in self.lanes.values()])
        route = self.reference.points
        # The route's box grown by the margin, but no wider than the road (lanes and junctions) plus 10 m.
        x0, y0 = np.maximum(pts.min(axis=0) - 10.0, route.min(axis=0) - RASTER_MARGIN_M)
        x1, y1 = np.minimum(pts.max(axis=0) + 10.0, route.max(axis=0) + RASTER_MARGIN_M)
        res = RASTER_RESOLUTION_M
        # On the global pixel grid: a road rasterises the same whatever the corridor around it.
        x0, y1 = math.floor(x0 / res) * res, math.ceil(y1 / res) * res
        w, h = int(math.ceil((x1 - x0) / res)), int(math.ceil((y1 - y0) / res))

        def px(points: np.ndarray) -> list[tuple[float, float]]:
            return [((p[0] - x0) / res, (y1 - p[1]) / res) for p in points]

        def lane_polygon(lane: Lane) -> list[tuple[float, float]]:
            left, right = lane.line.offset(lane.width / 2), lane.line.offset(-lane.width / 2)
            return px(np.concatenate([left, right[::-1]]))

        drivable = Image.new("L", (w, h), 0)
        draw = ImageDraw.Draw(drivable)
        for shape in self.junction_shapes:
            draw.polygon(px(shape), fill=1)
        for shape in self.walking_areas:  # a junction's shape takes in the sidewalk corners: not road
            draw.polygon(px(shape), fill=0)
        for lane in self.lanes.values():
            draw.polygon(lane_polygon(lane), fill=1)

        markings = Image.new("L", (w, h), 0)
        mdraw = ImageDraw.Draw(markings)
        line_px = max(1, int(round(MARKING_WIDTH_M / res)))
        for lane in self.lanes.values():
            if lane.internal:
                continue
            mdraw.line(px(lane.line.offset(lane.width / 2)), fill=1, width=line_px)
            if lane is self.lanes_of_edge(lane.edge_id)[0]:  # the road's right border: its rightmost car lane
                mdraw.line(px(lane.line.offset(-lane.width / 2)), fill=1, width=line_px)

        route_img = Image.new("L", (w, h), 0)
        rdraw = ImageDraw.Draw(route_img)
        for lane_id in self.route_lane_ids:
            rdraw.polygon(lane_polygon(self.lanes[lane_id]), fill=1)

        layers = _close_seams(np.asarray(drivable, dtype=np.uint8)) * np.uint8(DRIVABLE_BIT)
        del drivable, draw
        layers |= np.asarray(markings, dtype=np.uint8) * np.uint8(MARKING_BIT)
        del markings, mdraw
        layers |= _close_seams(np.asarray(route_img, dtype=np.uint8)) * np.uint8(ROUTE_BIT)
        layers[0, :] = layers[-1, :] = layers[:, 0] = layers[:, -1] = 0
        return WorldRaster(x0=float(x0), y1=float(y1), resolution=res, layers=layers)

    def on_drivable(self, x: float, y: float) -> bool:
        return bool(self.raster.bits_at(x, y) & DRIVABLE_BIT)


def _densify(points: np.ndarray, spacing_m: float) -> np.ndarray:
    """A polyline's vertices plus points between them, no two consecutive ones farther apart than `spacing_m`."""
    if len(points) < 2:
        return points
    out = [points[:1]]
    for a, b in zip(points[:-1], points[1:]):
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / spacing_m)))
        out.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    return np.concatenate(out)


def _close_seams(layer: np.ndarray) -> np.ndarray:
    """Fill the one-pixel seams that the polygons of neighbouring lanes leave between them.

    Each lane's polygon is rasterised on its own; on a curved road the shared border of two lanes
    then sometimes belongs to neither, and a car driving along the lane line would be "off the road".
    A pixel is filled when both its neighbours across some direction are set: a seam, never a real
    gap (roads are not laid out 0.25 m apart).
    """
    on = layer.astype(bool)
    seam = np.zeros_like(on)
    c = on[1:-1, 1:-1]
    across = ((on[1:-1, :-2] & on[1:-1, 2:]) | (on[:-2, 1:-1] & on[2:, 1:-1])
              | (on[:-2, :-2] & on[2:, 2:]) | (on[:-2, 2:] & on[2:, :-2]))
    seam[1:-1, 1:-1] = ~c & across
    return (on | seam).astype(np.uint8)

