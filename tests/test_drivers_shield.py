"""The give-way shield on real SUMO: it stops a driver that would take a gap no expert takes, and only then."""

from __future__ import annotations

import math

import pytest

from core_helpers import RouteFollower, empty_world
from stage_sumo.drivers.shield import GiveWayShield, GiveWayShieldConfig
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
        state = SimpleNamespace(step=7, speed_limit=13.9, safety=SimpleNamespace(junction=junction))
        return SimpleNamespace(state=state, ego=SimpleNamespace(speed=speed_mps), params=EgoParams())

    shield, go = GiveWayShield(), Action(0.0, 0.4, 0.0)
    held = shield.filter(world_at(0.3, 1.0, 1.7), go)
    assert held.throttle == 0.0 and held.brake > 0.0 and shield.vetoes == [7]
    assert shield.filter(world_at(0.3, 1.0, 8.0), go) is go        # a gap every expert takes
    assert shield.filter(world_at(0.3, 4.0, 1.7), go) is go        # 4 m/s in 0.3 m: too late to stop
    assert shield.filter(world_at(60.0, 10.0, 0.5), go) is go      # beyond the watch distance
