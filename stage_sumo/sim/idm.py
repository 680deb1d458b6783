"""Intelligent Driver Model terms (Treiber et al. 2000): the scripted drivers' IDM+ and the traffic's own IDM.

IDM+ (Schakel et al. 2010) takes min(free-road, interaction) instead of their
sum, which keeps the time headway the driver asked for in dense traffic; stop
lines are handled as a standing virtual leader. `traffic_follower_accel` is what
SUMO's IDM background vehicles do: the world asks it where the ego may appear,
the drivers whether a lane change leaves the new follower braking hard.
"""

from __future__ import annotations

import math

IDM_DELTA = 4.0
"""Acceleration exponent, as SUMO's IDM default."""


def free_road_accel(speed: float, desired_speed: float, max_accel: float) -> float:
    """Acceleration towards the desired speed; negative above it."""
    v0 = max(desired_speed, 0.1)
    return max_accel * (1.0 - (max(speed, 0.0) / v0) ** IDM_DELTA)


def interaction_accel(speed: float, gap_m: float, leader_speed: float, max_accel: float, comfortable_decel: float,
                      time_headway_s: float, min_gap_m: float) -> float:
    """Acceleration that keeps `min_gap + speed * headway` to a leader `gap_m` ahead (bumper to bumper)."""
    dv = speed - leader_speed
    desired_gap = min_gap_m + max(0.0, speed * time_headway_s + speed * dv / (2.0 * math.sqrt(max_accel * comfortable_decel)))
    return max_accel * (1.0 - (desired_gap / max(gap_m, 0.1)) ** 2)


def traffic_follower_accel(speed: float, desired_speed: float, gap_m: float, leader_speed: float, max_accel: float,
                           comfortable_decel: float, time_headway_s: float, min_gap_m: float,
                           delta: float = IDM_DELTA) -> float:
    """What SUMO's IDM car-following model (the background traffic) does behind a leader `gap_m` ahead.

    Plain IDM, not IDM+: the free-road and interaction terms are summed, so a vehicle
    cruising at its desired speed brakes a full `max_accel` harder than the interaction
    term alone says.
    """
    v0 = max(desired_speed, 0.1)
    free = 1.0 - (max(speed, 0.0) / v0) ** delta
    return free * max_accel + interaction_accel(speed, gap_m, leader_speed, max_accel, comfortable_decel,
                                                time_headway_s, min_gap_m) - max_accel


def stop_accel(speed: float, distance_m: float, comfortable_decel: float, max_brake: float) -> float:
    """Backstop for a stop line `distance_m` ahead: inf while a comfortable stop is still possible.

    The smooth approach itself comes from the driver's speed preview (a stop is
    a point where the allowed speed is zero); this only brakes harder than
    comfortable when the stop was decided late.
    """
    if distance_m <= 0.05:
        return -max_brake
    needed = speed * speed / (2.0 * distance_m)
    if needed <= comfortable_decel:
        return math.inf
    return -min(max_brake, needed)
