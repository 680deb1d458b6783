"""The shield on real SUMO: it stops a driver that would take a gap no expert takes, brakes one that would run
into the car ahead, steers back one that would pull out in front of a closing car, and only then."""

from __future__ import annotations

import math

import pytest

from core_helpers import RouteFollower, StandingFoe, empty_world
from stage_sumo.drivers.control import speed_control, track_path
from stage_sumo.drivers.paths import route_lane_path
from stage_sumo.drivers.scripted import ScriptedDriver
from stage_sumo.drivers.shield import (FollowingShield, GiveWayShield, GiveWayShieldConfig, LaneChangeShield,
                                       RoadKeepingShield, Shield, StartOffShield, StartOffShieldConfig)
from stage_sumo.scenarios import EpisodeWorlds, resolve_scenario
from stage_sumo.sim.ego import Action

STREAM_GAP_S = 2.0
"""Oncoming cars 2 s apart: a gap under every scripted expert's 2.5 s floor."""


def oncoming_stream(world, cars: int = 6, speed_mps: float = 10.0) -> None:
    """A platoon of oncoming cars at constant speed, one every STREAM_GAP_S, leaving now."""
    world.sumo.route.add("oncoming_test", ["E2C", "C2W"])
    now = world.sumo.simulation.getTime()
    for k in range(cars):
        world.sumo.vehicle.add(f"oncoming{k}", "oncoming_test", typeID="idm", depart=f"{now + 1 + k * STREAM_GAP_S:.1f}",
                               departPos="0", departSpeed=f"{speed_mps}")


def drive(shield: GiveWayShield | None, max_steps: int = 600):
    """The empty left turn and a driver that ignores traffic (8 m/s along the route), into an oncoming stream."""
    with empty_world("left_turn") as world:
        world.reset(seed=2)
        follower = RouteFollower(world, target_speed=8.0)
        oncoming_stream(world)
        states, before_area = [world.state], []
        while not states[-1].done and len(states) < max_steps:
            action = follower.action()
            if shield is not None:
                vetoed = len(shield.vetoes)
                filtered = shield.filter(world, action)
                if len(shield.vetoes) > vetoed:
                    assert filtered.throttle == 0.0 and filtered.brake >= action.brake
                    assert filtered.steer == action.steer
                    before_area.append(world.state.safety.junction.distance_m)
                else:
                    assert filtered is action  # nothing changed where the shield has no say
                action = filtered
            states.append(world.step(action))
        return states, before_area


def test_a_driver_that_ignores_the_oncoming_stream_conflicts_and_the_shield_stops_it():
    alone, _ = drive(None)
    assert alone[-1].outcome in ("conflict", "collision"), alone[-1].outcome

    shield = GiveWayShield()
    shielded, before_area = drive(shield)
    assert shielded[-1].outcome == "completed"
    assert sum(s.safety.conflict is not None for s in shielded) == 0
    assert shield.vetoes and min(before_area) > 0.0  # it braked, always before the conflict area
    stopped = [s for s in shielded if s.ego.speed < 0.3 and 0.0 < s.safety.junction.distance_m < 10.0]
    assert stopped, "it waited at the junction for the stream to pass"
    # it went once the stream had passed: after the last veto nobody the ego gives way to was near
    last = shielded[shield.vetoes[-1] + 1].safety.junction
    assert last.priority_arrival_s >= GiveWayShieldConfig().min_gap_s


def test_the_floor_includes_the_time_to_clear():
    """From a standstill the crossing takes longer than the 2.5 s floor: the gap asked for is longer too."""
    shield = GiveWayShield()
    rolling = shield.required_gap_s(speed_mps=10.0, clear_m=8.0, speed_limit_mps=13.9)
    standing = shield.required_gap_s(speed_mps=0.0, clear_m=25.0, speed_limit_mps=13.9)
    assert rolling == pytest.approx(2.5)
    assert standing > 3.5 and standing == pytest.approx(
        math.sqrt(2 * 25.0 / shield.config.crossing_accel_mps2) + shield.config.min_post_encroachment_s, rel=1e-6)


def test_a_braking_ego_needs_the_gap_its_response_takes():
    """A policy that brakes hard on the approach and then goes has let the gap shrink: the crossing is timed
    with `response_s` of further braking first (block 200000's left-turn conflicts, all vetoed too late)."""
    from stage_sumo.drivers.crossing import time_to_travel

    shield = GiveWayShield()
    c = shield.config
    rolling = shield.required_gap_s(6.0, 16.0, 13.9)
    braking = shield.required_gap_s(6.0, 16.0, 13.9, accel_mps2=-4.0)
    # 0.5 s more at -4 m/s²: 2.5 m covered, 4 m/s left, then the boldest acceleration over the other 13.5 m
    assert braking == pytest.approx(0.5 + time_to_travel(13.5, 4.0, c.crossing_accel_mps2, 13.9)
                                    + c.min_post_encroachment_s)
    assert braking > rolling + 0.3
    # stopping within the response: 0.25 s to a stand, 0.125 m on, then from rest
    assert shield.required_gap_s(1.0, 10.0, 13.9, accel_mps2=-4.0) == pytest.approx(
        0.25 + math.sqrt(2 * 9.875 / c.crossing_accel_mps2) + c.min_post_encroachment_s)
    assert shield.required_gap_s(6.0, 16.0, 13.9, accel_mps2=1.0) == rolling  # accelerating: as before


def test_too_late_to_stop_or_no_give_way_it_lets_the_action_through():
    with empty_world("left_turn") as world:
        world.reset(seed=2)
        follower = RouteFollower(world, target_speed=12.0)
        oncoming_stream(world, cars=2)
        shield = GiveWayShield(GiveWayShieldConfig(max_stop_decel_mps2=0.5))  # any stop is "too late"
        for _ in range(200):
            action = follower.action()
            assert shield.filter(world, action) is action
            if world.step(action).done:
                break
    with empty_world("straight") as world:  # no junction at all
        world.reset(seed=2)
        shield, action = GiveWayShield(), Action(0.0, 1.0, 0.0)
        for _ in range(30):
            assert shield.filter(world, action) is action
            world.step(action)
        assert not shield.vetoes


def test_standing_inside_the_stop_margin_it_still_holds_the_ego():
    """The shield stops the ego 0.5 m before the area; an ego already closer (the policy crept on) is still
    held before the area itself, not let go as if it were too late (the bug that let it creep into a 1.7 s gap)."""
    from types import SimpleNamespace

    from stage_sumo.sim.ego import EgoParams
    from stage_sumo.sim.junction import JunctionAhead

    def world_at(distance_m, speed_mps, arrival_s):
        junction = JunctionAhead(distance_m, arrival_s, True, float("inf"), distance_m + 6.5)
        state = SimpleNamespace(step=7, speed_limit=13.9, safety=SimpleNamespace(junction=junction), traffic=None)
        monitor = SimpleNamespace(junction_ahead_other_turns=lambda ego, traffic: [])  # one way through only
        return SimpleNamespace(state=state, ego=SimpleNamespace(speed=speed_mps, accel=0.0), params=EgoParams(),
                               safety=monitor)

    shield, go = GiveWayShield(), Action(0.0, 0.4, 0.0)
    held = shield.filter(world_at(0.3, 1.0, 1.7), go)
    assert held.throttle == 0.0 and held.brake > 0.0 and shield.vetoes == [7]
    assert shield.filter(world_at(0.3, 1.0, 8.0), go) is go        # a gap every expert takes
    assert shield.filter(world_at(0.3, 4.0, 1.7), go) is go        # 4 m/s in 0.3 m: too late to stop
    assert shield.filter(world_at(60.0, 10.0, 0.5), go) is go      # beyond the watch distance


def pull_out(shield: LaneChangeShield | None, behind_m: float = 25.0, max_steps: int = 300):
    """The empty straight road: a driver that steers for the left lane at once (10 m/s), while a car in that
    lane comes up from `behind_m` behind at 16 m/s."""
    with empty_world("straight") as world:
        world.reset(seed=2)
        left = route_lane_path(world.roadmap, "A2B_1").line
        world.sumo.route.add("passing_test", ["A2B", "B2D"])
        world.sumo.vehicle.add("fast", "passing_test", typeID="idm", depart="now", departLane="1",
                               departPos=f"{world.scenario.ego.depart_pos_m - behind_m}", departSpeed="16")
        states, s = [world.state], None
        while not states[-1].done and len(states) < max_steps:
            steer, s = track_path(world.ego, left, world.params, s_hint=s)
            action = Action(steer, *speed_control(world.ego.speed, 10.0, world.params))
            if shield is not None:
                vetoed = len(shield.vetoes)
                filtered = shield.filter(world, action)
                if len(shield.vetoes) > vetoed:
                    assert (filtered.throttle, filtered.brake) == (action.throttle, action.brake)  # steer only
                    assert world.state.lane_id == "A2B_0"  # before the ego is over the line, never after
                else:
                    assert filtered is action
                action = filtered
            states.append(world.step(action))
        return states


def test_a_pull_out_in_front_of_a_closing_car_is_steered_back_until_the_car_has_passed():
    alone = pull_out(None)
    assert sum(st.safety.conflict is not None for st in alone) > 0  # the car behind brakes hard for the ego

    shield = LaneChangeShield()
    shielded = pull_out(shield)
    assert sum(st.safety.conflict is not None for st in shielded) == 0
    assert shield.vetoes
    # held in its lane while the car came by, then let over: the change itself is the driver's
    first_over = next(k for k, st in enumerate(shielded) if st.lane_id == "A2B_1")
    assert first_over > shield.vetoes[0] + 10 and shielded[-1].lane_id == "A2B_1"
    fast = shielded[first_over].traffic
    k = list(fast.ids).index("fast")
    ego = shielded[first_over].ego
    assert (fast.x[k] - ego.x) * math.cos(ego.heading) + (fast.y[k] - ego.y) * math.sin(ego.heading) > 0.0, \
        "the ego moved over only once the fast car was ahead of it"


def brake_only_run(world, follower: RouteFollower, shield, max_steps: int):
    """Drive `follower` through `shield` (None: alone) from the reset state; every change the shield makes must be
    braking only (throttle off, more brake, the steer kept). Returns the states and those the shield acted in."""
    states, vetoed = [world.state], []
    while not states[-1].done and len(states) < max_steps:
        action = follower.action()
        if shield is not None:
            filtered = shield.filter(world, action)
            if filtered is not action:
                assert filtered.steer == action.steer and filtered.throttle == 0.0
                assert filtered.brake > action.brake
                vetoed.append(states[-1])
            action = filtered
        states.append(world.step(action))
    return states, vetoed


def test_following_too_close_is_braked_to_the_boldest_experts_headway():
    """A driver that holds 14 m/s behind a car doing 4 m/s: alone it runs into it; with the shield it brakes
    (never steers), slows to the leader's speed and keeps a gap."""
    def run(shield):
        with empty_world("straight") as world:
            world.reset(seed=2)
            world.sumo.route.add("slow_test", ["A2B", "B2D"])
            world.sumo.vehicle.add("slow", "slow_test", typeID="idm", depart="now", departLane="0", departPos="90",
                                   departSpeed="4")
            world.sumo.vehicle.setMaxSpeed("slow", 4.0)
            world.sumo.vehicle.setLaneChangeMode("slow", 0)
            states, _ = brake_only_run(world, RouteFollower(world, target_speed=14.0), shield, 250)
            return states

    alone = run(None)
    assert any(st.safety.conflict is not None for st in alone) or alone[-1].outcome == "collision"
    shield = FollowingShield()
    shielded = run(shield)
    assert shield.vetoes and not any(st.safety.conflict is not None for st in shielded)
    assert shielded[-1].outcome is None and shielded[-1].ego.speed == pytest.approx(4.0, abs=0.5)
    c = shield.config
    assert min(st.gap for st in shielded) > c.min_gap_m + c.time_headway_s * 4.0  # the boldest expert's, at 4 m/s


def test_no_leader_or_no_lane_beside_the_action_passes_untouched():
    with empty_world("straight") as world:
        world.reset(seed=2)
        follower, shield = RouteFollower(world, target_speed=14.0), Shield()
        for _ in range(100):  # an empty road: nothing to brake for, and the left lane free
            action = follower.action()
            assert shield.filter(world, action) is action
            world.step(action)
        assert not shield.vetoes


@pytest.mark.parametrize("scenario", ["straight", "straight:random", "right_turn", "left_turn:random"])
def test_the_experts_own_driving_passes_the_following_and_lane_change_shields(scenario):
    """The floors are below every scripted style: on the straight road, where the experts overtake and follow,
    neither part changes a single one of their actions, nor does the start-off part (an expert never stalls; the
    give-way part: docs/safety.md); nor, on the straight roads and through the turns, the road-keeping part (on
    the right turn an expert may turn into either lane of the two-lane road it enters)."""
    worlds, lane_changes = EpisodeWorlds(), 0
    for seed, name in zip(range(300000, 300006), ["conservative", "normal", "aggressive"] * 2):
        world = worlds.get(resolve_scenario(scenario), seed)
        world.reset(seed)
        expert, shield = ScriptedDriver(name), Shield()
        expert.reset(world, seed)
        while not world.state.done:
            action = expert.act(world)
            shield.filter(world, action)
            world.step(action)
        assert not shield.following.vetoes and not shield.lane_change.vetoes and not shield.start_off.vetoes, \
            (seed, name)
        assert not shield.road_keeping.vetoes, (seed, name)
        assert world.state.outcome == "completed"
        lane_changes += expert.lane_changes
    if scenario.startswith("straight"):
        assert lane_changes >= 3  # they did overtake: the lane-change part had changes to judge


@pytest.mark.parametrize("target_lane", [1, 0])
def test_the_gap_must_hold_for_every_turn_the_ego_can_still_take(target_lane):
    """The right turn into a two-lane road, cars going straight on in its far lane 2 s apart. The world tracks
    the turn that keeps the lane index, whose gap it sees as free; a driver turning wide into the far lane (or
    tight: its sweep still makes them brake) conflicts alone. The shield holds the gap for both turns
    (`SafetyMonitor.junction_ahead_other_turns`): it waits, then completes."""
    def run(shield):
        with empty_world("right_turn") as world:
            world.reset(seed=2)
            path = route_lane_path(world.roadmap, "S2C_0", {"C2E": target_lane}).line
            world.sumo.route.add("far_lane_test", ["W2C", "C2E"])
            now = world.sumo.simulation.getTime()
            for k in range(4):
                world.sumo.vehicle.add(f"far{k}", "far_lane_test", typeID="idm",
                                       depart=f"{now + k * STREAM_GAP_S:.1f}",
                                       departLane="1", departPos="0", departSpeed="12", arrivalLane="1")
            states, s, tracked_gap_free = [world.state], None, 0
            while not states[-1].done and len(states) < 600:
                steer, s = track_path(world.ego, path, world.params, s_hint=s)
                action = Action(steer, *speed_control(world.ego.speed, 6.0, world.params))
                if shield is not None:
                    vetoed = len(shield.vetoes)
                    action = shield.filter(world, action)
                    tracked = world.state.safety.junction
                    if len(shield.vetoes) > vetoed and tracked.priority_arrival_s >= shield.config.min_gap_s:
                        tracked_gap_free += 1
                states.append(world.step(action))
            return states, tracked_gap_free

    alone, _ = run(None)
    assert any(st.safety.conflict is not None for st in alone)
    shield = GiveWayShield()
    shielded, tracked_gap_free = run(shield)
    assert shielded[-1].outcome == "completed" and not any(st.safety.conflict is not None for st in shielded)
    assert shielded[-1].lane_id == f"C2E_{target_lane}"
    assert tracked_gap_free > 0  # it braked where the tracked turn alone showed no short gap


class StallingDriver(RouteFollower):
    """Drives the route at 8 m/s, stops before the left turn's conflict area, and then stalls there as the
    policy was measured to: throttle 0.05 against brake 0.02, standing still, until something sets it moving
    (then, as the policy did, it drives on)."""

    def __init__(self, world):
        super().__init__(world, target_speed=8.0)
        self.phase = "approach"

    def action(self) -> Action:
        action = super().action()
        speed, junction = self.world.ego.speed, self.world.state.safety.junction
        if self.phase == "approach" and 0.0 < junction.distance_m < 18.0:
            self.phase = "stopping"
        if self.phase == "stopping":
            if speed < 0.1:
                self.phase = "stalled"
            return Action(action.steer, 0.0, 0.6)
        if self.phase == "stalled":
            if speed < 1.0:
                return Action(action.steer, 0.05, 0.02)
            self.phase = "going"
        return action


def stall(shield: Shield | None, oncoming: int = 0, max_steps: int = 900):
    """The empty left turn with the stalling driver (and `oncoming` cars 2 s apart): states and, per step, the
    start-off part's changed actions as (step, action in, action out)."""
    with empty_world("left_turn") as world:
        world.reset(seed=2)
        driver = StallingDriver(world)
        if oncoming:
            oncoming_stream(world, cars=oncoming)
        states, started = [world.state], []
        while not states[-1].done and len(states) < max_steps:
            action = driver.action()
            if shield is not None:
                start_off = shield.start_off
                assert isinstance(start_off, StartOffShield)
                before = len(start_off.vetoes)
                filtered = shield.filter(world, action)
                if len(start_off.vetoes) > before:
                    started.append((world.state, action, start_off.filter(world, action)))
                action = filtered
            states.append(world.step(action))
        return states, started


def test_a_stalled_driver_is_started_off_once_it_has_stood_with_nothing_to_wait_for():
    alone, _ = stall(None)
    assert alone[-1].outcome == "timeout", "alone it stands until the episode's time is up"
    assert alone[-1].ego.speed < 0.3 and alone[-1].safety.junction.distance_m > 0.0

    config = StartOffShieldConfig(after_s=4.0)
    shielded, started = stall(Shield(start_off=StartOffShield(config)))
    assert shielded[-1].outcome == "completed"
    assert sum(s.safety.conflict is not None for s in shielded) == 0
    assert started
    first_stop = next(s.t for s in shielded if s.ego.speed < config.stopped_below_mps and s.step > 10)
    assert started[0][0].t - first_stop >= 4.0 - 1e-9, "it waits its seconds first"
    for state, given, taken in started:
        assert taken.throttle >= config.throttle and taken.brake == 0.0 and taken.steer == given.steer
        assert state.ego.speed < config.until_mps


def test_it_is_not_started_off_while_a_priority_car_is_near_and_is_once_they_have_passed():
    config = StartOffShieldConfig()
    shielded, started = stall(Shield(), oncoming=8)
    assert shielded[-1].outcome == "completed"
    assert sum(s.safety.conflict is not None for s in shielded) == 0
    assert started
    part = StartOffShield(config)
    for state, _, _ in started:  # the gap the most cautious expert takes at once from a standstill, at least 7 s
        junction = state.safety.junction
        assert junction.priority_arrival_s >= part.required_gap_s(junction.clear_m, state.speed_limit) >= 7.0
    # it stood through the stream: longer than the seconds it waits on an empty road
    first_stop = next(s.t for s in shielded if s.ego.speed < config.stopped_below_mps and s.step > 10)
    assert started[0][0].t - first_stop > config.after_s + 2 * STREAM_GAP_S


def test_it_is_not_started_off_while_a_vehicle_stands_ahead_of_it():
    """A vehicle standing inside the junction on the oncoming path, before the conflict area (one waiting for the
    ego, say), arrives nowhere by the world's arrival times; the start-off part waits for it all the same, and
    starts the ego once it has gone."""
    config = StartOffShieldConfig()
    with empty_world("left_turn") as world:
        world.reset(seed=2)
        driver, shield = StallingDriver(world), Shield()
        start_off, foe, foe_steps, started, conflicts = shield.start_off, None, 0, [], 0
        state = world.state
        while not state.done and state.step < 900:
            if driver.phase == "stalled" and foe is None and foe_steps == 0:
                ego = world.ego
                ahead = (ego.x + 28.0 * math.cos(ego.heading) - 3.2 * math.sin(ego.heading),
                         ego.y + 28.0 * math.sin(ego.heading) + 3.2 * math.cos(ego.heading))
                foe = StandingFoe(world, "standing", ["E2C", "C2W"], *ahead, ego.heading + math.pi)
            if foe is not None:
                foe.hold()
                foe_steps += 1
                if foe_steps * world.config.step_length_s > 3 * config.after_s:
                    world.sumo.vehicle.remove(foe.vid)
                    foe, removed_at = None, state.t
            before = len(start_off.vetoes)
            action = shield.filter(world, driver.action())
            if len(start_off.vetoes) > before:
                started.append(state.t)
                assert foe is None, "started off beside a standing vehicle"
            state = world.step(action)
            conflicts += state.safety.conflict is not None
        assert foe_steps > 0 and started and started[0] >= removed_at
        assert state.outcome == "completed" and conflicts == 0


def test_a_pull_toward_a_lane_the_route_does_not_go_on_from_is_steered_back(tmp_path):
    """A real network's turning lane beside a straight-only one: the ego, on the left-turn lane of a widening
    approach, drifts toward the lane that only goes straight. The route cannot be driven on from there (that lane
    has no gap path to judge: it used to end the episode in a ValueError); the shield holds the ego in its lane."""
    from signal_fixtures import split_left_scenario
    from stage_sumo.sim.world import World

    with World(str(split_left_scenario(tmp_path / "split"))) as world:
        world.reset(3)
        state = world.sumo.trafficlight.getRedYellowGreenState("C")
        world.sumo.trafficlight.setRedYellowGreenState("C", "G" * len(state))  # no signal to wait for
        path = route_lane_path(world.roadmap, "A2W_0", {"W2C": 1}).line
        shield, s, lanes = Shield(), None, set()
        while not world.state.done:
            steer, s = track_path(world.ego, path, world.params, s_hint=s)
            on_approach = world.state.lane_id == "W2C_1"
            action = Action(steer - (0.3 if on_approach else 0.0), *speed_control(world.ego.speed, 10.0, world.params))
            lanes.add(world.state.lane_id)
            world.step(shield.filter(world, action))
    assert shield.lane_change.vetoes and "W2C_0" not in lanes
    assert world.state.outcome == "completed"


def test_a_car_standing_just_past_the_junction_is_braked_for_while_the_ego_crosses():
    """A driver that turns left at 10 m/s, blind to a car standing on its exit road 3 m past the junction: alone it
    runs into it; the following part brakes already inside the junction (it had no say there, and on the exit road
    it was too late: cologne3's queue past a 10 m junction)."""
    def run(shield):
        with empty_world("left_turn") as world:
            world.reset(seed=2)
            world.sumo.route.add("queue_test", ["C2N"])
            world.sumo.vehicle.add("queue", "queue_test", typeID="idm", depart="now", departPos="7.5", departSpeed="0")
            world.sumo.vehicle.setSpeed("queue", 0.0)
            states, vetoed = brake_only_run(world, RouteFollower(world, target_speed=10.0), shield, 300)
            return states, [world.roadmap.lanes[st.lane_id].internal for st in vetoed]

    alone, _ = run(None)
    assert alone[-1].outcome == "collision" and alone[-1].collided_with == "queue"
    shield = FollowingShield()
    shielded, inside = run(shield)
    assert shielded[-1].outcome is None and shielded[-1].collided_with is None
    assert any(inside)  # it braked inside the junction
    assert shielded[-1].ego.speed < 0.1 and shielded[-1].gap > 4.0  # standing behind it


class Drifting(RouteFollower):
    """Tracks the route as the experts do, but with its steer scaled by `gain` and offset by `bias` (a policy
    that under-steers a corner, or drifts toward one side); `inside_junction_only`: only on internal lanes."""

    def __init__(self, world, gain: float = 1.0, bias: float = 0.0, inside_junction_only: bool = False):
        super().__init__(world, target_speed=8.0)
        self.gain, self.bias, self.inside_junction_only = gain, bias, inside_junction_only

    def action(self) -> Action:
        action = super().action()
        lane = self.world.roadmap.lanes.get(self.world.state.lane_id)
        if self.inside_junction_only and not (lane is not None and lane.internal):
            return action
        return Action(max(-1.0, min(1.0, action.steer * self.gain + self.bias)), action.throttle, action.brake)


def steered_run(scenario: str, make_driver, shield, max_steps: int = 600):
    """An empty world of `scenario` and a driver through `shield` (None: alone); every change the shield makes
    is steering only. Returns the states and those the shield acted in."""
    with empty_world(scenario) as world:
        world.reset(seed=2)
        driver, states, vetoed = make_driver(world), [world.state], []
        while not states[-1].done and len(states) < max_steps:
            action = driver.action()
            if shield is not None:
                filtered = shield.filter(world, action)
                if filtered is not action:
                    assert filtered.throttle == action.throttle and filtered.brake == action.brake
                    vetoed.append(world.roadmap.lanes[world.state.lane_id])
                action = filtered
            states.append(world.step(action))
        return states, vetoed


def test_a_corner_under_steered_inside_the_junction_is_steered_along_the_route():
    """A quarter of the experts' steer inside the left turn's junction: alone it leaves the road; the road-keeping part
    steers it along its movement, inside the junction, and it completes."""
    def under_steering(world):
        return Drifting(world, gain=0.25, inside_junction_only=True)

    alone, _ = steered_run("left_turn", under_steering, None)
    assert alone[-1].outcome in ("off_road", "wrong_way", "off_route"), alone[-1].outcome
    shielded, vetoed = steered_run("left_turn", under_steering, RoadKeepingShield())
    assert shielded[-1].outcome == "completed", shielded[-1].outcome
    assert vetoed and vetoed[0].internal  # it acted inside the junction, where the drift began


def test_a_drift_over_the_road_edge_is_steered_back_and_one_toward_a_lane_beside_is_left_to_the_lane_change_part():
    """On the straight road's right lane: a drift to the right (the road's edge) alone runs off the road, and is
    steered back; a drift to the left, toward the second lane, is not the road-keeping part's to judge."""
    alone, _ = steered_run("straight", lambda world: Drifting(world, gain=0.0, bias=-0.03), None, max_steps=300)
    assert alone[-1].outcome == "off_road", alone[-1].outcome
    part = RoadKeepingShield()
    kept, vetoed = steered_run("straight", lambda world: Drifting(world, gain=0.0, bias=-0.03), part, max_steps=300)
    assert vetoed and kept[-1].outcome in (None, "completed"), kept[-1].outcome
    assert max(abs(st.lane_offset) for st in kept) < 1.2  # never over the edge line
    drifted, vetoed = steered_run("straight", lambda world: Drifting(world, gain=0.0, bias=0.03), RoadKeepingShield(),
                                  max_steps=300)
    start_lane = drifted[0].lane_id
    assert any(st.lane_id != start_lane for st in drifted)  # it did move over
    assert all(lane.id != start_lane for lane in vetoed)  # and was let, on its first lane
