"""A small signalised crossroads built by the tests (plain XML, netconvert's own signal program)."""

from __future__ import annotations

from pathlib import Path

NODES = """<nodes>
    <node id="C" x="0.0" y="0.0" type="traffic_light"/>
    <node id="W" x="-200.0" y="0.0" type="dead_end"/>
    <node id="E" x="200.0" y="0.0" type="dead_end"/>
    <node id="N" x="0.0" y="200.0" type="dead_end"/>
    <node id="S" x="0.0" y="-200.0" type="dead_end"/>
</nodes>
"""
EDGES = """<edges>
    <edge id="W2C" from="W" to="C" priority="3" numLanes="1" speed="13.89"/>
    <edge id="C2E" from="C" to="E" priority="3" numLanes="1" speed="13.89"/>
    <edge id="E2C" from="E" to="C" priority="3" numLanes="1" speed="13.89"/>
    <edge id="C2W" from="C" to="W" priority="3" numLanes="1" speed="13.89"/>
    <edge id="N2C" from="N" to="C" priority="1" numLanes="1" speed="11.11"/>
    <edge id="C2N" from="C" to="N" priority="1" numLanes="1" speed="11.11"/>
    <edge id="S2C" from="S" to="C" priority="1" numLanes="1" speed="11.11"/>
    <edge id="C2S" from="C" to="S" priority="1" numLanes="1" speed="11.11"/>
</edges>
"""
# netconvert's default program for this crossroads (cycle 90 s): phase 0 gives the east-west road green
# (straight and right `G`, left `g`, permissive), 1 its amber, 2 the north-south road green, 3 its amber.
EW_GREEN, EW_AMBER, NS_GREEN, NS_AMBER = 0, 1, 2, 3
PROGRAM = [(42.0, "rrrGGgrrrGGg"), (3.0, "rrryyyrrryyy"), (42.0, "GGgrrrGGgrrr"), (3.0, "yyyrrryyyrrr")]
W2C_STRAIGHT_LINK = 10
"""Link index of W2C -> C2E in the signal's state string."""
W2C_STOP_X = -7.5
"""The stop line of W2C (its lane ends at the junction's edge)."""


def signal_scenario(folder: Path, route=("W2C", "C2E"), flows: str = "[]", extra: str = "",
                    depart_speed: float = 10.0, depart_pos: float = 60.0) -> Path:
    """Write the crossroads scenario into `folder` (ego from the west; no traffic unless `flows` says so)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "cross.nod.xml").write_text(NODES)
    (folder / "cross.edg.xml").write_text(EDGES)
    (folder / "scenario.yaml").write_text(f"""name: signal_cross
description: Signalised crossroads (tests)
network:
  sources: [cross.nod.xml, cross.edg.xml]
episode_length_s: 60.0
ego:
  route: [{", ".join(route)}]
  depart_pos_m: {depart_pos}
  depart_lane: 0
  depart_speed_mps: [{depart_speed}, {depart_speed}]
  goal_pos_m: 60.0
traffic:
  warmup_s: 0.0
  flows: {flows}
{extra}""")
    return folder


def hold_phase(world, phase: int, seconds: float) -> None:
    """Put the signal in `phase` for the next `seconds` (then its program goes on)."""
    world.sumo.trafficlight.setPhase("C", phase)
    world.sumo.trafficlight.setPhaseDuration("C", seconds)


# A signalised left turn whose reference path jumps lanes at the stop line: the approach W2C has two lanes, the
# left turn leaves only from lane 1, and the road before it (A2W, one lane) feeds lane 0 first. The route's
# reference path (lowest lane that connects) runs along W2C_0 and steps sideways onto the turn at the junction;
# the ego (and the scripted driver's path) takes lane 1.
SPLIT_NODES = """<nodes>
    <node id="A" x="-300.0" y="0.0" type="dead_end"/>
    <node id="W" x="-120.0" y="0.0" type="priority"/>
    <node id="C" x="0.0" y="0.0" type="traffic_light"/>
    <node id="E" x="200.0" y="0.0" type="dead_end"/>
    <node id="N" x="0.0" y="200.0" type="dead_end"/>
    <node id="S" x="0.0" y="-200.0" type="dead_end"/>
</nodes>
"""
SPLIT_EDGES = """<edges>
    <edge id="A2W" from="A" to="W" priority="3" numLanes="1" speed="13.89"/>
    <edge id="W2C" from="W" to="C" priority="3" numLanes="2" speed="13.89"/>
    <edge id="C2E" from="C" to="E" priority="3" numLanes="1" speed="13.89"/>
    <edge id="E2C" from="E" to="C" priority="3" numLanes="1" speed="13.89"/>
    <edge id="C2N" from="C" to="N" priority="1" numLanes="1" speed="11.11"/>
    <edge id="N2C" from="N" to="C" priority="1" numLanes="1" speed="11.11"/>
    <edge id="C2S" from="C" to="S" priority="1" numLanes="1" speed="11.11"/>
    <edge id="S2C" from="S" to="C" priority="1" numLanes="1" speed="11.11"/>
</edges>
"""
SPLIT_CONNECTIONS = """<connections>
    <connection from="A2W" to="W2C" fromLane="0" toLane="0"/>
    <connection from="A2W" to="W2C" fromLane="0" toLane="1"/>
    <connection from="W2C" to="C2S" fromLane="0" toLane="0"/>
    <connection from="W2C" to="C2E" fromLane="0" toLane="0"/>
    <connection from="W2C" to="C2N" fromLane="1" toLane="0"/>
</connections>
"""


def split_left_scenario(folder: Path, depart_speed: float = 10.0) -> Path:
    """Write the split-approach left turn (A2W, W2C, C2N) into `folder`: ego from the far west, no traffic."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "split.nod.xml").write_text(SPLIT_NODES)
    (folder / "split.edg.xml").write_text(SPLIT_EDGES)
    (folder / "split.con.xml").write_text(SPLIT_CONNECTIONS)
    (folder / "scenario.yaml").write_text(f"""name: signal_split_left
description: Signalised left turn from the second lane of a widening approach (tests)
network:
  sources: [split.nod.xml, split.edg.xml, split.con.xml]
episode_length_s: 60.0
ego:
  route: [A2W, W2C, C2N]
  depart_pos_m: 100.0
  depart_lane: 0
  depart_speed_mps: [{depart_speed}, {depart_speed}]
  goal_pos_m: 40.0
traffic:
  warmup_s: 0.0
  flows: []
""")
    return folder
