"""The drive and keyboard windows, drawn for real (SDL dummy video) and read back pixel by pixel."""

from __future__ import annotations

import numpy as np
import pygame
import pytest

from drive_fixtures import tiny_checkpoint
from stage_sumo.drivers.wheel import WHEEL_HELP
from stage_sumo.sim.ego import Action
from stage_sumo.sim.world import World
from stage_sumo.ui import panel
from stage_sumo.ui.drive_window import DriveWindow
from stage_sumo.ui.human_window import HELP, HumanWindow

BACKGROUND = (20, 20, 24)
EDGE_PX = 6
"""Nothing may be drawn this close to the window's right edge (the old slider label ran into it)."""


def _right_edge_is_empty(screen) -> bool:
    pixels = pygame.surfarray.array3d(screen)  # [x, y, rgb]
    return bool((pixels[-EDGE_PX:, :, :] == np.array(BACKGROUND)).all())


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    from stage_sumo.checkpoints import load_policy_or_fail

    return load_policy_or_fail(str(tiny_checkpoint(tmp_path_factory.mktemp("windows"))))


@pytest.mark.parametrize("style", [-1.0, 0.35, 1.0])
def test_drive_window_draws_inside_its_edges(policy, style):
    from stage_sumo.drivers.policy import PolicyDriver

    driver = PolicyDriver(policy, style=style, show_extremes=True)
    window = DriveWindow(style)
    try:
        with World("straight") as world:
            world.reset(seed=100000)
            driver.reset(world, 100000)
            world.step(driver.act(world))
            window.render(world, driver)
            assert _right_edge_is_empty(window.screen)
            assert set(driver.extreme_trajectories) == {-1.0, 1.0}
    finally:
        window.close()


def test_help_lines_fit_the_keyboard_and_wheel_windows():
    window = HumanWindow(realtime_factor=0)
    try:
        room = window.screen.get_width() - EDGE_PX
        from stage_sumo.ui.human_window import PANEL_X

        for line in (*HELP, *WHEEL_HELP):
            assert PANEL_X + window.font.size(line)[0] <= room, line
        with World("straight") as world:
            world.reset(seed=100000)
            window.render(world, None)
            assert _right_edge_is_empty(window.screen)
    finally:
        window.close()


@pytest.mark.parametrize("steer, filled", [(0.0, "none"), (0.5, "left"), (-0.5, "right")])
def test_steer_bar_fills_from_the_centre(steer, filled):
    pygame.display.init()
    pygame.font.init()
    surface = pygame.Surface((400, 100))
    surface.fill(BACKGROUND)
    panel.draw_control_bars(surface, pygame.font.Font(None, 22), 0, 0, Action(steer=steer, throttle=0.0, brake=0.0))
    row = pygame.surfarray.array3d(surface)[:, 3 + panel.BAR_HEIGHT_PX // 2, :]  # the steer bar's middle row
    lit = np.flatnonzero((row == np.array(panel.BAR)).all(axis=1))
    mid = panel.LABEL_WIDTH_PX + panel.BAR_WIDTH_PX // 2
    if filled == "none":
        assert len(lit) == 0  # straight ahead: an empty bar, not a half-full one
    else:
        assert len(lit) == pytest.approx(panel.BAR_WIDTH_PX / 4, abs=1)
        assert (lit < mid).all() if filled == "left" else (lit >= mid).all()


def test_gap_text_says_what_an_infinite_gap_means():
    assert panel.format_gap(float("inf"), 50.0) == "none within 50 m"
    assert panel.format_gap(12.34, 50.0) == "12.3 m"


def test_junction_text_says_how_far_and_when_the_car_to_wait_for_comes():
    from stage_sumo.sim.junction import JunctionAhead

    assert panel.format_junction(JunctionAhead()) == "no junction ahead"
    assert panel.format_junction(JunctionAhead(42.4, 3.14, True)) == "give way  42 m: next car in  3.1 s"
    assert panel.format_junction(JunctionAhead(0.0, 0.0, True)) == "give way   0 m: a car is in it"
    assert panel.format_junction(JunctionAhead(12.0, float("inf"), False)) == "junction  12 m: nobody to wait for"
    assert panel.format_junction(JunctionAhead(3.0, 0.0, True, 1.2)) == "give way   3 m: a car is in it"
    assert panel.format_next_car(JunctionAhead(3.0, 0.0, True, 1.2)) == "  then another in  1.2 s"
    assert panel.format_next_car(JunctionAhead(3.0, 0.0, True)) == "" and panel.format_next_car(JunctionAhead()) == ""
    from stage_sumo.drivers.shield import Shield

    shield = Shield()
    start_off, give_way, lane_change = shield.start_off, shield.give_way, shield.lane_change
    assert panel.format_shield(None, 10) == "shield off" and panel.format_shield(shield, 10) == "shield on"
    give_way.vetoes.append(9)  # it braked on the action that led to step 10
    assert panel.format_shield(shield, 10) == "shield: braking for a give-way"
    lane_change.vetoes.append(9)
    assert panel.format_shield(shield, 10) == "shield: give-way + lane held"  # both: the short forms
    assert panel.format_shield(shield, 12) == "shield on"
    assert panel.format_shield(lane_change, 10) == "shield: holding the lane"  # one part alone works too
    start_off.vetoes.append(13)
    assert panel.format_shield(shield, 14) == "shield: starting off a stall"
    shield.signal.vetoes.append(15)
    assert panel.format_shield(shield, 16) == "shield: stopping for a red light"


def test_windows_initialise_no_audio():
    """pygame.init() would open the sound card (ALSA noise on machines without one); the windows must not."""
    pygame.quit()
    window = HumanWindow(realtime_factor=0)
    try:
        assert pygame.display.get_init() and pygame.font.get_init()
        assert not pygame.mixer.get_init()
    finally:
        window.close()
    window = DriveWindow(0.0)
    try:
        assert not pygame.mixer.get_init()
    finally:
        window.close()
