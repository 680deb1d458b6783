"""The scripted driver on real SUMO: behaviour ordered by aggressiveness, gap acceptance, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from collect_fixtures import PRESETS, SCENARIOS, ladder_scenario, mean_metric, preset_runs, run_gap_ladder
from stage_sumo.drivers.scripted import ScriptedDriver
from stage_sumo.drivers.style import PRESET_AGGRESSIVENESS, style_for
from stage_sumo.sim.world import World


def test_style_parameters_move_with_aggressiveness():
    lo, hi = style_for(0.0), style_for(1.0)
    bolder = ("desired_speed_factor", "max_accel_mps2", "comfortable_decel_mps2", "lateral_accel_mps2",
              "approach_speed_mps", "lane_change_gain")
    cautious = ("time_headway_s", "min_gap_m", "critical_gap_s", "post_encroachment_s", "patience_s",
                "overtake_speed_gain", "overtake_patience_s", "lane_change_rear_headway_s", "return_gap_m")
    for name in bolder:
        assert getattr(lo, name) < getattr(hi, name), name
    for name in cautious:
        assert getattr(lo, name) > getattr(hi, name), name


def test_style_jitter_is_per_seed_and_wide_turns_rise():
    a = style_for(0.5, np.random.default_rng(1))
    b = style_for(0.5, np.random.default_rng(2))
    assert a != b and a == style_for(0.5, np.random.default_rng(1))
    share = {x: np.mean([style_for(x, np.random.default_rng(s)).wide_turn for s in range(400)]) for x in (0.15, 0.5, 0.85)}
    assert share[0.15] < share[0.5] < share[0.85]
    with pytest.raises(ValueError):
        style_for(float("nan"))


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_mean_speed_and_throttle_rise_with_aggressiveness(scenario):
    runs = preset_runs(scenario)
    speed = [mean_metric(runs[p], "mean_speed_mps") for p in PRESETS]
    throttle = [mean_metric(runs[p], "mean_throttle") for p in PRESETS]
    assert speed[0] < speed[1] < speed[2], speed
    assert throttle[0] < throttle[1] < throttle[2], throttle


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_presets_are_competent_on_the_ordering_seeds(scenario):
    for preset, episodes in preset_runs(scenario).items():
        outcomes = [e.outcome for e in episodes]
        assert "collision" not in outcomes and "off_road" not in outcomes, (preset, outcomes)
        assert outcomes.count("completed") >= len(outcomes) - 1, (preset, outcomes)


def test_straight_overtakes_rise_with_aggressiveness():
    runs = preset_runs("straight")
    overtakes = [mean_metric(runs[p], "overtakes") for p in PRESETS]
    lane_changes = [mean_metric(runs[p], "lane_changes") for p in PRESETS]
    assert overtakes[0] < overtakes[1] < overtakes[2], overtakes
    assert lane_changes[0] < lane_changes[1] < lane_changes[2], lane_changes


def test_right_turn_wide_turns_rise_with_aggressiveness():
    runs = preset_runs("right_turn")
    wide = [np.mean([e.metrics["exit_lane"] == "C2E_1" for e in runs[p]]) for p in PRESETS]
    assert wide[0] <= wide[1] <= wide[2] and wide[0] < wide[2], wide


def test_left_turn_entry_in_traffic_is_bolder_with_aggressiveness():
    """In random traffic: a bolder driver waits less and enters the conflict area faster.

    The accepted gap (issue 10: priority vehicles' time to arrival when the ego enters the conflict area)
    is mostly "nobody coming" on six random seeds; its ordering is checked on the gap ladder below.
    """
    runs = preset_runs("left_turn")
    entry = [mean_metric(runs[p], "entry_speed") for p in PRESETS]
    waits = [mean_metric(runs[p], "wait_s") for p in PRESETS]
    assert entry[0] < entry[1] < entry[2] and waits[0] > waits[2], (entry, waits)


def test_left_turn_accepted_gap_shrinks_on_a_gap_ladder():
    """Oncoming cars with growing gaps: each preset takes a smaller gap than the more cautious one."""
    results = {}
    with World(ladder_scenario()) as world:
        for preset in PRESETS:
            results[preset] = [run_gap_ladder(world, ScriptedDriver(preset), seed) for seed in (1, 2)]
    for preset, runs in results.items():
        assert all(r["outcome"] == "completed" for r in runs), (preset, runs)
    taken = [np.mean([r["headway_taken_s"] for r in results[p]]) for p in PRESETS]
    measured = [np.mean([r["accepted_gap_s"] for r in results[p]]) for p in PRESETS]
    assert taken[0] > taken[1] > taken[2], taken
    assert measured[0] > measured[1] > measured[2], measured


def _enter_between_two_oncoming_cars(view_m: float, headway_s: float = 8.0) -> dict:
    """A conservative driver at the empty left turn; two oncoming cars at full speed, `headway_s` apart, the
    first one stops it at the line. Returns the world's junction report."""
    from stage_sumo.drivers.scripted import ScriptedDriverConfig
    from stage_sumo.sim.world import WorldConfig

    with World(ladder_scenario(), config=WorldConfig(context_range_m=view_m)) as world:
        driver = ScriptedDriver("conservative", config=ScriptedDriverConfig(perception_range_m=view_m))
        state = world.reset(1)
        driver.reset(world, 1)
        added: list[float] = []
        while not state.done:
            if (not added and state.progress_m > 40.0) or (len(added) == 1 and state.t >= added[0] + headway_s - 1e-6):
                # 130 m before the junction, at full speed (the ladder's insertion point).
                world.sumo.vehicle.add(f"oncoming_{len(added)}", "route_oncoming", typeID="idm", depart="now",
                                       departSpeed="max", departPos="60", departLane="0")
                added.append(state.t)
            state = world.step(driver.act(world))
        assert state.outcome == "completed" and len(added) == 2
        return world.safety.report()


def test_a_cautious_driver_sees_the_gap_it_needs_before_taking_it():
    """The second car is 110 m out when the first has passed: beyond a 100 m view. Seeing 150 m (the world's
    and the driver's default), the conservative driver waits for it too, as its 7 s critical gap says; with
    the old 100 m view it entered in front of it, 5 s away when the ego reached the conflict area."""
    report = _enter_between_two_oncoming_cars(view_m=150.0)
    assert report["stopped_before_junction"] and report["accepted_gap_s"] >= 7.0, report
    short_view = _enter_between_two_oncoming_cars(view_m=100.0)
    assert short_view["accepted_gap_s"] < 6.0, short_view


def test_same_seed_same_driving_other_seed_other_driving():
    def actions(seed):
        with World("right_turn") as world:
            driver = ScriptedDriver("mixed")
            state = world.reset(seed)
            driver.reset(world, seed)
            out = []
            for _ in range(60):
                a = driver.act(world)
                out.append((a.steer, a.throttle, a.brake))
                state = world.step(a)
                if state.done:
                    break
            return np.array(out), driver.aggressiveness

    a1, agg1 = actions(5)
    a2, agg2 = actions(5)
    a3, agg3 = actions(6)
    assert np.array_equal(a1, a2) and agg1 == agg2
    assert agg1 != agg3 and not np.array_equal(a1[: len(a3)], a3[: len(a1)])
    assert 0.0 <= agg1 <= 1.0


def test_driver_validates_its_name_and_aggressiveness():
    with pytest.raises(ValueError):
        ScriptedDriver("reckless")
    with pytest.raises(ValueError):
        ScriptedDriver("normal", aggressiveness=1.5)
    assert ScriptedDriver("aggressive").aggressiveness == PRESET_AGGRESSIVENESS["aggressive"]
    assert math.isnan(ScriptedDriver("mixed").aggressiveness)


def test_an_overtake_waits_for_the_follower_still_on_the_lane_before():
    """Issue 12, a generated `straight` map (seed 28484): the aggressive driver started an overtake just past
    the joint of the two road sections, while a faster car came up in the target lane still on the first
    section. Its rear-gap check saw only the target lane's own edge (no follower at all) and read SUMO's IDM
    as IDM+ (without the free-road term a car at its desired speed brakes by), and the car had to brake at
    6.6 m/s², a conflict. The check now sees the feeding lane and brakes as the traffic does."""
    from stage_sumo.scenarios.resolve import resolve_scenario
    from stage_sumo.sim.world import WorldConfig

    seed = 28484
    scenario = resolve_scenario("straight:random").scenario(seed)
    driver = ScriptedDriver("aggressive")
    with World(scenario, config=WorldConfig(conflict_ends_episode=False)) as world:
        state = world.reset(seed)
        driver.reset(world, seed)
        while not state.done:
            state = world.step(driver.act(world))
        report = world.safety.report()
    assert state.outcome == "completed", state.outcome
    assert driver.lane_changes >= 2  # it still overtakes...
    assert report["conflicts"] == 0 and report["max_decel_caused"] < 4.5, report  # ...without forcing anyone to brake


def _write_straight_road(folder, name: str, description: str, edge_xml: str, length_m: float, ego_lane: int,
                         depart_speed_mps: float, slow_leader: str) -> str:
    """A one-edge road A2B of `length_m` (`edge_xml`: its <edge> element) as a scenario folder: the ego departs at
    40 m on `ego_lane` and must reach 40 m before the end; `slow_leader` is the scenario's slow_leaders entry."""
    (folder / "road.nod.xml").write_text(f"""<nodes>
    <node id="A" x="0.0" y="0.0" type="dead_end"/>
    <node id="B" x="{length_m:.1f}" y="0.0" type="dead_end"/>
</nodes>
""")
    (folder / "road.edg.xml").write_text(f"<edges>\n{edge_xml}\n</edges>\n")
    (folder / "scenario.yaml").write_text(f"""name: {name}
description: {description}
network:
  sources: [road.nod.xml, road.edg.xml]
episode_length_s: 70.0
ego:
  route: [A2B]
  depart_pos_m: 40.0
  depart_lane: {ego_lane}
  depart_speed_mps: [{depart_speed_mps:.1f}, {depart_speed_mps:.1f}]
  goal_pos_m: {length_m - 40.0:.1f}
traffic:
  warmup_s: 0.0
  flows: []
  slow_leaders: [{slow_leader}]
""")
    return str(folder)


SIDEWALK_EDGE = """    <edge id="A2B" from="A" to="B" priority="1" numLanes="3" speed="13.89">
        <lane index="0" allow="pedestrian" width="2.0"/>
    </edge>"""


def test_overtakes_and_returns_on_a_road_whose_lane_0_is_a_sidewalk(tmp_path):
    """Car lanes 1 and 2 beside a sidewalk lane 0 (as netconvert builds real streets): the lane beside the
    ego is found among the car lanes, not by SUMO index. Taking `lanes[index + 1]` the driver, on lane 1
    behind a slow car, saw no lane to its left (1 + 1 is not below two car lanes) and never overtook."""
    road = _write_straight_road(tmp_path, "sidewalk_road", "a straight road with a sidewalk lane 0 and two car lanes (tests)",
                                SIDEWALK_EDGE, 600.0, ego_lane=1, depart_speed_mps=10.0,
                                slow_leader="{lane: 1, ahead_m: [40.0, 40.0], speed_factor: [0.35, 0.35]}")
    driver = ScriptedDriver("aggressive")
    with World(road) as world:
        state = world.reset(5)
        rm = world.roadmap
        one, two = rm.lanes["A2B_1"], rm.lanes["A2B_2"]
        assert rm.neighbour_lane(one, +1) is two and rm.neighbour_lane(two, -1) is one
        assert rm.neighbour_lane(one, -1) is None and rm.neighbour_lane(two, +1) is None  # the sidewalk is no lane
        driver.reset(world, 5)
        lanes = [state.lane_id]
        while not state.done:
            state = world.step(driver.act(world))
            lanes.append(state.lane_id)
    assert state.outcome == "completed", state.outcome
    assert "A2B_0" not in lanes  # never onto the sidewalk
    first_left = lanes.index("A2B_2")  # it overtook on the car lane beside it...
    assert "A2B_1" in lanes[first_left:]  # ...and moved back
    assert driver.lane_changes == 2


def _leaning_run(tmp_path, lean_m: float) -> tuple[list[str], float]:
    """The aggressive driver behind a slow car with a patience it never reaches; the first steps steer it
    `lean_m` left of its lane's centre, then it drives alone for 6 s. Returns (lanes driven, lean at the end)."""
    import dataclasses

    from stage_sumo.sim.ego import Action

    tmp_path.mkdir()
    road = _write_straight_road(tmp_path, "two_lane_road", "a straight two-lane road with a slow car ahead of the ego (tests)",
                                '    <edge id="A2B" from="A" to="B" priority="1" numLanes="2" speed="16.67"/>', 800.0,
                                ego_lane=0, depart_speed_mps=12.0,
                                slow_leader="{lane: 0, ahead_m: [60.0, 60.0], speed_factor: [0.4, 0.4]}")
    driver = ScriptedDriver("aggressive")
    with World(road) as world:
        state = world.reset(3)
        driver.reset(world, 3)
        driver.style = dataclasses.replace(driver.style, overtake_patience_s=1e9)
        lanes = [state.lane_id]
        for _ in range(100):  # the drift: the driver's own action with a bias to the left
            if driver._leaning_left(world) >= lean_m:
                break
            a = driver.act(world)
            state = world.step(Action(a.steer + 0.1, a.throttle, a.brake))
            lanes.append(state.lane_id)
        assert driver._leaning_left(world) >= lean_m  # the bias did move it left
        for _ in range(60):
            state = world.step(driver.act(world))
            lanes.append(state.lane_id)
        return lanes, driver._leaning_left(world)


def test_a_car_already_pulling_out_is_taken_over_not_steered_back(tmp_path):
    """DAgger (issue 11): the policy drifts toward the passing lane behind a slow leader; the shadow expert's
    label must follow that state. Beyond `lane_change_lean_m` the patience counts as spent and the driver
    finishes the overtake (the lane is free); a smaller drift, lane keeping's own size, is steered back."""
    lanes, _ = _leaning_run(tmp_path / "far", ScriptedDriver("aggressive").config.lane_change_lean_m + 0.1)
    assert "A2B_1" in lanes, "leaning past lane_change_lean_m, it should have gone over"
    lanes, lean = _leaning_run(tmp_path / "near", 0.2)
    assert "A2B_1" not in lanes and abs(lean) < 0.15, (set(lanes), lean)
