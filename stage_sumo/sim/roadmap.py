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
import sumolib
from PIL import Image, ImageDraw

from stage_sumo.errors import UserError
from stage_sumo.sim.geometry import Polyline, wrap_angle
from stage_sumo.sim.scenario import Scenario

RASTER_RESOLUTION_M = 0.25
"""Metres per pixel of the world rasters; the BEV samples them at 0.5 m/px."""
RASTER_MARGIN_M = 60.0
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

        Queries reach at most ~50 m from an ego that is on the road, well inside the
        raster's margin, so a clipped flat index is exact where it matters.
        """
        h, w = self.layers.shape
        col = ((x - self.x0) * (1.0 / self.resolution)).astype(np.int64)
        row = ((self.y1 - y) * (1.0 / self.resolution)).astype(np.int64)
        return np.take(self.layers.reshape(-1), row * w + col, mode="clip")

    def bits_at(self, x: float, y: float) -> int:
        """Scalar version of `lookup` (0 outside the raster)."""
        h, w = self.layers.shape
        col = int((x - self.x0) / self.resolution)
        row = int((self.y1 - y) / self.resolution)
        if 0 <= row < h and 0 <= col < w:
            return int(self.layers[row, col])
        return 0

    def layer(self, bit: int) -> np.ndarray:
        return (self.layers & bit) > 0


class RoadMap:
    """Lanes of one network plus the ego's route through it."""

    def __init__(self, net_file: Path, scenario: Scenario):
        self.net_file = Path(net_file)
        self.scenario = scenario
        net = sumolib.net.readNet(str(net_file), withInternal=True)
        self._net = net
        self.lanes: dict[str, Lane] = {}
        for edge in net.getEdges(withInternal=True):
            internal = edge.getFunction() == "internal"
            for lane in edge.getLanes():
                shape = np.array(lane.getShape(), dtype=np.float64)
                if len(shape) < 2 or np.linalg.norm(shape[-1] - shape[0]) < 1e-6 and len(shape) == 2:
                    continue
                self.lanes[lane.getID()] = Lane(
                    id=lane.getID(), edge_id=edge.getID(), index=lane.getIndex(), width=lane.getWidth(),
                    speed_limit=lane.getSpeed(), internal=internal, line=Polyline(shape))
        self.junction_shapes = [np.array(n.getShape()) for n in net.getNodes() if len(n.getShape()) >= 3]
        self._check_route(scenario.ego.route, "ego.route")
        for flow in scenario.traffic.flows:
            self._check_route(flow.route, f"traffic.flows[{flow.id}].route")
        self.route_edges = tuple(scenario.ego.route)
        self.route_lane_ids = self._route_lanes()
        self.reference = self._reference_path()
        self.start_s = self._start_s()
        self.goal_s = self._goal_s()
        self._build_segment_index()

    @property
    def net(self):
        """The sumolib network (connections, right of way) for the road's other queries (`sim.junction`)."""
        return self._net

    # -- validation -------------------------------------------------------
    def _check_route(self, route: tuple[str, ...], where: str) -> None:
        for e in route:
            if not self._net.hasEdge(e):
                raise UserError(f"scenario '{self.scenario.name}' {where}: edge '{e}' is not in the network")
        for a, b in zip(route, route[1:]):
            if not self._net.getEdge(a).getConnections(self._net.getEdge(b)):
                raise UserError(f"scenario '{self.scenario.name}' {where}: no connection from '{a}' to '{b}'")

    # -- route --------------------------------------------------------------
    def _route_lanes(self) -> frozenset[str]:
        """Every lane of the route's edges and every internal lane joining consecutive route edges."""
        ids = set()
        for e in self.route_edges:
            ids.update(l.getID() for l in self._net.getEdge(e).getLanes())
        for a, b in zip(self.route_edges, self.route_edges[1:]):
            for conn in self._net.getEdge(a).getConnections(self._net.getEdge(b)):
                ids.update(self._via_chain(conn))
        return frozenset(i for i in ids if i in self.lanes)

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
            conns = [c for c in lane.getOutgoing() if c.getTo().getID() == nxt_edge]
            if not conns:  # change lane on this edge to one that connects
                edge = lane.getEdge()
                candidates = [c for l in edge.getLanes() for c in l.getOutgoing() if c.getTo().getID() == nxt_edge]
                conns = candidates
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

    def match_lane(self, x: float, y: float, heading: float) -> LaneMatch:
        """The lane containing (x, y) whose direction agrees with the heading; route lanes win ties."""
        rel_x = x - self._seg_a[:, 0]
        rel_y = y - self._seg_a[:, 1]
        t = np.minimum(np.maximum(rel_x * self._seg_dir[:, 0] + rel_y * self._seg_dir[:, 1], 0.0), self._seg_len)
        dx = rel_x - t * self._seg_dir[:, 0]
        dy = rel_y - t * self._seg_dir[:, 1]
        dist = np.hypot(dx, dy)
        herr = (heading - self._seg_heading + np.pi) % (2 * np.pi) - np.pi  # wrap_angle, inlined
        ok = (dist <= self._seg_match_width) & (np.abs(herr) < math.pi / 2)
        if not ok.any():
            return LaneMatch(None)
        # Route lanes first, then the nearest centre line.
        cost = np.where(ok, dist - 100.0 * self._seg_on_route, np.inf)
        i = int(np.argmin(cost))
        lateral = self._seg_dir[i, 0] * rel_y[i] - self._seg_dir[i, 1] * rel_x[i]
        return LaneMatch(self._lane_list[self._seg_owner[i]], float(lateral), float(herr[i]))

    def opposing_lane(self, x: float, y: float, heading: float, max_angle_rad: float) -> tuple[Lane, float] | None:
        """The normal lane under (x, y) that runs against the heading (more than `max_angle_rad` apart), if any.

        None when the point is on no normal lane, or when some lane under it (a junction's
        internal lanes included) agrees with the heading: inside a junction many lanes
        cross, and only the one being driven counts. Returns the lane and the angle (rad).
        """
        rel_x = x - self._seg_a[:, 0]
        rel_y = y - self._seg_a[:, 1]
        t = np.clip(rel_x * self._seg_dir[:, 0] + rel_y * self._seg_dir[:, 1], 0.0, self._seg_len)
        dist = np.hypot(rel_x - t * self._seg_dir[:, 0], rel_y - t * self._seg_dir[:, 1])
        under = np.flatnonzero(dist <= self._seg_half_width)
        if not len(under):
            return None
        angle = np.abs(wrap_angle(heading - self._seg_heading[under]))
        if np.any(angle <= max_angle_rad):
            return None
        normal = [k for k in range(len(under)) if not self._lane_list[self._seg_owner[under[k]]].internal]
        if not normal:
            return None
        k = min(normal, key=lambda i: dist[under[i]])
        return self._lane_list[self._seg_owner[under[k]]], float(angle[k])

    def lanes_of_edge(self, edge_id: str) -> list[Lane]:
        """Lanes of an edge, rightmost first."""
        return self._edge_lanes.get(edge_id, [])

    @cached_property
    def _edge_lanes(self) -> dict[str, list[Lane]]:
        by_edge: dict[str, list[Lane]] = {}
        for lane in self.lanes.values():
            by_edge.setdefault(lane.edge_id, []).append(lane)
        return {e: sorted(ls, key=lambda l: l.index) for e, ls in by_edge.items()}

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
        x0, y0 = pts.min(axis=0) - RASTER_MARGIN_M
        x1, y1 = pts.max(axis=0) + RASTER_MARGIN_M
        res = RASTER_RESOLUTION_M
        w, h = int(math.ceil((x1 - x0) / res)), int(math.ceil((y1 - y0) / res))

        def px(points: np.ndarray) -> list[tuple[float, float]]:
            return [((p[0] - x0) / res, (y1 - p[1]) / res) for p in points]

        def lane_polygon(lane: Lane) -> list[tuple[float, float]]:
            left, right = lane.line.offset(lane.width / 2), lane.line.offset(-lane.width / 2)
            return px(np.concatenate([left, right[::-1]]))

        drivable = Image.new("L", (w, h), 0)
        draw = ImageDraw.Draw(drivable)
        for lane in self.lanes.values():
            draw.polygon(lane_polygon(lane), fill=1)
        for shape in self.junction_shapes:
            draw.polygon(px(shape), fill=1)

        markings = Image.new("L", (w, h), 0)
        mdraw = ImageDraw.Draw(markings)
        line_px = max(1, int(round(MARKING_WIDTH_M / res)))
        for lane in self.lanes.values():
            if lane.internal:
                continue
            mdraw.line(px(lane.line.offset(lane.width / 2)), fill=1, width=line_px)
            if lane.index == 0:
                mdraw.line(px(lane.line.offset(-lane.width / 2)), fill=1, width=line_px)

        route = Image.new("L", (w, h), 0)
        rdraw = ImageDraw.Draw(route)
        for lane_id in self.route_lane_ids:
            rdraw.polygon(lane_polygon(self.lanes[lane_id]), fill=1)

        layers = (_close_seams(np.asarray(drivable, dtype=np.uint8)) * DRIVABLE_BIT
                  | np.asarray(markings, dtype=np.uint8) * MARKING_BIT
                  | _close_seams(np.asarray(route, dtype=np.uint8)) * ROUTE_BIT)
        layers[0, :] = layers[-1, :] = layers[:, 0] = layers[:, -1] = 0
        return WorldRaster(x0=float(x0), y1=float(y1), resolution=res, layers=layers)

    def on_drivable(self, x: float, y: float) -> bool:
        return bool(self.raster.bits_at(x, y) & DRIVABLE_BIT)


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

