"""Plane geometry on polylines and oriented boxes, vectorised with numpy.

Conventions everywhere in stage_sumo: metres, radians, heading counter-clockwise
from +x (SUMO's compass angle is converted at the SUMO boundary only), ego frame
x forward / y left.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from stage_sumo.sim.kernels import project_onto_window


def wrap_angle(a):
    """Wrap to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def sumo_angle_to_heading(angle_deg: float) -> float:
    """SUMO compass degrees (0 = north, clockwise) to math radians (0 = east, counter-clockwise)."""
    return math.radians(90.0 - angle_deg)


def heading_to_sumo_angle(heading: float) -> float:
    return (90.0 - math.degrees(heading)) % 360.0


def to_ego_frame(points: np.ndarray, x: float, y: float, heading: float) -> np.ndarray:
    """World points [..., 2] into the frame of a pose (x forward, y left)."""
    c, s = math.cos(heading), math.sin(heading)
    d = np.asarray(points, dtype=np.float64) - (x, y)
    out = np.empty_like(d)
    out[..., 0] = d[..., 0] * c + d[..., 1] * s
    out[..., 1] = d[..., 1] * c - d[..., 0] * s
    return out


_CORNER_SIGNS = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
"""Corner (length, width) signs, counter-clockwise from front-left."""


def numpy_cos_sin(angle: float) -> tuple[float, float]:
    """numpy's cos and sin of one angle, as `box_corners` computes them for a box's heading (a compiled test
    against boxes made here must use the same bits; Python's math may differ in the last one)."""
    a = np.array([angle], dtype=np.float64)
    return float(np.cos(a)[0]), float(np.sin(a)[0])


def box_corners(x, y, heading, length, width) -> np.ndarray:
    """Corners [N, 4, 2] of oriented boxes centred at (x, y) (counter-clockwise from front-left)."""
    if not (isinstance(x, np.ndarray) and x.ndim == 1 and x.dtype == np.float64
            and all(isinstance(v, np.ndarray) and v.shape == x.shape for v in (y, heading, length, width))):
        x, y, heading, length, width = np.broadcast_arrays(
            *(np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in (x, y, heading, length, width)))
    # (float64 arrays of one shape skip the broadcasting: the hot callers pass those, and it costs more than the maths)
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    local_x = (length / 2)[:, None] * _CORNER_SIGNS[:, 0]  # [N, 4]; a sign flip is exact
    local_y = (width / 2)[:, None] * _CORNER_SIGNS[:, 1]
    out = np.empty(local_x.shape + (2,))
    out[..., 0] = local_x * c - local_y * s + x[:, None]
    out[..., 1] = local_x * s + local_y * c + y[:, None]
    return out


def boxes_overlap(box: np.ndarray, others: np.ndarray) -> np.ndarray:
    """Separating-axis test of one box [4, 2] against boxes [N, 4, 2]; True where they intersect."""
    if len(others) == 0:
        return np.zeros(0, dtype=bool)
    return boxes_overlap_pairwise(np.broadcast_to(box, others.shape), others)


def boxes_overlap_pairwise(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Separating-axis test of boxes a[i] against b[i] (both [N, 4, 2]); True where they intersect."""
    if len(a) == 0:
        return np.zeros(0, dtype=bool)

    def axes(box):  # two edge normals per rectangle
        e1 = box[..., 1, :] - box[..., 0, :]
        e2 = box[..., 2, :] - box[..., 1, :]
        return np.stack([e1, e2], axis=-2)

    all_axes = np.concatenate([axes(a), axes(b)], axis=1)  # [N, 4, 2]
    proj_a = np.einsum("nkd,ncd->nkc", all_axes, a)         # [N, 4 axes, 4 corners]
    proj_b = np.einsum("nkd,ncd->nkc", all_axes, b)
    separated = (proj_a.max(-1) < proj_b.min(-1)) | (proj_b.max(-1) < proj_a.min(-1))
    return ~separated.any(axis=1)


@dataclass
class Projection:
    s: float
    """Arc length of the foot point (m)."""
    lateral: float
    """Signed distance, + = left of the direction of travel (m)."""
    direction: float
    """Heading of the polyline at the foot point (rad)."""
    distance: float


class Polyline:
    """A polyline with arc lengths, for projection and sampling."""

    def __init__(self, points: np.ndarray):
        pts = np.asarray(points, dtype=np.float64)
        keep = np.ones(len(pts), dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6
        self.points = pts[keep]
        if len(self.points) < 2:
            raise ValueError("a polyline needs two distinct points")
        seg = np.diff(self.points, axis=0)
        self.seg_len = np.linalg.norm(seg, axis=1)
        self.seg_dir = seg / self.seg_len[:, None]
        self.seg_heading = np.arctan2(self.seg_dir[:, 1], self.seg_dir[:, 0])
        self.cum_s = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.length = float(self.cum_s[-1])
        self._cum_s_list = self.cum_s.tolist()  # scalar queries: bisect on a list beats numpy's call overhead
        self._seg_heading_list = self.seg_heading.tolist()

    # The compiled kernels' arguments (`sim.kernels`), made on first use: most polylines never meet a kernel.
    @cached_property
    def segment_arrays(self) -> tuple[np.ndarray, ...]:
        """Segment starts (x, y), directions (x, y), lengths, arc lengths and headings as contiguous arrays."""
        return tuple(np.ascontiguousarray(a) for a in (
            self.points[:-1, 0], self.points[:-1, 1], self.seg_dir[:, 0], self.seg_dir[:, 1], self.seg_len,
            self.cum_s, self.seg_heading))

    @cached_property
    def point_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The vertices' x and y as contiguous arrays."""
        return np.ascontiguousarray(self.points[:, 0]), np.ascontiguousarray(self.points[:, 1])

    @cached_property
    def seg_cos(self) -> np.ndarray:
        """numpy's cos of the segment headings (the compiled `safety._along`)."""
        return np.cos(self.seg_heading)

    @cached_property
    def seg_sin(self) -> np.ndarray:
        """numpy's sin of the segment headings."""
        return np.sin(self.seg_heading)

    def project(self, x: float, y: float, s_min: float = -np.inf, s_max: float = np.inf) -> Projection:
        """Closest point on the polyline, optionally only among segments overlapping [s_min, s_max] (all of
        them if none does); the first segment wins a tie. One compiled loop (`kernels.project_onto_window`)."""
        windowed = bool(np.isfinite(s_min) or np.isfinite(s_max))
        i, t, lateral, dist2 = project_onto_window(float(x), float(y), float(s_min), float(s_max), windowed,
                                                   *self.segment_arrays)
        return Projection(s=float(self.cum_s[i] + t), lateral=float(lateral),
                          direction=self._seg_heading_list[i], distance=math.sqrt(dist2))

    def sample(self, s: np.ndarray) -> np.ndarray:
        """Points [len(s), 2] at arc lengths s (clamped to the ends)."""
        s = np.minimum(np.maximum(np.asarray(s, dtype=np.float64), 0.0), self.length)
        x = np.interp(s, self.cum_s, self.points[:, 0])
        y = np.interp(s, self.cum_s, self.points[:, 1])
        return np.stack([x, y], axis=-1)

    def heading_at(self, s: float) -> float:
        """Heading of the segment holding arc length s (the first or last beyond the ends)."""
        i = bisect.bisect_right(self._cum_s_list, s) - 1
        return self._seg_heading_list[min(max(i, 0), len(self._seg_heading_list) - 1)]

    def headings_at(self, s: np.ndarray) -> np.ndarray:
        """`heading_at` for an array of arc lengths (one call instead of one per point)."""
        i = np.searchsorted(self.cum_s, s, side="right") - 1
        return self.seg_heading[np.minimum(np.maximum(i, 0), len(self.seg_len) - 1)]

    def offset(self, distance: float) -> np.ndarray:
        """The polyline shifted sideways (+ = left) by `distance`, with mitred corners."""
        normals = np.stack([-self.seg_dir[:, 1], self.seg_dir[:, 0]], axis=1)
        vertex_n = np.empty_like(self.points)
        vertex_n[0], vertex_n[-1] = normals[0], normals[-1]
        if len(normals) > 1:
            avg = normals[:-1] + normals[1:]
            avg /= np.maximum(np.linalg.norm(avg, axis=1, keepdims=True), 1e-9)
            cos_half = np.maximum((avg * normals[1:]).sum(axis=1, keepdims=True), 0.3)
            vertex_n[1:-1] = avg / cos_half
        return self.points + distance * vertex_n


class PolylineStack:
    """Many polylines' arrays end to end, so one compiled call can follow vehicles on different lanes
    (`kernels.collision_course`); a polyline added once keeps its index, and the arrays are rebuilt only
    when a new one arrives (a lane seen for the first time)."""

    def __init__(self):
        self._index: dict[int, int] = {}
        self._lines: list[Polyline] = []
        self.arrays: tuple[np.ndarray, ...] = (np.zeros(0, dtype=np.int64),) * 3 + (np.zeros(0),) * 11
        """seg_start, seg_count, point_start [lines]; start_x, start_y, dir_x, dir_y, seg_len, seg_heading, seg_cos,
        seg_sin [segments]; cum_s, point_x, point_y [points] (empty while no line is stacked)."""

    def index(self, line: Polyline) -> int:
        """The stack position of `line`, added if new."""
        k = self._index.get(id(line))
        if k is None or self._lines[k] is not line:
            k = self._index[id(line)] = len(self._lines)
            self._lines.append(line)
            self._pack()
        return k

    def _pack(self) -> None:
        lines = self._lines
        seg_count = np.array([len(line.seg_len) for line in lines], dtype=np.int64)
        seg_start = np.concatenate([[0], np.cumsum(seg_count)[:-1]]).astype(np.int64)
        point_start = seg_start + np.arange(len(lines), dtype=np.int64)  # a line has one point more than segments
        segments = [np.concatenate([line.segment_arrays[i] for line in lines]) for i in (0, 1, 2, 3, 4)]
        per_segment = [np.concatenate([getattr(line, name) for line in lines]) for name in ("seg_heading", "seg_cos", "seg_sin")]
        points = [np.concatenate([line.cum_s for line in lines])] + [
            np.concatenate([line.point_arrays[i] for line in lines]) for i in (0, 1)]
        self.arrays = (seg_start, seg_count, point_start, *segments, *per_segment, *points)
