"""A scenario's SUMO files as they come: reading the network and checking route files against it.

Each failure is one line naming the file and the element (or key) at fault, raised before SUMO
starts: SUMO itself would report a missing edge only when the vehicle departs, minutes into a
run, or not at all (a route file's vehicle is silently dropped with a warning).
"""

from __future__ import annotations

import gzip
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import IO, Callable

import sumolib

from stage_sumo.errors import UserError

ROUTE_EDGE_ATTRIBUTES = ("edges", "from", "to", "via")
"""Attributes of route-file elements that name edges (`via` and `edges` are space-separated lists)."""
ROUTE_ELEMENTS = ("route", "vehicle", "trip", "flow")
"""The elements of a route file that can name edges (persons and containers walk or ride: not checked)."""


def read_net(net_file: Path, **options):
    """The sumolib network of a `.net.xml` (internal lanes included), or a one-line error naming the file.

    `options` go to `sumolib.net.readNet` (`withPrograms=True` for the signal programs)."""
    net_file = Path(net_file)
    try:
        net = sumolib.net.readNet(str(net_file), withInternal=True, **options)
    except Exception as err:  # sumolib raises SAX parse errors, KeyErrors on broken references, ...
        raise UserError(f"{net_file}: not a network SUMO can load ({_first_line(err)})") from None
    if not net.getEdges():
        raise UserError(f"{net_file}: holds no edges (is it a SUMO .net.xml?)")
    return net


NET_SUFFIXES = (".net.xml", ".net.xml.gz")
"""A ready network, gzip-compressed or not (SUMO reads both)."""


def open_xml(path: Path) -> IO[bytes]:
    """A SUMO XML file for reading, gzip-compressed (by its `.gz` name, as SUMO decides) or not: SUMO and sumolib
    read both, and networks often come as `.net.xml.gz` (the OSM web wizard writes one)."""
    path = Path(path)
    return gzip.open(path, "rb") if path.name.endswith(".gz") else open(path, "rb")


def is_lefthand(net_file: Path) -> bool:
    """Whether the network drives on the left (`<net lefthand="true">`, netconvert's `--lefthand`): SUMO then
    numbers each edge's lanes from the left, so lane index is no longer a side. sumolib does not read it."""
    try:
        with open_xml(net_file) as f:
            for _event, elem in ET.iterparse(f, events=("start",)):
                return elem.tag == "net" and elem.get("lefthand", "false").lower() == "true"
    except (ET.ParseError, OSError):
        return False  # read_net reports a broken file
    return False


def check_route_file(route_file: Path, has_edge: Callable[[str], bool], net_name: str) -> int:
    """Check that every edge a route file names is in the network; returns how many elements were checked."""
    route_file = Path(route_file)
    try:
        with open_xml(route_file) as f:
            return _check_routes(f, route_file, has_edge, net_name)
    except (ET.ParseError, EOFError, OSError) as err:  # EOFError / OSError: a broken gzip stream
        raise UserError(f"{route_file}: not valid XML ({err})") from None


def _check_routes(f: IO[bytes], route_file: Path, has_edge: Callable[[str], bool], net_name: str) -> int:
    checked = 0
    owners: list[str] = []  # the id of each enclosing element, for a nested <route> without one
    for event, elem in ET.iterparse(f, events=("start", "end")):
        if event == "start":
            owners.append(elem.get("id") or (owners[-1] if owners else ""))
            continue
        owner = owners.pop()
        if elem.tag in ROUTE_ELEMENTS:
            checked += 1
            for attr in ROUTE_EDGE_ATTRIBUTES:
                for edge in (elem.get(attr) or "").split():
                    if not has_edge(edge):
                        raise UserError(f"{route_file}: {elem.tag} '{owner}' ({attr}) uses edge '{edge}', "
                                        f"which is not in the network {net_name}")
        if not owners:
            continue
        if elem.tag in ROUTE_ELEMENTS or elem.tag == "vType":
            elem.clear()
    return checked


def signal_programs(path: Path) -> dict[tuple[str, str], list[str]]:
    """(traffic light id, program id) -> the phase states in order, of every `<tlLogic>` in a network or additional file."""
    out: dict[tuple[str, str], list[str]] = {}
    with open_xml(path) as f:
        for _, elem in ET.iterparse(f, events=("end",)):
            if elem.tag == "tlLogic":
                out[(elem.get("id"), elem.get("programID"))] = [ph.get("state") for ph in elem.iter("phase")]
                elem.clear()
    return out


def _first_line(err: Exception) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__
