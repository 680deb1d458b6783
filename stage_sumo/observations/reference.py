"""The reference implementation of the observations: straightforward numpy, one piece at a time.

Kept beside the fast builder (`builder.py`) as the definition the fast one must reproduce:
the equivalence test compares both on recorded states (rasters bit for bit, lidar within
1e-4 m, the rest float32-equal). Use `ObservationBuilder` for speed; change both together.
"""

from __future__ import annotations

import math

import numpy as np

from stage_sumo.observations.spec import BEV_CHANNELS, ObservationConfig, observation_spec
from stage_sumo.sim.geometry import to_ego_frame, wrap_angle
from stage_sumo.sim.junction import JunctionAhead
from stage_sumo.sim.roadmap import DRIVABLE_BIT, MARKING_BIT, ROUTE_BIT
from stage_sumo.sim.signals import STOP_LINE_DEPTH_M, SignalStep
from stage_sumo.sim.world import TrafficSnapshot, World, WorldState

_VEHICLES = BEV_CHANNELS.index("vehicles")
_STOP_LINE = BEV_CHANNELS.index("stop_line")


def signal_features(signal: SignalStep, range_m: float) -> list[float]:
    """`SIGNAL_FEATURES` of a signal step: red, amber, green, must_yield flags and the capped stop-line distance."""
    if signal.tls_id is None or not signal.distance_m <= range_m:
        return [0.0, 0.0, 0.0, 0.0, float(range_m)]
    return [float(signal.red), float(signal.amber), float(signal.green), float(signal.must_yield),
            float(signal.distance_m)]


def junction_features(junction: JunctionAhead, range_m: float, horizon_s: float, next_arrival: bool) -> list[float]:
    """`JUNCTION_FEATURES` of the junction ahead: capped distance, capped priority arrival, give-way flag; with
    `next_arrival` then `NEXT_ARRIVAL_FEATURES`: the next vehicle's arrival, capped."""
    if not junction.distance_m <= range_m:
        return [float(range_m), float(horizon_s), 0.0] + ([float(horizon_s)] if next_arrival else [])
    values = [float(junction.distance_m), float(min(junction.priority_arrival_s, horizon_s)), float(junction.give_way)]
    return values + ([float(min(junction.next_priority_arrival_s, horizon_s))] if next_arrival else [])


def stop_line_boxes(signal: SignalStep, range_m: float) -> TrafficSnapshot:
    """The stop lines to draw as oriented boxes (centre, lane direction, depth, lane width); empty if none in range."""
    lines = signal.stop_lines if signal.tls_id is not None and signal.distance_m <= range_m else ()
    if not lines:
        return TrafficSnapshot.empty()
    heading = np.array([ln.stop_heading for ln in lines])
    back = STOP_LINE_DEPTH_M / 2  # the line lies just before the lane's end
    return TrafficSnapshot(
        ids=[ln.from_lane for ln in lines],
        x=np.array([ln.stop_x for ln in lines]) - back * np.cos(heading),
        y=np.array([ln.stop_y for ln in lines]) - back * np.sin(heading),
        heading=heading, speed=np.zeros(len(lines)), length=np.full(len(lines), STOP_LINE_DEPTH_M),
        width=np.array([ln.lane_width for ln in lines]))


class ReferenceObservationBuilder:
    """The observations as their spec defines them, computed plainly (slow; for tests and checks)."""

    def __init__(self, config: ObservationConfig | None = None):
        self.config = c = config or ObservationConfig()
        self.spec = observation_spec(c)
        n, res = c.bev_size_px, c.bev_resolution_m
        ego_row = int(n * c.bev_ego_row_fraction)
        rows, cols = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        # Pixel centres in the ego frame: x forward (up the image), y left (towards column 0).
        self._bev_fwd = ((ego_row - rows) - 0.5) * res
        self._bev_left = ((n // 2 - cols) - 0.5) * res
        self._bev_radius = float(np.hypot(np.abs(self._bev_fwd).max(), np.abs(self._bev_left).max()))
        angles = np.arange(c.lidar_beams) * (2 * math.pi / c.lidar_beams)
        self._beam_cos, self._beam_sin = np.cos(angles), np.sin(angles)
        # Road-edge march: 0.5 m steps to 20 m, 1 m beyond (the far edges matter less).
        near = np.arange(0.5, min(20.0, c.lidar_range_m) + 1e-9, 0.5)
        self._march = np.concatenate([near, np.arange(near[-1] + 1.0, c.lidar_range_m + 1e-9, 1.0)])

    def build(self, world: World) -> dict[str, np.ndarray]:
        state = world.state
        return {
            "bev": self.bev(world, state),
            "lidar": self.lidar(world, state),
            "ego": self.ego_vector(state),
            "route": self.route(world, state),
            "history": self.history(world, state),
        }

    # -- pieces -------------------------------------------------------------
    def ego_vector(self, s: WorldState) -> np.ndarray:
        values = [s.ego.speed, s.ego.accel, s.ego.yaw_rate, s.lane_offset, s.heading_error,
                  s.dist_left_edge, s.dist_right_edge, s.speed_limit, s.progress_fraction]
        c = self.config
        if c.traffic_signals:
            values += signal_features(s.signal, c.signal_range_m)
        if c.junction_features:
            values += junction_features(s.safety.junction, c.junction_range_m, c.priority_horizon_s, c.next_arrival)
        return np.array(values, dtype=np.float32)

    def bev(self, world: World, s: WorldState) -> np.ndarray:
        c = self.config
        ego = s.ego
        cos_h, sin_h = math.cos(ego.heading), math.sin(ego.heading)
        wx = ego.x + self._bev_fwd * cos_h - self._bev_left * sin_h
        wy = ego.y + self._bev_fwd * sin_h + self._bev_left * cos_h
        bits = world.roadmap.raster.lookup(wx, wy)
        out = np.empty((len(c.bev_channels), c.bev_size_px, c.bev_size_px), dtype=np.uint8)
        out[0] = bits & DRIVABLE_BIT
        out[1] = (bits & MARKING_BIT) >> 1
        out[2] = (bits & ROUTE_BIT) >> 2
        out[_VEHICLES] = self._vehicle_layer(s.traffic, ego)
        if c.traffic_signals:  # the same box rasteriser as the vehicles
            out[_STOP_LINE] = self._vehicle_layer(stop_line_boxes(s.signal, c.signal_range_m), ego)
        out *= 255
        return out

    def _vehicle_layer(self, traffic: TrafficSnapshot, ego) -> np.ndarray:
        layer = np.zeros(self._bev_fwd.shape, dtype=bool)
        if len(traffic) == 0:
            return layer
        c = self.config
        n, res = c.bev_size_px, c.bev_resolution_m
        ego_row = int(n * c.bev_ego_row_fraction)
        rel = to_ego_frame(np.stack([traffic.x, traffic.y], axis=-1), ego.x, ego.y, ego.heading)
        radius = np.hypot(traffic.length, traffic.width) / 2
        # Pixel window of each vehicle's bounding circle; vehicles outside the image are skipped.
        r0 = np.floor(ego_row - (rel[:, 0] + radius) / res).astype(int)
        r1 = np.ceil(ego_row - (rel[:, 0] - radius) / res).astype(int) + 1
        c0 = np.floor(n // 2 - (rel[:, 1] + radius) / res).astype(int)
        c1 = np.ceil(n // 2 - (rel[:, 1] - radius) / res).astype(int) + 1
        for i in np.flatnonzero((r1 > 0) & (r0 < n) & (c1 > 0) & (c0 < n)):
            rs = slice(max(r0[i], 0), min(r1[i], n))
            cs = slice(max(c0[i], 0), min(c1[i], n))
            rh = traffic.heading[i] - ego.heading
            ch, sh = math.cos(rh), math.sin(rh)
            du, dv = self._bev_fwd[rs, cs] - rel[i, 0], self._bev_left[rs, cs] - rel[i, 1]
            u = du * ch + dv * sh
            v = -du * sh + dv * ch
            layer[rs, cs] |= (np.abs(u) <= traffic.length[i] / 2) & (np.abs(v) <= traffic.width[i] / 2)
        return layer

    def lidar(self, world: World, s: WorldState) -> np.ndarray:
        c = self.config
        ego = s.ego
        cos_h, sin_h = math.cos(ego.heading), math.sin(ego.heading)
        ray_x = self._beam_cos * cos_h - self._beam_sin * sin_h  # world-frame beam directions
        ray_y = self._beam_cos * sin_h + self._beam_sin * cos_h
        dist = self._road_edges(world.roadmap.raster, ego, ray_x, ray_y)
        # Vehicles: ray / oriented-box slab intersection.
        t = s.traffic
        if len(t):
            near = np.hypot(t.x - ego.x, t.y - ego.y) < c.lidar_range_m + t.length
            if near.any():
                dist = np.minimum(dist, self._ray_boxes(ego.x, ego.y, ray_x, ray_y, t, near))
        return np.minimum(dist, c.lidar_range_m).astype(np.float32)

    def _road_edges(self, raster, ego, ray_x: np.ndarray, ray_y: np.ndarray) -> np.ndarray:
        """Per beam: metres to the first off-road sample of the march through the drivable raster."""
        px = ego.x + ray_x[:, None] * self._march[None, :]
        py = ego.y + ray_y[:, None] * self._march[None, :]
        off_road = (raster.lookup(px, py) & DRIVABLE_BIT) == 0
        first = np.where(off_road.any(axis=1), off_road.argmax(axis=1), len(self._march) - 1)
        return np.where(off_road.any(axis=1), self._march[first], self.config.lidar_range_m)

    @staticmethod
    def _ray_boxes(ox, oy, ray_x, ray_y, t: TrafficSnapshot, near: np.ndarray) -> np.ndarray:
        bx, by, bh = t.x[near], t.y[near], t.heading[near]
        hl, hw = t.length[near] / 2, t.width[near] / 2
        ch, sh = np.cos(bh), np.sin(bh)
        # Ray origin and direction in each box frame: [K] and [B, K].
        o_u = (ox - bx) * ch + (oy - by) * sh
        o_v = -(ox - bx) * sh + (oy - by) * ch
        d_u = ray_x[:, None] * ch + ray_y[:, None] * sh
        d_v = -ray_x[:, None] * sh + ray_y[:, None] * ch
        with np.errstate(divide="ignore", invalid="ignore"):
            t1u, t2u = (-hl - o_u) / d_u, (hl - o_u) / d_u
            t1v, t2v = (-hw - o_v) / d_v, (hw - o_v) / d_v
        t_near = np.maximum(np.minimum(t1u, t2u), np.minimum(t1v, t2v))
        t_far = np.minimum(np.maximum(t1u, t2u), np.maximum(t1v, t2v))
        hit = (t_far >= np.maximum(t_near, 0.0)) & np.isfinite(t_near)
        t_hit = np.where(hit, np.maximum(t_near, 0.0), np.inf)
        return t_hit.min(axis=1)

    def route(self, world: World, s: WorldState) -> np.ndarray:
        c = self.config
        rm = world.roadmap
        s_now = rm.start_s + s.progress_m
        pts = rm.reference.sample(s_now + c.route_spacing_m * np.arange(1, c.route_points + 1))
        return to_ego_frame(pts, s.ego.x, s.ego.y, s.ego.heading).astype(np.float32)

    def history(self, world: World, s: WorldState) -> np.ndarray:
        c = self.config
        n_ent = 1 + c.history_vehicles
        ego = s.ego
        past = list(world.history)[-c.history_steps:]
        offset = c.history_steps - len(past)
        t = s.traffic
        chosen: list[str] = []
        if len(t) and c.history_vehicles:  # nearest vehicles now within the range, nearest first
            dist = np.hypot(t.x - ego.x, t.y - ego.y)
            order = [i for i in np.argsort(dist, kind="stable") if dist[i] <= c.history_range_m]
            chosen = [t.ids[i] for i in order[: c.history_vehicles]]
        # Gather (entity, time, x, y, heading, speed) rows in Python, then transform them in one go.
        ent, row, xs, ys, hs, vs = [], [], [], [], [], []
        for k, ps in enumerate(past):
            pe = ps.ego
            ent.append(0); row.append(offset + k); xs.append(pe.x); ys.append(pe.y); hs.append(pe.heading); vs.append(pe.speed)
            if chosen:
                tr = ps.traffic
                index = tr.index
                for e, vid in enumerate(chosen, start=1):
                    j = index.get(vid)
                    if j is not None:
                        ent.append(e); row.append(offset + k)
                        xs.append(tr.x[j]); ys.append(tr.y[j]); hs.append(tr.heading[j]); vs.append(tr.speed[j])
        out = np.zeros((n_ent, c.history_steps, 4), dtype=np.float32)
        xy = to_ego_frame(np.stack([np.array(xs), np.array(ys)], axis=-1), ego.x, ego.y, ego.heading)
        ent_i, row_i = np.array(ent), np.array(row)
        out[ent_i, row_i, 0] = xy[:, 0]
        out[ent_i, row_i, 1] = xy[:, 1]
        out[ent_i, row_i, 2] = wrap_angle(np.array(hs) - ego.heading)
        out[ent_i, row_i, 3] = vs
        return out
