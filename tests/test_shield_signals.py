"""The shield's signal part on real SUMO: a driver that knows nothing of signals runs the red alone; shielded it
stops short of the line the red-light check judges and goes on green; at an amber too close to stop comfortably,
and on green, the part does nothing."""

from __future__ import annotations

import pytest

from signal_fixtures import EW_AMBER, EW_GREEN, NS_GREEN, W2C_STOP_X, hold_phase, signal_scenario
from stage_sumo.drivers.control import speed_control, track_path
from stage_sumo.drivers.shield import Shield, SignalShield
from stage_sumo.sim.ego import Action
from stage_sumo.sim.world import World

EGO_HALF_LENGTH_M = 2.25


class SignalBlind:
    """Follows the route at up to 12 m/s, whatever the lights say (the bundled policy's way with signals)."""

    def reset(self, world) -> None:
        self.path, self.s = world.roadmap.lane_path_line(world.roadmap.default_lane_path()), None

    def act(self, world) -> Action:
        steer, self.s = track_path(world.ego, self.path, world.params, s_hint=self.s)
        return Action(steer, *speed_control(world.ego.speed, 12.0, world.params))


def front_x(state) -> float:
    return state.ego.x + EGO_HALF_LENGTH_M  # the ego drives east on W2C


def drive(folder, shield, phase: int, phase_s: float, amber_at_m: float | None = None, seed: int = 1,
          amber_s: float = 3.0):
    """One episode of the signal-blind driver (through `shield` unless None), the signal held in `phase` for
    `phase_s` after the reset, or, with `amber_at_m`, put to amber for `amber_s` once the ego's front is that far
    from the line.
    Returns the states and, per vetoed step, (the driver's action, the shield's)."""
    changed = []
    with World(folder) as world:
        states = [world.reset(seed)]
        hold_phase(world, phase, phase_s)
        driver = SignalBlind()
        driver.reset(world)
        if shield is not None:
            shield.reset()
        while not states[-1].done:
            if amber_at_m is not None and W2C_STOP_X - front_x(states[-1]) <= amber_at_m:
                hold_phase(world, EW_AMBER, amber_s)
                amber_at_m = None
            action = driver.act(world)
            if shield is not None:
                vetoes = len(shield.vetoes)
                filtered = shield.filter(world, action)
                if len(shield.vetoes) > vetoes:
                    changed.append((action, filtered))
                action = filtered
            states.append(world.step(action))
        return states, changed, world.safety.report()


@pytest.fixture(scope="module")
def cross(tmp_path_factory):
    return str(signal_scenario(tmp_path_factory.mktemp("cross")))


def test_a_signal_blind_driver_runs_the_red_and_the_shield_stops_it_at_the_line(cross):
    red_s = 18.0  # the ego (10 m/s, 130 m out) arrives long before the cross road's green ends
    alone, _, _ = drive(cross, None, NS_GREEN, red_s)
    assert alone[-1].outcome == "red_light"
    states, changed, report = drive(cross, Shield(), NS_GREEN, red_s)
    assert states[-1].outcome == "completed" and report["red_lights"] == 0, (states[-1].outcome, report)
    red = [st for st in states if st.signal.tls_id == "C" and st.signal.red]
    assert red and all(front_x(st) < W2C_STOP_X for st in red)  # never past the line on red
    stopped = [st for st in red if st.ego.speed < 0.05]
    assert stopped and all(W2C_STOP_X - 2.0 < front_x(st) for st in stopped)  # it waits at the line, not before
    assert stopped[0].t < red_s - 3.0
    # Only ever braking: throttle off, at least the driver's brake, its steer.
    assert changed and all(f.throttle == 0.0 and f.brake >= a.brake and f.steer == a.steer for a, f in changed)
    crossed = next(st for st in states if front_x(st) >= W2C_STOP_X)
    assert crossed.signal.crossed is not None and crossed.signal.crossed.state not in ("r", "u")
    assert red_s + 3.0 <= crossed.t <= red_s + 8.0  # it goes on the green (the cross road's amber lasts 3 s)


def test_the_signal_part_brakes_no_earlier_than_the_boldest_expert(cross):
    part = SignalShield()
    states, changed, _ = drive(cross, part, NS_GREEN, 18.0)
    first = part.vetoes[0]
    before = next(st for st in states if st.step == first)
    room = before.signal.distance_m - part.config.stop.stop_margin_m
    decel = before.ego.speed ** 2 / (2 * room)
    # Nothing changed until the stop took the boldest expert's 3.5 m/s² (or 1 s was left), then it stopped.
    assert decel >= part.config.stop.brake_from_mps2 - 0.3 or room < before.ego.speed * part.config.stop.brake_within_s
    assert not any(st.ego.speed < 1.0 for st in states if st.step < first)
    assert states[-1].outcome == "completed"


def test_on_green_and_at_an_amber_too_close_to_stop_for_it_does_nothing(cross):
    states, changed, report = drive(cross, Shield(), EW_GREEN, 40.0)
    assert states[-1].outcome == "completed" and not changed
    # Amber with the front 15 m from the line at 12 m/s: stopping takes ~5 m/s², which the shield could make it
    # do, but the experts stop for an amber only at 3 m/s²: it goes on, and is over the line before the red.
    shield = Shield()
    states, changed, report = drive(cross, shield, EW_GREEN, 40.0, amber_at_m=15.0)
    amber = next(st for st in states if st.signal.amber)
    assert amber.ego.speed > 11.0 and 3.5 < amber.ego.speed ** 2 / (2 * amber.signal.distance_m) < 7.0
    assert not shield.signal.vetoes and report["red_lights"] == 0 and states[-1].outcome == "completed"


def test_at_an_amber_it_can_stop_for_it_stops_and_waits_out_the_red(cross):
    shield = Shield()
    states, changed, report = drive(cross, shield, EW_GREEN, 40.0, amber_at_m=60.0)
    assert shield.signal.vetoes and report["red_lights"] == 0
    assert all(front_x(st) < W2C_STOP_X for st in states if st.t < 20.0)
    assert min(st.ego.speed for st in states if st.t < 20.0) < 0.05


def test_at_a_short_amber_it_would_not_clear_in_time_it_stops_however_close(cross):
    """Amber for 1 s (sumo-rl's grids) with the front 15 m out at 12 m/s: too close to stop comfortably, but the
    line is 1.25 s away, so going on runs the red; stopping takes ~5 m/s², within the shield's 7."""
    alone, _, report = drive(cross, None, EW_GREEN, 40.0, amber_at_m=15.0, amber_s=1.0)
    assert alone[-1].outcome == "red_light"
    shield = Shield()
    states, changed, report = drive(cross, shield, EW_GREEN, 40.0, amber_at_m=15.0, amber_s=1.0)
    amber = next(st for st in states if st.signal.amber)
    assert amber.signal.amber_left_s <= 1.0 and amber.ego.speed * amber.signal.amber_left_s < amber.signal.distance_m
    assert shield.signal.vetoes and report["red_lights"] == 0, report
    waiting = [st for st in states if st.t < amber.t + 5.0]
    assert all(front_x(st) < W2C_STOP_X for st in waiting) and min(st.ego.speed for st in waiting) < 0.05
