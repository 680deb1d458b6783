"""Driving style: one `aggressiveness` in [0, 1] mapped to every parameter a scripted driver uses.

Each parameter is interpolated between a cautious value (aggressiveness 0) and
a bold one (aggressiveness 1), then jittered per episode from the seed, so two
episodes of the same preset are alike in tendency but never identical. The end
points are chosen so that even aggressiveness 1 stays a competent driver: it
keeps a post-encroachment margin at junctions, checks both gaps before a lane
change and never plans past the car's braking limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

PRESET_AGGRESSIVENESS = {"conservative": 0.15, "normal": 0.5, "aggressive": 0.85}
"""Scripted presets; `mixed` draws aggressiveness uniformly in [0, 1] per episode (the driver names:
`drivers/factory.py`)."""


@dataclass(frozen=True)
class DriverStyle:
    """Parameters of the scripted driver (the docstring of each field says how aggressiveness moves it)."""

    aggressiveness: float
    desired_speed_factor: float
    """Cruise speed / the lane's speed limit: below the limit when cautious, a little above when bold."""
    max_accel_mps2: float
    """IDM maximum acceleration: how hard the driver presses the throttle."""
    comfortable_decel_mps2: float
    """IDM comfortable deceleration; also how late the driver brakes for curves and stop lines."""
    time_headway_s: float
    """Following time gap to the vehicle ahead."""
    min_gap_m: float
    """Bumper-to-bumper gap kept at a standstill."""
    lateral_accel_mps2: float
    """Lateral acceleration accepted in curves: sets the turning speed."""
    critical_gap_s: float
    """Junctions: the shortest time-to-arrival of a foe at the conflict point the driver accepts at all."""
    post_encroachment_s: float
    """Junctions: how long before the foe arrives the ego must have cleared the conflict zone."""
    approach_speed_mps: float
    """Junctions: the speed at which it crosses the stop line before it has accepted a gap (look, then go)."""
    patience_s: float
    """Junctions: waiting this long makes the driver start to accept shorter gaps (down to a safe floor)."""
    wide_turn: bool
    """Turning onto a multi-lane road: take the wide arc into the far lane (faster) instead of the near lane."""
    overtake_speed_gain: float
    """Overtake a leader only if it is at least this fraction slower than the driver's cruise speed."""
    overtake_patience_s: float
    """Follow a slow leader at least this long before pulling out.

    At most ~1 s (the observation history's span): with a longer timer the moment of pulling out
    depends on a clock the policy cannot see, and imitation averages "keep following" and "pull
    out" into a half-hearted drift that does neither (measured on generated straight maps).
    """
    lane_change_rear_headway_s: float
    """Lane change: time headway the follower in the target lane must keep behind the ego."""
    lane_change_front_headway_s: float
    """Lane change: time headway to the vehicle ahead in the target lane."""
    lane_change_gain: float
    """Lane change: cross-track gain of the path tracker; higher = quicker, sharper lane change."""
    return_gap_m: float
    """After passing: how far ahead of the overtaken vehicle the ego must be before moving back."""
    accel_noise_mps2: float
    """Standard deviation of the per-step (temporally correlated) acceleration noise."""
    steer_noise: float
    """Standard deviation of the per-step steering noise (fraction of full lock)."""

    def __post_init__(self):
        if not 0.0 <= self.aggressiveness <= 1.0:
            raise ValueError(f"aggressiveness must be in [0, 1], got {self.aggressiveness}")


# (value at aggressiveness 0, value at aggressiveness 1, relative per-episode jitter)
_RANGES: dict[str, tuple[float, float, float]] = {
    "desired_speed_factor": (0.75, 1.15, 0.04),
    "max_accel_mps2": (0.9, 3.2, 0.08),
    "comfortable_decel_mps2": (1.5, 3.5, 0.08),
    "time_headway_s": (2.4, 0.9, 0.08),
    "min_gap_m": (4.0, 1.8, 0.08),
    "lateral_accel_mps2": (1.6, 3.6, 0.06),
    "critical_gap_s": (7.0, 2.5, 0.06),
    "post_encroachment_s": (3.0, 0.3, 0.08),
    "approach_speed_mps": (1.5, 7.0, 0.08),
    "patience_s": (15.0, 6.0, 0.15),
    "overtake_speed_gain": (0.6, 0.1, 0.1),
    "overtake_patience_s": (1.0, 0.3, 0.2),
    "lane_change_rear_headway_s": (2.0, 0.7, 0.08),
    "lane_change_front_headway_s": (1.6, 0.6, 0.08),
    "lane_change_gain": (0.35, 0.9, 0.06),
    "return_gap_m": (18.0, 7.0, 0.1),
    "accel_noise_mps2": (0.08, 0.3, 0.1),
    "steer_noise": (0.004, 0.012, 0.1),
}

STYLE_JITTER: dict[str, float] = {name: jitter for name, (_, _, jitter) in _RANGES.items()}
"""Each parameter's relative per-episode jitter (the std of its log): how far one episode's expert strays."""


def style_for(aggressiveness: float, rng: np.random.Generator | None = None) -> DriverStyle:
    """The style of one episode; `rng=None` gives the un-jittered style (used by tests and docs)."""
    a = float(aggressiveness)
    if not math.isfinite(a) or not 0.0 <= a <= 1.0:
        raise ValueError(f"aggressiveness must be in [0, 1], got {aggressiveness!r}")
    values = {}
    for name, (lo, hi, jitter) in _RANGES.items():
        v = lo + (hi - lo) * a
        if rng is not None:
            v *= float(np.exp(rng.normal(0.0, jitter)))
        values[name] = v
    # Probability of the wide turn rises with aggressiveness (a choice, not a continuum).
    p_wide = 0.1 + 0.8 * a
    values["wide_turn"] = bool(rng.random() < p_wide) if rng is not None else a >= 0.5
    return DriverStyle(aggressiveness=a, **values)

