"""The co-simulation core on real SUMO: scenarios, ego dynamics, reacting traffic, collisions, determinism."""

from __future__ import annotations

import math

import pytest

from core_helpers import RouteFollower, empty_world
from stage_sumo.errors import UserError
from stage_sumo.sim.ego import Action
from stage_sumo.sim.scenario import list_scenarios
from stage_sumo.sim.world import World

SCENARIOS = ["left_turn", "right_turn", "straight"]


def test_the_three_scenarios_are_shipped():
    assert set(SCENARIOS) <= set(list_scenarios())


@pytest.mark.parametrize("name", SCENARIOS)
def test_scenario_loads_and_traffic_appears(name):
    with World(name) as world:
        state = world.reset(seed=3)
        assert state.lane_id.split("_")[0] == world.scenario.ego.route[0]
        seen = set()
        follower = RouteFollower(world, target_speed=6.0)
        for _ in range(100):
            state = world.step(follower.action())
            seen.update(state.traffic.ids)
            if state.done:
                break
        assert len(seen) >= 2, f"no traffic around the ego in {name}"
        assert all(world.sumo.vehicle.getTypeID(v) == "idm" for v in world.sumo.vehicle.getIDList() if v != "ego")


def _drive(world: World, action: Action, steps: int):
    states = [world.state]
    for _ in range(steps):
        states.append(world.step(action))
    return states


def test_full_throttle_accelerates_and_brake_stops():
    with empty_world("straight") as world:
        world.reset(seed=1)
        v0 = world.ego.speed
        states = _drive(world, Action(0.0, 1.0, 0.0), 20)
        assert states[-1].ego.speed > v0 + 4.0
        assert all(b.ego.speed >= a.ego.speed for a, b in zip(states, states[1:]))
        states = _drive(world, Action(0.0, 0.0, 1.0), 40)
        assert states[-1].ego.speed == 0.0
        assert states[-1].outcome is None


@pytest.mark.parametrize("steer, side", [(0.3, +1), (-0.3, -1)])
def test_steer_turns_the_right_way(steer, side):
    with empty_world("straight") as world:
        start = world.reset(seed=1)
        states = _drive(world, Action(steer, 0.2, 0.0), 5)
        assert states[-1].outcome is None
        turned = states[-1].ego.heading - start.ego.heading
        assert side * turned > 0.05  # + steer = counter-clockwise = left
        assert side * (states[-1].ego.y - start.ego.y) > 0
        assert side * states[-1].ego.yaw_rate > 0


def test_sumo_sees_the_ego_where_the_bicycle_model_put_it():
    with World("left_turn") as world:
        world.reset(seed=2)
        _drive(world, Action(0.0, 0.4, 0.0), 10)
        fx, fy = world.sumo.vehicle.getPosition("ego")  # SUMO reports the front bumper
        half = world.params.length_m / 2
        assert math.hypot(fx - (world.ego.x + half * math.cos(world.ego.heading)),
                          fy - (world.ego.y + half * math.sin(world.ego.heading))) < 0.05
        # SUMO derives the speed from the distance moved: the step's mean speed, within a*dt/2 of ours.
        assert world.sumo.vehicle.getSpeed("ego") == pytest.approx(world.ego.speed, abs=0.5 * 3.5 * 0.1 + 1e-3)


def _follower_speeds(ego_brakes: bool) -> list[float]:
    with empty_world("straight") as world:
        world.reset(seed=4)
        follower = RouteFollower(world, target_speed=10.0)
        for _ in range(20):
            world.step(follower.action())
        ego_edge = world.sumo.vehicle.getRoadID("ego")
        ego_pos = world.sumo.vehicle.getLanePosition("ego")
        world.sumo.vehicle.add("follower", "route_ego", typeID="idm", depart="now", departLane="0",
                               departPos=f"{ego_pos - 30:.1f}", departSpeed="10")
        if ego_edge != "A2B":
            pytest.skip("ego left the first edge too early for this set-up")
        world.step(follower.action())
        world.sumo.vehicle.setLaneChangeMode("follower", 0)  # it must stay behind, not overtake
        speeds = []
        follower.target_speed = 0.0 if ego_brakes else 10.0
        for _ in range(80):
            state = world.step(follower.action())
            assert state.outcome is None, state.outcome
            speeds.append(world.sumo.vehicle.getSpeed("follower"))
        return speeds


def test_follower_brakes_for_a_braking_ego():
    braking = _follower_speeds(ego_brakes=True)
    cruising = _follower_speeds(ego_brakes=False)
    assert min(cruising) > 8.0  # nothing else slows it down
    assert braking[-1] < 1.0    # it stops behind the stopped ego, without a collision
    assert min(braking) < min(cruising) - 7.0


def test_oncoming_traffic_stops_for_an_ego_inside_the_junction():
    with empty_world("left_turn") as world:
        world.reset(seed=5)
        follower = RouteFollower(world, target_speed=6.0)
        # Drive onto the left-turn arc until the ego blocks the oncoming lane, then stop there.
        while not (world.state.lane_id.startswith(":") and world.ego.heading > math.radians(35)):
            state = world.step(follower.action())
            assert state.outcome is None and state.step < 300
        follower.target_speed = 0.0
        for _ in range(30):
            world.step(follower.action())
        assert world.ego.speed == 0.0
        world.sumo.route.add("oncoming_test", ["E2C", "C2W"])
        for k in range(3):
            world.sumo.vehicle.add(f"oncoming{k}", "oncoming_test", typeID="idm", depart="now",
                                   departPos=f"{120 - 30 * k}", departSpeed="12")
        oncoming_speeds = {f"oncoming{k}": [] for k in range(3)}
        for _ in range(200):
            state = world.step(follower.action())
            assert state.outcome is None, f"{state.outcome} with {state.collided_with}"
            for vid, speeds in oncoming_speeds.items():
                speeds.append(world.sumo.vehicle.getSpeed(vid))
        first = oncoming_speeds["oncoming0"]
        assert max(first[:5]) > 10.0 and first[-1] < 0.1
        x_first = world.sumo.vehicle.getPosition("oncoming0")[0]
        assert x_first > world.ego.x  # it waits east of the ego, in its own lane


def test_a_geometric_collision_is_detected():
    with empty_world("straight") as world:
        world.reset(seed=6)
        ego_pos = world.sumo.vehicle.getLanePosition("ego")
        world.sumo.vehicle.add("parked", "route_ego", typeID="idm", depart="now", departLane="0",
                               departPos=f"{ego_pos + 100:.1f}", departSpeed="0")
        world.step(Action(0.0, 0.0, 0.0))
        world.sumo.vehicle.setSpeed("parked", 0.0)
        state = world.state
        for _ in range(100):
            state = world.step(Action(0.0, 1.0, 0.0))
            if state.done:
                break
        assert state.outcome == "collision"
        assert state.collided_with == "parked"


def test_leaving_the_road_ends_the_episode_off_road():
    with empty_world("straight") as world:
        world.reset(seed=1)
        state = world.state
        for _ in range(80):
            state = world.step(Action(-0.6, 0.5, 0.0))
            if state.done:
                break
        assert state.outcome == "off_road"


def test_sumo_losing_the_ego_ends_the_episode_instead_of_crashing():
    with World("straight") as world:
        world.reset(seed=1)
        world.sumo.vehicle.remove("ego")
        state = world.step(Action(0.0, 0.3, 0.0))
        assert state.outcome == "sumo_error"
        world.reset(seed=2)  # the world is usable again
        assert world.step(Action(0.0, 0.3, 0.0)).outcome is None


def _episode_trace(name: str, seed: int) -> list[tuple]:
    with World(name) as world:
        world.reset(seed)
        follower = RouteFollower(world, target_speed=9.0)
        trace = []
        for _ in range(120):
            s = world.step(follower.action())
            trace.append((s.ego.x, s.ego.y, s.ego.heading, s.ego.speed, s.gap, s.lane_id,
                          tuple(s.traffic.ids), s.traffic.x.tobytes(), s.traffic.speed.tobytes()))
            if s.done:
                break
        return trace


@pytest.mark.parametrize("name", ["left_turn", "straight"])
def test_same_seed_same_episode_bit_for_bit(name):
    a, b = _episode_trace(name, 11), _episode_trace(name, 11)
    assert a == b
    assert _episode_trace(name, 12) != a


def test_action_outside_its_range_is_a_user_error():
    with World("straight") as world:
        world.reset(seed=1)
        for bad in ([1.5, 0, 0], [0, -0.1, 0], [0, 0, 2], [float("nan"), 0, 0]):
            with pytest.raises(UserError, match="outside"):
                world.step(bad)
        with pytest.raises(UserError, match="3 values"):
            world.step([0.0, 1.0])


def test_route_progress_and_lane_measures():
    with World("right_turn") as world:
        state = world.reset(seed=2)
        assert state.progress_m == 0.0 and state.progress_fraction == 0.0
        assert abs(state.lane_offset) < 0.05 and abs(state.heading_error) < 0.01
        follower = RouteFollower(world, target_speed=7.0)
        lanes = []
        while not state.done:
            state = world.step(follower.action())
            lanes.append(state.lane_id)
            assert abs(state.lane_offset) < 1.0
        assert state.outcome == "completed" or state.outcome == "collision"
        if state.outcome == "completed":
            assert state.progress_fraction == pytest.approx(1.0, abs=0.01)
        assert any(l.startswith(":") for l in lanes) and lanes[-1].startswith("C2E")


def test_history_and_time_limit_follow_the_world_not_fixed_numbers():
    """The history holds the whole episode, so an observation with a longer history than the old default (10)
    gets real past states, not zero padding; the time limit counts steps of the configured step length."""
    from stage_sumo.observations import ObservationBuilder, ObservationConfig
    from stage_sumo.sim.world import WorldConfig

    builder = ObservationBuilder(ObservationConfig(history_steps=25))
    with World("straight", config=WorldConfig(step_length_s=0.2)) as world:
        assert world.max_steps == round(world.scenario.episode_length_s / 0.2)
        world.reset(seed=5)
        for _ in range(30):
            world.step(Action(steer=0.0, throttle=0.3, brake=0.0))
        history = builder.build(world)["history"]
        assert history.shape[1] == 25
        assert (history[0, :, 3] > 0).all()  # the ego's speed is known at every one of the 25 past steps
