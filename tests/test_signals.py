"""Traffic signals end to end on real SUMO: observed, obeyed by the scripted drivers, `red_light` when run.

Also the right of way at unsignalised junctions: the scripted driver yields only to foes that have
priority over its own movement.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from core_helpers import RouteFollower
from signal_fixtures import (EW_AMBER, EW_GREEN, NS_GREEN, PROGRAM, W2C_STOP_X, W2C_STRAIGHT_LINK, hold_phase,
                             signal_scenario, split_left_scenario)
from stage_sumo.drivers.control import speed_control, track_path
from stage_sumo.drivers.scripted import ScriptedDriver
from stage_sumo.errors import UserError
from stage_sumo.observations import ObservationBuilder, ObservationConfig
from stage_sumo.sim.ego import Action
from stage_sumo.sim.scenario import load_scenario
from stage_sumo.sim.world import World, WorldConfig

EGO_HALF_LENGTH_M = 2.25


class ConstantThrottle:
    """Follows the route at full throttle up to a speed: a driver that knows nothing of signals."""

    def __init__(self, speed_mps: float = 12.0):
        self.speed_mps = speed_mps

    def reset(self, world, seed: int) -> None:
        self.path, self.s = world.roadmap.lane_path_line(world.roadmap.default_lane_path()), None

    def act(self, world) -> Action:
        steer, self.s = track_path(world.ego, self.path, world.params, s_hint=self.s)
        throttle, brake = speed_control(world.ego.speed, self.speed_mps, world.params)
        return Action(steer, throttle, brake)


def drive(world, driver, seed: int, phase: int | None = None, phase_s: float = 0.0):
    """One episode; the signal is put in `phase` for `phase_s` right after the reset."""
    states = [world.reset(seed)]
    if phase is not None:
        hold_phase(world, phase, phase_s)
    driver.reset(world, seed)
    while not states[-1].done:
        states.append(world.step(driver.act(world)))
    return states


def ego_front_x(state) -> float:
    return state.ego.x + EGO_HALF_LENGTH_M  # the ego drives east on W2C


@pytest.fixture(scope="module")
def cross(tmp_path_factory):
    return str(signal_scenario(tmp_path_factory.mktemp("cross")))


@pytest.mark.parametrize("preset", ["conservative", "aggressive"])
def test_scripted_driver_stops_on_red_and_goes_on_green(cross, preset):
    red_s = 18.0  # the ego (10 m/s, 130 m out) arrives long before this ends
    with World(cross) as world:
        states = drive(world, ScriptedDriver(preset), seed=1, phase=NS_GREEN, phase_s=red_s)
        report = world.safety.report()
    assert states[-1].outcome == "completed" and report["red_lights"] == 0, report
    red = [st for st in states if st.signal.tls_id == "C" and st.signal.red]
    assert red and all(ego_front_x(st) < W2C_STOP_X for st in red)  # never past the line on red
    assert min(st.ego.speed for st in red) < 0.05  # it came to a stop
    waited = [st.t for st in red if st.ego.speed < 0.05]
    assert waited[0] < red_s - 3.0  # ... well before the phase ended
    crossed = next(st for st in states if ego_front_x(st) >= W2C_STOP_X)
    # Red lasts the held phase and the north-south amber after it (3 s); then it goes, promptly.
    assert red_s + 3.0 <= crossed.t <= red_s + 8.0
    assert crossed.signal.crossed is not None and crossed.signal.crossed.state not in ("r", "u")


def test_scripted_driver_stops_before_the_line_the_red_light_check_uses_where_the_reference_changes_lane(tmp_path):
    """The left turn leaves from W2C's lane 1, the route's reference path runs along lane 0 and steps across at the
    junction. The ego waits at the red on lane 1, its front short of that lane's stop line: no `red_light` (the
    check measured the front on the reference path, which put it past the line while it stood before it), and
    the distance to the stop line it observes is the distance its front still has to go."""
    folder = split_left_scenario(tmp_path / "split")
    with World(str(folder)) as world:
        states = [world.reset(3)]
        world.sumo.trafficlight.setPhase("C", 4)  # north-south green: the left turn from W2C_1 (link 8) is red
        world.sumo.trafficlight.setPhaseDuration("C", 25.0)
        driver = ScriptedDriver("normal")
        driver.reset(world, 3)
        assert world.roadmap.default_lane_path()[2] == "W2C_0" and "W2C_1" in driver._current.path.lane_ids
        link = next(link for link in world.signals.links if link.from_lane == "W2C_1")
        while not states[-1].done:
            states.append(world.step(driver.act(world)))
        report = world.safety.report()
    stop_x = link.stop_x  # W2C runs east: the stop line is x = stop_x across lane 1
    red = [st for st in states if st.signal.tls_id == "C" and st.signal.red]
    assert states[-1].outcome == "completed" and report["red_lights"] == 0, (states[-1].outcome, report)
    assert red and all(ego_front_x(st) < stop_x for st in red)
    stopped = [st for st in red if st.ego.speed < 0.05]
    assert stopped and all(stop_x - 1.5 < ego_front_x(st) < stop_x for st in stopped)  # it waits at the line
    for st in stopped:
        assert st.signal.distance_m == pytest.approx(stop_x - ego_front_x(st), abs=0.1)
    crossed = next(st for st in states if ego_front_x(st) >= stop_x)
    assert crossed.signal.crossed is not None and crossed.signal.crossed.state not in ("r", "u")


def test_scripted_driver_drives_through_its_green_without_slowing(cross):
    with World(cross) as world:
        states = drive(world, ScriptedDriver("normal"), seed=1, phase=EW_GREEN, phase_s=40.0)
    assert states[-1].outcome == "completed"
    near = [st for st in states if -40.0 < ego_front_x(st) < 5.0]
    assert near and min(st.ego.speed for st in near) > 0.8 * max(st.ego.speed for st in states[:20])


def test_scripted_driver_stops_for_an_amber_it_can_stop_for(cross):
    """Amber 60 m out at 10 m/s (0.8 m/s² to stop): it stops, and waits out the red that follows."""
    with World(cross) as world:
        world.reset(1)
        driver = ScriptedDriver("aggressive")
        driver.reset(world, 1)
        states = [world.state]
        while ego_front_x(states[-1]) < W2C_STOP_X - 60.0:
            states.append(world.step(driver.act(world)))
        hold_phase(world, EW_AMBER, 3.0)
        while not states[-1].done and states[-1].t < 20.0:
            states.append(world.step(driver.act(world)))
        report = world.safety.report()
    assert report["red_lights"] == 0
    assert all(ego_front_x(st) < W2C_STOP_X for st in states)
    assert states[-1].ego.speed < 0.05


@pytest.mark.parametrize("amber_s, stops", [(1.0, True), (3.0, False)])
def test_scripted_driver_at_an_amber_too_close_for_a_comfortable_stop_stops_only_if_it_would_not_clear(
        cross, amber_s, stops):
    """Amber with the front 25 m out at about 15 m/s (over 4 m/s² to stop, the experts stop comfortably at 3):
    in a 3 s amber it goes on and is across before the red; in a 1 s amber (sumo-rl's grids) going on would run
    the red (1.7 s to the line), so it stops hard instead."""
    with World(cross) as world:
        world.reset(1)
        hold_phase(world, EW_GREEN, 40.0)
        driver = ScriptedDriver("aggressive")
        driver.reset(world, 1)
        states = [world.state]
        while ego_front_x(states[-1]) < W2C_STOP_X - 25.0:
            states.append(world.step(driver.act(world)))
        hold_phase(world, EW_AMBER, amber_s)
        at = states[-1]
        while not states[-1].done and states[-1].t < at.t + 10.0:
            states.append(world.step(driver.act(world)))
        report = world.safety.report()
    to_line = W2C_STOP_X - ego_front_x(at)
    assert at.ego.speed ** 2 / (2 * to_line) > 3.5 and to_line / at.ego.speed > 1.0
    assert report["red_lights"] == 0, report
    assert all(ego_front_x(st) < W2C_STOP_X for st in states) is stops
    assert (min(st.ego.speed for st in states) < 0.05) is stops


@pytest.mark.parametrize("preset", ["conservative", "aggressive"])
def test_scripted_driver_that_stopped_for_an_amber_goes_on_the_next_green(cross, preset):
    """Amber 60 m out, then the cross road's green (8 s) and amber (3 s), then its own green again: it waits, then
    goes. (It used to keep its amber decision through the green and stand at the line for good: on cologne8's
    protected left turns every preset timed out.)"""
    with World(cross) as world:
        world.reset(1)
        driver = ScriptedDriver(preset)
        driver.reset(world, 1)
        states = [world.state]
        while ego_front_x(states[-1]) < W2C_STOP_X - 60.0:
            states.append(world.step(driver.act(world)))
        hold_phase(world, EW_AMBER, 3.0)
        for _ in range(30):
            states.append(world.step(driver.act(world)))
        hold_phase(world, NS_GREEN, 8.0)
        while not states[-1].done:
            states.append(world.step(driver.act(world)))
        report = world.safety.report()
    assert states[-1].outcome == "completed" and report["red_lights"] == 0, (states[-1].outcome, report)
    waiting = [st for st in states if st.ego.speed < 0.05 and ego_front_x(st) < W2C_STOP_X]
    assert waiting  # it stopped for the amber
    crossed = next(st for st in states if ego_front_x(st) >= W2C_STOP_X)
    assert crossed.signal.crossed.state in ("G", "g") and crossed.t < waiting[-1].t + 4.0


def test_driving_through_red_ends_in_red_light_with_the_signal_and_time(cross):
    with World(cross) as world:
        states = drive(world, ConstantThrottle(), seed=2, phase=NS_GREEN, phase_s=40.0)
        report = world.safety.report()
    last = states[-1]
    assert last.outcome == "red_light" and last.failure == "red_light"
    assert ego_front_x(last) >= W2C_STOP_X > ego_front_x(states[-2])  # ended where the front crossed the line
    event = last.event
    assert event.kind == "red_light" and event.signal_id == "C" and event.lane_id == "W2C_0"
    assert event.t == pytest.approx(last.t) and event.measure == "red_for_s"
    assert event.value == pytest.approx(last.t, abs=0.15)  # red from the first step on
    assert report["red_lights"] == 1 and report["safety_events"][0]["signal_id"] == "C"
    assert report["safety_events"][0]["kind"] == "red_light"


def test_world_config_overrides_whether_a_red_light_ends_the_episode(cross, tmp_path):
    """The evaluation's lenient run records red lights without ending on them (WorldConfig), whatever the yaml says."""
    from stage_sumo.sim.world import WorldConfig

    with World(cross, config=WorldConfig(red_light_ends_episode=False)) as world:
        states = drive(world, ConstantThrottle(), seed=2, phase=NS_GREEN, phase_s=40.0)
        assert states[-1].outcome == "completed" and world.safety.report()["red_lights"] == 1
    recorded = signal_scenario(tmp_path / "recorded", extra="safety: {red_light_ends_episode: false}\n")
    with World(str(recorded), config=WorldConfig(red_light_ends_episode=True)) as world:
        states = drive(world, ConstantThrottle(), seed=2, phase=NS_GREEN, phase_s=40.0)
        assert states[-1].outcome == "red_light"


def test_red_light_threshold_and_record_only_come_from_the_scenario_yaml(tmp_path):
    folder = signal_scenario(tmp_path / "graceful", extra="safety: {red_light_grace_s: 60.0}\n")
    with World(str(folder)) as world:
        states = drive(world, ConstantThrottle(), seed=2, phase=NS_GREEN, phase_s=40.0)
    assert states[-1].outcome == "completed" and world.safety.report()["red_lights"] == 0

    folder = signal_scenario(tmp_path / "recorded", extra="safety: {red_light_ends_episode: false}\n")
    with World(str(folder)) as world:
        states = drive(world, ConstantThrottle(), seed=2, phase=NS_GREEN, phase_s=40.0)
        report = world.safety.report()
    assert states[-1].outcome == "completed" and report["red_lights"] == 1
    flagged = [st for st in states if st.safety.red_light is not None]
    assert len(flagged) == 1 and flagged[0].failure == "red_light"

    folder = signal_scenario(tmp_path / "bad", extra="safety: {red_light_grace_s: -1}\n")
    with pytest.raises(UserError, match="red_light_grace_s"):
        load_scenario(str(folder))
    folder = signal_scenario(tmp_path / "bad2", extra="signals: {random_offset: 3}\n")
    with pytest.raises(UserError, match="signals.random_offset"):
        load_scenario(str(folder))


def test_driving_through_green_is_no_red_light(cross):
    with World(cross) as world:
        states = drive(world, ConstantThrottle(), seed=2, phase=EW_GREEN, phase_s=40.0)
    assert states[-1].outcome == "completed" and world.safety.report()["red_lights"] == 0


def _cycle_position(state_string: str, phase: int, remaining_s: float) -> float:
    """Seconds into the cycle that a (phase, remaining duration) is."""
    return sum(d for d, _ in PROGRAM[:phase]) + PROGRAM[phase][0] - remaining_s


def test_signal_phase_offset_is_drawn_per_seed_and_the_same_for_the_same_seed(cross):
    seen = {}
    with World(cross) as world:
        for seed in (0, 1, 2, 0, 1):
            world.reset(seed)
            tl = world.sumo.trafficlight
            phase = tl.getPhase("C")
            remaining = tl.getNextSwitch("C") - world.sumo.simulation.getTime()
            offsets = dict(world.signal_offsets)
            position = _cycle_position(tl.getRedYellowGreenState("C"), phase, remaining)
            # SUMO runs the program from the drawn point (two steps in at this time: ego insertion and first step).
            assert position == pytest.approx((offsets["C"] + world.sumo.simulation.getTime()) % 90.0, abs=0.25)
            seen.setdefault(seed, []).append((offsets["C"], tl.getRedYellowGreenState("C")))
    assert seen[0][0] == seen[0][1] and seen[1][0] == seen[1][1]
    assert len({v[0][0] for v in seen.values()}) == 3  # another seed, another offset

    folder = signal_scenario(load_scenario(cross).folder.parent / "fixed", extra="signals: {random_offset: false}\n")
    with World(str(folder)) as world:
        world.reset(5)
        assert world.signal_offsets == {} and world.sumo.trafficlight.getPhase("C") == EW_GREEN


def test_observations_show_the_signal_state_and_the_distance_to_its_stop_line(cross):
    builder = ObservationBuilder()
    with World(cross) as world:
        world.reset(1)
        hold_phase(world, NS_GREEN, 30.0)
        follower = RouteFollower(world, target_speed=8.0)
        while ego_front_x(world.state) < W2C_STOP_X - 15.0:
            world.step(follower.action())
        red, red_front = builder.build(world), ego_front_x(world.state)
        hold_phase(world, EW_GREEN, 30.0)
        world.step(follower.action())
        green, green_front = builder.build(world), ego_front_x(world.state)
        while ego_front_x(world.state) < W2C_STOP_X + 30.0:
            world.step(follower.action())
        past = builder.build(world)
    names = ("signal_red", "signal_amber", "signal_green", "signal_must_yield")
    assert dict(zip(names, red["ego"][9:13].tolist())) == {"signal_red": 1, "signal_amber": 0, "signal_green": 0,
                                                           "signal_must_yield": 0}
    assert dict(zip(names, green["ego"][9:13].tolist())) == {"signal_red": 0, "signal_amber": 0, "signal_green": 1,
                                                             "signal_must_yield": 0}
    assert red["ego"][13] == pytest.approx(W2C_STOP_X - red_front, abs=0.3)
    assert green["ego"][13] == pytest.approx(W2C_STOP_X - green_front, abs=0.3)
    assert red["bev"][4].max() == 255 and green["bev"][4].max() == 0  # drawn while it says stop
    # Past the signal (no other ahead): no flags, the distance at the range, nothing drawn.
    assert past["ego"][9:13].tolist() == [0, 0, 0, 0] and past["ego"][13] == ObservationConfig().signal_range_m
    assert past["bev"][4].max() == 0


def test_the_stop_line_is_drawn_across_the_lane_where_it_is(cross):
    builder = ObservationBuilder()
    with World(cross) as world:
        world.reset(1)
        hold_phase(world, NS_GREEN, 30.0)
        follower = RouteFollower(world, target_speed=6.0)
        while ego_front_x(world.state) < W2C_STOP_X - 12.0:
            world.step(follower.action())
        st = world.state
        bev = builder.build(world)["bev"][4]
    rows, cols = np.nonzero(bev)
    ahead_m = W2C_STOP_X - 0.5 - st.ego.x  # the line's centre, half its 1 m depth before the lane's end
    assert len(rows) and abs((48 - rows.mean() - 0.5) * 0.5 - ahead_m) < 0.6
    assert (cols.max() - cols.min() + 1) * 0.5 == pytest.approx(3.5, abs=1.0)  # across the 3.5 m lane
    assert bev[:, 32].any() and not bev[48:].any()  # in front of the ego, not behind


def test_permissive_left_turn_yields_to_oncoming_traffic(tmp_path):
    """Green `g` for the left turn: the oncoming straight (green `G`) goes first, with no conflict."""
    folder = signal_scenario(tmp_path / "left", route=("W2C", "C2N"),
                             flows="[{id: oncoming, route: [E2C, C2W], vehicles_per_hour: 0}]")
    with World(str(folder), config=WorldConfig(conflict_ends_episode=False)) as world:
        world.reset(4)
        hold_phase(world, EW_GREEN, 60.0)
        driver = ScriptedDriver("normal")
        driver.reset(world, 4)
        state, added = world.state, False
        entered_at = passed_at = None
        while not state.done:
            if not added and ego_front_x(state) > W2C_STOP_X - 35.0:
                # Reaches the junction (193 m lane) ~3.5 s from now at 13.9 m/s: about when the ego would turn.
                world.sumo.vehicle.add("oncoming_car", "route_oncoming", typeID="idm", depart="now",
                                       departLane="0", departSpeed="13.89", departPos="140")
                added = True
            state = world.step(driver.act(world))
            if entered_at is None and state.lane_id.startswith(":C"):
                entered_at = state.t
            if passed_at is None and "oncoming_car" in state.traffic.ids:
                j = state.traffic.ids.index("oncoming_car")
                if state.traffic.x[j] < -8.0:
                    passed_at = state.t
        report = world.safety.report()
    assert state.outcome == "completed" and report["conflicts"] == 0 and report["red_lights"] == 0, report
    assert passed_at is not None and entered_at is not None and entered_at > passed_at - 1.5


def _left_turn_network(route: tuple[str, ...], speed_mps: float):
    """left_turn's network (main road east-west, priority 3; side streets priority 1), no traffic, another route."""
    sc = load_scenario("left_turn")
    traffic = dataclasses.replace(sc.traffic, flows=(), slow_leaders=(), warmup_s=0.0)
    ego = dataclasses.replace(sc.ego, route=route, depart_speed_mps=(speed_mps, speed_mps))
    return dataclasses.replace(sc, ego=ego, traffic=traffic)


def test_scripted_driver_keeps_going_past_a_side_street_on_the_priority_road():
    """Straight along the main road past the side streets, with nobody about: no slowing down, no stop."""
    with World(_left_turn_network(("W2C", "C2E"), 12.0)) as world:
        states = drive(world, ScriptedDriver("conservative"), seed=3)
    assert states[-1].outcome == "completed"
    near = [st for st in states if -40.0 < st.ego.x < 10.0]
    cruise = max(st.ego.speed for st in states)
    assert near and min(st.ego.speed for st in near) > 0.85 * cruise


def test_scripted_driver_still_gives_way_on_the_side_street():
    """The same junction from the side street (priority 1) onto the main road: it stops at the line for
    a main-road car, which keeps its speed (no conflict)."""
    with World(_left_turn_network(("S2C", "C2N"), 10.0), config=WorldConfig(conflict_ends_episode=False)) as world:
        world.reset(3)
        driver = ScriptedDriver("normal")
        driver.reset(world, 3)
        world.sumo.route.add("main_route", ["E2C", "C2W"])
        world.sumo.vehicle.add("main_car", "main_route", typeID="idm", depart="now", departLane="0",
                               departSpeed="13.89", departPos="40")
        state, min_speed_before = world.state, np.inf
        while not state.done:
            state = world.step(driver.act(world))
            if state.ego.y < -7.5 and "main_car" in state.traffic.ids:
                j = state.traffic.ids.index("main_car")
                if state.traffic.x[j] > 0:  # the main-road car has not passed yet
                    min_speed_before = min(min_speed_before, state.ego.speed)
        report = world.safety.report()
    assert state.outcome == "completed" and report["conflicts"] == 0, report
    assert min_speed_before < 0.5


@pytest.mark.parametrize("speed, room, amber_s, stops", [
    (10.0, 20.0, 1.0, True),    # 2.5 m/s²: comfortable, whatever the amber
    (10.0, 12.0, 3.0, False),   # 4.2 m/s², and across the line long before the red: goes on
    (10.0, 12.0, 1.0, True),    # 4.2 m/s², but the line is 1.2 s away in a 1 s amber: stops
    (15.0, 12.0, 0.5, False),   # 9.4 m/s²: harder than it may brake, goes on (and runs the red)
    (10.0, 9.0, 1.0, False),    # 5.6 m/s², and across within the amber: goes on
])
def test_the_amber_rule(speed, room, amber_s, stops):
    from stage_sumo.sim.signals import stops_at_amber
    assert stops_at_amber(speed, room, room, amber_s, 3.0, 7.0) is stops
