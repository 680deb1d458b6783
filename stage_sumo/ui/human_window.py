"""The window a person drives in: top-down view, speed, route progress, the controls, at 10 Hz real time.

Keys the window itself handles: Esc or closing the window stops collecting
(the episode in progress is discarded), P pauses. The drivers handle the rest.
`realtime_factor` scales the pace: 1 = 10 steps per second, 0.5 = half speed
for practice, 0 = no waiting at all (tests).
"""

from __future__ import annotations

import time

from stage_sumo.ui.panel import (BAR_BG, BAR_WIDTH_PX, DIM, LABEL_WIDTH_PX, TEXT, draw_control_bars, format_gap,
                                 format_junction, open_window)
from stage_sumo.ui.topdown import TopDownView

WINDOW_SIZE = (800, 480)
VIEW_PX = 480
PANEL_X = VIEW_PX + 25
"""Left edge of the text column; lines must fit between it and the window's right edge."""
OUTCOME_COLOURS = {"completed": (90, 220, 120), "collision": (255, 90, 80)}
HELP = ("W/Up throttle   S/Down brake", "A/D or Left/Right: steer", "Space: full brake   P: pause   Esc: stop")


class HumanWindow:
    """Opens the pygame window on construction; `poll`, `render`, `tick` once per step."""

    def __init__(self, realtime_factor: float = 1.0, title: str = "stage-sumo collect",
                 help_lines: tuple[str, ...] = HELP):
        import pygame

        self.screen = open_window(WINDOW_SIZE, title)
        self.font = pygame.font.Font(None, 22)
        self.big_font = pygame.font.Font(None, 40)
        self.clock = pygame.time.Clock()
        self.view = TopDownView(size_px=VIEW_PX, span_m=60.0)
        self.realtime_factor = float(realtime_factor)
        self.help_lines = help_lines
        self.closed = False
        self.paused = False
        self.label = ""

    # -- events -------------------------------------------------------------------
    def poll(self) -> list:
        """Pending events the window does not consume itself (quit, Esc and P are handled here)."""
        import pygame

        passed = []
        for event in pygame.event.get():
            if event.type == pygame.QUIT or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
                self.closed = True
            elif event.type == pygame.KEYDOWN and event.key == pygame.K_p:
                self.paused = not self.paused
            else:
                passed.append(event)
        return passed

    def request_stop(self) -> None:
        self.closed = True

    def toggle_pause(self) -> None:
        self.paused = not self.paused

    # -- pacing ---------------------------------------------------------------------
    def tick(self) -> None:
        """Hold the loop at 10 Hz x realtime_factor (no wait when the factor is 0)."""
        if self.realtime_factor > 0:
            self.clock.tick(10.0 * self.realtime_factor)

    def wait(self, seconds: float) -> None:
        """Sleep `seconds` of simulated pace (scaled by the realtime factor; none at factor 0)."""
        if self.realtime_factor > 0:
            time.sleep(seconds / self.realtime_factor)

    # -- drawing --------------------------------------------------------------------
    def start_episode(self, world, label: str) -> None:
        """Show the start of an episode for a moment so the driver can get ready."""
        self.label = label
        for remaining in (3, 2, 1):
            if self.closed:
                return
            self.poll()
            self.render(world, None, banner=f"{remaining}")
            self.wait(0.5)

    def show_outcome(self, world) -> None:
        outcome = world.state.outcome or "stopped"
        self.render(world, None, banner=outcome)
        self.wait(1.5)
        self.poll()

    def render(self, world, action, paused: bool = False, banner: str | None = None) -> None:
        import pygame

        self.screen.fill((20, 20, 24))
        self.view.draw(self.screen, world, self._route_plan(world))
        state = world.state
        x0, y = PANEL_X, 18
        limit = state.speed_limit
        lines = [
            (self.big_font, f"{state.ego.speed * 3.6:5.1f} km/h", TEXT),
            (self.font, f"limit {limit * 3.6:4.0f} km/h   gap {format_gap(state.gap, world.config.gap_range_m)}", DIM),
            (self.font, f"{world.scenario.name}   {self.label}", DIM),
            (self.font, f"t {state.t:5.1f} s   lane {state.lane_id or '-'}", DIM),
            (self.font, format_junction(state.safety.junction), DIM),
        ]
        for font, text, colour in lines:
            self.screen.blit(font.render(text, True, colour), (x0, y))
            y += font.get_height() + 6
        y += 4
        self.screen.blit(self.font.render("route", True, DIM), (x0, y))
        bar_x = x0 + LABEL_WIDTH_PX
        pygame.draw.rect(self.screen, BAR_BG, (bar_x, y + 3, BAR_WIDTH_PX, 12))
        pygame.draw.rect(self.screen, (90, 200, 120), (bar_x, y + 3, int(BAR_WIDTH_PX * state.progress_fraction), 12))
        y += 28
        draw_control_bars(self.screen, self.font, x0, y, action if action is not None else state.action)
        y = WINDOW_SIZE[1] - 20 - len(self.help_lines) * 22
        for line in self.help_lines:
            self.screen.blit(self.font.render(line, True, DIM), (x0, y))
            y += 22
        text = "paused (P)" if paused else banner
        if text:
            colour = OUTCOME_COLOURS.get(text, TEXT)
            img = self.big_font.render(text, True, colour)
            self.screen.blit(img, (VIEW_PX // 2 - img.get_width() // 2, 40))
        pygame.display.flip()

    @staticmethod
    def _route_plan(world):
        """The next route points as a dotted line (the BEV's route channel, made visible)."""
        import numpy as np

        from stage_sumo.sim.geometry import to_ego_frame

        rm, s = world.roadmap, world.state
        pts = rm.reference.sample(rm.start_s + s.progress_m + 5.0 * np.arange(1, 9))
        return [(to_ego_frame(pts, s.ego.x, s.ego.y, s.ego.heading), (120, 230, 140), 2)]

    def close(self) -> None:
        import pygame

        pygame.display.quit()
