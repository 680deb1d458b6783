"""Compute every observation of `observation_spec` from the world: the fast path.

Same definitions as `reference.py` (the equivalence test holds them together), arranged so
that a step costs a fixed, small number of numpy calls whatever the traffic:
- BEV map layers: the static world raster (rendered once per scenario) resampled at the
  rotated pixel centres with one gather (the pixels of `WorldRaster.lookup`), unpacked by bit ops.
- BEV vehicles: every box inside the image rasterised in one batch over padded pixel windows.
- lidar: the beam march through the drivable raster (the spec's road edge) and the
  ray/box slabs, both as whole-array operations with preallocated sample offsets.
- route and history: interpolation and one ego-frame transform; the history gathers the past
  rows of the chosen vehicles through each snapshot's id index.
Everything is sized by the `ObservationConfig`, nothing by constants.
"""

from __future__ import annotations

import math

import numpy as np

from stage_sumo.observations.reference import ReferenceObservationBuilder, stop_line_boxes
from stage_sumo.observations.spec import BEV_CHANNELS, ObservationConfig
from stage_sumo.sim.roadmap import DRIVABLE_BIT, MARKING_BIT, ROUTE_BIT, WorldRaster
from stage_sumo.sim.world import TrafficSnapshot, World, WorldState

_VEHICLES = BEV_CHANNELS.index("vehicles")
_STOP_LINE = BEV_CHANNELS.index("stop_line")
_TWO_PI = 2 * math.pi


class ObservationBuilder(ReferenceObservationBuilder):
    """Turns a world (its current state, history and map) into policy observations (the fast path).

    The reference's `build`, `ego_vector` and sizes; faster BEV, lidar, route and history.
    """

    def __init__(self, config: ObservationConfig | None = None):
        super().__init__(config)
        self._ego_row = int(self.config.bev_size_px * self.config.bev_ego_row_fraction)
        self._fwd_flat = self._bev_fwd.reshape(-1)
        self._left_flat = self._bev_left.reshape(-1)
        self._fwd_rows = np.ascontiguousarray(self._bev_fwd[:, 0])  # fwd depends on the row only
        self._left_cols = np.ascontiguousarray(self._bev_left[0, :])  # left on the column only
        self._route_offsets = self.config.route_spacing_m * np.arange(1, self.config.route_points + 1)
        self._window: tuple[int, np.ndarray, np.ndarray] | None = None
        self._rows_cache: dict[int, tuple] = {}

    # -- pieces -------------------------------------------------------------
    def _raster_index(self, raster: WorldRaster, x0: float, y0: float, col_rows: np.ndarray, col_cols: np.ndarray,
                      row_rows: np.ndarray, row_cols: np.ndarray) -> np.ndarray:
        """Flat raster index of the BEV's sample grid around the ego at (x0, y0).

        A pixel centre is affine in its row and column, so each raster coordinate is one outer
        sum (col_rows[r] + col_cols[c], in raster pixels); `WorldRaster.lookup` picks the same
        pixels up to rounding in the last bit (the equivalence test checks that they agree).
        """
        scale = 1.0 / raster.resolution
        col = np.add.outer(col_rows + (x0 - raster.x0) * scale, col_cols).astype(np.int64)
        row = np.add.outer(row_rows + (raster.y1 - y0) * scale, row_cols).astype(np.int64)
        row *= raster.layers.shape[1]
        row += col
        return row

    def bev(self, world: World, s: WorldState) -> np.ndarray:
        c = self.config
        n = c.bev_size_px
        ego = s.ego
        raster = world.roadmap.raster
        # World point of pixel (r, c): ego + fwd[r] * (cos, sin) + left[c] * (-sin, cos), in raster pixels.
        k = 1.0 / raster.resolution
        cos_h, sin_h = math.cos(ego.heading) * k, math.sin(ego.heading) * k
        fwd, left = self._fwd_rows, self._left_cols
        index = self._raster_index(raster, ego.x, ego.y, fwd * cos_h, left * -sin_h, fwd * -sin_h, left * -cos_h)
        bits = np.take(raster.layers.reshape(-1), index.reshape(-1), mode="clip")
        channels = len(c.bev_channels)
        out = np.empty((channels, n * n), dtype=np.uint8)
        # Channels as 0/1 first (the raster's bits, then the vehicles), then 0/255 in one pass: -1 wraps to 255.
        np.bitwise_and(bits, DRIVABLE_BIT, out=out[0])
        for channel, bit in ((1, MARKING_BIT), (2, ROUTE_BIT)):
            np.right_shift(bits, bit.bit_length() - 1, out=out[channel])
            out[channel] &= 1
        out[_VEHICLES] = self._vehicle_layer(s.traffic, ego)
        if c.traffic_signals:  # stop lines are boxes too
            out[_STOP_LINE] = self._vehicle_layer(stop_line_boxes(s.signal, c.signal_range_m), ego)
        np.negative(out, out=out)
        return out.reshape(channels, n, n)

    def _pixel_window(self, size: int) -> tuple[np.ndarray, np.ndarray]:
        """Row and column offsets [size * size] of a square pixel window (cached per size)."""
        if self._window is None or self._window[0] != size:
            r, q = np.divmod(np.arange(size * size), size)
            self._window = (size, r, q)
        return self._window[1], self._window[2]

    def _vehicle_layer(self, traffic: TrafficSnapshot, ego) -> np.ndarray:
        n = self.config.bev_size_px
        layer = np.zeros(n * n, dtype=bool)
        if len(traffic) == 0:
            return layer
        res, ego_row = self.config.bev_resolution_m, self._ego_row
        dx, dy = traffic.x - ego.x, traffic.y - ego.y
        ch, sh = math.cos(ego.heading), math.sin(ego.heading)
        rel_f, rel_l = dx * ch + dy * sh, dy * ch - dx * sh  # to_ego_frame's arithmetic
        radius = np.hypot(traffic.length, traffic.width) / 2
        # Pixel window of each vehicle's bounding circle; vehicles outside the image are skipped.
        r0 = np.floor(ego_row - (rel_f + radius) / res).astype(int)
        r1 = np.ceil(ego_row - (rel_f - radius) / res).astype(int) + 1
        c0 = np.floor(n // 2 - (rel_l + radius) / res).astype(int)
        c1 = np.ceil(n // 2 - (rel_l - radius) / res).astype(int) + 1
        inside = np.flatnonzero((r1 > 0) & (r0 < n) & (c1 > 0) & (c0 < n))
        if len(inside) == 0:
            return layer
        r0, r1, c0, c1 = (np.clip(v[inside], 0, n) for v in (r0, r1, c0, c1))
        size = int(max((r1 - r0).max(), (c1 - c0).max()))
        wr, wc = self._pixel_window(size)
        rows = r0[:, None] + wr[None, :]  # [K, size^2], padded beyond each vehicle's own window
        cols = c0[:, None] + wc[None, :]
        valid = (rows < r1[:, None]) & (cols < c1[:, None])
        flat = np.where(valid, rows * n + cols, 0)
        rh = (traffic.heading[inside] - ego.heading).tolist()
        # math's cos/sin, as the reference: numpy's vectorised ones may differ in the last bit.
        cr = np.array([math.cos(a) for a in rh])[:, None]
        sr = np.array([math.sin(a) for a in rh])[:, None]
        du = self._fwd_flat[flat] - rel_f[inside, None]
        dv = self._left_flat[flat] - rel_l[inside, None]
        u = du * cr + dv * sr
        v = -du * sr + dv * cr
        hit = valid & (np.abs(u) <= traffic.length[inside, None] / 2) & (np.abs(v) <= traffic.width[inside, None] / 2)
        layer[flat[hit]] = True
        return layer

    def _road_edges(self, raster: WorldRaster, ego, ray_x: np.ndarray, ray_y: np.ndarray) -> np.ndarray:
        """The reference's march, as one gather: the first off-road sample of each beam is its edge."""
        k = 1.0 / raster.resolution
        march = self._march
        # Sample (beam b, distance m) sits at ego + march[m] * ray[b]: its raster (row, column), both at once.
        pixels = np.multiply.outer(np.stack([ray_y * -k, ray_x * k]), march)
        pixels += np.array([(raster.y1 - ego.y) * k, (ego.x - raster.x0) * k])[:, None, None]
        rc = pixels.astype(np.int64)
        index = rc[0] * raster.layers.shape[1] + rc[1]
        on_road = np.take(raster.layers.reshape(-1), index, mode="clip") & DRIVABLE_BIT
        first = on_road.argmin(axis=1)
        hit = on_road[np.arange(len(first)), first] == 0
        return np.where(hit, march[first], self.config.lidar_range_m)

    @staticmethod
    def _ray_boxes(ox, oy, ray_x, ray_y, t: TrafficSnapshot, near: np.ndarray) -> np.ndarray:
        """Distance along each ray to the nearest box (slab test), u and v slabs side by side: [B]."""
        bh = t.heading[near]
        k = len(bh)
        ch, sh = np.cos(bh), np.sin(bh)
        # Box frame axes (u along the box, v across) as columns [2, 2K]: ray direction and origin in one product.
        axes = np.empty((2, 2 * k))
        axes[0, :k], axes[1, :k], axes[0, k:], axes[1, k:] = ch, sh, -sh, ch
        d = np.stack([ray_x, ray_y], axis=1) @ axes  # [B, 2K]
        o = (ox - np.tile(t.x[near], 2)) * axes[0] + (oy - np.tile(t.y[near], 2)) * axes[1]  # [2K]
        half = np.concatenate([t.length[near], t.width[near]]) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-half - o) / d, (half - o) / d
        lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
        t_near = np.maximum(lo[:, :k], lo[:, k:])
        t_far = np.minimum(hi[:, :k], hi[:, k:])
        hit = (t_far >= np.maximum(t_near, 0.0)) & np.isfinite(t_near)
        return np.where(hit, np.maximum(t_near, 0.0), np.inf).min(axis=1)

    def route(self, world: World, s: WorldState) -> np.ndarray:
        rm = world.roadmap
        line = rm.reference
        along = np.minimum(np.maximum(rm.start_s + s.progress_m + self._route_offsets, 0.0), line.length)
        ego = s.ego
        dx = np.interp(along, line.cum_s, line.points[:, 0]) - ego.x
        dy = np.interp(along, line.cum_s, line.points[:, 1]) - ego.y
        c, sn = math.cos(ego.heading), math.sin(ego.heading)
        out = np.empty((len(along), 2), dtype=np.float32)
        out[:, 0] = dx * c + dy * sn
        out[:, 1] = dy * c - dx * sn
        return out

    def _snapshot_rows(self, past: list[WorldState]) -> list[list[tuple]]:
        """(x, y, heading, speed) per vehicle of each past snapshot, as Python floats, converted once.

        The cache holds the snapshots themselves (so their ids stay unique) and only those of `past`.
        """
        cache = self._rows_cache
        fresh = {}
        for ps in past:
            key = id(ps.traffic)
            hit = cache.get(key)
            if hit is None or hit[0] is not ps.traffic:
                t = ps.traffic
                hit = (t, list(zip(t.x.tolist(), t.y.tolist(), t.heading.tolist(), t.speed.tolist())))
            fresh[key] = hit
        self._rows_cache = fresh
        return [fresh[id(ps.traffic)][1] for ps in past]

    def history(self, world: World, s: WorldState) -> np.ndarray:
        c = self.config
        steps = c.history_steps
        ego = s.ego
        history = world.history
        past = list(history)[-steps:] if len(history) > steps else list(history)
        offset = steps - len(past)
        t = s.traffic
        chosen: list[str] = []
        if len(t) and c.history_vehicles:  # nearest vehicles now within the range, nearest first
            dist = np.hypot(t.x - ego.x, t.y - ego.y)
            order = np.argsort(dist, kind="stable")[: c.history_vehicles]
            chosen = [t.ids[i] for i in order[dist[order] <= c.history_range_m]]
        # Rows (entity, time) and their world values; each snapshot's id index finds a vehicle's row.
        cells = [offset + k for k in range(len(past))]  # entity 0, the ego
        values = []  # flat: x, y, heading, speed per cell
        for p in past:
            values += (p.ego.x, p.ego.y, p.ego.heading, p.ego.speed)
        if chosen:
            rows = self._snapshot_rows(past)
            for e, vid in enumerate(chosen, start=1):
                base = e * steps + offset
                for k, ps in enumerate(past):
                    j = ps.traffic.index.get(vid)
                    if j is not None:
                        cells.append(base + k)
                        values += rows[k][j]
        out = np.zeros(((1 + c.history_vehicles) * steps, 4), dtype=np.float32)
        if not values:
            return out.reshape(1 + c.history_vehicles, steps, 4)
        v = np.fromiter(values, dtype=np.float64, count=len(values)).reshape(-1, 4)
        dx, dy = v[:, 0] - ego.x, v[:, 1] - ego.y
        cos_h, sin_h = math.cos(ego.heading), math.sin(ego.heading)
        v[:, 0] = dx * cos_h + dy * sin_h
        v[:, 1] = dy * cos_h - dx * sin_h
        v[:, 2] = (v[:, 2] - ego.heading + np.pi) % _TWO_PI - np.pi  # wrap_angle
        out[cells] = v
        return out.reshape(1 + c.history_vehicles, steps, 4)
