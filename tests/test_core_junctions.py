"""Junctions on real SUMO: crossing and oncoming collisions, and foes that yield to the ego.

The world writes the ego into SUMO with `moveToXY`; junction foes only yield to it while SUMO
holds the ego on its scenario route, so these tests watch the route SUMO holds as well as what
the foes do.
"""

from __future__ import annotations

import math

import pytest

from core_helpers import RouteFollower, StandingFoe, empty_world
from stage_sumo.drivers.scripted import ScriptedDriver
from stage_sumo.sim.ego import Action
from stage_sumo.sim.world import World


def _drive_into(world, foe: StandingFoe, max_steps: int = 300):
    follower = RouteFollower(world, target_speed=6.0)
    states = [world.state]
    while not states[-1].done and len(states) < max_steps:
        foe.hold()
        states.append(world.step(follower.action()))
    return states


def test_a_vehicle_crossing_the_ego_path_is_a_collision():
    """right_turn: a car stands across the side road, perpendicular to the ego, which drives into it."""
    with empty_world("right_turn") as world:
        world.reset(seed=1)
        x0, y0 = world.ego.x, world.ego.y  # on S2C, heading north
        assert abs(world.ego.heading - math.pi / 2) < 0.05
        foe = StandingFoe(world, "crossing", ["W2C", "C2E"], x0, y0 + 30.0, 0.0)  # 30 m ahead, facing east
        states = _drive_into(world, foe)
        last = states[-1]
        assert last.outcome == "collision" and last.collided_with == "crossing"
        # It is the first contact: the ego's front reached the crossing car's near flank (y0 + 30 - 0.9 m).
        ego_front = last.ego.y + world.params.length_m / 2
        assert y0 + 30.0 - 0.9 < ego_front < y0 + 30.0 - 0.9 + last.ego.speed * 0.1 + 0.05
        assert states[-2].outcome is None


def test_an_oncoming_vehicle_in_the_ego_lane_is_a_collision():
    """straight: a car stands in the ego's lane facing it (head-on)."""
    with empty_world("straight") as world:
        world.reset(seed=1)
        x0, y0, h0 = world.ego.x, world.ego.y, world.ego.heading
        ahead_x, ahead_y = x0 + 40.0 * math.cos(h0), y0 + 40.0 * math.sin(h0)
        edges = list(world.roadmap.route_edges)
        foe = StandingFoe(world, "oncoming", edges, ahead_x, ahead_y, h0 + math.pi)
        states = _drive_into(world, foe)
        last = states[-1]
        assert last.outcome == "collision" and last.collided_with == "oncoming"
        # Head-on: the two fronts meet, 40 m - both half lengths from the start, within one step.
        travelled = math.hypot(last.ego.x - x0, last.ego.y - y0)
        meet = 40.0 - foe.length_m / 2 - world.params.length_m / 2
        assert meet <= travelled < meet + last.ego.speed * 0.1 + 0.05


def _enter_right_turn_and_stop(world):
    """Drive the right turn until the ego is well into the junction, then stand there."""
    follower = RouteFollower(world, target_speed=5.0)
    while not (world.state.lane_id.startswith(":") and world.ego.heading < math.radians(50)):
        state = world.step(follower.action())
        assert state.outcome is None and state.step < 400, state.outcome
    follower.target_speed = 0.0
    for _ in range(20):
        world.step(follower.action())
    assert world.ego.speed == 0.0
    return follower


def test_priority_traffic_yields_to_an_ego_inside_the_right_turn():
    """right_turn: the ego stands inside the junction, merging into C2E lane 0; cars from the left
    (priority road, W2C -> C2E lane 0, kept in their lane) stop behind it instead of driving into it."""
    with empty_world("right_turn") as world:
        world.reset(seed=5)
        follower = _enter_right_turn_and_stop(world)
        sumo_road = world.sumo.vehicle.getRoadID("ego")
        assert sumo_road.startswith(":")
        # SUMO holds the ego on the scenario's route (S2C -> C2E), on the right turn's connection.
        assert list(world.sumo.vehicle.getRoute("ego")) == list(world.scenario.ego.route)
        right_turn_edges = {c[4].rsplit("_", 1)[0] for c in world.sumo.lane.getLinks("S2C_0") if c[0].startswith("C2E")}
        assert sumo_road in right_turn_edges, (sumo_road, right_turn_edges)
        world.sumo.route.add("from_left_test", ["W2C", "C2E"])
        for k in range(3):
            world.sumo.vehicle.add(f"from_left{k}", "from_left_test", typeID="idm", depart="now", departLane="0",
                                   departPos=f"{110 - 25 * k}", departSpeed="12")
            world.sumo.vehicle.setLaneChangeMode(f"from_left{k}", 0)  # they must wait, not pass in lane 1
        speeds = {f"from_left{k}": [] for k in range(3)}
        for _ in range(150):
            state = world.step(follower.action())
            assert state.outcome is None, f"{state.outcome} with {state.collided_with}"
            assert list(world.sumo.vehicle.getRoute("ego")) == list(world.scenario.ego.route)
            for vid, v in speeds.items():
                v.append(world.sumo.vehicle.getSpeed(vid))
        first = speeds["from_left0"]
        assert max(first[:5]) > 10.0 and first[-1] < 0.1  # it came at speed, and stopped
        # It waits behind the ego (SUMO reports its front bumper): short of the ego's rear, in the lane it merges into.
        x_front = world.sumo.vehicle.getPosition("from_left0")[0]
        ego_rear_x = world.ego.x - world.params.length_m / 2 * math.cos(world.ego.heading)
        assert x_front < ego_rear_x - 0.5
        assert world.sumo.vehicle.getLaneID("from_left0").rsplit("_", 1)[0] in ("W2C", ":C_12")


@pytest.mark.parametrize("name", ["left_turn", "right_turn"])
def test_sumo_keeps_the_ego_on_its_scenario_route_through_the_junction(name):
    """Whatever lane the ego's pose is nearest to, SUMO holds it on its scenario route (junction
    foes yield only to a vehicle whose route crosses their path)."""
    with World(name) as world:
        route = list(world.scenario.ego.route)
        for seed in (0, 3):
            state = world.reset(seed=seed)
            driver = ScriptedDriver("normal")
            driver.reset(world, seed)
            roads = []
            while not state.done:
                state = world.step(driver.act(world))
                if state.outcome is None:
                    roads.append(world.sumo.vehicle.getRoadID("ego"))
                    assert list(world.sumo.vehicle.getRoute("ego")) == route, (seed, state.step, roads[-1])
            assert any(r.startswith(":") for r in roads) and roads[-1] == route[-1]
            assert state.outcome == "completed"


def test_the_junction_ahead_says_when_the_oncoming_car_reaches_the_conflict_area():
    """left_turn, one oncoming car at constant speed: the world's `junction.priority_arrival_s`, read while
    the ego waits before the junction, comes true (the car's front reaches the area when it said), the
    distance is the ego's path to the area, and the observation's ego vector carries both, capped."""
    from stage_sumo.observations import ObservationBuilder, ObservationConfig
    from stage_sumo.observations.spec import EGO_FEATURES, JUNCTION_FEATURES

    config = ObservationConfig()
    tail = [EGO_FEATURES.index(name) for name in JUNCTION_FEATURES]
    with empty_world("left_turn") as world:
        world.reset(seed=5)
        first = world.state.safety.junction
        assert first.give_way and 0.0 < first.distance_m < math.inf and first.priority_arrival_s == math.inf
        follower = RouteFollower(world, target_speed=6.0)
        distances = []
        while world.state.safety.junction.distance_m > 8.0:  # up to the junction, then wait
            distances.append(world.step(follower.action()).safety.junction.distance_m)
            assert world.state.outcome is None and len(distances) < 400
        assert all(b < a for a, b in zip(distances, distances[1:]))  # it closes in, step by step
        travelled = world.state.progress_m
        follower.target_speed = 0.0
        for _ in range(20):
            world.step(follower.action())
        waiting = world.state.safety.junction
        assert waiting.distance_m == pytest.approx(distances[-1] - (world.state.progress_m - travelled), abs=0.3)
        world.sumo.route.add("oncoming_test", ["E2C", "C2W"])
        world.sumo.vehicle.add("oncoming", "oncoming_test", typeID="idm", depart="now", departPos="20",
                               departSpeed="10")
        world.sumo.vehicle.setSpeedMode("oncoming", 0)  # keeps 10 m/s whatever it sees
        world.sumo.vehicle.setSpeed("oncoming", 10.0)
        said: list[tuple[float, float]] = []  # (t, predicted arrival time)
        arrived_at = None
        ego_vectors = ObservationBuilder(config)
        for _ in range(250):
            state = world.step(follower.action())
            j = state.safety.junction
            ego = ego_vectors.build(world)["ego"][tail]
            assert ego[0] == pytest.approx(min(j.distance_m, config.junction_range_m), abs=1e-4)
            assert ego[1] == pytest.approx(min(j.priority_arrival_s, config.priority_horizon_s), abs=1e-4)
            assert ego[2] == 1.0
            if "oncoming" in state.traffic.ids and j.priority_arrival_s > 0.0 and arrived_at is None:
                said.append((state.t, state.t + j.priority_arrival_s))
            elif j.priority_arrival_s == 0.0 and arrived_at is None:
                arrived_at = state.t
        assert arrived_at is not None and len(said) > 50  # seen for over 5 s before it got there
        errors = [abs(predicted - arrived_at) for t, predicted in said if arrived_at - t < 10.0]
        assert max(errors) < 0.3, max(errors)
        assert world.state.safety.junction.priority_arrival_s == math.inf  # it has passed; nobody else comes


def wait_before_the_left_turn(world) -> RouteFollower:
    """Drive the ego of an empty left turn up to 8 m before its conflict area and stop it there."""
    follower = RouteFollower(world, target_speed=6.0)
    while world.state.safety.junction.distance_m > 8.0:
        world.step(follower.action())
        assert world.state.outcome is None and world.state.step < 400
    follower.target_speed = 0.0
    for _ in range(20):
        world.step(follower.action())
    return follower


def test_the_next_arrival_is_the_car_behind_the_first():
    """Two oncoming cars 20 m apart at 10 m/s: while both come, the next arrival is the second car's, 2 s after
    the first's; while the first is in the area it counts the second down (the first time says only 0 s); once
    the first has passed, the second is the first arrival and nobody is next. The observation carries it,
    capped as the first arrival is."""
    from stage_sumo.observations import ObservationBuilder, ObservationConfig
    from stage_sumo.observations.spec import EGO_FEATURES

    config = ObservationConfig()
    first_at, next_at = EGO_FEATURES.index("priority_arrival_s"), EGO_FEATURES.index("next_priority_arrival_s")
    with empty_world("left_turn") as world:
        world.reset(seed=5)
        follower = wait_before_the_left_turn(world)
        world.sumo.route.add("oncoming_test", ["E2C", "C2W"])
        for vid, pos in (("lead", "40"), ("behind", "20")):
            world.sumo.vehicle.add(vid, "oncoming_test", typeID="idm", depart="now", departPos=pos, departSpeed="10")
            world.sumo.vehicle.setSpeedMode(vid, 0)  # keeps 10 m/s whatever it sees
            world.sumo.vehicle.setSpeed(vid, 10.0)
        builder = ObservationBuilder(config)
        phases = {"both coming": 0, "lead inside": 0, "lead passed": 0}
        countdown = []
        for _ in range(250):
            state = world.step(follower.action())
            j = state.safety.junction
            ego = builder.build(world)["ego"]
            assert ego[first_at] == pytest.approx(min(j.priority_arrival_s, config.priority_horizon_s), abs=1e-4)
            assert ego[next_at] == pytest.approx(min(j.next_priority_arrival_s, config.priority_horizon_s), abs=1e-4)
            assert j.next_priority_arrival_s >= j.priority_arrival_s
            both = {"lead", "behind"} <= set(state.traffic.ids)
            if both and j.priority_arrival_s > 0.0 and math.isfinite(j.next_priority_arrival_s):
                phases["both coming"] += 1
                assert j.next_priority_arrival_s - j.priority_arrival_s == pytest.approx(2.0, abs=0.15)
            elif both and j.priority_arrival_s == 0.0 and 0.0 < j.next_priority_arrival_s < math.inf:
                phases["lead inside"] += 1
                countdown.append(j.next_priority_arrival_s)
            elif phases["lead inside"] and 0.0 < j.priority_arrival_s < math.inf:
                phases["lead passed"] += 1
                assert j.next_priority_arrival_s == math.inf  # nobody behind the second
        assert phases["both coming"] > 20 and phases["lead inside"] > 3 and phases["lead passed"] > 0, phases
        assert all(b < a for a, b in zip(countdown, countdown[1:]))  # the car behind draws closer, step by step
        assert world.state.safety.junction.next_priority_arrival_s == math.inf


def test_a_straight_road_has_no_junction_ahead_and_observes_the_caps():
    from stage_sumo.observations import ObservationBuilder, ObservationConfig

    config = ObservationConfig()
    with empty_world("straight") as world:
        world.reset(seed=5)
        for _ in range(5):
            world.step(Action(0.0, 0.3, 0.0))
        assert world.state.safety.junction.distance_m == math.inf
        ego = ObservationBuilder(config).build(world)["ego"]
        assert list(ego[-4:]) == [config.junction_range_m, config.priority_horizon_s, 0.0, config.priority_horizon_s]


def test_the_clear_distance_ends_where_the_experts_call_a_junction_clear():
    """`clear_m`: the right turn's one area is a merge, clear 2 m into it (`MERGE_CLEAR_M`) with the ego's whole
    length in; the left turn also crosses the oncoming lanes, so it ends past the last crossing area's exit."""
    from stage_sumo.sim.junction import MERGE_CLEAR_M

    for name in ("right_turn", "left_turn"):
        with empty_world(name) as world:
            world.reset(seed=2)
            follower = RouteFollower(world, target_speed=6.0)
            while world.state.safety.junction.distance_m > 10.0:
                world.step(follower.action())
                assert world.state.step < 300
            junction = world.state.safety.junction
            length = world.params.length_m
            if name == "right_turn":
                assert junction.clear_m - junction.distance_m == pytest.approx(MERGE_CLEAR_M + length, abs=0.05)
            else:
                model, s = world.safety._movement.model, world.safety._s
                last_crossing = max(c.ego_out_s for c in model.conflicts if not c.merge)
                assert junction.clear_m >= last_crossing - (s - length / 2) - 1e-6
