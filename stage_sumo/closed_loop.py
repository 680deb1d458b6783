"""Closed-loop episodes with any driver, and the per-episode summary `drive` and `eval` report.

The summary's aggressiveness score is the rule scorer's (scoring.score_episode)
mean over the episode's 1 s windows, so "more aggressive" means the same thing
in training labels and in evaluation. Route completion comes twice: strict (up
to the first failure, conflicts and wrong-way driving included: the headline)
and lenient (up to where the episode ended; conflicts and wrong way only count
there when the world was told not to end on them, as `eval` does). The junction
behaviour and safety numbers are the world's (docs/safety.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pandas as pd

from stage_sumo.collect.metrics import safety_metrics
from stage_sumo.drivers.base import Driver
from stage_sumo.sim.world import World, WorldState

BRAKE_USE_THRESHOLD = 0.05
"""A step counts as braking when brake exceeds this."""


@dataclass
class EpisodeTrace:
    """Per-step signals of one episode (what the summary and the plots need)."""

    scenario: str
    seed: int
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    speed: list[float] = field(default_factory=list)
    steer: list[float] = field(default_factory=list)
    throttle: list[float] = field(default_factory=list)
    brake: list[float] = field(default_factory=list)
    gap: list[float] = field(default_factory=list)
    lane_offset: list[float] = field(default_factory=list)
    lane_id: list[str] = field(default_factory=list)
    style: list[float] = field(default_factory=list)
    min_ttc_s: list[float] = field(default_factory=list)
    max_decel_caused: list[float] = field(default_factory=list)
    conflict: list[bool] = field(default_factory=list)
    outcome: str = ""
    """How the episode ended (lenient: a recorded conflict or wrong way did not end it)."""
    route_completion: float = 0.0
    """Fraction of the route driven when the episode ended (lenient)."""
    strict_outcome: str = ""
    """The first failure (conflict and wrong way included), else `outcome`."""
    strict_route_completion: float = 0.0
    """Fraction of the route driven before the first failure (the strict Average Completion Rate's)."""
    safety: dict = field(default_factory=dict)
    """The world's per-episode safety report (`World.safety.report()`)."""

    def add(self, state: WorldState, style: float = math.nan) -> None:
        a = state.action
        self.x.append(state.ego.x)
        self.y.append(state.ego.y)
        self.speed.append(state.ego.speed)
        self.steer.append(a.steer)
        self.throttle.append(a.throttle)
        self.brake.append(a.brake)
        self.gap.append(state.gap)
        self.lane_offset.append(state.lane_offset)
        self.lane_id.append(state.lane_id)
        self.style.append(style)
        self.min_ttc_s.append(state.safety.min_ttc_s)
        self.max_decel_caused.append(state.safety.max_decel_caused)
        self.conflict.append(state.safety.conflict is not None)
        if not self.strict_outcome and state.failure is not None:
            self.strict_outcome = state.failure
            self.strict_route_completion = float(state.progress_fraction)

    def frame(self) -> pd.DataFrame:
        return pd.DataFrame({"step": np.arange(len(self.speed)), "speed": self.speed, "throttle": self.throttle,
                             "brake": self.brake, "gap": self.gap, "lane_offset": self.lane_offset})


def style_value(driver) -> float:
    """The style value in [-1, 1] the driver acts with (the policy's knob); NaN for drivers without one.

    ScriptedDriver.style is its DriverStyle parameters, not a style value: it records NaN too.
    """
    value = getattr(driver, "style", None)
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else math.nan


def run_episode(world: World, driver: Driver, seed: int, on_step: Callable[[World], None] | None = None,
                max_steps: int | None = None) -> EpisodeTrace:
    """Drive one episode to its end; `on_step` runs after every step (windows, live style)."""
    state = world.reset(seed)
    driver.reset(world, seed)
    trace = EpisodeTrace(scenario=world.scenario.name, seed=seed)
    while not state.done:
        if on_step is not None:
            on_step(world)
        action = driver.act(world)
        state = world.step(action)
        trace.add(state, style_value(driver))
        if max_steps is not None and state.step >= max_steps:
            break
    trace.outcome = state.outcome or "stopped"
    trace.route_completion = float(state.progress_fraction)
    if not trace.strict_outcome:
        trace.strict_outcome, trace.strict_route_completion = trace.outcome, trace.route_completion
    trace.safety = world.safety.report()
    return trace


def lane_changes(lane_ids: list[str]) -> int:
    """Changes of lane index within one normal edge (junction lanes do not count)."""
    count, last = 0, None
    for lane in lane_ids:
        if not lane or lane.startswith(":"):
            continue
        edge, _, index = lane.rpartition("_")
        if last is not None and last[0] == edge and last[1] != index:
            count += 1
        last = (edge, index)
    return count


def aggressiveness_score(trace: EpisodeTrace) -> float | None:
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


def summarize(trace: EpisodeTrace, style: float | None) -> dict:
    """One episode's row. `style` is the style it started with; when a slider moved it during the episode,
    `style_mean` / `style_min` / `style_max` and `style_sequence` ([[step, style], ...]) say what was driven."""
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
        "mean_speed": float(np.mean(trace.speed)) if trace.speed else 0.0,
        "mean_throttle": float(np.mean(trace.throttle)) if trace.throttle else 0.0,
        "brake_fraction": float(np.mean(np.asarray(trace.brake) > BRAKE_USE_THRESHOLD)) if trace.brake else 0.0,
        "min_gap": float(finite.min()) if len(finite) else None,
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
            "mean_speed": float(np.mean([r["mean_speed"] for r in rows])),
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

