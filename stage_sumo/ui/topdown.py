"""A top-down picture of the world around the ego, heading up: map, traffic, ego, planned trajectories.

Rendered with numpy from the world raster (so it matches the BEV observation)
and drawn onto a pygame surface; shared by the human-driving and drive windows.
"""

from __future__ import annotations

import math

import numpy as np

from stage_sumo.sim.geometry import box_corners, to_ego_frame
from stage_sumo.sim.roadmap import DRIVABLE_BIT, MARKING_BIT, ROUTE_BIT
from stage_sumo.sim.world import World

ROAD = np.array([70, 70, 75], dtype=np.uint8)
ROUTE = np.array([45, 95, 60], dtype=np.uint8)
MARKING = np.array([225, 225, 225], dtype=np.uint8)
GRASS = np.array([28, 40, 30], dtype=np.uint8)
TRAFFIC = (70, 130, 255)
EGO = (255, 215, 0)
PLAN = (235, 60, 60)


class TopDownView:
    """Pixels of a square view `size_px` wide covering `span_m` metres, ego at 3/4 height."""

    def __init__(self, size_px: int = 480, span_m: float = 60.0):
        self.size_px = size_px
        self.scale = size_px / span_m  # px per metre
        rows, cols = np.meshgrid(np.arange(size_px), np.arange(size_px), indexing="ij")
        self.ego_row = int(size_px * 0.75)
        self._fwd = (self.ego_row - rows - 0.5) / self.scale
        self._left = (size_px / 2 - cols - 0.5) / self.scale

    def to_px(self, local_xy: np.ndarray) -> np.ndarray:
        """Ego-frame metres [N, 2] to (col, row) pixels."""
        local_xy = np.asarray(local_xy, dtype=np.float64).reshape(-1, 2)
        cols = self.size_px / 2 - local_xy[:, 1] * self.scale
        rows = self.ego_row - local_xy[:, 0] * self.scale
        return np.stack([cols, rows], axis=-1)

    def background(self, world: World) -> np.ndarray:
        ego = world.ego
        c, s = math.cos(ego.heading), math.sin(ego.heading)
        wx = ego.x + self._fwd * c - self._left * s
        wy = ego.y + self._fwd * s + self._left * c
        bits = world.roadmap.raster.lookup(wx, wy)
        img = np.empty(bits.shape + (3,), dtype=np.uint8)
        img[:] = GRASS
        img[(bits & DRIVABLE_BIT) > 0] = ROAD
        img[(bits & ROUTE_BIT) > 0] = ROUTE
        img[(bits & MARKING_BIT) > 0] = MARKING
        return img

    def draw(self, surface, world: World, plans: list[tuple[np.ndarray, tuple, int]] = ()) -> None:
        """Paint the view onto a pygame surface.

        `plans` = [(trajectory [T, 2] ego frame, colour, radius_px[, ring_width_px])], drawn in order:
        a dot per point, or a ring of that line width (so a plan drawn later stays visible over one below).
        """
        import pygame

        img = self.background(world)
        surface.blit(pygame.surfarray.make_surface(img.swapaxes(0, 1)), (0, 0))
        ego = world.ego
        t = world.state.traffic
        if len(t):
            corners = box_corners(t.x, t.y, t.heading, t.length, t.width)
            for box in corners:
                px = self.to_px(to_ego_frame(box, ego.x, ego.y, ego.heading))
                pygame.draw.polygon(surface, TRAFFIC, px.tolist())
        ego_box = box_corners(0.0, 0.0, 0.0, world.params.length_m, world.params.width_m)[0]
        pygame.draw.polygon(surface, EGO, self.to_px(ego_box).tolist())
        for trajectory, colour, radius, *ring in plans:
            pts = self.to_px(np.vstack([[0.0, 0.0], trajectory]))
            for p in pts[1:]:
                pygame.draw.circle(surface, colour, (int(p[0]), int(p[1])), radius, *ring)
