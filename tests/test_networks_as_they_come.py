"""Networks as they come: a ready `.net.xml` with its own signal program and route file, lanes by vehicle class,
and one-line errors for bad network input (real netconvert and SUMO runs, few steps)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sumolib

from core_helpers import RouteFollower
from network_fixtures import CITY_YAML, LANE_WIDTH_M, city_scenario, net_signal_program, netconvert
from stage_sumo.errors import UserError
from stage_sumo.files import TEMP_MARK
from stage_sumo.sim.ego import Action
from stage_sumo.sim.netfiles import signal_programs
from stage_sumo.sim.roadmap import DRIVABLE_BIT
from stage_sumo.sim.scenario import load_scenario
from stage_sumo.sim.world import World


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("STAGE_SUMO_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.fixture(scope="module")
def city_template(tmp_path_factory) -> Path:
    return city_scenario(tmp_path_factory.mktemp("city") / "city")


@pytest.fixture
def city(tmp_path, city_template) -> Path:
    import shutil

    return Path(shutil.copytree(city_template, tmp_path / "city"))


def test_net_file_runs_as_it_is_with_its_signal_programs_lane_widths_and_types(city, cache):
    import libsumo

    scenario = load_scenario(city)
    with World(scenario) as world:
        assert world.net_file == city / "city.net.xml"   # used directly ...
        assert not list(cache.rglob("*.net.xml"))           # ... never rebuilt through plain XML
        world.reset(3)
        tl_id, net_phases = net_signal_program(city / "city.net.xml")
        own = signal_programs(city / "city.tll.xml")[(tl_id, "own")]
        loaded = {logic.programID: [p.state for p in logic.phases] for logic in libsumo.trafficlight.getAllProgramLogics(tl_id)}
        assert loaded["0"] == [state for _, state in net_phases]   # the network's own program, unchanged
        assert loaded["own"] == own                                   # and the one of the additional file ...
        assert libsumo.trafficlight.getProgram(tl_id) == "own"        # ... which runs
        # the reset drew a phase offset (signals.random_offset): the running state is the file's current phase
        phase = libsumo.trafficlight.getPhase(tl_id)
        assert libsumo.trafficlight.getRedYellowGreenState(tl_id) == own[phase]
        widths = {round(lane.width, 3) for lane in world.roadmap.lanes.values() if not lane.internal}
        assert widths == {LANE_WIDTH_M}
        assert {world.roadmap.net.getEdge(e).getType() for e in scenario.ego.route} == {"city_street"}
        seen = set()
        for _ in range(60):  # the route file's flows drive, with its own vehicle type
            state = world.step(Action(0.0, 0.2, 0.0))
            seen.update(v for v in libsumo.vehicle.getIDList() if v.startswith("f"))
        assert seen and {libsumo.vehicle.getTypeID(v) for v in libsumo.vehicle.getIDList() if v in seen} == {"city_car"}
        assert state.outcome is None and state.lane_id.startswith("W2C_")


def test_route_file_traffic_scales_with_the_drawn_density(city, cache):
    """The episode's density draw multiplies the route file's traffic (SUMO's --scale), as it does the flows."""
    import libsumo

    text = CITY_YAML.replace("warmup_s: 5.0", "warmup_s: 60.0\n  density_range: [0.2, 0.2]")
    (city / "scenario.yaml").write_text(text)
    counts = []
    for yaml_text in (text, CITY_YAML.replace("warmup_s: 5.0", "warmup_s: 60.0\n  density_range: [2.0, 2.0]")):
        (city / "scenario.yaml").write_text(yaml_text)
        with World(load_scenario(city)) as world:
            world.reset(0)
            counts.append(libsumo.simulation.getDepartedNumber() + len(libsumo.vehicle.getIDList()))
    assert counts[0] * 3 < counts[1]


def test_plain_sources_may_bring_a_signal_program(tmp_path, cache):
    """A plain `.tll.xml` source goes to netconvert (--tllogic-files): the built network runs that program."""
    net = city_scenario(tmp_path / "src") / "city.net.xml"
    folder = tmp_path / "plain"
    folder.mkdir()
    netconvert(["-s", str(net), "--plain-output-prefix", str(folder / "city"), "--no-warnings", "true"], cwd=folder)
    tll = folder / "city.tll.xml"
    text = tll.read_text()
    tl_id, phases = net_signal_program(net)
    first = phases[0][1]
    edited = text.replace(f'state="{first}"', f'state="{first.replace("g", "r")}"', 1)
    assert edited != text
    tll.write_text(edited)
    (folder / "scenario.yaml").write_text(CITY_YAML.replace(
        "  net_file: city.net.xml\n  additional_files: [city.tll.xml]\n",
        "  sources: [city.nod.xml, city.edg.xml, city.con.xml, city.typ.xml, city.tll.xml]\n").replace(
        "  route_files: [city.rou.xml]\n", ""))
    with World(load_scenario(folder)) as world:
        built = signal_programs(world.net_file)
        assert built[(tl_id, "0")][0] == first.replace("g", "r")


def test_sumo_refusing_a_network_as_it_comes_names_every_file_it_was_given(city, cache):
    from stage_sumo.sim.world import WorldConfig

    scenario = load_scenario(city)
    with pytest.raises(UserError) as caught:
        World(scenario, config=WorldConfig(sumo_extra_args=("--no-such-option", "1"))).reset(1)
    files = ", ".join(str(f) for f in (city / "city.net.xml", *scenario.additional_files, *scenario.route_files))
    assert str(caught.value).startswith(f"SUMO could not load scenario '{scenario.name}' ({files}): ")
    assert scenario.additional_files and scenario.route_files


def test_only_car_lanes_are_road(city, cache):
    with World(load_scenario(city)) as world:
        rm = world.roadmap
        net = rm.net
        sidewalk = net.getEdge("W2C").getLane(0)
        assert not sidewalk.allows("passenger") and sidewalk.getID() not in rm.lanes
        assert [lane.id for lane in rm.lanes_of_edge("W2C")] == ["W2C_1", "W2C_2"]
        # The sidewalk's centre is not drivable, the car lanes' are (along the whole arm).
        for lane_id, drivable in (("W2C_0", False), ("W2C_1", True), ("W2C_2", True)):
            shape = np.array(net.getLane(lane_id).getShape())
            xs = np.linspace(shape[0, 0] + 5, shape[-1, 0] - 5, 40)
            bits = rm.raster.lookup(xs, np.full_like(xs, shape[0, 1]))
            assert bool(((bits & DRIVABLE_BIT) > 0).all()) is drivable, lane_id
        # Sidewalk corners inside the junction are not road either.
        corners = [np.array(lane.getShape()) for e in net.getEdges(withInternal=True)
                   if e.getFunction() == "walkingarea" and e.getID().startswith(":C_") for lane in e.getLanes()]
        assert len(corners) == 4
        for shape in corners:
            assert _inside(shape.mean(axis=0), np.array(net.getNode("C").getShape()))  # in the junction's shape
            x, y = shape.mean(axis=0)
            assert not rm.on_drivable(float(x), float(y))
        # The distance to the road's right border stops at the car lanes: 1.6 m on the rightmost one.
        state = world.reset(0)
        assert state.lane_id == "W2C_1" and state.dist_right_edge == pytest.approx(LANE_WIDTH_M / 2, abs=0.05)
        assert state.dist_left_edge == pytest.approx(1.5 * LANE_WIDTH_M, abs=0.05)


@pytest.mark.parametrize("edit, key, words", [
    (("depart_lane: 1", "depart_lane: 0"), "ego.depart_lane", "lane 0 of edge 'W2C' does not allow passenger cars"),
    (("depart_lane: 1", "depart_lane: 7"), "ego.depart_lane", "edge 'W2C' has lanes 0..2, got 7"),
    (("depart_pos_m: 120.0", "depart_pos_m: 480.0"), "ego.depart_pos_m", "480 m is not on edge 'W2C'"),
    (("route: [W2C, C2E]", "route: [W2C, X9]"), "ego.route", "edge 'X9' is not in the network city.net.xml"),
    (("flows: []", "flows: [{route: [N2C, C2S], vehicles_per_hour: 60, lane: 0}]"), "traffic.flows[0].lane",
     "does not allow passenger cars"),
])
def test_bad_lane_position_or_route_is_one_line_naming_the_key(city, cache, edit, key, words):
    (city / "scenario.yaml").write_text(CITY_YAML.replace(*edit))
    with pytest.raises(UserError) as err:
        World(load_scenario(city))
    message = str(err.value)
    assert "\n" not in message and f"{city / 'scenario.yaml'}:{key}" in message and words in message, message


def _inside(point: np.ndarray, polygon: np.ndarray) -> bool:
    """Even-odd rule."""
    x, y = point
    inside = False
    for (x0, y0), (x1, y1) in zip(polygon, np.roll(polygon, -1, axis=0)):
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


def _cli(*args: str, cache: Path) -> subprocess.CompletedProcess:
    import os

    env = dict(os.environ, STAGE_SUMO_CACHE=str(cache))
    return subprocess.run([sys.executable, "-m", "stage_sumo.cli", *args], capture_output=True, text=True, env=env)


@pytest.mark.parametrize("breakage, culprit", [
    ("unloadable_net", "city.net.xml: not a network SUMO can load"),
    ("route_file_edge", "city.rou.xml: flow 'f1' (from) uses edge 'NOWHERE', which is not in the network city.net.xml"),
    ("route_file_xml", "city.rou.xml: not valid XML"),
    ("missing_route_file", "traffic.route_files: file"),
    ("plain_source", "netconvert_options: only for 'sources'"),
])
def test_bad_network_files_are_one_line_naming_file_and_key(city, tmp_path, breakage, culprit):
    cache = tmp_path / "cli-cache"
    if breakage == "unloadable_net":
        (city / "city.net.xml").write_text("<net><edge id='a' from='x'")
    elif breakage == "route_file_edge":
        text = (city / "city.rou.xml").read_text()
        (city / "city.rou.xml").write_text(text.replace('from="E2C"', 'from="NOWHERE"'))
    elif breakage == "route_file_xml":
        (city / "city.rou.xml").write_text("<routes><flow id='f0'>")
    elif breakage == "missing_route_file":
        (city / "city.rou.xml").unlink()
    else:
        (city / "scenario.yaml").write_text(CITY_YAML.replace("net_file: city.net.xml", "net_file: city.net.xml\n"
                                                                "  netconvert_options: [--lefthand]"))
    proc = _cli("demo", "--scenario", str(city), "--episodes", "1", cache=cache)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and culprit in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not [p for p in cache.rglob("*") if TEMP_MARK in p.name or p.name.endswith(".net.xml")]


def test_a_net_xml_in_sources_points_to_net_file(city):
    (city / "scenario.yaml").write_text(CITY_YAML.replace("net_file: city.net.xml", "sources: [city.net.xml]"))
    with pytest.raises(UserError, match=r"network.sources: 'city.net.xml' is not a SUMO plain-XML source.*net_file"):
        load_scenario(city)


def test_a_left_hand_network_keeps_its_sides(tmp_path, cache):
    """SUMO numbers a left-hand network's lanes from the left: the lane beside, the road's edges and the overtaking
    side go by position, not index (they were mirrored: the lane-change checks judged the lane on the other side)."""
    folder = city_scenario(tmp_path / "city", tls=False, lefthand=True)
    with World(str(folder)) as world:
        state = world.reset(0)
        rm = world.roadmap
        assert rm.lefthand and state.lane_id == "W2C_1"  # lane 0 is the sidewalk, on the left
        rightmost, leftmost = rm.lanes_of_edge("W2C")
        assert (rightmost.id, leftmost.id) == ("W2C_2", "W2C_1")
        # W2C runs east: the right is south.
        assert rightmost.line.sample([10.0])[0][1] < leftmost.line.sample([10.0])[0][1]
        assert rm.neighbour_lane(leftmost, -1) is rightmost and rm.neighbour_lane(leftmost, +1) is None
        assert state.dist_left_edge == pytest.approx(LANE_WIDTH_M / 2, abs=0.3)
        assert state.dist_right_edge == pytest.approx(1.5 * LANE_WIDTH_M, abs=0.3)


def test_gzip_compressed_network_and_route_files_run_as_they_are(city, cache, tmp_path):
    """SUMO and sumolib read `.net.xml.gz` (the OSM web wizard writes one) and compressed route and additional
    files; so do the scenario files, `discover` and every XML read of ours (the route check, the signal programs,
    the road priorities, left-hand traffic)."""
    import gzip
    import shutil

    import libsumo

    from stage_sumo.scenarios.discover import discover, network_files

    for name in ("city.net.xml", "city.rou.xml", "city.tll.xml"):
        with open(city / name, "rb") as src, gzip.open(city / f"{name}.gz", "wb") as dst:
            shutil.copyfileobj(src, dst)
        (city / name).unlink()
    text = (city / "scenario.yaml").read_text()
    (city / "scenario.yaml").write_text(text.replace("city.net.xml", "city.net.xml.gz")
                                        .replace("city.rou.xml", "city.rou.xml.gz").replace("city.tll.xml", "city.tll.xml.gz"))
    with World(str(city)) as world:
        world.reset(3)
        assert world.net_file == city / "city.net.xml.gz" and not world.roadmap.lefthand
        seen = set()
        for _ in range(60):
            state = world.step(Action(0.0, 0.2, 0.0))
            seen.update(v for v in libsumo.vehicle.getIDList() if v.startswith("f"))
        assert seen and state.outcome is None  # the compressed route file's flows drive
    assert {m.kind for m in discover(network_files(city / "city.net.xml.gz"))} >= {"left_permissive", "right"}


def test_a_route_into_a_road_whose_lowest_connected_lane_is_for_buses_keeps_to_the_car_lanes(tmp_path, cache):
    """The ego's road feeds both lanes of the next one, whose lane 0 is a bus lane (SUMO's tools/game ingolstadt
    network has such a road): the reference path goes into its car lane. It used to pick the lowest connected lane,
    drop it as no road, and end `discover` (or any command) in a StopIteration."""
    folder = tmp_path / "bus"
    folder.mkdir()
    (folder / "bus.nod.xml").write_text('<nodes><node id="a" x="0" y="0"/><node id="b" x="200" y="0"/>'
                                        '<node id="c" x="400" y="0"/></nodes>\n')
    (folder / "bus.edg.xml").write_text('<edges><edge id="A" from="a" to="b" numLanes="1" speed="13.89"/>'
                                        '<edge id="B" from="b" to="c" numLanes="2" speed="13.89">'
                                        '<lane index="0" allow="bus"/></edge></edges>\n')
    (folder / "bus.con.xml").write_text('<connections><connection from="A" to="B" fromLane="0" toLane="0"/>'
                                        '<connection from="A" to="B" fromLane="0" toLane="1"/></connections>\n')
    (folder / "scenario.yaml").write_text("""name: bus_lane
network:
  sources: [bus.nod.xml, bus.edg.xml, bus.con.xml]
episode_length_s: 30.0
ego:
  route: [A, B]
  depart_pos_m: 50.0
  depart_lane: 0
  goal_pos_m: 100.0
traffic:
  warmup_s: 0.0
  flows: []
""")
    with World(str(folder)) as world:
        world.reset(0)
        assert world.roadmap.default_lane_path()[-1] == "B_1"
        for _ in range(5):
            state = world.step(Action(0.0, 0.5, 0.0))
        assert state.outcome is None


REROUTED_NODES = """<nodes>
    <node id="W" x="-200.0" y="0.0" type="dead_end"/>
    <node id="C" x="0.0" y="0.0" type="priority"/>
    <node id="E" x="200.0" y="0.0" type="priority"/>
    <node id="F" x="400.0" y="0.0" type="dead_end"/>
</nodes>
"""
REROUTED_EDGES = """<edges>
    <edge id="W2C" from="W" to="C" numLanes="1" speed="13.89"/>
    <edge id="C2E" from="C" to="E" numLanes="1" speed="13.89"/>
    <edge id="E2F" from="E" to="F" numLanes="1" speed="13.89"/>
</edges>
"""
# As sumo-rl's 4x4loop keeps its traffic circling: every vehicle entering C2E is given a route on beyond it.
REROUTER = """<additional>
    <route id="onwards" edges="C2E E2F"/>
    <rerouter id="rr" edges="C2E">
        <interval begin="0" end="1e9"><routeProbReroute id="onwards"/></interval>
    </rerouter>
    <inductionLoop id="loop" lane="W2C_0" pos="20" period="10" file="out/loop.xml"/>
</additional>
"""


def test_a_rerouter_on_the_ego_route_reroutes_the_traffic_and_not_the_ego(tmp_path, cache):
    """SUMO has no per-vehicle opt-out of a rerouter: on 4x4loop it gave the ego its route while the ego was
    placed by moveToXY, and the next step crashed SUMO (a segmentation fault). The world loads a copy in which
    the rerouter applies to the traffic's types only; what the file writes still lands beside it."""
    folder = tmp_path / "rerouted"
    folder.mkdir()
    (folder / "out").mkdir()
    (folder / "road.nod.xml").write_text(REROUTED_NODES)
    (folder / "road.edg.xml").write_text(REROUTED_EDGES)
    (folder / "rerouter.add.xml").write_text(REROUTER)
    (folder / "cars.rou.xml").write_text(
        '<routes>\n    <vehicle id="car" depart="0" departSpeed="max"><route edges="W2C C2E"/></vehicle>\n</routes>\n')
    (folder / "scenario.yaml").write_text("""name: rerouted
description: a rerouter on the ego's last road (tests)
network:
  sources: [road.nod.xml, road.edg.xml]
  additional_files: [rerouter.add.xml]
episode_length_s: 40.0
ego:
  route: [W2C, C2E]
  depart_pos_m: 150.0
  depart_lane: 0
  depart_speed_mps: [10.0, 10.0]
  goal_pos_m: 190.0
traffic:
  warmup_s: 0.0
  flows: []
  route_files: [cars.rou.xml]
""")
    ego_routes, car_routes = set(), set()
    with World(str(folder)) as world:
        state = world.reset(1)
        driver = RouteFollower(world, target_speed=10.0)
        while not state.done:
            state = world.step(driver.action())
            vehicles = world.sumo.vehicle
            ego_routes.add(vehicles.getRoute("ego"))
            if "car" in vehicles.getIDList():
                car_routes.add(vehicles.getRoute("car"))
    assert state.outcome == "completed", state.outcome
    assert ego_routes == {("W2C", "C2E")}  # its own route throughout
    assert ("C2E", "E2F") in car_routes  # the traffic is rerouted as the network says
    assert (folder / "out" / "loop.xml").is_file()  # the copy's relative output path still points beside the file
