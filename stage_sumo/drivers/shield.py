"""A give-way shield around a learned driver: the scripted experts' competence floor, enforced.

Why: trained by imitation, the policy now and then drives into a give-way on a gap that none of its
experts would take. In the bundled model's evaluation the left-turn conflicts were gaps of 1.0-2.4 s
(`accepted_gap_s`), where every scripted style, however aggressive or impatient, waits for at least
2.5 s and for the time it needs to clear the junction plus 0.6 s (`ScriptedDriverConfig`'s floors).
A deployed stack does not leave that one decision to a network that is right most of the time: it
checks it against a rule and vetoes it (a safety filter, or runtime assurance, around a learned
controller).

The shield only ever brakes, and only before a give-way: while a vehicle the ego must give way to
arrives at the conflict area sooner than that floor, and the ego can still stop before the area, it
brakes to stop there (at least as hard as the policy does, its steer untouched). Everywhere else,
and above the floor, the policy's action passes unchanged, so the style knob still sets the gap.
It reads what the world measures for the policy's own observation (`WorldState.safety.junction`).
"""

from __future__ import annotations

from dataclasses import dataclass

from stage_sumo.drivers.crossing import time_to_travel
from stage_sumo.drivers.scripted import ScriptedDriverConfig
from stage_sumo.drivers.style import style_for
from stage_sumo.sim.ego import Action

SHIELD_HELP = ("brake where the policy would take a give-way gap no scripted expert takes (under 2.5 s, or under its "
               "time to clear + 0.6 s) while it can still stop: the give-way shield, docs/safety.md")
"""The `--shield` help of every command that drives a policy (drive, eval)."""

_BOLDEST = style_for(1.0)
"""The most aggressive scripted style's mean parameters: the shield assumes the ego crosses as briskly as it."""


@dataclass(frozen=True)
class GiveWayShieldConfig:
    """The floor the shield enforces (the scripted experts' own, so it vetoes nothing an expert would do)."""

    min_gap_s: float = ScriptedDriverConfig.min_critical_gap_s
    """A priority vehicle closer in time than this is never a gap to take."""
    min_post_encroachment_s: float = ScriptedDriverConfig.min_post_encroachment_s
    """Nor is one that arrives less than this after the ego would be clear of the area."""
    crossing_accel_mps2: float = _BOLDEST.max_accel_mps2
    """The acceleration the crossing is timed with (the boldest expert's), from the ego's current speed."""
    watch_distance_m: float = ScriptedDriverConfig.decision_distance_m
    """The shield watches from this close to the conflict area (the experts judge gaps from this far)."""
    stop_margin_m: float = ScriptedDriverConfig.stop_line_margin_m
    """Where the shield stops the ego: this far before the conflict area."""
    max_stop_decel_mps2: float = 6.0
    """A stop that needs harder braking than this is too late: the ego is committed, the policy drives on
    (braking hard inside the area would leave it standing in the priority vehicle's way)."""


class GiveWayShield:
    """`filter(world, action) -> action`; `vetoes`: the steps it braked on (for the episode's record)."""

    def __init__(self, config: GiveWayShieldConfig | None = None):
        self.config = config or GiveWayShieldConfig()
        self.vetoes: list[int] = []

    def reset(self) -> None:
        self.vetoes = []

    def required_gap_s(self, speed_mps: float, clear_m: float, speed_limit_mps: float) -> float:
        """Seconds a priority vehicle must be away for the ego to cross now: the floor, or clearing + margin."""
        c = self.config
        clearing = time_to_travel(clear_m, speed_mps, c.crossing_accel_mps2, max(speed_limit_mps, speed_mps))
        return max(c.min_gap_s, clearing + c.min_post_encroachment_s)

    def filter(self, world, action: Action) -> Action:
        state = world.state
        junction = state.safety.junction
        if not (junction.give_way and 0.0 < junction.distance_m <= self.config.watch_distance_m):
            return action  # no give-way near, or the ego is already in the area
        speed = world.ego.speed
        if junction.priority_arrival_s >= self.required_gap_s(speed, junction.clear_m, state.speed_limit):
            return action
        # Stop the margin short of the area; where the ego already stands inside the margin, at the area itself.
        room = junction.distance_m - self.config.stop_margin_m
        if room <= 0.0:
            room = junction.distance_m
        decel = speed * speed / (2.0 * room)
        if decel > self.config.max_stop_decel_mps2:
            return action  # too late to stop before the area: committed
        brake = min(1.0, decel / world.params.max_brake_mps2) if speed > 0.0 else 1.0
        self.vetoes.append(int(state.step))
        return Action(action.steer, 0.0, max(action.brake, brake))
