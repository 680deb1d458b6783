"""A small "city" network built with netconvert, as a user brings one: a ready `.net.xml` with sidewalks,
3.2 m lanes of a named road type, a signalised 4-way junction, a signal program of its own in an
additional file, and a route file of background traffic.

The junction C at (0, 0) has arms to W, E, N, S (200 m, two car lanes each way beside a sidewalk,
lane 0); the ego's scenario drives W -> C -> E (straight through the signal).
"""

from __future__ import annotations

import os
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

from stage_sumo.sim.sumo_home import sumo_binary, sumo_home

LANE_WIDTH_M = 3.2
ARM_M = 200.0
ARMS = {"W": (-ARM_M, 0.0), "E": (ARM_M, 0.0), "N": (0.0, ARM_M), "S": (0.0, -ARM_M)}

CITY_YAML = """\
name: city
description: a ready .net.xml with its own signal program and route file
network:
  net_file: city.net.xml
  additional_files: [city.tll.xml]
traffic:
  warmup_s: 5.0
  route_files: [city.rou.xml]
  flows: []
episode_length_s: 30.0
ego:
  route: [W2C, C2E]
  depart_pos_m: 120.0
  depart_lane: 1
  depart_speed_mps: [6.0, 6.0]
  goal_pos_m: 40.0
"""


def netconvert(args: list[str], cwd: Path) -> None:
    env = dict(os.environ, SUMO_HOME=str(sumo_home()))
    proc = subprocess.run([sumo_binary("netconvert"), *args], cwd=cwd, capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr


def build_city_net(folder: Path, tls: bool = True, node_type: str | None = None, turnarounds: bool = False,
                   lefthand: bool = False) -> Path:
    """Write plain sources and build `city.net.xml` in `folder` (the plain files are removed after).

    The centre junction is a traffic light (`tls`) or a priority junction, or of `node_type` where given;
    `turnarounds`: with U-turn connections (netconvert's default; off here unless asked for); `lefthand`:
    left-hand traffic (netconvert's `--lefthand`: lanes numbered from the left)."""
    folder.mkdir(parents=True, exist_ok=True)
    node_type = node_type or ("traffic_light" if tls else "priority")
    nodes = [f'  <node id="C" x="0" y="0" type="{node_type}"/>']
    nodes += [f'  <node id="{n}" x="{x}" y="{y}" type="priority"/>' for n, (x, y) in ARMS.items()]
    (folder / "plain.nod.xml").write_text("<nodes>\n" + "\n".join(nodes) + "\n</nodes>\n")
    edges = []
    for n in ARMS:
        edges.append(f'  <edge id="{n}2C" from="{n}" to="C" type="city_street"/>')
        edges.append(f'  <edge id="C2{n}" from="C" to="{n}" type="city_street"/>')
    (folder / "plain.edg.xml").write_text("<edges>\n" + "\n".join(edges) + "\n</edges>\n")
    (folder / "plain.typ.xml").write_text(
        f'<types>\n  <type id="city_street" numLanes="2" speed="13.89" priority="3" width="{LANE_WIDTH_M}" '
        f'sidewalkWidth="2.0"/>\n</types>\n')
    netconvert(["--node-files", "plain.nod.xml", "--edge-files", "plain.edg.xml", "--type-files", "plain.typ.xml",
                "--no-turnarounds", str(not turnarounds).lower(), "--offset.disable-normalization", "true", "--no-warnings", "true",
                "--walkingareas", "true", "--lefthand", str(lefthand).lower(),
                "--output-file", "city.net.xml"], cwd=folder)
    for name in ("plain.nod.xml", "plain.edg.xml", "plain.typ.xml"):
        (folder / name).unlink()
    return folder / "city.net.xml"


def net_signal_program(net_file: Path) -> tuple[str, list[tuple[float, str]]]:
    """(traffic light id, [(duration, state)]) of the network's one program."""
    logic = next(e for e in ET.parse(net_file).getroot() if e.tag == "tlLogic")
    return logic.get("id"), [(float(p.get("duration")), p.get("state")) for p in logic.iter("phase")]


def write_own_program(net_file: Path, out: Path) -> list[str]:
    """An additional file with a signal program unlike netconvert's (other durations, phases in reverse
    order, every permissive green 'g' made a protected 'G'); returns its phase states."""
    tl_id, phases = net_signal_program(net_file)
    own = [(round(d * 1.5 + 1.0, 1), state.replace("g", "G")) for d, state in reversed(phases)]
    lines = ["<additional>", f'  <tlLogic id="{tl_id}" type="static" programID="own" offset="0">']
    lines += [f'    <phase duration="{d}" state="{s}"/>' for d, s in own]
    lines += ["  </tlLogic>", "</additional>", ""]
    out.write_text("\n".join(lines))
    return [s for _, s in own]


def write_routes(out: Path, edges: list[list[str]], period_s: float = 6.0) -> None:
    """A route file with one flow per route, a vehicle type of its own."""
    lines = ["<routes>", '  <vType id="city_car" accel="2.6" decel="4.5" length="4.5" minGap="2.5" maxSpeed="15"/>']
    for i, route in enumerate(edges):
        lines.append(f'  <flow id="f{i}" type="city_car" begin="0" end="3600" period="{period_s}" '
                     f'from="{route[0]}" to="{route[-1]}" departLane="best"/>')
    lines += ["</routes>", ""]
    out.write_text("\n".join(lines))


def city_scenario(folder: Path, yaml_text: str = CITY_YAML, tls: bool = True, lefthand: bool = False) -> Path:
    """The full city scenario folder: network, own signal program, route file, scenario.yaml."""
    net = build_city_net(folder, tls=tls, lefthand=lefthand)
    if tls:
        write_own_program(net, folder / "city.tll.xml")
    else:
        (folder / "city.tll.xml").write_text("<additional/>\n")
    write_routes(folder / "city.rou.xml", [["N2C", "C2S"], ["E2C", "C2W"]])
    (folder / "scenario.yaml").write_text(yaml_text)
    return folder
