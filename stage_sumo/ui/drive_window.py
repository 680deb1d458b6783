"""The `stage-sumo drive` window: top-down view with the planned trajectories and a live style slider.

The slider is moved with the mouse (click or drag) or the keys ←/→ (or A/D, ±0.1)
and 0 (back to 0); the new style is used from the next policy step on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stage_sumo.ui.panel import (DIM, TEXT, draw_control_bars, format_gap, format_junction, format_next_car,
                                 format_shield, open_window)
from stage_sumo.ui.topdown import PLAN, TopDownView

WINDOW_SIZE = (800, 480)
PANEL_X = 505
"""Left edge of the text column (the view is 480 px wide)."""
EXTREME_CONSERVATIVE = (110, 170, 255)
EXTREME_AGGRESSIVE = (255, 150, 60)
"""The plans at style -1 / +1: rings of different sizes drawn over the red plan's dots, so all three stay
visible where they coincide (nested: blue outside, orange inside, red dot in the middle)."""
PLAN_DOT_PX = 2
CONSERVATIVE_RING_PX = 7
AGGRESSIVE_RING_PX = 4


@dataclass
class StyleSlider:
    """A horizontal slider over [-1, 1]; pure logic plus drawing, so tests can drive it with events."""

    x: int
    y: int
    width: int
    height: int = 26
    value: float = 0.0
    key_step: float = 0.1
    dragging: bool = False

    def contains(self, pos) -> bool:
        px, py = pos
        return self.x - 8 <= px <= self.x + self.width + 8 and self.y - 8 <= py <= self.y + self.height + 8

    def value_at(self, px: float) -> float:
        return float(np.clip((px - self.x) / self.width * 2.0 - 1.0, -1.0, 1.0))

    def set(self, value: float) -> None:
        self.value = float(np.clip(round(value, 3), -1.0, 1.0))

    def handle(self, event) -> bool:
        """Apply one pygame event; True when the value changed."""
        import pygame

        before = self.value
        if event.type == pygame.MOUSEBUTTONDOWN and event.button == 1 and self.contains(event.pos):
            self.dragging = True
            self.set(self.value_at(event.pos[0]))
        elif event.type == pygame.MOUSEMOTION and self.dragging:
            self.set(self.value_at(event.pos[0]))
        elif event.type == pygame.MOUSEBUTTONUP and event.button == 1:
            self.dragging = False
        elif event.type == pygame.KEYDOWN:
            if event.key in (pygame.K_RIGHT, pygame.K_d):
                self.set(self.value + self.key_step)
            elif event.key in (pygame.K_LEFT, pygame.K_a):
                self.set(self.value - self.key_step)
            elif event.key in (pygame.K_0, pygame.K_KP0, pygame.K_HOME):
                self.set(0.0)
        return self.value != before

    def draw(self, surface, font) -> None:
        import pygame

        pygame.draw.rect(surface, (60, 60, 70), (self.x, self.y + self.height // 2 - 3, self.width, 6), border_radius=3)
        for tick in (-1.0, -0.5, 0.0, 0.5, 1.0):
            tx = self.x + (tick + 1) / 2 * self.width
            pygame.draw.line(surface, (130, 130, 140), (tx, self.y), (tx, self.y + self.height), 1)
        knob_x = self.x + (self.value + 1) / 2 * self.width
        pygame.draw.circle(surface, (255, 215, 0), (int(knob_x), self.y + self.height // 2), 10)
        # The default font has no arrow glyphs; the ends are named instead, each inside the slider's width.
        surface.blit(font.render(f"style {self.value:+.2f}", True, TEXT), (self.x, self.y - 44))
        left = font.render("-1 conservative", True, DIM)
        right = font.render("aggressive +1", True, DIM)
        surface.blit(left, (self.x, self.y - 22))
        surface.blit(right, (self.x + self.width - right.get_width(), self.y - 22))


class DriveWindow:
    """Opens the pygame window; call `poll()`, `render(world, driver)` and `tick()` once per step."""

    def __init__(self, style: float, realtime_factor: float = 1.0, title: str = "stage-sumo drive"):
        import pygame

        self.screen = open_window(WINDOW_SIZE, title)
        self.font = pygame.font.Font(None, 22)
        self.big_font = pygame.font.Font(None, 34)
        self.clock = pygame.time.Clock()
        self.view = TopDownView(size_px=480, span_m=60.0)
        self.slider = StyleSlider(x=PANEL_X, y=420, width=270, value=style)
        self.realtime_factor = realtime_factor
        self.closed = False

    @property
    def style(self) -> float:
        return self.slider.value

    def poll(self) -> bool:
        """Handle pending events; False once the user closed the window (or pressed Esc)."""
        import pygame

        for event in pygame.event.get():
            if event.type == pygame.QUIT or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
                self.closed = True
            else:
                self.slider.handle(event)
        return not self.closed

    def render(self, world, driver) -> None:
        import pygame

        self.screen.fill((20, 20, 24))
        plans = []
        if getattr(driver, "last_trajectory", None) is not None:
            plans.append((driver.last_trajectory, PLAN, PLAN_DOT_PX))
        extremes = getattr(driver, "extreme_trajectories", None) or {}
        if extremes:
            plans += [(extremes[-1.0], EXTREME_CONSERVATIVE, CONSERVATIVE_RING_PX, 2),
                      (extremes[1.0], EXTREME_AGGRESSIVE, AGGRESSIVE_RING_PX, 2)]
        self.view.draw(self.screen, world, plans)
        state = world.state
        x0 = PANEL_X
        lines = [
            (self.big_font, f"{state.ego.speed * 3.6:5.1f} km/h"),
            (self.font, f"scenario {world.scenario.name}   t {state.t:5.1f} s"),
            (self.font, f"route {state.progress_fraction:4.0%}   gap {format_gap(state.gap, world.config.gap_range_m)}"),
            (self.font, format_junction(state.safety.junction)),
            (self.font, format_next_car(state.safety.junction)),
            (self.font, format_shield(getattr(driver, "shield", None), state.step)),
            (self.font, f"outcome {state.outcome or 'driving'}"),
        ]
        y = 20
        for font, text in lines:  # an empty line keeps its slot, so the panel does not jump
            self.screen.blit(font.render(text, True, TEXT), (x0, y))
            y += font.get_height() + 8
        y = draw_control_bars(self.screen, self.font, x0, y, state.action, colour=(200, 200, 200), row_px=26) + 8
        if extremes:
            y = self._legend(x0, y)
        self.slider.draw(self.screen, self.font)
        pygame.display.flip()

    def _legend(self, x0: int, y: int) -> int:
        """What the three plans on the view are."""
        import pygame

        for colour, radius, width, text in ((PLAN, PLAN_DOT_PX, 0, "plan at the current style"),
                                            (EXTREME_CONSERVATIVE, CONSERVATIVE_RING_PX, 2, "plan at style -1"),
                                            (EXTREME_AGGRESSIVE, AGGRESSIVE_RING_PX, 2, "plan at style +1")):
            pygame.draw.circle(self.screen, colour, (x0 + 8, y + 8), radius, width)
            self.screen.blit(self.font.render(text, True, DIM), (x0 + 24, y))
            y += 22
        return y

    def tick(self) -> None:
        self.clock.tick(10.0 * self.realtime_factor)

    def close(self) -> None:
        import pygame

        pygame.display.quit()
