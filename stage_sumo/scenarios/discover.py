"""`stage-sumo scenarios discover`: the candidate movements of a user's network, ranked, written as ready scenarios.

A movement is one connection of a junction between two car lanes, read with sumolib:
- `left_unprotected`: a left turn without priority (link state m/s/w/=) at an unsignalised junction, or
  `left_permissive` at a signal whose program gives it a permissive green `g` in some phase (it must yield
  to oncoming traffic while its light is green);
- `left_protected`: a signalised left turn that only ever gets a protected `G`;
- `right`: a right turn; `straight`: straight on from a road with two or more car lanes;
each `_signal` (at a traffic light) or `_priority` (not). A signalised movement whose light is never green
in the program SUMO will run (the last one loaded for that signal: the network's, then the additional
files' in order) is left out: no episode of it could be completed; so is one that stays red longer than
`MAX_RED_S` in its cycle (a program switched by hand), and every movement of an `unregulated`
junction (no right of way: SUMO's traffic yields to nobody there). They are ranked by kind (the unprotected left
turns first: the hardest and most telling), then by how many streams cross the movement, then by how
much room the approach leaves; the output takes the kinds in turn so each kind is represented.

Each written scenario drives the movement from an approach of at least `APPROACH_M` (edges before
the junction are added while the approach is shorter) to `EXIT_M` after it. Its background traffic is
the network's own route files when it has some (a .sumocfg names them, or `--routes`), otherwise one
flow per conflicting stream (every connection of the junction that crosses or merges with the ego's, U-turns aside)
plus one on the ego's own road. Its episode lasts `EPISODE_S`, plus at a signal the longest the movement's
light stays other than green in a cycle (an ego may arrive just as it turns red). The network and its files are copied into DIR once; the scenario
folders refer to them (`../NAME.net.xml`), so DIR is self-contained. DIR is assembled under a temporary
name and renamed when every scenario in it has loaded, so a failure leaves nothing behind.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from sumolib.miscutils import parseTime

from stage_sumo.errors import UserError
from stage_sumo.sim.junction import UNREGULATED_TYPES
from stage_sumo.sim.netfiles import NET_SUFFIXES, read_net
from stage_sumo.sim.roadmap import CAR_CLASS
from stage_sumo.sim.signals import GREEN_STATES, OFF_STATES

APPROACH_M = 100.0
"""The ego spawns at most this far before the junction (less only where the network ends sooner)."""
MIN_APPROACH_M = 35.0
"""Movements whose approach (with the edges before it) is shorter than this are left out: no room to
reach speed and decide."""
EXIT_M = 40.0
"""The goal lies this far after the junction (or at the end of the exit edges, if they are shorter)."""
MAX_EXTRA_EDGES = 3
"""At most this many edges are added before and after the movement to make up the approach and exit."""
STREAM_VEHICLES_PER_HOUR = 200.0
"""Rate of each conflicting stream's flow (networks without route files)..."""
CONFLICTING_VEHICLES_PER_HOUR = 600.0
"""...and of all of them together at most (the streams share it when there are more than three)."""
OWN_ROAD_VEHICLES_PER_HOUR = 120.0
KIND_ORDER = ("left_unprotected", "left_permissive", "right", "straight", "left_protected")
"""Rank of the movement kinds: earlier is more interesting for a driving style."""
EPISODE_S = 60.0
"""Episode length of a written scenario (the approach, the junction and the exit, with time to wait for a gap)..."""
EPISODE_ROUND_S = 5.0
"""...plus the movement's longest wait for green at a signal, rounded up to a multiple of this."""
MAX_RED_S = 180.0
"""A movement whose light stays other than green longer than this in its cycle is left out: no real signal keeps
a driver waiting that long; a program that does is meant to be switched by hand (SUMO's tools/game `cross` has
phases of 10,000 s), and its episode would last hours."""
ADAPTIVE_TYPES = ("actuated", "delay_based")
"""Signal program types whose phases may run up to their `maxDur` (SUMO's static programs keep `duration`)."""
YIELDING_STATES = set("msw=")
"""SUMO link states without priority: minor (m), stop (s), all-way stop (w), equal (=)."""


@dataclass
class Movement:
    """One candidate: the ego route through a junction and what makes it interesting."""

    kind: str
    signalised: bool
    junction: str
    from_edge: str
    to_edge: str
    route: list[str]
    depart_lane: int
    depart_pos_m: float
    goal_pos_m: float
    approach_m: float
    streams: list[list[str]] = field(default_factory=list)
    """Routes of the conflicting streams (incoming edge, outgoing edge)."""
    longest_red_s: float = 0.0
    """At a signal: the longest time in a cycle that the movement's light is not green (0 elsewhere)."""

    @property
    def label(self) -> str:
        return f"{self.kind}_{'signal' if self.signalised else 'priority'}"

    def name(self, rank: int) -> str:
        raw = f"{rank:02d}_{self.label}_{self.from_edge}_to_{self.to_edge}"
        return re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9]+", "_", raw)).strip("_")


@dataclass
class NetworkFiles:
    """The network and what comes with it: from a .net.xml alone, or from a .sumocfg."""

    net_file: Path
    route_files: list[Path]
    additional_files: list[Path]
    begin_s: float = 0.0


def network_files(path: Path, routes: list[Path] | None = None) -> NetworkFiles:
    """Read NET: a `.net.xml`, or a `.sumocfg` naming the network, route and additional files and the begin time."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"NET '{path}' does not exist; give a .net.xml or a .sumocfg")
    if path.name.endswith(NET_SUFFIXES):
        return NetworkFiles(path, [Path(r) for r in routes or []], [])
    if not path.name.endswith(".sumocfg"):
        raise UserError(f"NET '{path}': expected a .net.xml (or .net.xml.gz) or a .sumocfg")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as err:
        raise UserError(f"{path}: not valid XML ({err})") from None

    def values(key: str) -> list[Path]:
        elem = root.find(f".//{key}")
        text = elem.get("value", "") if elem is not None else ""
        return [path.parent / v.strip() for v in text.split(",") if v.strip()]

    nets = values("net-file")
    if len(nets) != 1:
        raise UserError(f"{path}: net-file: expected one network, found {len(nets)}")
    begin = root.find(".//begin")
    try:  # seconds, or SUMO's clock format (15:00:00, 1:06:00:00)
        begin_s = parseTime(begin.get("value", "0")) if begin is not None else 0.0
    except ValueError:
        raise UserError(f"{path}: begin: '{begin.get('value')}' is not a time (seconds, or H:M:S)") from None
    for f in [*nets, *values("route-files"), *values("additional-files")]:
        if not f.is_file():
            raise UserError(f"{path}: file '{f}' does not exist")
    return NetworkFiles(nets[0], [Path(r) for r in routes] if routes else values("route-files"),
                        values("additional-files"), begin_s)


def discover(files: NetworkFiles) -> list[Movement]:
    """Every candidate movement of the network, best first."""
    net = read_net(files.net_file, withPrograms=True)
    programs = active_programs(net, files.additional_files)
    found: dict[tuple[str, str], Movement] = {}
    for node in sorted(net.getNodes(), key=lambda n: n.getID()):
        if node.getType() in UNREGULATED_TYPES:
            continue
        for conn in node.getConnections():
            movement = _movement(net, node, conn, programs)
            if movement is None:
                continue
            key = (movement.from_edge, movement.to_edge)
            if key not in found or KIND_ORDER.index(movement.kind) < KIND_ORDER.index(found[key].kind):
                found[key] = movement
    ranked = sorted(found.values(), key=lambda m: (KIND_ORDER.index(m.kind), -len(m.streams), -m.approach_m,
                                                   m.from_edge, m.to_edge))
    return _interleave(ranked)


def _interleave(ranked: list[Movement]) -> list[Movement]:
    """Kind by kind in turn (signalised and not alternating within a kind), each in its own rank order."""
    groups: dict[str, list[Movement]] = {}
    for m in ranked:
        groups.setdefault(m.label, []).append(m)
    order = sorted(groups, key=lambda g: (KIND_ORDER.index(groups[g][0].kind), g.endswith("priority")))
    out: list[Movement] = []
    while any(groups.values()):
        for label in order:
            if groups[label]:
                out.append(groups[label].pop(0))
    return out


def active_programs(net, additional_files: list[Path]) -> dict[str, list[tuple[float, str]]]:
    """Traffic light id -> the phases (longest duration s, state) of the program SUMO runs for it.

    SUMO activates the program it loads last: the network's own (its last one), replaced by a `tlLogic`
    for the same signal in an additional file (the last such, files in the order given). A phase of an
    actuated program counts with its `maxDur` where that is longer than its `duration` (a static program
    ignores minDur/maxDur, as SUMO does)."""
    out: dict[str, list[tuple[float, str]]] = {}
    for tls in net.getTrafficLights():
        programs = list(tls.getPrograms().values())
        if programs:
            adaptive = programs[-1].getType() in ADAPTIVE_TYPES
            out[tls.getID()] = [(_longest(p.duration, p.maxDur if adaptive else None), p.state)
                                for p in programs[-1].getPhases()]
    for path in additional_files:
        try:
            root = ET.parse(path).getroot()
        except ET.ParseError as err:
            raise UserError(f"{path}: not valid XML ({err})") from None
        for logic in root.iter("tlLogic"):
            adaptive = logic.get("type", "static") in ADAPTIVE_TYPES
            phases = [(_longest(ph.get("duration"), ph.get("maxDur") if adaptive else None), ph.get("state", ""))
                      for ph in logic.iter("phase")]
            if logic.get("id") and phases:
                out[logic.get("id")] = phases
    return out


def _longest(duration, max_duration) -> float:
    values = [float(v) for v in (duration, max_duration) if v not in (None, "")]
    return max([v for v in values if v >= 0], default=0.0)


def _light(phases: list[tuple[float, str]], index: int) -> tuple[bool, bool, float]:
    """(ever green, ever permissive `g`, longest run of not-green seconds, cyclic) of link `index`.

    A light that is off (`o`/`O`) counts as green: the junction's priority rules let the movement go."""
    green = [index < len(state) and state[index] in GREEN_STATES | OFF_STATES for _, state in phases]
    permissive = any(index < len(state) and state[index] == "g" for _, state in phases)
    if not any(green):
        return False, permissive, float("inf")
    longest = run = 0.0
    for (duration, _), g in zip(phases * 2, green * 2):  # twice round: a red run across the cycle's end
        run = 0.0 if g else run + duration
        longest = max(longest, run)
    return True, permissive, longest


def _car(lane) -> bool:
    return lane.allows(CAR_CLASS)


def _movement(net, node, conn, programs: dict[str, list[tuple[float, str]]]) -> Movement | None:
    if not (_car(conn.getFromLane()) and _car(conn.getToLane())):
        return None
    from_edge, to_edge = conn.getFrom(), conn.getTo()
    if from_edge.getFunction() or to_edge.getFunction():  # internal, walking areas, crossings
        return None
    direction = conn.getDirection().lower()
    signalised = bool(conn.getTLSID())
    permissive, longest_red = False, 0.0
    if signalised:
        green, permissive, longest_red = _light(programs.get(conn.getTLSID(), []), int(conn.getTLLinkIndex()))
        if not green or longest_red > MAX_RED_S:
            return None  # never green, or only after longer than anyone waits: no episode to complete
    if direction == "l":
        if signalised:
            kind = "left_permissive" if permissive else "left_protected"
        else:
            kind = "left_unprotected" if conn.getState() in YIELDING_STATES else None
            if kind is None:
                return None  # a left turn with the right of way: no decision to make
    elif direction == "r":
        kind = "right"
    elif direction == "s":
        if sum(_car(l) for l in from_edge.getLanes()) < 2:
            return None
        kind = "straight"
    else:
        return None
    before, approach, start_lane = _extend(conn.getFromLane(), backwards=True)
    if approach < MIN_APPROACH_M:
        return None
    after, exit_m, _ = _extend(conn.getToLane(), backwards=False)
    route = [e.getID() for e in before] + [e.getID() for e in after]
    first = before[0]
    depart_lane = start_lane.getIndex()  # on the lane chain that leads into the movement's lane
    first_len = first.getLane(depart_lane).getLength()
    rest = approach - first_len
    depart_pos = max(0.0, first_len - max(APPROACH_M - rest, 0.0))
    depart_pos = round(min(depart_pos, max(first_len - 10.0, 0.0)), 1)
    last_len = min(l.getLength() for l in after[-1].getLanes() if _car(l))
    goal = round(min(last_len - 2.0, max(EXIT_M - (exit_m - last_len), 2.0)), 1)
    return Movement(kind=kind, signalised=signalised, junction=node.getID(), from_edge=from_edge.getID(),
                    to_edge=to_edge.getID(), route=route, depart_lane=depart_lane, depart_pos_m=depart_pos,
                    goal_pos_m=goal, approach_m=round(min(approach, APPROACH_M), 1),
                    streams=_conflicting_streams(node, conn), longest_red_s=longest_red)


def _extend(lane, backwards: bool) -> tuple[list, float, object]:
    """The lane's edge plus the edges before (or after) it, following straight-on lane connections, until
    APPROACH_M / EXIT_M are covered; returns the edges, their length and the first (last) lane.

    Following lanes, not edges, keeps the ego on one lane chain into the movement: no lane change is
    needed on the way (a lane that does not lead into the movement's lane ends the approach there)."""
    need = APPROACH_M if backwards else EXIT_M
    edges, total = [lane.getEdge()], _car_length(lane.getEdge())
    while total < need and len(edges) <= MAX_EXTRA_EDGES:
        nxt = _straight_lane(lane, backwards)
        if nxt is None or nxt.getEdge() in edges:
            break
        lane = nxt
        edges.insert(0, lane.getEdge()) if backwards else edges.append(lane.getEdge())
        total += _car_length(lane.getEdge())
    return edges, total, lane


def _car_length(edge) -> float:
    return max((l.getLength() for l in edge.getLanes() if _car(l)), default=0.0)


def _straight_lane(lane, backwards: bool):
    """The car lane leading straight into `lane` (backwards) or that `lane` leads straight into, if any."""
    if backwards:
        options = [c.getFromLane() for c in lane.getIncomingConnections() if c.getDirection().lower() == "s"
                   and not c.getFrom().getFunction() and _car(c.getFromLane())]
    else:
        options = [c.getToLane() for c in lane.getOutgoing() if c.getDirection().lower() == "s"
                   and not c.getTo().getFunction() and _car(c.getToLane())]
    return min(options, key=lambda l: (-l.getEdge().getPriority(), l.getID())) if options else None


def _conflicting_streams(node, conn) -> list[list[str]]:
    """(incoming, outgoing) edges of every car connection of the junction whose path crosses or merges with the ego's."""
    ego = node.getLinkIndex(conn)
    streams = []
    seen = set()
    for other in node.getConnections():
        if other.getFrom() == conn.getFrom() or not (_car(other.getFromLane()) and _car(other.getToLane())):
            continue
        if other.getFrom().getFunction() or other.getTo().getFunction():
            continue
        if other.getDirection().lower() == "t":
            continue  # a U-turn is no stream of traffic to generate (SUMO's U-turners stand across the junction)
        idx = node.getLinkIndex(other)
        if ego < 0 or idx < 0:
            continue
        merges = other.getTo() == conn.getTo()
        if node.areFoes(ego, idx) or merges:
            key = (other.getFrom().getID(), other.getTo().getID())
            if key not in seen:
                seen.add(key)
                streams.append(list(key))
    return streams


def episode_length_s(m: Movement) -> float:
    """`EPISODE_S`, plus the movement's longest wait for green (rounded up to `EPISODE_ROUND_S`)."""
    extra = math.ceil(m.longest_red_s / EPISODE_ROUND_S - 1e-9) * EPISODE_ROUND_S if m.longest_red_s > 0 else 0.0
    return float(EPISODE_S + extra)


def scenario_yaml(m: Movement, name: str, net_name: str, files: NetworkFiles, copied: dict[Path, str]) -> dict:
    network: dict = {"net_file": f"../{net_name}"}
    if files.additional_files:
        network["additional_files"] = [f"../{copied[f]}" for f in files.additional_files]
    traffic: dict = {"warmup_s": 20.0, "density_range": [0.8, 1.2]}
    if files.route_files:
        traffic["begin_s"] = files.begin_s
        traffic["route_files"] = [f"../{copied[f]}" for f in files.route_files]
    else:
        rate = round(min(STREAM_VEHICLES_PER_HOUR, CONFLICTING_VEHICLES_PER_HOUR / max(len(m.streams), 1)), 1)
        flows = [{"id": f"stream{i}", "route": s, "vehicles_per_hour": rate} for i, s in enumerate(m.streams)]
        flows.append({"id": "own_road", "route": [m.from_edge, m.to_edge], "vehicles_per_hour": OWN_ROAD_VEHICLES_PER_HOUR})
        traffic["flows"] = flows
    return {
        "name": name,
        "description": (f"{m.kind.replace('_', ' ')} at {'signalised' if m.signalised else 'unsignalised'} junction "
                        f"{m.junction} ({m.from_edge} -> {m.to_edge}), found by `stage-sumo scenarios discover` in "
                        f"{net_name}; {len(m.streams)} conflicting stream(s)"),
        "network": network,
        "episode_length_s": episode_length_s(m),
        "ego": {"route": m.route, "depart_pos_m": m.depart_pos_m, "depart_lane": m.depart_lane,
                "depart_speed_mps": [5.0, 8.0], "goal_pos_m": m.goal_pos_m},
        "traffic": traffic,
    }


def write_discovered(files: NetworkFiles, movements: list[Movement], count: int, out: Path) -> list[tuple[str, Movement]]:
    """Write the first `count` movements that load as scenarios into `out` (new or empty), with the network files."""
    from stage_sumo.sim.roadmap import RoadMap
    from stage_sumo.sim.scenario import load_scenario

    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UserError(f"--out '{out}' exists and is not an empty directory; give a new directory")
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    written: list[tuple[str, Movement]] = []
    skipped: list[str] = []
    try:
        copied: dict[Path, str] = {}
        for f in [files.net_file, *files.additional_files, *files.route_files]:
            name = f.name if f.name not in copied.values() else f"{len(copied)}_{f.name}"
            shutil.copyfile(f, staging / name)
            copied[f] = name
        net_name = copied[files.net_file]
        net = read_net(staging / net_name)
        for m in movements:
            if len(written) == count:
                break
            name = m.name(len(written) + 1)
            folder = staging / name
            folder.mkdir()
            text = yaml.safe_dump(scenario_yaml(m, name, net_name, files, copied), sort_keys=False,
                                  default_flow_style=None, width=120)
            (folder / "scenario.yaml").write_text(text, encoding="utf-8")
            scenario = load_scenario(folder)
            try:
                RoadMap(scenario.net_file, scenario, net=net)  # route, lanes, spawn, goal, route files
            except UserError as err:
                shutil.rmtree(folder)
                skipped.append(f"{m.label} {m.from_edge}->{m.to_edge}: {err}")
                continue
            written.append((name, m))
        if not written:
            why = skipped[0] if skipped else (f"none at a junction with rules of right of way, car lanes on both "
                                              f"sides, room to approach and, at a signal, a green within {MAX_RED_S:.0f} s")
            raise UserError(f"{files.net_file}: no movement makes a scenario ({why})")
        index = [{"name": n, "kind": m.kind, "signalised": m.signalised, "junction": m.junction,
                  "route": m.route, "conflicting_streams": len(m.streams)} for n, m in written]
        (staging / "discovered.json").write_text(json.dumps({"network": net_name, "scenarios": index}, indent=1) + "\n")
        if out.is_dir():
            out.rmdir()
        os.replace(staging, out)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    return written
