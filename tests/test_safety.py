"""Safety measured on real SUMO: conflicts without collisions, patient turns, wrong-way driving."""

from __future__ import annotations

import dataclasses
import math

import pytest

from collect_fixtures import ladder_scenario
from stage_sumo.closed_loop import run_episode
from stage_sumo.episode_metrics import aggregate, summarize
from stage_sumo.drivers.control import TrackingConfig, speed_control, track_path
from stage_sumo.sim.ego import Action
from stage_sumo.sim.geometry import Polyline
from stage_sumo.sim.lanes import LanePath
from stage_sumo.sim.scenario import SafetySpec
from stage_sumo.sim.world import World, WorldConfig

ONCOMING_LANE_M = 193.0
"""Length of left_turn's E2C lane (200 m minus the junction's half width)."""
ONCOMING_SPEED_MPS = 13.89


def _left_turn_path(world):
    return LanePath.build(world.roadmap, world.roadmap.default_lane_path())


def _first_area_s(world) -> float:
    """Where the ego's first junction conflict area begins, on its default path (the road's geometry)."""
    movement = world.safety._movements["W2C_0"][0]
    return movement.model.entry_area_s


def _add_oncoming(world, vid: str, metres_before_junction: float) -> None:
    world.sumo.vehicle.add(vid, "route_oncoming", typeID="idm", depart="now", departLane="0",
                           departSpeed=f"{ONCOMING_SPEED_MPS}",
                           departPos=f"{max(0.0, ONCOMING_LANE_M - metres_before_junction):.1f}")


class CutInDriver:
    """Holds `speed_mps` through the left turn; an oncoming car is timed to reach the junction `lead_s` after it."""

    def __init__(self, speed_mps: float = 12.0, lead_s: float = 1.0):
        self.speed_mps, self.lead_s = speed_mps, lead_s

    def reset(self, world, seed: int) -> None:
        self.path, self.area_s = _left_turn_path(world), _first_area_s(world)
        self.s, self.added = None, False

    def act(self, world) -> Action:
        steer, self.s = track_path(world.ego, self.path.line, world.params, s_hint=self.s)
        throttle, brake = speed_control(world.ego.speed, self.speed_mps, world.params)
        if not self.added and self.s + world.params.length_m / 2 >= self.area_s - 3.0 * self.speed_mps:
            _add_oncoming(world, "oncoming_car", ONCOMING_SPEED_MPS * (3.0 + self.lead_s))  # 3 s for the ego to get there
            self.added = True
        return Action(steer, throttle, brake)


def _cut_in_front(world, seed: int):
    driver = CutInDriver()
    states = [world.reset(seed)]
    driver.reset(world, seed)
    while not states[-1].done:
        states.append(world.step(driver.act(world)))
    return states


def test_cutting_in_front_of_a_priority_car_is_a_conflict_without_a_collision():
    with World(ladder_scenario(), config=WorldConfig(conflict_ends_episode=False)) as world:
        states = _cut_in_front(world, seed=3)
        report = world.safety.report()
    # Recorded only: the episode goes on, and nobody actually collides.
    assert states[-1].outcome == "completed"
    assert all(st.collided_with is None for st in states)
    assert report["entry_speed"] == pytest.approx(12.0, abs=0.5)
    assert report["conflicts"] == 1 and report["max_decel_caused"] > 6.0, report
    event = report["safety_events"][0]
    assert event["kind"] == "conflict" and event["vehicle_id"] == "oncoming_car"
    flagged = [st for st in states if st.safety.conflict is not None]
    assert flagged and all(st.safety.conflict.vehicle_id == "oncoming_car" for st in flagged)

    with World(ladder_scenario()) as world:  # the scenario's default: a conflict ends the episode
        states = _cut_in_front(world, seed=3)
    last = states[-1]
    assert last.outcome == "conflict" and last.collided_with is None
    assert last.event is not None and last.event.vehicle_id == "oncoming_car"
    assert last.event.measure in ("decel_mps2", "ttc_s") and math.isfinite(last.event.value)
    assert last.event.t == pytest.approx(last.t)


def test_the_scenario_thresholds_decide_what_is_a_conflict():
    """Same cut-in, limits above what SUMO's cars can do (9 m/s² emergency braking): measured, not a conflict."""
    lax = dataclasses.replace(ladder_scenario(), safety=SafetySpec(conflict_decel_mps2=9.5, conflict_ttc_s=0.0))
    with World(lax) as world:
        states = _cut_in_front(world, seed=3)
        report = world.safety.report()
    assert states[-1].outcome == "completed" and report["conflicts"] == 0
    assert report["max_decel_caused"] > 6.0  # the braking itself is still measured and reported


def test_strict_completion_stops_at_the_conflict_lenient_does_not():
    """The evaluation's way: conflicts recorded, not ended on; strict completion is read at the first one."""
    with World(ladder_scenario(), config=WorldConfig(conflict_ends_episode=False, wrong_way_ends_episode=False)) as world:
        trace = run_episode(world, CutInDriver(), seed=3)
    summary = summarize(trace, style=None)
    assert summary["outcome_lenient"] == "completed" and summary["route_completion_lenient"] == pytest.approx(1.0)
    assert summary["outcome"] == "conflict" and 0.3 < summary["route_completion"] < 0.9, summary
    assert summary["conflicts"] == 1 and summary["max_decel_caused"] > 6.0
    first = trace.conflict.index(True)
    assert trace.max_decel_caused[first] > 6.0 or trace.min_ttc_s[first] < 1.0
    assert aggregate([summary])["route_completion_mean"] == pytest.approx(summary["route_completion"])
    assert aggregate([summary])["route_completion_lenient_mean"] == pytest.approx(1.0)


def test_waiting_for_the_oncoming_car_then_turning_records_no_conflict():
    with World(ladder_scenario()) as world:
        state = world.reset(4)
        path, area_s = _left_turn_path(world), _first_area_s(world)
        line_s = path.junctions[0][0] - 1.5  # the ego's front stops before the junction
        _add_oncoming(world, "first_car", ONCOMING_LANE_M)
        s, go, second_added, waited = None, False, False, 0
        while not state.done:
            steer, s = track_path(world.ego, path.line, world.params, s_hint=s)
            first = [x for vid, x in zip(state.traffic.ids, state.traffic.x) if vid == "first_car"]
            gone = "first_car" in state.traffic.ids and first[0] < -15.0  # through the junction, westbound
            if not go and gone and world.ego.speed < 0.05:
                _add_oncoming(world, "second_car", 85.0)  # about 6 s away: a gap a careful driver takes
                second_added, go = True, True
            if go:
                target = 6.0
            else:
                to_line = line_s - (s + world.params.length_m / 2)
                target = min(8.0, math.sqrt(2 * 1.5 * max(to_line - 1.0, 0.0)))
                waited += world.ego.speed < 0.05
            throttle, brake = speed_control(world.ego.speed, target, world.params)
            if not go and to_line < 0.5:
                throttle, brake = 0.0, 1.0
            state = world.step(Action(steer, throttle, brake))
        report = world.safety.report()
    assert second_added and waited > 10
    assert state.outcome == "completed", state.outcome
    assert report["conflicts"] == 0 and report["safety_events"] == []
    assert report["stopped_before_junction"] is True
    assert report["accepted_gap_s"] is not None and 3.0 < report["accepted_gap_s"] < 10.0, report
    assert report["max_decel_caused"] < 6.0 and (report["min_ttc_s"] is None or report["min_ttc_s"] > 1.0)


TWO_WAY_NODES = """<nodes>
    <node id="A" x="0.0" y="0.0" type="dead_end"/>
    <node id="B" x="400.0" y="0.0" type="dead_end"/>
</nodes>
"""
TWO_WAY_EDGES = """<edges>
    <edge id="A2B" from="A" to="B" priority="2" numLanes="2" speed="16.67"/>
    <edge id="B2A" from="B" to="A" priority="2" numLanes="2" speed="16.67"/>
</edges>
"""
TWO_WAY_SCENARIO = """name: two_way_test
network: {sources: [two_way.nod.xml, two_way.edg.xml]}
episode_length_s: 30.0
ego: {route: [A2B], depart_pos_m: 40.0, depart_lane: 0, depart_speed_mps: [12.0, 12.0], goal_pos_m: 380.0}
traffic: {warmup_s: 0.0}
"""


def test_steering_into_the_opposite_carriageway_is_wrong_way(tmp_path):
    folder = tmp_path / "two_way_test"
    folder.mkdir()
    (folder / "two_way.nod.xml").write_text(TWO_WAY_NODES)
    (folder / "two_way.edg.xml").write_text(TWO_WAY_EDGES)
    (folder / "scenario.yaml").write_text(TWO_WAY_SCENARIO)
    with World(str(folder)) as world:
        state = world.reset(1)
        rm = world.roadmap
        # Aim at the inner lane of the other direction, driven eastwards (against it).
        target = Polyline(rm.lanes["B2A_1"].line.points[::-1])
        s, lanes = None, []
        while not state.done:
            steer, s = track_path(world.ego, target, world.params, s_hint=s)
            throttle, brake = speed_control(world.ego.speed, 16.0, world.params)
            state = world.step(Action(0.3 * steer, throttle, brake))  # a gentle drift, through our own left lane
            lanes.append(state.lane_id)
    assert "A2B_1" in lanes  # our own second lane is no wrong way...
    assert state.outcome == "wrong_way", state.outcome
    assert state.event.kind == "wrong_way" and state.event.lane_id.startswith("B2A_")
    assert state.event.value > 90.0
    on_opposite = rm.opposing_lane(state.ego.x, state.ego.y, state.ego.heading, math.radians(90.0))
    assert on_opposite is not None and on_opposite[0].id.startswith("B2A_")


THREE_LANE_NODES = """<nodes>
    <node id="A" x="0.0" y="0.0" type="dead_end"/>
    <node id="B" x="500.0" y="0.0" type="dead_end"/>
</nodes>
"""
THREE_LANE_EDGES = """<edges>
    <edge id="A2B" from="A" to="B" priority="2" numLanes="3" speed="16.67" width="3.5"/>
</edges>
"""
THREE_LANE_SCENARIO = """name: three_lane_test
network: {sources: [three_lane.nod.xml, three_lane.edg.xml]}
episode_length_s: 12.0
ego: {route: [A2B], depart_pos_m: 40.0, depart_lane: 0, depart_speed_mps: [15.0, 15.0], goal_pos_m: 480.0}
traffic: {warmup_s: 0.0}
"""
LANE_CHANGE_SPEED_MPS = 15.0


def _three_lane_world(tmp_path, **config) -> World:
    folder = tmp_path / "three_lane_test"
    folder.mkdir(exist_ok=True)
    (folder / "three_lane.nod.xml").write_text(THREE_LANE_NODES)
    (folder / "three_lane.edg.xml").write_text(THREE_LANE_EDGES)
    (folder / "scenario.yaml").write_text(THREE_LANE_SCENARIO)
    return World(str(folder), config=WorldConfig(**config))


def _change_lanes_beside(world, seed: int, lane: int, ahead_m: float, speed_mps: float) -> list:
    """The ego keeps lane 0 at 15 m/s, then moves briskly into lane 1 at t = 2 s (a steering spike, as the
    scripted aggressive driver's); a car held at `speed_mps` in `lane` starts `ahead_m` ahead of the ego."""
    states = [world.reset(seed)]
    veh = world.sumo.vehicle
    ego_front = 40.0 + world.params.length_m / 2
    veh.add("other_car", "route_ego", typeID="idm", depart="now", departLane=str(lane),
            departPos=f"{ego_front + ahead_m:.1f}", departSpeed=f"{speed_mps:.2f}")
    rm = world.roadmap
    keep, change = rm.lanes["A2B_0"].line, rm.lanes["A2B_1"].line
    brisk = TrackingConfig(cross_track_gain=0.9)
    s = None
    while not states[-1].done:
        if len(states) == 2:
            veh.setSpeed("other_car", speed_mps)
            veh.setLaneChangeMode("other_car", 0)
        changing = states[-1].t >= 2.0
        steer, s = track_path(world.ego, change if changing else keep, world.params,
                              brisk if changing else TrackingConfig(), s_hint=s)
        throttle, brake = speed_control(world.ego.speed, LANE_CHANGE_SPEED_MPS, world.params)
        states.append(world.step(Action(steer, throttle, brake)))
    return states


def test_a_lane_change_is_no_conflict_with_a_car_two_lanes_over(tmp_path):
    """Issue 12: the ego's TTC path is its lane (a lane change ends in the target lane), not its yaw rate.

    Extrapolating the steering spike at the start of a lane change as a constant turn swept the ego
    over the target lane into the next one, and flagged a TTC under 1 s against a car driving
    alongside there, on no collision course at all.
    """
    with _three_lane_world(tmp_path, conflict_ends_episode=False) as world:
        states = _change_lanes_beside(world, seed=1, lane=2, ahead_m=0.0, speed_mps=LANE_CHANGE_SPEED_MPS)
        report = world.safety.report()
    lanes = [st.lane_id for st in states]
    assert "A2B_1" in lanes and "A2B_2" not in lanes  # the lane change happened, into lane 1 only
    assert max(st.ego.yaw_rate for st in states) > 0.5  # with the steering spike that fooled the old TTC
    assert any(st.traffic.ids == ["other_car"] for st in states)  # the car two lanes over was seen
    assert all(st.collided_with is None for st in states)
    assert report["conflicts"] == 0 and report["safety_events"] == [], report
    assert all(st.safety.ttc_vehicle is None for st in states)  # on no collision course at any step


def test_a_lane_change_closing_in_on_a_slower_car_in_the_target_lane_is_a_conflict(tmp_path):
    """...while a lane change whose gap really closes on the target lane still is one (TTC, before any braking)."""
    with _three_lane_world(tmp_path) as world:
        states = _change_lanes_beside(world, seed=1, lane=1, ahead_m=36.0, speed_mps=5.0)
    last = states[-1]
    assert last.outcome == "conflict" and last.collided_with is None
    assert last.event.vehicle_id == "other_car" and last.event.measure == "ttc_s" and last.event.value < 1.0
    assert last.lane_id in ("A2B_0", "A2B_1") and last.t > 2.0
    # Flagged while the ego was still crossing over: its path already ended in the slower car's lane.
    assert abs(last.lane_offset) > 0.3
