"""How long the ego needs to cross a junction: the driver's side of gap acceptance.

The road's side (conflict zones, foes' arrival, right of way) is `stage_sumo.sim.junction`.
"""

from __future__ import annotations

import math


def time_to_clear(to_entry_m: float, to_clear_m: float, speed_mps: float, accel_mps2: float, decel_mps2: float,
                  turn_speed_mps: float) -> float:
    """Seconds until the ego has cleared a point `to_clear_m` ahead, crossing the junction at `turn_speed`.

    A fast ego first slows down to the turning speed by the junction entry
    (`to_entry_m` ahead), so its clearing time is not its distance over its
    current speed; a slow one accelerates up to the turning speed.
    """
    v, vt = max(speed_mps, 0.0), max(turn_speed_mps, 0.5)
    if v <= vt or to_entry_m <= 0:
        return time_to_travel(to_clear_m, v, accel_mps2, max(vt, v if to_entry_m <= 0 else vt))
    braking = (v * v - vt * vt) / (2 * max(decel_mps2, 0.1))
    if braking >= to_entry_m:
        t_approach = 2 * to_entry_m / (v + vt)
    else:
        t_approach = (to_entry_m - braking) / v + (v - vt) / max(decel_mps2, 0.1)
    return t_approach + max(to_clear_m - to_entry_m, 0.0) / vt


def time_to_travel(distance_m: float, speed_mps: float, accel_mps2: float, cap_mps: float) -> float:
    """Seconds to cover a distance from `speed`, accelerating at `accel` up to `cap` (then cruising)."""
    if distance_m <= 0:
        return 0.0
    v, a, cap = max(speed_mps, 0.0), max(accel_mps2, 0.1), max(cap_mps, 0.5)
    if v >= cap:
        return distance_m / v
    d_acc = (cap * cap - v * v) / (2 * a)
    if d_acc >= distance_m:
        return (-v + math.sqrt(v * v + 2 * a * distance_m)) / a
    return (cap - v) / a + (distance_m - d_acc) / cap
