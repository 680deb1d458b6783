"""Behaviour measured on an episode (for the manifest and the summary), independent of who drove.

Measured from the world's states, not taken from the driver, so scripted and
human episodes are described the same way and a driver cannot misreport. The
junction behaviour and the safety numbers are the world's own (`World.safety`,
see docs/safety.md): this module adds them to the entry, it does not recompute them.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from stage_sumo.sim.geometry import to_ego_frame, wrap_angle
from stage_sumo.sim.safety import REPORT_KEYS

STOPPED_SPEED_MPS = 0.5
"""Slower than this counts as waiting."""
SAME_DIRECTION_RAD = math.radians(30.0)
OVERTAKE_LATERAL_M = 6.0


@dataclass
class EpisodeMetrics:
    """Accumulates per-step measures; `finish()` returns the manifest's `metrics` object."""

    step_length_s: float
    speeds: list[float] = field(default_factory=list)
    throttles: list[float] = field(default_factory=list)
    gaps: list[float] = field(default_factory=list)
    lane_changes: int = 0
    overtakes: int = 0
    wait_s: float = 0.0
    exit_lane: str | None = None
    _last_lane: str | None = None
    _entered_junction: bool = False
    _ahead: set = field(default_factory=set)
    _passed: set = field(default_factory=set)
    _safety: object = None

    def observe(self, world, state, action) -> None:
        """One step: the state the action was chosen in, and the action."""
        self._safety = world.safety
        self.speeds.append(state.ego.speed)
        self.throttles.append(action.throttle)
        if math.isfinite(state.gap):
            self.gaps.append(state.gap)
        rm = world.roadmap
        lane = rm.lanes.get(state.lane_id)
        if lane is not None and not lane.internal:
            last = rm.lanes.get(self._last_lane) if self._last_lane else None
            if last is not None and last.edge_id == lane.edge_id and last.index != lane.index:
                self.lane_changes += 1
            if self._entered_junction and self.exit_lane is None:
                self.exit_lane = lane.id
            self._last_lane = lane.id
        elif lane is not None and lane.internal and not self._entered_junction and self._last_lane:
            self._entered_junction = True
        if not self._entered_junction and state.ego.speed < STOPPED_SPEED_MPS:
            self.wait_s += self.step_length_s
        self._track_overtakes(world, state)

    def _track_overtakes(self, world, state) -> None:
        """A vehicle counts as overtaken once it went from ahead of the ego to behind it, driving the same way."""
        t = state.traffic
        if len(t) == 0:
            return
        ego = state.ego
        local = to_ego_frame(np.stack([t.x, t.y], axis=-1), ego.x, ego.y, ego.heading)
        same = np.abs(wrap_angle(t.heading - ego.heading)) < SAME_DIRECTION_RAD
        beside = np.abs(local[:, 1]) < OVERTAKE_LATERAL_M
        reach = (world.params.length_m + t.length) / 2
        for j in np.flatnonzero(same & beside):
            vid = t.ids[j]
            if local[j, 0] > reach[j]:
                self._ahead.add(vid)
            elif local[j, 0] < -reach[j] and vid in self._ahead and vid not in self._passed:
                self._passed.add(vid)
                self.overtakes += 1

    def finish(self) -> dict:
        def rounded(v, nd=4):
            return None if v is None or not math.isfinite(v) else round(float(v), nd)

        return {
            "mean_speed_mps": rounded(np.mean(self.speeds) if self.speeds else None),
            "max_speed_mps": rounded(max(self.speeds) if self.speeds else None),
            "mean_throttle": rounded(np.mean(self.throttles) if self.throttles else None),
            "median_gap_m": rounded(float(np.median(self.gaps)) if self.gaps else None),
            "lane_changes": int(self.lane_changes),
            "overtakes": int(self.overtakes),
            "wait_s": rounded(self.wait_s, 2),
            "exit_lane": self.exit_lane,
            **safety_metrics(self._safety.report() if self._safety is not None else None),
        }


def safety_metrics(report: dict | None) -> dict:
    """The world's per-episode junction behaviour and safety numbers (`REPORT_KEYS`, plus the events)."""
    report = report or {}
    out = {key: report.get(key) for key in REPORT_KEYS}
    out["safety_events"] = report.get("safety_events", [])
    return out


SUMMARY_COLUMNS = ("scenario", "driver", "episodes", "completed", "collision", "conflict", "mean speed",
                   "mean throttle", "median gap", "overtakes / lane chg")


def summary_rows(entries: list[dict]) -> list[dict]:
    """One row per (scenario, driver) over manifest entries: rates, means and medians of episode metrics."""
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for e in entries:
        groups[(e["scenario"], e["driver"])].append(e)
    rows = []
    for (scenario, driver), items in sorted(groups.items()):
        m = [e.get("metrics") or {} for e in items]

        def values(key):
            return [x[key] for x in m if x.get(key) is not None]

        n = len(items)
        gaps = values("median_gap_m")
        rows.append({
            "scenario": scenario, "driver": driver, "episodes": n,
            "completion_rate": sum(e["outcome"] == "completed" for e in items) / n,
            "collision_rate": sum(e["outcome"] == "collision" for e in items) / n,
            # Episodes with at least one conflict, ended by it or (record-only) not.
            "conflict_rate": sum(e["outcome"] == "conflict" or bool((e.get("metrics") or {}).get("conflicts"))
                                 for e in items) / n,
            "mean_speed_mps": float(np.mean(values("mean_speed_mps"))) if values("mean_speed_mps") else math.nan,
            "mean_throttle": float(np.mean(values("mean_throttle"))) if values("mean_throttle") else math.nan,
            "median_gap_m": float(np.median(gaps)) if gaps else math.nan,
            "overtakes": float(np.mean(values("overtakes"))) if values("overtakes") else 0.0,
            "lane_changes": float(np.mean(values("lane_changes"))) if values("lane_changes") else 0.0,
        })
    return rows


def format_summary(rows: list[dict]) -> str:
    """A plain-text table (rates in %, speeds in m/s, gaps in m; overtakes and lane changes per episode).

    `conflict`: share of episodes with at least one conflict (docs/safety.md), whether it ended them or not.
    """
    lines = []
    cells = [list(SUMMARY_COLUMNS)]
    for r in rows:
        cells.append([r["scenario"], r["driver"], str(r["episodes"]), f"{100 * r['completion_rate']:.0f}%",
                      f"{100 * r['collision_rate']:.0f}%", f"{100 * r['conflict_rate']:.0f}%",
                      _num(r["mean_speed_mps"], "{:.2f} m/s"),
                      _num(r["mean_throttle"], "{:.3f}"), _num(r["median_gap_m"], "{:.1f} m"),
                      f"{r['overtakes']:.2f} / {r['lane_changes']:.2f}"])
    widths = [max(len(row[i]) for row in cells) for i in range(len(SUMMARY_COLUMNS))]
    for k, row in enumerate(cells):
        lines.append("  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths))))
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _num(v: float, fmt: str) -> str:
    return "-" if v is None or not math.isfinite(v) else fmt.format(v)
