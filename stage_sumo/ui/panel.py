"""The side panel both windows share: opening pygame, the gap text, the control bars.

pygame is initialised module by module (display and font only): `pygame.init()` would also
open the audio device these windows never use, and without a sound card that prints a
screenful of ALSA errors on every start.
"""

from __future__ import annotations

import math

TEXT = (235, 235, 235)
DIM = (160, 160, 170)
BAR_BG = (60, 60, 70)
BAR = (250, 200, 60)
BAR_WIDTH_PX = 180
BAR_HEIGHT_PX = 12
LABEL_WIDTH_PX = 80
"""The bars start this far right of the panel's text column."""


def open_window(size: tuple[int, int], title: str):
    """The display surface of a new window (display and font modules only; see the module docstring)."""
    import pygame

    pygame.display.init()
    pygame.font.init()
    screen = pygame.display.set_mode(size)
    pygame.display.set_caption(title)
    return screen


def format_gap(gap_m: float, range_m: float | None = None) -> str:
    """`gap` text: metres, or what an infinite gap means (nobody ahead within the world's gap range)."""
    if math.isfinite(gap_m):
        return f"{gap_m:4.1f} m"
    return f"none within {range_m:.0f} m" if range_m is not None else "none ahead"


def format_junction(junction) -> str:
    """The junction ahead (`WorldState.safety.junction`) in words: how far, and when the car to give way to arrives."""
    if not math.isfinite(junction.distance_m):
        return "no junction ahead"
    kind = "give way" if junction.give_way else "junction"
    t = junction.priority_arrival_s
    who = "nobody to wait for" if not math.isfinite(t) else ("a car is in it" if t == 0.0 else f"next car in {t:4.1f} s")
    return f"{kind} {junction.distance_m:3.0f} m: {who}"


def format_next_car(junction) -> str:
    """The car after that one, when there is one (a line of its own: the panel is narrow); '' otherwise."""
    if not math.isfinite(junction.distance_m) or not math.isfinite(junction.next_priority_arrival_s):
        return ""
    return f"  then another in {junction.next_priority_arrival_s:4.1f} s"


def format_shield(shield, step: int) -> str:
    """The shield's state for the panel: off, watching, or what it did to the action that led to `step`, the
    state on screen (braking for a give-way, holding the lane)."""
    if shield is None:
        return "shield off"
    parts = [part for part in getattr(shield, "parts", (shield,)) if part.vetoes and part.vetoes[-1] == step - 1]
    if not parts:
        return "shield on"
    if len(parts) == 1:
        return f"shield: {parts[0].veto_label}"
    return "shield: " + " + ".join(part.veto_short for part in parts)  # the long forms overflow the panel


def draw_control_bars(surface, font, x: int, y: int, action, colour=DIM, row_px: int = 24) -> int:
    """steer (from the centre; + = left, drawn to the left), throttle and brake (from the left); returns the next y."""
    import pygame

    for name, value in (("steer", action.steer), ("throttle", action.throttle), ("brake", action.brake)):
        surface.blit(font.render(name, True, colour), (x, y))
        left = x + LABEL_WIDTH_PX
        pygame.draw.rect(surface, BAR_BG, (left, y + 3, BAR_WIDTH_PX, BAR_HEIGHT_PX))
        if name == "steer":
            mid = left + BAR_WIDTH_PX // 2
            w = int(round(BAR_WIDTH_PX / 2 * min(abs(value), 1.0)))
            pygame.draw.rect(surface, BAR, (mid - w if value > 0 else mid, y + 3, w, BAR_HEIGHT_PX))
            pygame.draw.line(surface, TEXT, (mid, y + 1), (mid, y + BAR_HEIGHT_PX + 4), 1)
        else:
            pygame.draw.rect(surface, BAR, (left, y + 3, int(round(BAR_WIDTH_PX * min(max(value, 0.0), 1.0))),
                                            BAR_HEIGHT_PX))
        y += row_px
    return y
