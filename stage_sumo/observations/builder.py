"""Compute every observation of `observation_spec` from the world: the fast path.

Same definitions as `reference.py` (the equivalence test holds them together), arranged so
that a step costs a fixed, small number of calls whatever the traffic:
- BEV map layers: the static world raster (rendered once per scenario) sampled at the rotated
  pixel centres (the pixels of `WorldRaster.lookup`) and unpacked, in one compiled pass
  (`observations.kernels`: with a few vehicles around, numpy's per-call cost was the cost).
- BEV vehicles: every box inside the image rasterised over its pixel window, compiled too.
- lidar: the beam march through the drivable raster (the spec's road edge, stopping at each
  beam's first off-road sample) and the ray/box slab test, one compiled call.
- route: interpolation and the ego-frame transform, compiled; history: every snapshot written
  once into a ring as it arrives (`observations.tracks`), the chosen vehicles' rows gathered and
  transformed into the ego frame by one compiled loop.
Everything is sized by the `ObservationConfig`, nothing by constants.
"""

from __future__ import annotations

import math

import numpy as np

from stage_sumo.observations.kernels import bev_map_layers, history_from_tracks, lidar_scan, rasterise_boxes, route_points
from stage_sumo.observations.reference import ReferenceObservationBuilder, stop_line_boxes
from stage_sumo.observations.spec import BEV_CHANNELS, ObservationConfig
from stage_sumo.observations.tracks import HistoryTracks
from stage_sumo.sim.roadmap import DRIVABLE_BIT, MARKING_BIT, ROUTE_BIT
from stage_sumo.sim.world import TrafficSnapshot, World, WorldState

_VEHICLES = BEV_CHANNELS.index("vehicles")
_STOP_LINE = BEV_CHANNELS.index("stop_line")


class ObservationBuilder(ReferenceObservationBuilder):
    """Turns a world (its current state, history and map) into policy observations (the fast path).

    The reference's `build`, `ego_vector` and sizes; faster BEV, lidar, route and history.
    """

    def __init__(self, config: ObservationConfig | None = None):
        super().__init__(config)
        self._ego_row = int(self.config.bev_size_px * self.config.bev_ego_row_fraction)
        self._fwd_rows = np.ascontiguousarray(self._bev_fwd[:, 0])  # fwd depends on the row only
        self._left_cols = np.ascontiguousarray(self._bev_left[0, :])  # left on the column only
        self._route_offsets = self.config.route_spacing_m * np.arange(1, self.config.route_points + 1)
        self._tracks = HistoryTracks(self.config.history_steps)

    # -- pieces -------------------------------------------------------------
    def bev(self, world: World, s: WorldState) -> np.ndarray:
        c = self.config
        n = c.bev_size_px
        ego = s.ego
        raster = world.roadmap.raster
        # World point of pixel (r, c): ego + fwd[r] * (cos, sin) + left[c] * (-sin, cos), in raster pixels;
        # a pixel centre is affine in its row and column, so each raster coordinate is a sum of a row and a
        # column term (`WorldRaster.lookup` picks the same pixels up to rounding in the last bit: the
        # equivalence test checks that they agree).
        k = 1.0 / raster.resolution
        channels = len(c.bev_channels)
        out = np.empty((channels, n * n), dtype=np.uint8)
        bev_map_layers(raster.layers, self._fwd_rows, self._left_cols, math.cos(ego.heading) * k,
                       math.sin(ego.heading) * k, (ego.x - raster.x0) * k, (raster.y1 - ego.y) * k,
                       DRIVABLE_BIT, MARKING_BIT.bit_length() - 1, ROUTE_BIT.bit_length() - 1, out)
        out[_VEHICLES] = self._vehicle_layer(s.traffic, ego)
        if c.traffic_signals:  # stop lines are boxes too
            out[_STOP_LINE] = self._vehicle_layer(stop_line_boxes(s.signal, c.signal_range_m), ego)
        np.negative(out, out=out)  # 0/1 -> 0/255: -1 wraps to 255
        return out.reshape(channels, n, n)

    def _vehicle_layer(self, traffic: TrafficSnapshot, ego) -> np.ndarray:
        n = self.config.bev_size_px
        layer = np.zeros((n, n), dtype=bool)
        if len(traffic) == 0:
            return layer.reshape(-1)
        rh = (traffic.heading - ego.heading).tolist()
        # math's cos/sin, as the reference: numpy's vectorised ones may differ in the last bit.
        rasterise_boxes(self._fwd_rows, self._left_cols, self._ego_row, self.config.bev_resolution_m, ego.x, ego.y,
                        math.cos(ego.heading), math.sin(ego.heading), traffic.x, traffic.y,
                        np.array([math.cos(a) for a in rh]), np.array([math.sin(a) for a in rh]), traffic.length,
                        traffic.width, layer)
        return layer.reshape(-1)

    def lidar(self, world: World, s: WorldState) -> np.ndarray:
        """The reference's march through the drivable raster and its ray/box slabs, in one compiled call."""
        c = self.config
        ego, t = s.ego, s.traffic
        raster = world.roadmap.raster
        k = 1.0 / raster.resolution
        return lidar_scan(raster.layers, self._beam_cos, self._beam_sin, math.cos(ego.heading), math.sin(ego.heading),
                          self._march, k, (raster.y1 - ego.y) * k, (ego.x - raster.x0) * k, DRIVABLE_BIT,
                          float(c.lidar_range_m), ego.x, ego.y, t.x, t.y, t.heading_cos, t.heading_sin,
                          t.length, t.width)

    def route(self, world: World, s: WorldState) -> np.ndarray:
        rm = world.roadmap
        line = rm.reference
        ego = s.ego
        return route_points(rm.start_s + s.progress_m, self._route_offsets, line.cum_s, *line.point_arrays, ego.x,
                            ego.y, math.cos(ego.heading), math.sin(ego.heading))

    def history(self, world: World, s: WorldState) -> np.ndarray:
        c = self.config
        ego = s.ego
        position = self._tracks.update(world.history)
        t = s.traffic
        chosen: list[str] = []
        if len(t) and c.history_vehicles:  # nearest vehicles now within the range, nearest first
            dist = np.hypot(t.x - ego.x, t.y - ego.y)
            order = np.argsort(dist, kind="stable")[: c.history_vehicles]
            chosen = [t.ids[i] for i in order[dist[order] <= c.history_range_m]]
        slots = np.empty(1 + c.history_vehicles, dtype=np.int64)
        slots[0] = 0  # the ego's slot
        slots[1:] = -1
        slots[1:1 + len(chosen)] = self._tracks.slots(chosen)
        out = np.zeros((1 + c.history_vehicles, c.history_steps, 4), dtype=np.float32)
        if position >= 0:
            history_from_tracks(self._tracks.ring, self._tracks.stamps, slots, position, ego.x, ego.y,
                                math.cos(ego.heading), math.sin(ego.heading), ego.heading, out)
        return out
