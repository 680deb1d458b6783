"""Closed-loop episodes with any driver: drive one to its end and keep its per-step trace.

`drive`, `demo` and `eval` run episodes here; what they report of one is
`stage_sumo.episode_metrics.summarize(trace)`. The trace keeps the strict outcome
(the first failure, conflicts and wrong-way driving included) beside the lenient one
(where the episode ended; conflicts and wrong way only differ when the world was told
not to end on them, as `eval` does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pandas as pd

from stage_sumo.drivers.base import Driver
from stage_sumo.sim.world import World, WorldState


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
