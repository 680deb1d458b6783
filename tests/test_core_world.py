"""The co-simulation core on real SUMO: scenarios, ego dynamics, reacting traffic, collisions, determinism."""

from __future__ import annotations

import math

import numpy as np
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
        assert state.lane_id == "" and state.lane_index == -1  # no lane: no edges to measure either
        assert state.dist_left_edge == 0.0 and state.dist_right_edge == 0.0


def test_sumo_losing_the_ego_ends_the_episode_instead_of_crashing():
    with World("straight") as world:
        world.reset(seed=1)
        world.sumo.vehicle.remove("ego")
        state = world.step(Action(0.0, 0.3, 0.0))
        assert state.outcome == "sumo_error"
        assert len(state.traffic) == 0 and type(state.signal).__name__ == "SignalStep" and state.signal.tls_id is None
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


# -- the world's own bookkeeping (each test below was written against a mutant that survived) ----------------
def test_step_before_reset_or_after_the_end_says_what_to_do():
    with World("straight") as world:
        with pytest.raises(RuntimeError, match=r"^call reset\(seed\) before step\(\)$"):
            world.step(Action(0.0, 0.0, 0.0))
        world.reset(seed=1)
        world.sumo.vehicle.remove("ego")
        assert world.step(Action(0.0, 0.3, 0.0)).outcome == "sumo_error"
        with pytest.raises(RuntimeError, match=r"the episode is over \(sumo_error\); call reset\(seed\)"):
            world.step(Action(0.0, 0.3, 0.0))


def test_the_ego_has_the_size_its_scenario_gives_it():
    import dataclasses

    from stage_sumo.sim.scenario import load_scenario

    scenario = load_scenario("straight")
    scenario = dataclasses.replace(scenario, ego=dataclasses.replace(scenario.ego, length_m=5.1, width_m=2.05))
    world = World(scenario)
    assert (world.params.length_m, world.params.width_m) == (5.1, 2.05)


def test_an_empty_traffic_snapshot_has_every_field_empty():
    from stage_sumo.sim.world import TrafficSnapshot

    empty = TrafficSnapshot.empty()
    assert len(empty) == 0 and empty.index == {}
    for name in ("x", "y", "heading", "speed", "length", "width", "accel"):
        assert getattr(empty, name).shape == (0,), name
    assert empty.lane_ids == [] and len(empty.subset(np.zeros(0, dtype=bool))) == 0


def _snapshot(rows):
    from stage_sumo.sim.world import TrafficSnapshot

    rows = list(rows)
    col = lambda k: np.array([r[k] for r in rows], dtype=float)  # noqa: E731
    return TrafficSnapshot(ids=[r[0] for r in rows], x=col(1), y=col(2), heading=col(3), speed=np.zeros(len(rows)),
                           length=np.full(len(rows), 4.0), width=np.full(len(rows), 1.8))


@pytest.mark.parametrize("heading", [0.0, 2.2, -2.6])
def test_gap_is_the_nearest_vehicle_ahead_within_range_at_any_heading(heading):
    from stage_sumo.sim.ego import EgoState

    world = World("straight")
    world.ego = EgoState(x=100.0, y=50.0, heading=heading, speed=5.0)
    ahead = lambda d, side=0.0: (100.0 + d * math.cos(heading) - side * math.sin(heading),  # noqa: E731
                                 50.0 + d * math.sin(heading) + side * math.cos(heading))
    behind = ahead(-12.0)
    beside_ahead = ahead(30.0, side=20.0)  # ahead of the ego's front line, off to the side: still "ahead"
    traffic = _snapshot([("behind", *behind, heading), ("far", *ahead(45.0), heading),
                         ("beside", *beside_ahead, heading)])
    gap, collided = world._gap_and_collision(traffic)
    assert gap == pytest.approx(math.hypot(30.0, 20.0)) and collided is None
    if heading == 0.0:  # exactly at the range limit still counts (exact in binary at heading 0)
        at_limit = _snapshot([("at", *ahead(world.config.gap_range_m), heading)])
        assert world._gap_and_collision(at_limit)[0] == world.config.gap_range_m
    beyond = _snapshot([("beyond", *ahead(world.config.gap_range_m + 0.5), heading), ("behind", *behind, heading)])
    assert world._gap_and_collision(beyond) == (math.inf, None)
    # a 16 m bus whose rear overlaps the ego's front: its centre is 10 m away, beyond a car-sized search radius
    bus = _snapshot([("bus", *ahead(10.0), heading)])
    bus.length[:] = 16.0
    assert world._gap_and_collision(bus) == (pytest.approx(10.0), "bus")


def _vehicle_behind(behind, heading, ego_length, across=0.0, speed=10.0, turn_deg=0.0, centre=(100.0, 20.0)):
    """(id, front x, front y, SUMO angle, speed) of a vehicle whose front is `behind` m behind the ego's rear."""
    c, s = math.cos(heading), math.sin(heading)
    back = behind + ego_length / 2
    return ("v", centre[0] - back * c - across * s, centre[1] - back * s + across * c,
            90.0 - math.degrees(heading) + turn_deg, speed)


def test_spawn_blockers_are_the_overlapping_and_the_fast_close_followers():
    from stage_sumo.sim.world import SPAWN_CLEAR_M, SPAWN_FOLLOWER_CHECK_M, SPAWN_MIN_GAP_M, spawn_blockers

    def blocks(vehicle, heading, ego_length=4.5):
        return spawn_blockers(100.0, 20.0, heading, 8.0, ego_length, [vehicle]) == ["v"]

    for heading in (0.0, 1.0, -2.5):
        at = lambda behind, **kw: _vehicle_behind(behind, heading, 4.5, **kw)  # noqa: E731
        cases = {  # the ego appears at 8 m/s
            "on the spot": (at(-SPAWN_CLEAR_M / 2, speed=0.0), True),
            "oncoming, on the spot": (at(-4.0, across=3.0, turn_deg=180.0, speed=0.0), True),
            "fast, close behind": (at(25.0, speed=20.0), True),
            "slow, close behind": (at(25.0, speed=5.0), False),
            "fast, behind in the next lane": (at(25.0, across=3.2, speed=20.0), False),
            "fast, behind, driving the other way": (at(25.0, turn_deg=180.0, speed=20.0), False),
            "fast, behind, 30.5 degrees off": (at(25.0, turn_deg=30.5, speed=20.0), False),
            "fast, far behind": (at(SPAWN_FOLLOWER_CHECK_M + 1.0, speed=30.0), False),
            "level with it, 20 m to the side": (at(-4.5 / 2, across=20.0, speed=0.0), False),
            # closing at 8 m/s needs 8^2 / (2 room) m/s^2 to keep the minimum gap: 2 m/s^2 at room = 16 m
            "closing 8 m/s, room 15.9 m": (at(SPAWN_MIN_GAP_M + 15.9, speed=16.0), True),
            "closing 8 m/s, room 16.1 m": (at(SPAWN_MIN_GAP_M + 16.1, speed=16.0), False),
        }
        for name, (vehicle, expected) in cases.items():
            assert blocks(vehicle, heading) == expected, (heading, name)
    # exactly at the check distance is outside it (heading 0: the distances are exact in binary)
    assert not blocks(_vehicle_behind(SPAWN_FOLLOWER_CHECK_M, 0.0, 4.5, speed=30.0), 0.0)
    # a long ego (a bus, 16 m): a follower within the minimum gap goes even when slower; exactly at it, too
    for behind in (SPAWN_MIN_GAP_M - 1.0, SPAWN_MIN_GAP_M):
        vehicle = _vehicle_behind(behind, 0.0, 16.0, speed=0.0)
        assert math.hypot(vehicle[1] - 100.0, vehicle[2] - 20.0) >= SPAWN_CLEAR_M  # not the overlap rule
        assert blocks(vehicle, 0.0, ego_length=16.0), behind
    order = [("a", 100.0, 20.0, 90.0, 0.0), ("b", 300.0, 20.0, 90.0, 0.0), ("c", 101.0, 21.0, 0.0, 0.0)]
    assert spawn_blockers(100.0, 20.0, 0.0, 8.0, 4.5, order) == ["a", "c"]


def test_a_fast_follower_beyond_80_m_is_a_spawn_blocker_where_it_would_brake_as_hard_as_a_conflict():
    """SUMO's tools/game `ramp`: a car 80 m behind the ego's rear at 34 m/s, the ego appearing at 6 m/s, braked at
    9 m/s² (a conflict charged to the ego at t = 0.1 s). Beyond 80 m a follower goes only where it would brake
    harder than a conflict: a city road's 23 m/s car 85 m behind an ego at 5 m/s (about 3 m/s²) stays."""
    from stage_sumo.sim.scenario import IdmSpec
    from stage_sumo.sim.world import SPAWN_FAR_CHECK_M, spawn_blockers

    motorway = _vehicle_behind(81.0, 0.0, 4.5, speed=34.2)
    city = _vehicle_behind(85.0, 0.0, 4.5, speed=23.0)
    far = _vehicle_behind(SPAWN_FAR_CHECK_M + 1.0, 0.0, 4.5, speed=40.0)
    assert spawn_blockers(100.0, 20.0, 0.0, 6.1, 4.5, [motorway], IdmSpec()) == []  # without a conflict limit: 80 m
    assert spawn_blockers(100.0, 20.0, 0.0, 6.1, 4.5, [motorway], IdmSpec(), 6.0) == ["v"]
    assert spawn_blockers(100.0, 20.0, 0.0, 5.0, 4.5, [city, far], IdmSpec(), 6.0) == []


def test_a_follower_whose_idm_would_brake_hard_is_a_spawn_blocker_too():
    """Seed 210004 of the left turn: a car 15.5 m behind the ego's rear at 14.6 m/s, the ego appearing at 9 m/s.
    Keeping 5 m takes only 1.5 m/s² of braking, but SUMO's IDM brakes at 9 m/s² there: with the traffic's IDM
    it is a blocker; a car as close at the ego's own speed is not."""
    from stage_sumo.sim.scenario import IdmSpec
    from stage_sumo.sim.world import spawn_blockers

    fast = _vehicle_behind(15.5, 0.0, 4.5, speed=14.6)
    level = _vehicle_behind(15.5, 0.0, 4.5, speed=9.0)
    assert spawn_blockers(100.0, 20.0, 0.0, 9.0, 4.5, [fast]) == []  # the kinematic rule alone lets it stay
    assert spawn_blockers(100.0, 20.0, 0.0, 9.0, 4.5, [fast], IdmSpec()) == ["v"]
    assert spawn_blockers(100.0, 20.0, 0.0, 9.0, 4.5, [level], IdmSpec()) == []
    with World("left_turn") as world:
        world.reset(seed=210004)
        for _ in range(5):
            state = world.step(Action(0.0, 0.3, 0.0))
            assert state.safety.conflict is None and state.safety.max_decel_caused < 4.5


def test_warm_up_runs_the_traffic_for_exactly_its_seconds():
    import dataclasses

    from stage_sumo.sim.scenario import load_scenario

    scenario = load_scenario("straight")
    for warmup in (1.0, 0.0):
        timed = dataclasses.replace(scenario, traffic=dataclasses.replace(scenario.traffic, warmup_s=warmup))
        with World(timed) as world:
            world.reset(seed=3)
            # warm-up, then one step that inserts the ego and one that places it
            assert world.sumo.simulation.getTime() == pytest.approx(timed.traffic.begin_s + warmup + 0.2)


def test_sumo_holds_the_ego_at_its_exact_lateral_position():
    """keepRoute=3: SUMO keeps the ego where the bicycle model is, off the lane centre too (keepRoute=1 would
    snap it to the centre, and foes would react to a car that is not there)."""
    with empty_world("straight") as world:
        world.reset(seed=2)
        state = _drive(world, Action(0.2, 0.3, 0.0), 10)[-1]  # drifting across into the left lane
        assert abs(state.lane_offset) > 1.0, state.lane_offset  # the set-up: well off any lane centre
        fx, fy = world.sumo.vehicle.getPosition("ego")  # the front bumper
        half = world.params.length_m / 2
        assert math.hypot(fx - (world.ego.x + half * math.cos(world.ego.heading)),
                          fy - (world.ego.y + half * math.sin(world.ego.heading))) < 0.05
        assert world.sumo.vehicle.getLaneID("ego") == state.lane_id == "A2B_1" and state.lane_index == 1


def test_each_state_reports_time_lane_edges_and_the_lane_speed_limit():
    with empty_world("left_turn") as world:
        state = world.reset(seed=4)
        follower = RouteFollower(world, target_speed=6.0)
        internal = 0
        while not state.done:
            state = world.step(follower.action())
            assert state.t == pytest.approx(state.step * world.config.step_length_s)
            assert type(state.safety).__name__ == "SafetyStep" and type(state.signal).__name__ == "SignalStep"
            match = world.roadmap.match_lane(state.ego.x, state.ego.y, state.ego.heading)
            assert state.speed_limit == match.lane.speed_limit
            if match.lane.internal:  # inside the junction: the edges are the lane's own
                internal += 1
                assert state.dist_left_edge == pytest.approx(max(match.lane.width / 2 - match.lateral, 0.0))
                assert state.dist_right_edge == pytest.approx(max(match.lane.width / 2 + match.lateral, 0.0))
        assert state.outcome == "completed" and internal > 5
    with empty_world("straight") as world:  # a 60 km/h road: not the 50 km/h a lost lane falls back to
        world.reset(seed=1)
        state = world.step(Action(0.0, 0.2, 0.0))
        assert state.speed_limit == pytest.approx(16.67)


def test_driving_onto_an_edge_off_the_route_ends_the_episode_off_route():
    with empty_world("left_turn") as world:
        state = world.reset(seed=1)
        while not state.done:  # straight on through the junction where the route turns left
            throttle = 0.4 if state.ego.speed < 8.0 else 0.0
            steer = -0.8 * state.heading_error - 0.3 * state.lane_offset if not state.lane_id.startswith(":") else 0.0
            state = world.step(Action(float(np.clip(steer, -1, 1)), throttle, 0.0))
        assert state.outcome == "off_route", state.outcome
        assert not state.lane_id.startswith(":") and state.lane_id.split("_")[0] not in world.roadmap.route_edges


def test_sumo_refusing_to_start_or_reload_is_a_user_error_naming_the_scenario_and_files():
    from stage_sumo.sim.world import WorldConfig

    bad = WorldConfig(sumo_extra_args=("--no-such-option", "1"))
    for started_before in (False, True):  # libsumo.start, then libsumo.load of a world already running
        world = World("straight")
        if started_before:
            world.reset(seed=1)
        world.config = bad
        with pytest.raises(UserError) as caught:
            world.reset(seed=2)
        message = str(caught.value)
        assert message.startswith(f"SUMO could not load scenario 'straight' ({world.net_file}): Could not parse")
        assert "\n" not in message
        world.close()
    with World("straight") as world:  # and SUMO works again afterwards
        assert world.reset(seed=1).outcome is None


def test_first_line_of_an_error_or_its_type_when_it_says_nothing():
    from stage_sumo.sim.world import _first_line

    assert _first_line(RuntimeError("  SUMO said this\nand more\n")) == "SUMO said this"
    assert _first_line(KeyError()) == "KeyError" and _first_line(ValueError("   ")) == "ValueError"


def test_spawn_blockers_at_their_exact_boundaries():
    from stage_sumo.sim.world import SPAWN_CLEAR_M, SPAWN_MIN_GAP_M, spawn_blockers

    # exactly SPAWN_CLEAR_M ahead of the spawn point is clear of it (the rule is "closer than")
    assert spawn_blockers(100.0, 20.0, 0.0, 8.0, 4.5, [("v", 100.0 + SPAWN_CLEAR_M, 20.0, 90.0, 0.0)]) == []
    # a 24 m ego: a follower whose front is 0.5 m behind its rear is outside the clear radius, inside the gap
    vehicle = _vehicle_behind(0.5, 0.0, 24.0, speed=0.0)
    assert math.hypot(vehicle[1] - 100.0, vehicle[2] - 20.0) >= SPAWN_CLEAR_M
    assert spawn_blockers(100.0, 20.0, 0.0, 8.0, 24.0, [vehicle]) == ["v"]
    # closing only 1 m/s but with 0.2 m of room: it would need 2.5 m/s^2, it goes
    vehicle = _vehicle_behind(SPAWN_MIN_GAP_M + 0.2, 0.0, 16.0, speed=9.0)
    assert spawn_blockers(100.0, 20.0, 0.0, 8.0, 16.0, [vehicle]) == ["v"]
    # closing 4 m/s with room 4 m needs exactly 2 m/s^2: allowed ("more than" the limit goes), exact in binary
    vehicle = _vehicle_behind(SPAWN_MIN_GAP_M + 4.0, 0.0, 16.0, speed=12.0)
    assert spawn_blockers(100.0, 20.0, 0.0, 8.0, 16.0, [vehicle]) == []


def test_traffic_snapshots_carry_sumo_lanes_and_subset_by_mask_or_index():
    with World("straight") as world:
        world.reset(seed=3)
        state = world.step(Action(0.0, 0.3, 0.0))
        traffic = state.traffic
        assert len(traffic) >= 2
        assert traffic.lane_ids == [world.sumo.vehicle.getLaneID(v) for v in traffic.ids] and all(traffic.lane_ids)
    mask = np.zeros(len(traffic), dtype=bool)
    mask[[0, len(traffic) - 1]] = True
    for index in (mask, np.array([0, len(traffic) - 1])):
        part = traffic.subset(index)
        assert part.ids == [traffic.ids[0], traffic.ids[-1]]
        assert part.lane_ids == [traffic.lane_ids[0], traffic.lane_ids[-1]]
        assert part.x.tolist() == [traffic.x[0], traffic.x[-1]] and part.accel.shape == (2,)


def test_reset_places_the_slow_leaders_on_their_lanes_ahead_of_the_ego():
    from stage_sumo.sim.traffic import plan_traffic

    with World("straight") as world:
        scenario = world.scenario
        plan = plan_traffic(scenario, 7)
        assert plan.leaders, "the straight plans slow leaders"
        state = world.reset(seed=7)
        assert state.action == Action() and list(world.history) == [state]
        veh = world.sumo.vehicle
        ego_pos = veh.getLanePosition("ego")  # front bumpers, lane positions from the same edge start
        for leader in plan.leaders:  # they keep their lane: they are the reason to overtake
            assert veh.getLaneIndex(leader.id) == leader.lane and veh.getLaneChangeMode(leader.id) == 0
            ahead = leader.pos_m - scenario.ego.length_m / 2
            assert veh.getLanePosition(leader.id) - ego_pos == pytest.approx(ahead, abs=3.0)


def test_planned_vehicles_depart_when_and_as_fast_as_the_plan_says():
    import dataclasses

    from stage_sumo.sim.scenario import load_scenario
    from stage_sumo.sim.traffic import plan_traffic
    from stage_sumo.sim.world import WorldConfig

    scenario = load_scenario("left_turn")
    flows = tuple(dataclasses.replace(f, depart_speed_mps=6.0) if f.id == "ego_road" else f
                  for f in scenario.traffic.flows)
    scenario = dataclasses.replace(scenario, traffic=dataclasses.replace(scenario.traffic, warmup_s=0.0, flows=flows))
    planned = {pv.id: pv for pv in plan_traffic(scenario, 7).vehicles if pv.depart_s < 19.0}
    departed = {}
    with World(scenario, config=WorldConfig(conflict_ends_episode=False)) as world:
        world.reset(seed=7)
        veh = world.sumo.vehicle
        for _ in range(200):  # the ego waits at its spawn point
            if world.step(Action(0.0, 0.0, 1.0)).done:
                break
            for vid in veh.getIDList():
                if vid in planned and vid not in departed:
                    departed[vid] = (veh.getDeparture(vid), veh.getSpeed(vid))
    assert len(departed) >= 5 and any(v.startswith("ego_road") for v in departed)
    for vid, (time_s, speed) in departed.items():
        assert time_s >= scenario.traffic.begin_s + planned[vid].depart_s - 1e-6, vid  # not before its time
        if vid.startswith("ego_road"):  # its flow's departure speed, never faster (a slower driver: slower)
            assert speed <= 6.0 * min(planned[vid].speed_factor, 1.0) + 0.4, (vid, speed)
    others = [speed for vid, (_, speed) in departed.items() if not vid.startswith("ego_road")]
    assert np.median(others) > 8.0  # the others depart at the lane's safe speed, not from a stop


def test_an_episode_that_runs_out_of_time_ends_in_timeout():
    import dataclasses

    from stage_sumo.sim.scenario import load_scenario

    scenario = load_scenario("straight")
    with World(dataclasses.replace(scenario, episode_length_s=1.5)) as world:
        world.reset(seed=1)
        states = _drive(world, Action(0.0, 0.0, 1.0), 15)
        assert [s.outcome for s in states[1:]] == [None] * 14 + ["timeout"] and states[-1].step == world.max_steps == 15


def test_a_closed_world_starts_sumo_again_on_the_next_reset():
    world = World("straight")
    world.reset(seed=1)
    world.close()
    assert world.reset(seed=2).outcome is None and world.step(Action(0.0, 0.2, 0.0)).outcome is None
    world.close()
