"""Scenario definitions: `networks/<name>/scenario.yaml` parsed into validated dataclasses.

A scenario folder holds a `scenario.yaml` (format documented in README, "Adding a
scenario") and its network: SUMO plain-XML sources (`*.nod.xml`, `*.edg.xml`, optionally
`*.con.xml`, `*.typ.xml`, `*.tll.xml`) built with netconvert, or a ready `.net.xml` used as it
comes (its signal programs, lane widths and road types untouched). Either may bring SUMO
additional files (signal programs, detectors, vehicle types) and route files (background
traffic), all relative to the folder. Validation happens here so a typo fails with one line
naming the file and key, not deep inside SUMO.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from networks import NETWORKS_DIR
from stage_sumo.errors import UserError
from stage_sumo.sim.netfiles import NET_SUFFIXES

SOURCE_SUFFIXES = (".nod.xml", ".edg.xml", ".con.xml", ".typ.xml", ".tll.xml")
"""Plain-XML sources netconvert builds a network from (`network.sources`)."""
XML_SUFFIXES = (".xml", ".xml.gz")
"""Route and additional files, gzip-compressed or not (SUMO reads both)."""


@dataclass(frozen=True)
class EgoSpec:
    """Where the ego starts, which way it goes and where it is done."""

    route: tuple[str, ...]
    """Edge ids from spawn to goal."""
    depart_pos_m: float = 50.0
    """Spawn position along the first route edge (m from its start)."""
    depart_lane: int = 0
    """Lane index on the first edge (0 = rightmost)."""
    depart_speed_mps: tuple[float, float] = (5.0, 8.0)
    """Initial speed range; the episode seed draws a value from it."""
    goal_pos_m: float = 50.0
    """Goal position along the last route edge (m from its start)."""
    length_m: float = 4.5
    width_m: float = 1.8


@dataclass(frozen=True)
class FlowSpec:
    """A stream of background vehicles on one route (Poisson arrivals)."""

    id: str
    route: tuple[str, ...]
    vehicles_per_hour: float
    lane: int | None = None
    """Departure lane index; None lets SUMO pick a free lane."""
    depart_speed_mps: float | None = None
    """None departs at the lane's maximum safe speed."""


@dataclass(frozen=True)
class SlowLeaderSpec:
    """A slow vehicle placed ahead of the ego when it appears (the reason to overtake)."""

    lane: int
    ahead_m: tuple[float, float]
    speed_factor: tuple[float, float]


@dataclass(frozen=True)
class SpeedFactorSpec:
    """Truncated normal of the background drivers' speed factor (desired speed / limit)."""

    mean: float = 1.0
    std: float = 0.1
    min: float = 0.75
    max: float = 1.2


@dataclass(frozen=True)
class IdmSpec:
    """SUMO IDM parameters of the background vehicles."""

    accel: float = 2.6
    decel: float = 4.5
    emergency_decel: float = 9.0
    tau: float = 1.0
    min_gap: float = 2.5
    delta: float = 4.0
    length_m: float = 4.5
    width_m: float = 1.8


@dataclass(frozen=True)
class TrafficSpec:
    begin_s: float = 0.0
    """Simulation time (s) at which every episode begins: route files give absolute departure times
    (a city's morning peak starts at 25200 s); flows depart relative to it."""
    warmup_s: float = 20.0
    """Traffic runs this long before the ego appears, so the roads are populated."""
    density_range: tuple[float, float] = (1.0, 1.0)
    """Every flow's rate is multiplied by a factor drawn from this range per episode."""
    speed_factor: SpeedFactorSpec = field(default_factory=SpeedFactorSpec)
    idm: IdmSpec = field(default_factory=IdmSpec)
    flows: tuple[FlowSpec, ...] = ()
    slow_leaders: tuple[SlowLeaderSpec, ...] = ()


@dataclass(frozen=True)
class SafetySpec:
    """Thresholds of the safety outcomes (`safety:` in scenario.yaml; every key optional).

    Definitions in docs/safety.md; the measures themselves are `stage_sumo.sim.safety`.
    """

    conflict_decel_mps2: float | None = None
    """Braking (m/s²) of a vehicle with priority over the ego (or following it) above which the ego
    caused a conflict; None: the traffic's comfortable IDM `decel` plus `conflict_decel_margin_mps2`."""
    conflict_decel_margin_mps2: float = 1.5
    """4.5 + 1.5 = 6 m/s² with the default IDM: harder than any planned stop, short of the 9 m/s² emergency."""
    conflict_ttc_s: float = 1.0
    """Time-to-collision below this, while both vehicles move, is a conflict."""
    moving_speed_mps: float = 0.5
    """"Moving" for the TTC criterion: both faster than this."""
    conflict_ends_episode: bool = True
    """False: a conflict is only recorded (counted, flagged per step) and the episode goes on (data collection)."""
    wrong_way_angle_deg: float = 90.0
    """The ego's centre on a lane whose direction differs from its heading by more than this is `wrong_way`."""
    stopped_speed_mps: float = 1.0
    """Slower than this before the first conflict area counts as `stopped_before_junction`."""
    ttc_horizon_s: float = 5.0
    """Time-to-collision is searched this far ahead; beyond it TTC is +inf."""
    red_light_grace_s: float = 0.0
    """The ego's front crossing a stop line whose signal has shown red (or red+amber) for longer than this is
    `red_light`; within it the crossing is tolerated (as enforcement cameras' grace time). 0: none."""
    red_light_ends_episode: bool = True
    """False: running a red light is only recorded (counted, flagged per step) and the episode goes on."""

    def conflict_decel_limit(self, idm_decel_mps2: float) -> float:
        if self.conflict_decel_mps2 is not None:
            return self.conflict_decel_mps2
        return idm_decel_mps2 + self.conflict_decel_margin_mps2


@dataclass(frozen=True)
class SignalSpec:
    """Traffic signals of the network (`signals:` in scenario.yaml; every key optional)."""

    random_offset: bool = True
    """Start each signal at a point of its cycle drawn from the episode seed (the same seed, the same point);
    False: the programs run as the network defines them (their own offsets), every episode alike."""


@dataclass(frozen=True)
class Scenario:
    name: str
    folder: Path
    sources: tuple[Path, ...]
    ego: EgoSpec
    traffic: TrafficSpec
    description: str = ""
    net_file: Path | None = None
    """A ready `.net.xml` used directly (`network.net_file`); None: built from `sources` with netconvert."""
    additional_files: tuple[Path, ...] = ()
    """SUMO additional files loaded with the network (`network.additional_files`): signal programs
    (`.tll.xml`/`.add.xml`), detectors, vehicle types."""
    route_files: tuple[Path, ...] = ()
    """SUMO route files of background traffic (`traffic.route_files`), beside or instead of `flows`."""
    episode_length_s: float = 45.0
    netconvert_options: tuple[str, ...] = ()
    safety: SafetySpec = field(default_factory=SafetySpec)
    signals: SignalSpec = field(default_factory=SignalSpec)
    generated: dict | None = None
    """For a map written by a network-family generator: family, seed, generator version and the drawn
    parameters (the `generated` section of scenario.yaml, see `stage_sumo.scenarios`); None otherwise."""

    yaml_path: Path | None = None
    """The scenario.yaml it was read from (None for one built in code)."""

    def where(self, key: str) -> str:
        """How an error names a key of this scenario: `<scenario.yaml>:<key>`."""
        return f"{self.yaml_path}:{key}" if self.yaml_path is not None else f"scenario '{self.name}' {key}"

    @property
    def input_files(self) -> tuple[Path, ...]:
        """Every file the scenario reads besides its YAML: what its digest covers."""
        net = (self.net_file,) if self.net_file is not None else ()
        return (*self.sources, *net, *self.additional_files, *self.route_files)


def list_scenarios(root: Path = NETWORKS_DIR) -> list[str]:
    """Names of the scenario folders (those with a scenario.yaml)."""
    return sorted(p.parent.name for p in root.glob("*/scenario.yaml"))


def load_scenario(name_or_path: str | Path, root: Path = NETWORKS_DIR) -> Scenario:
    """Load a scenario by name (a folder under `networks/`) or by folder/YAML path."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") and path.is_file():
        yaml_path = path
    elif path.is_dir() and (path / "scenario.yaml").is_file():
        yaml_path = path / "scenario.yaml"
    elif (root / str(name_or_path) / "scenario.yaml").is_file():
        yaml_path = root / str(name_or_path) / "scenario.yaml"
    else:
        known = ", ".join(list_scenarios(root)) or "none"
        raise UserError(f"unknown scenario '{name_or_path}' (known: {known}; or give a folder with scenario.yaml)")
    try:
        raw = yaml.safe_load(yaml_path.read_text())
    except yaml.YAMLError as err:
        raise UserError(f"{yaml_path}: not valid YAML ({_first_line(err)})") from None
    if not isinstance(raw, dict):
        raise UserError(f"{yaml_path}: expected a mapping at the top level")
    return _parse(raw, yaml_path)


def _first_line(err: Exception) -> str:
    return str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__


class _Reader:
    """Pulls typed values out of a YAML mapping and rejects unknown keys, naming the path."""

    def __init__(self, data: Any, where: str):
        if not isinstance(data, dict):
            raise UserError(f"{where}: expected a mapping")
        self.data = dict(data)
        self.where = where

    def take(self, key: str, kind: type | tuple, default: Any = dataclasses.MISSING) -> Any:
        if key not in self.data:
            if default is dataclasses.MISSING:
                raise UserError(f"{self.where}: missing key '{key}'")
            return default
        value = self.data.pop(key)
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
            raise UserError(f"{self.where}.{key}: expected {getattr(kind, '__name__', kind)}, got {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise UserError(f"{self.where}.{key}: must be finite, got {value!r}")
        return value

    def take_range(self, key: str, default: Any = dataclasses.MISSING, lo: float = 0.0) -> tuple[float, float]:
        value = self.take(key, (list, float), default)
        if isinstance(value, float):
            value = [value, value]
        if (
            len(value) != 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
            or value[0] > value[1]
            or value[0] < lo
        ):
            raise UserError(f"{self.where}.{key}: expected [min, max] with {lo} <= min <= max, got {value!r}")
        return float(value[0]), float(value[1])

    def finish(self) -> None:
        if self.data:
            raise UserError(f"{self.where}: unknown key '{sorted(self.data)[0]}'")


def _files(folder: Path, names: Any, where: str, suffixes: tuple[str, ...]) -> tuple[Path, ...]:
    """Files named relative to the scenario folder: each must exist and end with one of `suffixes`."""
    if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
        raise UserError(f"{where}: expected a list of file names (relative to {folder})")
    out = []
    for name in names:
        path = folder / name
        if not name.endswith(suffixes):
            raise UserError(f"{where}: '{name}' is not a {' or '.join(suffixes)} file")
        if not path.is_file():
            raise UserError(f"{where}: file '{path}' does not exist")
        out.append(path)
    return tuple(out)


def _edges(value: Any, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(e, str) and e for e in value):
        raise UserError(f"{where}: expected a non-empty list of edge ids")
    return tuple(value)


def _parse(raw: dict, yaml_path: Path) -> Scenario:
    folder = yaml_path.parent
    top = _Reader(raw, str(yaml_path))
    name = top.take("name", str, folder.name)
    description = top.take("description", str, "")
    episode_length_s = top.take("episode_length_s", float, 45.0)
    if episode_length_s <= 0:
        raise UserError(f"{yaml_path}.episode_length_s: must be > 0")

    net = _Reader(top.take("network", dict), f"{yaml_path}:network")
    where = f"{yaml_path}:network"
    source_names = net.take("sources", list, None)
    net_name = net.take("net_file", str, None)
    netconvert_options = tuple(str(o) for o in net.take("netconvert_options", list, []))
    additional_files = _files(folder, net.take("additional_files", list, []), f"{where}.additional_files", XML_SUFFIXES)
    net.finish()
    sources: list[Path] = []
    net_file = None
    if (source_names is None) == (net_name is None):
        raise UserError(f"{where}: give either 'sources' (plain XML, built with netconvert) or 'net_file' (a ready "
                        f"{NET_SUFFIXES[0]}), not {'both' if net_name else 'neither'}")
    if net_name is not None:
        net_file = _files(folder, [net_name], f"{where}.net_file", NET_SUFFIXES)[0]
        if netconvert_options:
            raise UserError(f"{where}.netconvert_options: only for 'sources'; a net_file is used as it is")
    else:
        for src in source_names:
            p = folder / str(src)
            if not str(src).endswith(SOURCE_SUFFIXES):
                raise UserError(f"{where}.sources: '{src}' is not a SUMO plain-XML source ({', '.join(SOURCE_SUFFIXES)}); "
                                f"a ready network goes in 'net_file'")
            if not p.is_file():
                raise UserError(f"{where}.sources: file '{p}' does not exist")
            sources.append(p)
        if not any(str(p).endswith(".nod.xml") for p in sources) or not any(str(p).endswith(".edg.xml") for p in sources):
            raise UserError(f"{where}.sources: needs at least one .nod.xml and one .edg.xml")

    e = _Reader(top.take("ego", dict), f"{yaml_path}:ego")
    ego = EgoSpec(
        route=_edges(e.take("route", list), f"{yaml_path}:ego.route"),
        depart_pos_m=e.take("depart_pos_m", float, 50.0),
        depart_lane=e.take("depart_lane", int, 0),
        depart_speed_mps=e.take_range("depart_speed_mps", [5.0, 8.0]),
        goal_pos_m=e.take("goal_pos_m", float, 50.0),
        length_m=e.take("length_m", float, 4.5),
        width_m=e.take("width_m", float, 1.8),
    )
    e.finish()

    t = _Reader(top.take("traffic", dict, {}), f"{yaml_path}:traffic")
    sf = _Reader(t.take("speed_factor", dict, {}), f"{yaml_path}:traffic.speed_factor")
    speed_factor = SpeedFactorSpec(
        mean=sf.take("mean", float, 1.0), std=sf.take("std", float, 0.1),
        min=sf.take("min", float, 0.75), max=sf.take("max", float, 1.2),
    )
    sf.finish()
    if not (0 < speed_factor.min <= speed_factor.mean <= speed_factor.max) or speed_factor.std < 0:
        raise UserError(f"{yaml_path}:traffic.speed_factor: need 0 < min <= mean <= max and std >= 0")
    idm_r = _Reader(t.take("idm", dict, {}), f"{yaml_path}:traffic.idm")
    idm = IdmSpec(**{f.name: idm_r.take(f.name, float, f.default) for f in dataclasses.fields(IdmSpec)})
    idm_r.finish()
    flows = []
    for i, fl in enumerate(t.take("flows", list, [])):
        fr = _Reader(fl, f"{yaml_path}:traffic.flows[{i}]")
        flow = FlowSpec(
            id=fr.take("id", str, f"flow{i}"),
            route=_edges(fr.take("route", list), f"{yaml_path}:traffic.flows[{i}].route"),
            vehicles_per_hour=fr.take("vehicles_per_hour", float),
            lane=fr.take("lane", int, None),
            depart_speed_mps=fr.take("depart_speed_mps", float, None),
        )
        fr.finish()
        if flow.vehicles_per_hour < 0:
            raise UserError(f"{yaml_path}:traffic.flows[{i}].vehicles_per_hour: must be >= 0")
        flows.append(flow)
    leaders = []
    for i, sl in enumerate(t.take("slow_leaders", list, [])):
        lr = _Reader(sl, f"{yaml_path}:traffic.slow_leaders[{i}]")
        leaders.append(SlowLeaderSpec(lane=lr.take("lane", int), ahead_m=lr.take_range("ahead_m"),
                                      speed_factor=lr.take_range("speed_factor")))
        lr.finish()
    route_files = _files(folder, t.take("route_files", list, []), f"{yaml_path}:traffic.route_files", XML_SUFFIXES)
    begin_s = t.take("begin_s", float, 0.0)
    if begin_s < 0:
        raise UserError(f"{yaml_path}:traffic.begin_s: must be >= 0")
    traffic = TrafficSpec(
        begin_s=begin_s,
        warmup_s=t.take("warmup_s", float, 20.0),
        density_range=t.take_range("density_range", [1.0, 1.0]),
        speed_factor=speed_factor, idm=idm, flows=tuple(flows), slow_leaders=tuple(leaders),
    )
    t.finish()
    safety = _parse_safety(top.take("safety", dict, {}), f"{yaml_path}:safety")
    sig = _Reader(top.take("signals", dict, {}), f"{yaml_path}:signals")
    signals = SignalSpec(random_offset=sig.take("random_offset", bool, True))
    sig.finish()
    generated = top.take("generated", dict, None)
    if generated is not None and not all(k in generated for k in ("family", "seed", "parameters")):
        raise UserError(f"{yaml_path}:generated: needs family, seed and parameters (written by "
                        "`stage-sumo scenarios generate`)")
    top.finish()
    return Scenario(name=name, folder=folder, sources=tuple(sources), ego=ego, traffic=traffic,
                    description=description, episode_length_s=episode_length_s, net_file=net_file,
                    additional_files=additional_files, route_files=route_files, yaml_path=yaml_path,
                    netconvert_options=netconvert_options, safety=safety, signals=signals, generated=generated)


def _parse_safety(raw: Any, where: str) -> SafetySpec:
    """The `safety:` section: non-negative numbers (a positive angle and horizon), and the `*_ends_episode` booleans."""
    r = _Reader(raw, where)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(SafetySpec):
        if f.type in (bool, "bool"):
            values[f.name] = r.take(f.name, bool, f.default)
            continue
        value = r.take(f.name, float, f.default)
        if value is not None and value < 0:
            raise UserError(f"{where}.{f.name}: must be >= 0, got {value!r}")
        values[f.name] = value
    r.finish()
    if not 0 < values["wrong_way_angle_deg"] <= 180:
        raise UserError(f"{where}.wrong_way_angle_deg: must be in (0, 180], got {values['wrong_way_angle_deg']!r}")
    if values["ttc_horizon_s"] <= 0:
        raise UserError(f"{where}.ttc_horizon_s: must be > 0, got {values['ttc_horizon_s']!r}")
    return SafetySpec(**values)
