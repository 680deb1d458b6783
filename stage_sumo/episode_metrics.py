"""Episode metrics: what one episode did, measured from the world's states, whoever drove it.

One module for both places an episode is described: `EpisodeMetrics` accumulates the
manifest's `metrics` while `collect` records (from the state each action was chosen in),
`summarize` makes the per-episode row `drive`, `demo` and `eval` report from an
`EpisodeTrace` (the states after each step). Both count lane changes with `lane_changes`
and use one set of key names, with units: `mean_speed_mps`, `mean_throttle`, `min_gap_m` /
`median_gap_m`, `lane_changes`. The junction behaviour and the safety numbers are the
world's own (`World.safety`, docs/safety.md; junction geometry: `stage_sumo/sim/junction.py`):
this module adds them to the row, it does not recompute them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from stage_sumo.sim.geometry import to_ego_frame, wrap_angle
from stage_sumo.sim.safety import REPORT_KEYS

STOPPED_SPEED_MPS = 0.5
"""Slower than this counts as waiting."""
SAME_DIRECTION_RAD = math.radians(30.0)
OVERTAKE_LATERAL_M = 6.0
BRAKE_USE_THRESHOLD = 0.05
"""A step counts as braking when brake exceeds this."""
RENAMED_SUMMARY_KEYS = {"mean_speed": "mean_speed_mps", "min_gap": "min_gap_m"}
"""Closed-loop summary keys before they carried their units (eval results cached by earlier versions)."""


def lane_changes(lane_ids) -> int:
    """Changes of lane index within one normal edge, over a sequence of SUMO lane ids (`<edge>_<index>`);
    junction (internal, `:`-prefixed) lanes and steps off every lane (empty id) do not count."""
    count, last = 0, None
    for lane in lane_ids:
        if not lane or lane.startswith(":"):
            continue
        edge, _, index = lane.rpartition("_")
        if last is not None and last[0] == edge and last[1] != index:
            count += 1
        last = (edge, index)
    return count


@dataclass
class EpisodeMetrics:
    """Accumulates per-step measures; `finish()` returns the manifest's `metrics` object."""

    step_length_s: float
    speeds: list[float] = field(default_factory=list)
    throttles: list[float] = field(default_factory=list)
    gaps: list[float] = field(default_factory=list)
    lane_ids: list[str] = field(default_factory=list)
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
        lane = world.roadmap.lanes.get(state.lane_id)
        if lane is not None:
            self.lane_ids.append(lane.id)
        if lane is not None and not lane.internal:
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
            "lane_changes": lane_changes(self.lane_ids),
            "overtakes": int(self.overtakes),
            "wait_s": rounded(self.wait_s, 2),
            "exit_lane": self.exit_lane,
            **safety_metrics(self._safety.report() if self._safety is not None else None),
        }


def aggressiveness_score(trace) -> float | None:
    """Mean rule score over the episode's windows (None for episodes shorter than a window)."""
    import scoring

    frame = trace.frame()
    rules = scoring.Rules.default()
    if len(frame) < rules.window_steps:
        return None
    scored = scoring.score_episode(frame, rules)
    return float(scored["score"].mean()) if len(scored) else None


def style_sequence(styles: list[float]) -> list[list[float]]:
    """The style as it was set step by step, compactly: [[step, style], ...] at the first step and every change."""
    sequence: list[list[float]] = []
    for step, value in enumerate(styles):
        if math.isfinite(value) and (not sequence or value != sequence[-1][1]):
            sequence.append([step, float(value)])
    return sequence


def style_statistics(styles: list[float]) -> dict:
    """Mean / min / max of the style over the episode's steps and its sequence (None without a style input)."""
    values = np.asarray([s for s in styles if math.isfinite(s)], dtype=np.float64)
    if not len(values):
        return {"style_mean": None, "style_min": None, "style_max": None, "style_sequence": []}
    return {"style_mean": float(values.mean()), "style_min": float(values.min()), "style_max": float(values.max()),
            "style_sequence": style_sequence(styles)}


def summarize(trace, style: float | None) -> dict:
    """One episode's row, from its `closed_loop.EpisodeTrace`.

    The aggressiveness score is the rule scorer's (scoring.score_episode) mean over the episode's 1 s
    windows, so "more aggressive" means the same thing in training labels and in evaluation. `style` is the
    style it started with; when a slider moved it during the episode, `style_mean` / `style_min` /
    `style_max` and `style_sequence` ([[step, style], ...]) say what was driven.
    """
    gaps = np.asarray(trace.gap, dtype=np.float64)
    finite = gaps[np.isfinite(gaps)]
    return {
        "scenario": trace.scenario,
        "seed": trace.seed,
        "style": style,
        **style_statistics(trace.style),
        # Strict: the first failure, conflicts and wrong-way driving included; a failed episode keeps
        # what it drove before failing. Lenient: as the episode ended (the measure before issue 10).
        "outcome": trace.strict_outcome or trace.outcome,
        "route_completion": trace.strict_route_completion if trace.strict_outcome else trace.route_completion,
        "outcome_lenient": trace.outcome,
        "route_completion_lenient": trace.route_completion,
        "mean_speed_mps": float(np.mean(trace.speed)) if trace.speed else 0.0,
        "mean_throttle": float(np.mean(trace.throttle)) if trace.throttle else 0.0,
        "brake_fraction": float(np.mean(np.asarray(trace.brake) > BRAKE_USE_THRESHOLD)) if trace.brake else 0.0,
        "min_gap_m": float(finite.min()) if len(finite) else None,
        "lane_changes": lane_changes(trace.lane_id),
        "aggressiveness_score": aggressiveness_score(trace),
        "steps": len(trace.speed),
        **safety_metrics(trace.safety),
    }


def aggregate(episodes: list[dict]) -> dict:
    """Summary over episodes, overall and per scenario."""
    def block(rows: list[dict]) -> dict:
        completion = np.array([r["route_completion"] for r in rows])
        lenient = np.array([r.get("route_completion_lenient", r["route_completion"]) for r in rows])
        scores = [r["aggressiveness_score"] for r in rows if r["aggressiveness_score"] is not None]
        outcomes: dict[str, int] = {}
        for r in rows:
            outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
        return {
            "episodes": len(rows),
            "route_completion_mean": float(completion.mean()),
            "route_completion_std": float(completion.std()),
            "route_completion_lenient_mean": float(lenient.mean()),
            "route_completion_lenient_std": float(lenient.std()),
            "completed_rate": outcomes.get("completed", 0) / len(rows),
            "collision_rate": outcomes.get("collision", 0) / len(rows),
            "conflict_rate": float(np.mean([bool(r.get("conflicts")) for r in rows])),
            "wrong_way_rate": outcomes.get("wrong_way", 0) / len(rows),
            "mean_speed_mps": float(np.mean([r["mean_speed_mps"] for r in rows])),
            "mean_throttle": float(np.mean([r["mean_throttle"] for r in rows])),
            "brake_fraction": float(np.mean([r["brake_fraction"] for r in rows])),
            "aggressiveness_score": float(np.mean(scores)) if scores else None,
            "outcomes": outcomes,
        }
    if not episodes:
        return {"episodes": 0}
    out = block(episodes)
    out["by_scenario"] = {name: block([r for r in episodes if r["scenario"] == name])
                          for name in sorted({r["scenario"] for r in episodes})}
    return out


def upgrade_summary(row: dict) -> dict:
    """A closed-loop summary as this version names its keys (`RENAMED_SUMMARY_KEYS`); a current row is unchanged."""
    if not any(old in row for old in RENAMED_SUMMARY_KEYS):
        return row
    return {RENAMED_SUMMARY_KEYS.get(key, key): value for key, value in row.items()}


def safety_metrics(report: dict | None) -> dict:
    """The world's per-episode junction behaviour and safety numbers (`REPORT_KEYS`, plus the events)."""
    report = report or {}
    out = {key: report.get(key) for key in REPORT_KEYS}
    out["safety_events"] = report.get("safety_events", [])
    return out
