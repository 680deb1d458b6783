"""`stage-sumo scenarios discover` on small networks built here with netconvert: it finds the left turn, the right
turn and the straight, and the scenarios it writes run as they are with `collect` and `drive` (few steps)."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from network_fixtures import build_city_net, write_routes
from stage_sumo.cli import main
from stage_sumo.scenarios.discover import discover, network_files
from stage_sumo.sim.netfiles import read_net


@pytest.fixture(scope="module")
def nets(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("discover")
    return {"signal": build_city_net(root / "signal", tls=True), "priority": build_city_net(root / "priority", tls=False)}


def test_finds_left_right_and_straight_at_signals_and_priority_junctions(nets):
    signal = {(m.kind, m.from_edge, m.to_edge) for m in discover(network_files(nets["signal"]))}
    # netconvert's default program lets the left turns go on a permissive green 'g': unprotected.
    assert ("left_permissive", "W2C", "C2N") in signal
    assert ("right", "W2C", "C2S") in signal and ("straight", "W2C", "C2E") in signal
    movements = discover(network_files(nets["priority"]))
    kinds = {(m.kind, m.from_edge, m.to_edge) for m in movements}
    # A 4-way priority junction of equal roads: lefts yield to oncoming traffic.
    assert ("left_unprotected", "W2C", "C2N") in kinds and ("right", "W2C", "C2S") in kinds
    assert ("straight", "W2C", "C2E") in kinds
    assert all(not m.signalised for m in movements)
    # Ranked, with the kinds taken in turn: an unprotected left turn first, every kind among the first three.
    assert movements[0].kind == "left_unprotected"
    assert {m.kind for m in movements[:3]} == {"left_unprotected", "right", "straight"}
    left = next(m for m in movements if m.kind == "left_unprotected" and m.from_edge == "W2C")
    assert ["E2C", "C2W"] in left.streams  # oncoming traffic crosses it
    assert left.depart_lane == 2  # the left turn leaves from the leftmost car lane (lane 0 is the sidewalk)


def test_an_unregulated_junction_offers_no_movement(tmp_path, capsys):
    # No right of way there (and no foe matrix in the network): a spider network's centre is one; it used to
    # end `discover` in a KeyError from sumolib.
    net = build_city_net(tmp_path / "unregulated", node_type="unregulated")
    assert "C" not in {m.junction for m in discover(network_files(net))}
    out = tmp_path / "maps"
    assert main(["scenarios", "discover", str(net), "--out", str(out)]) != 0
    assert "rules of right of way" in capsys.readouterr().err and not out.exists()


def test_a_light_that_stays_red_for_an_hour_offers_no_movement(nets, tmp_path):
    """A program meant to be switched by hand (SUMO's tools/game `cross`: phases of 10,000 s) made episodes of
    hours; movements whose light stays red longer than MAX_RED_S are left out, the others are kept."""
    from network_fixtures import net_signal_program
    from stage_sumo.scenarios.discover import MAX_RED_S, NetworkFiles

    tl_id, phases = net_signal_program(nets["signal"])
    manual = tmp_path / "manual.add.xml"
    lines = [f'<additional><tlLogic id="{tl_id}" type="static" programID="manual" offset="0">']
    lines += [f'<phase duration="{d * 100 if "G" in state else d}" state="{state}"/>' for d, state in phases]
    manual.write_text("\n".join(lines + ["</tlLogic></additional>", ""]))
    movements = discover(NetworkFiles(nets["signal"], [], [manual]))
    assert not any(m.signalised for m in movements)
    assert all(m.longest_red_s <= MAX_RED_S for m in discover(network_files(nets["signal"])))
    assert any(m.signalised for m in discover(network_files(nets["signal"])))


def test_u_turns_are_no_conflicting_stream(tmp_path):
    # netconvert builds U-turns by default; a flow of U-turners stood across the left turn's path (in a
    # left-hand network every scripted left turn ended in a collision with one).
    net = build_city_net(tmp_path / "turnarounds", tls=False, turnarounds=True)
    movements = discover(network_files(net))
    assert any(c.getDirection().lower() == "t" for c in read_net(net).getNode("C").getConnections())
    left = next(m for m in movements if m.kind == "left_unprotected" and m.from_edge == "W2C")
    assert ["E2C", "C2W"] in left.streams
    assert all(src[0] != dst[-1] for m in movements for src, dst in m.streams)  # W2C -> C2W is a U-turn


def test_written_scenarios_run_with_collect_and_drive(nets, tmp_path, tiny_checkpoint_path, capsys):
    out = tmp_path / "maps"
    assert main(["scenarios", "discover", str(nets["signal"]), "--out", str(out), "--count", "3"]) == 0
    index = json.loads((out / "discovered.json").read_text())["scenarios"]
    assert [s["kind"] for s in index] == ["left_permissive", "right", "straight"]
    assert (out / "city.net.xml").is_file() and len([p for p in out.iterdir() if p.is_dir()]) == 3
    first = yaml.safe_load((out / index[0]["name"] / "scenario.yaml").read_text())
    assert first["network"] == {"net_file": "../city.net.xml"} and first["traffic"]["flows"]
    data = tmp_path / "data"
    assert main(["collect", "--driver", "normal", "--scenario", str(out / index[2]["name"]), "--episodes", "1",
                 "--out", str(data), "--no-progress"]) == 0
    manifest = json.loads((data / "manifest.json").read_text())
    assert manifest["episodes"] and all(e["steps"] > 0 for e in manifest["episodes"])
    report = tmp_path / "drive.json"
    assert main(["drive", "--scenario", str(out / index[1]["name"]), "--checkpoint", str(tiny_checkpoint_path),
                 "--headless", "--episodes", "1", "--report", str(report)]) == 0
    assert json.loads(report.read_text())["episodes"][0]["scenario"] == index[1]["name"]


def test_a_sumocfg_brings_its_route_files_and_begin_time(nets, tmp_path):
    folder = nets["priority"].parent
    write_routes(folder / "city.rou.xml", [["N2C", "C2S"]])
    cfg = folder / "city.sumocfg"
    cfg.write_text('<configuration><input><net-file value="city.net.xml"/><route-files value="city.rou.xml"/>'
                   '</input><time><begin value="3600"/></time></configuration>\n')
    out = tmp_path / "maps"
    assert main(["scenarios", "discover", str(cfg), "--out", str(out), "--count", "1"]) == 0
    (folder_out,) = [p for p in out.iterdir() if p.is_dir()]
    traffic = yaml.safe_load((folder_out / "scenario.yaml").read_text())["traffic"]
    assert traffic["route_files"] == ["../city.rou.xml"] and traffic["begin_s"] == 3600.0 and "flows" not in traffic


def test_a_sumocfg_begin_in_sumo_clock_format(nets, tmp_path, capsys):
    folder = nets["priority"].parent
    cfg = folder / "clock.sumocfg"
    cfg.write_text('<configuration><input><net-file value="city.net.xml"/></input><time><begin value="1:30:00"/>'
                   '</time></configuration>\n')
    assert network_files(cfg).begin_s == 5400.0
    cfg.write_text('<configuration><input><net-file value="city.net.xml"/></input><time><begin value="soon"/>'
                   '</time></configuration>\n')
    assert main(["scenarios", "discover", str(cfg), "--out", str(tmp_path / "maps")]) != 0
    err = capsys.readouterr().err
    assert "begin: 'soon' is not a time" in err and "Traceback" not in err and not (tmp_path / "maps").exists()


def test_bad_net_is_one_line_and_writes_nothing(tmp_path):
    bad = tmp_path / "broken.net.xml"
    bad.write_text("<net><edge")
    out = tmp_path / "maps"
    proc = subprocess.run([sys.executable, "-m", "stage_sumo.cli", "scenarios", "discover", str(bad), "--out", str(out)],
                          capture_output=True, text=True)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "broken.net.xml: not a network SUMO can load" in lines[0]
    assert not out.exists() and not [p for p in tmp_path.iterdir() if ".partial-" in p.name]


def test_a_movement_whose_light_is_never_green_is_left_out_and_a_long_red_lengthens_the_episode(nets, tmp_path):
    """The network's program made to hold W2C -> C2N red in every phase: no episode of that left turn could be
    completed, so `discover` leaves it out (the other movements from W2C stay); the written scenarios last
    `EPISODE_S` plus their longest wait for green. An additional file's program (the one SUMO runs) decides."""
    from stage_sumo.scenarios.discover import EPISODE_S, episode_length_s
    from stage_sumo.sim.netfiles import read_net

    net_xml = nets["signal"].read_text()
    net = read_net(nets["signal"], withPrograms=True)
    conn = next(c for c in net.getEdge("W2C").getOutgoing()[net.getEdge("C2N")] if c.getFromLane().allows("passenger"))
    index = int(conn.getTLLinkIndex())
    root = ET.fromstring(net_xml)
    logic = next(root.iter("tlLogic"))
    phases = [(float(p.get("duration")), p.get("state")) for p in logic.iter("phase")]
    assert any(state[index] in "Gg" for _, state in phases)  # netconvert's own program lets it go
    for p in logic.iter("phase"):
        p.set("state", p.get("state")[:index] + "r" + p.get("state")[index + 1:])
    never = tmp_path / "never"
    never.mkdir()
    (never / "city.net.xml").write_bytes(ET.tostring(root))
    kept = {(m.kind, m.from_edge, m.to_edge) for m in discover(network_files(never / "city.net.xml"))}
    assert not any(m[1:] == ("W2C", "C2N") for m in kept)
    assert ("right", "W2C", "C2S") in kept and ("straight", "W2C", "C2E") in kept

    # The same network with the original program in an additional file (loaded last: SUMO runs it): back again.
    tll = tmp_path / "never" / "own.tll.xml"
    original = next(ET.fromstring(net_xml).iter("tlLogic"))
    original.set("programID", "own")
    tll.write_bytes(b"<additional>" + ET.tostring(original) + b"</additional>")
    cfg = never / "city.sumocfg"
    cfg.write_text('<configuration><input><net-file value="city.net.xml"/><additional-files value="own.tll.xml"/>'
                   '</input></configuration>\n')
    movements = discover(network_files(cfg))
    left = next(m for m in movements if (m.from_edge, m.to_edge) == ("W2C", "C2N"))
    # Its light is green in phase 0 only (netconvert's 4-phase program): red for all the other phases in a row.
    green = [state[index] in "Gg" for _, state in phases]
    assert green.count(True) == 1
    assert left.longest_red_s == pytest.approx(sum(d for (d, _), g in zip(phases, green) if not g))
    assert episode_length_s(left) >= EPISODE_S + left.longest_red_s
    assert episode_length_s(left) < EPISODE_S + left.longest_red_s + 5.0
    # minDur/maxDur count only in an actuated program (SUMO's static programs ignore them).
    for phase in original.iter("phase"):
        phase.set("maxDur", str(float(phase.get("duration")) + 20.0))
    tll.write_bytes(b"<additional>" + ET.tostring(original) + b"</additional>")
    static = next(m for m in discover(network_files(cfg)) if (m.from_edge, m.to_edge) == ("W2C", "C2N"))
    assert static.longest_red_s == pytest.approx(left.longest_red_s)
    original.set("type", "actuated")
    tll.write_bytes(b"<additional>" + ET.tostring(original) + b"</additional>")
    actuated = next(m for m in discover(network_files(cfg)) if (m.from_edge, m.to_edge) == ("W2C", "C2N"))
    assert actuated.longest_red_s == pytest.approx(left.longest_red_s + 20.0 * green.count(False))
    priority = discover(network_files(nets["priority"]))
    assert all(episode_length_s(m) == EPISODE_S for m in priority)


def test_a_route_through_an_unregulated_junction_drives(tmp_path):
    """A netgenerate spider: its centre has no right-of-way rules, and a discovered route that starts before it
    turns at the next ring. The junction model asked sumolib whether the ego must yield at the centre, and its
    empty request table ended the episode in a KeyError; there nobody yields, and the expert drives it."""
    from stage_sumo.drivers.scripted import ScriptedDriver
    from stage_sumo.sim.sumo_home import sumo_binary
    from stage_sumo.sim.world import World

    net = tmp_path / "spider.net.xml"
    subprocess.run([sumo_binary("netgenerate"), "--spider", "--spider.arm-number", "5", "--spider.circle-number", "3",
                    "--spider.space-radius", "80", "--default.lanenumber", "1", "-o", str(net), "--seed", "4"],
                   check=True, capture_output=True)
    centre = next(n.getID() for n in read_net(net).getNodes() if n.getType() == "unregulated")
    out = tmp_path / "maps"
    assert main(["scenarios", "discover", str(net), "--out", str(out), "--count", "6"]) == 0
    through = []
    for folder in sorted(p for p in out.iterdir() if p.is_dir()):
        route = yaml.safe_load((folder / "scenario.yaml").read_text())["ego"]["route"]
        if any(edge.endswith(centre) for edge in route[:-1]):  # an edge into the centre, then on
            through.append(folder)
    assert through
    with World(str(through[0])) as world:
        state = world.reset(100000)
        driver = ScriptedDriver("normal")
        driver.reset(world, 100000)
        while not state.done:
            state = world.step(driver.act(world))
    assert state.outcome == "completed", state.outcome
