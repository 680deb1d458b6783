"""Lane chains as one polyline: the road geometry that drivers, junctions and safety measures share.

A movement through the network is one concrete chain of SUMO lanes (a lane of
each edge and the internal lanes that join them); `LanePath` joins it into one
polyline with the arc length where each lane starts, and `project_points`
places many vehicles on such a line at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from stage_sumo.sim.geometry import Polyline, wrap_angle
from stage_sumo.sim.kernels import project_onto_polyline
from stage_sumo.sim.roadmap import RoadMap


@dataclass
class LanePath:
    """A chain of lane ids joined into one polyline, with the arc length where each lane starts."""

    lane_ids: tuple[str, ...]
    line: Polyline
    lane_start_s: tuple[float, ...]
    internal: tuple[bool, ...]
    speed_limits: tuple[float, ...]

    @classmethod
    def build(cls, roadmap: RoadMap, lane_ids: list[str] | tuple[str, ...]) -> "LanePath":
        ids = tuple(i for i in lane_ids if i in roadmap.lanes)  # zero-length internal lanes are not in the map
        starts, total, pts = [], 0.0, []
        for i in ids:
            p = roadmap.lanes[i].line.points
            if pts and np.linalg.norm(p[0] - pts[-1][-1]) > 1e-6:
                total += float(np.linalg.norm(p[0] - pts[-1][-1]))
            starts.append(total)
            total += roadmap.lanes[i].line.length
            pts.append(p)
        return cls(lane_ids=ids, line=Polyline(np.concatenate(pts)), lane_start_s=tuple(starts),
                   internal=tuple(roadmap.lanes[i].internal for i in ids),
                   speed_limits=tuple(roadmap.lanes[i].speed_limit for i in ids))

    @property
    def length(self) -> float:
        return self.line.length

    @cached_property
    def lane_set(self) -> frozenset[str]:
        return frozenset(self.lane_ids)

    def lane_index_at(self, s: float) -> int:
        """Position in `lane_ids` of the lane that contains arc length s."""
        return int(np.clip(np.searchsorted(self.lane_start_s, s, side="right") - 1, 0, len(self.lane_ids) - 1))

    def lane_end_s(self, k: int) -> float:
        return self.lane_start_s[k + 1] if k + 1 < len(self.lane_ids) else self.length

    def speed_limit_at(self, s: float) -> float:
        return self.speed_limits[self.lane_index_at(s)]

    @cached_property
    def junctions(self) -> list[tuple[float, float]]:
        """(entry s, exit s) of every run of internal lanes, i.e. of every junction the path crosses."""
        runs, k = [], 0
        while k < len(self.lane_ids):
            if self.internal[k]:
                j = k
                while j + 1 < len(self.lane_ids) and self.internal[j + 1]:
                    j += 1
                runs.append((self.lane_start_s[k], self.lane_end_s(j)))
                k = j + 1
            else:
                k += 1
        return runs

    @cached_property
    def curvature_profile(self) -> tuple[np.ndarray, np.ndarray]:
        """(s, |curvature| 1/m) sampled every metre, smoothed over 3 m so polyline corners do not spike."""
        s = np.arange(0.0, self.length + 1e-9, 1.0)
        window = 3.0
        ahead = np.array([self.line.heading_at(min(v + window / 2, self.length)) for v in s])
        behind = np.array([self.line.heading_at(max(v - window / 2, 0.0)) for v in s])
        kappa = np.abs(wrap_angle(ahead - behind)) / window
        return s, kappa


def project_points(line: Polyline, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised `Polyline.project` for many points: (s, lateral, direction, distance).

    The compiled loop (`kernels.project_onto_polyline`), bit-equal to `project_points_reference`
    (tests/test_kernels.py): with the handful of vehicles a step projects, numpy's calls were the cost.
    """
    return project_onto_polyline(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64),
                                 *line.segment_arrays)


def project_points_reference(line: Polyline, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised `Polyline.project` for many points: (s, lateral, direction, distance), in numpy (the definition)."""
    a = line.points[:-1]
    rel_x = x[:, None] - a[None, :, 0]
    rel_y = y[:, None] - a[None, :, 1]
    # minimum/maximum, not np.clip: the same values at a fraction of the call overhead (as Polyline.project).
    t = np.minimum(np.maximum(rel_x * line.seg_dir[:, 0] + rel_y * line.seg_dir[:, 1], 0.0), line.seg_len)
    dx = rel_x - t * line.seg_dir[:, 0]
    dy = rel_y - t * line.seg_dir[:, 1]
    dist2 = dx * dx + dy * dy
    i = np.argmin(dist2, axis=1)
    rows = np.arange(len(x))
    s = line.cum_s[i] + t[rows, i]
    lateral = line.seg_dir[i, 0] * rel_y[rows, i] - line.seg_dir[i, 1] * rel_x[rows, i]
    return s, lateral, line.seg_heading[i], np.sqrt(dist2[rows, i])
