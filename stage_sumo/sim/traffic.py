"""Background traffic: IDM vehicle types, and the per-episode vehicle plan drawn from the seed.

Departure times (Poisson per flow), densities and speed factors are drawn here
with numpy from the episode seed and handed to SUMO explicitly, so the traffic
of an episode is a pure function of (scenario, seed).
"""

from __future__ import annotations

import hashlib
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from stage_sumo.files import atomic_write
from stage_sumo.sim.netbuild import cache_dir
from stage_sumo.sim.netfiles import open_xml
from stage_sumo.sim.scenario import Scenario

IDM_TYPE = "idm"
EGO_TYPE = "ego_type"
EGO_ID = "ego"


@dataclass(frozen=True)
class PlannedVehicle:
    id: str
    route_id: str
    depart_s: float
    lane: int | None
    depart_speed_mps: float | None
    """None departs at the fastest safe speed ("max")."""
    speed_factor: float


@dataclass(frozen=True)
class SlowLeader:
    id: str
    lane: int
    pos_m: float
    speed_factor: float


@dataclass(frozen=True)
class TrafficPlan:
    density: float
    vehicles: tuple[PlannedVehicle, ...]
    leaders: tuple[SlowLeader, ...]


def route_id(flow_id: str) -> str:
    return f"route_{flow_id}"


def additional_file(scenario: Scenario) -> Path:
    """A SUMO additional file with the IDM type, the ego type and every route (cached by content)."""
    idm = scenario.traffic.idm
    ego = scenario.ego
    lines = [
        "<additional>",
        f'  <vType id="{IDM_TYPE}" carFollowModel="IDM" accel="{idm.accel}" decel="{idm.decel}" '
        f'emergencyDecel="{idm.emergency_decel}" tau="{idm.tau}" minGap="{idm.min_gap}" delta="{idm.delta}" '
        f'length="{idm.length_m}" width="{idm.width_m}" speedFactor="1" speedDev="0" color="0,90,255"/>',
        f'  <vType id="{EGO_TYPE}" length="{ego.length_m}" width="{ego.width_m}" minGap="0.5" '
        f'speedFactor="2" color="255,220,0"/>',
        f'  <route id="{route_id(EGO_ID)}" edges={quoteattr(" ".join(ego.route))}/>',
    ]
    for flow in scenario.traffic.flows:
        lines.append(f'  <route id="{route_id(flow.id)}" edges={quoteattr(" ".join(flow.route))}/>')
    lines.append("</additional>\n")
    return _cached_additional(scenario.name, "\n".join(lines))


def _cached_additional(stem: str, text: str) -> Path:
    """The additional file `text` in the cache, named by its content (written once, atomically)."""
    path = cache_dir() / f"{stem}-{hashlib.sha256(text.encode()).hexdigest()[:16]}.add.xml"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda tmp: tmp.write_text(text))
    return path


SUMO_DEFAULT_TYPES = ("DEFAULT_VEHTYPE", "DEFAULT_PEDTYPE", "DEFAULT_BIKETYPE", "DEFAULT_CONTAINERTYPE",
                      "DEFAULT_TAXITYPE", "DEFAULT_RAILTYPE")
"""The vehicle types SUMO defines itself (a flow without `type` is a DEFAULT_VEHTYPE)."""
_PATH_ATTRIBUTES = ("file", "output", "href")
"""Attributes of additional-file elements that name a file (relative to the file they are in)."""


def traffic_additional_files(scenario: Scenario) -> list[Path]:
    """The scenario's additional files as SUMO loads them with the ego: each one holding a `<rerouter>` that
    applies to every vehicle type is given as a copy (cached by content) in which it applies to the traffic's
    types only.

    Why: a rerouter replaces the route of any vehicle entering its edges, and SUMO offers no per-vehicle opt-out.
    Entering one, the moveToXY-placed ego got the rerouter's route but kept its old route index, and the next
    step crashed SUMO (a segmentation fault, ending the whole run: sumo-rl's 4x4loop, whose rerouters keep its
    traffic circling). The ego's route is the scenario's; the traffic is rerouted as before. In the copy, paths
    the file names (`file`, `output`, `href`) are made absolute, so they still point where they did."""
    files = list(scenario.additional_files)
    rerouted = [_has_rerouter_for_all(f) for f in files]
    if not any(rerouted):
        return files
    types = set(SUMO_DEFAULT_TYPES) | {IDM_TYPE}
    for source in (*files, *scenario.route_files):
        with open_xml(source) as f:
            for _, elem in ET.iterparse(f, events=("end",)):
                if elem.tag in ("vType", "vTypeDistribution") and elem.get("id"):
                    types.add(elem.get("id"))
                elem.clear()
    return [_for_traffic_only(f, sorted(types)) if has else f for f, has in zip(files, rerouted)]


def _has_rerouter_for_all(path: Path) -> bool:
    with open_xml(path) as f:
        for _, elem in ET.iterparse(f, events=("end",)):
            if elem.tag == "rerouter" and not (elem.get("vTypes") or "").strip():
                return True
            elem.clear()
    return False


def _for_traffic_only(path: Path, types: list[str]) -> Path:
    with open_xml(path) as f:
        tree = ET.parse(f)
    folder = path.resolve().parent
    for elem in tree.iter():
        if elem.tag == "rerouter" and not (elem.get("vTypes") or "").strip():
            elem.set("vTypes", " ".join(types))
        for key in _PATH_ATTRIBUTES:
            value = elem.get(key)
            if value and not os.path.isabs(value):
                elem.set(key, str(folder / value))
    stem = f"{path.name.split('.')[0]}-traffic-rerouters"
    return _cached_additional(stem, ET.tostring(tree.getroot(), encoding="unicode"))


def _truncated_normal(rng: np.random.Generator, n: int, mean: float, std: float, lo: float, hi: float) -> np.ndarray:
    return np.clip(rng.normal(mean, std, size=n), lo, hi) if std > 0 else np.full(n, mean)


def plan_traffic(scenario: Scenario, seed: int) -> TrafficPlan:
    """Every background vehicle of the episode: when, where and how fast it wants to go."""
    rng = np.random.default_rng([int(seed), 0x7AFF1C])
    t = scenario.traffic
    density = float(rng.uniform(*t.density_range))
    horizon_s = t.warmup_s + scenario.episode_length_s
    vehicles: list[PlannedVehicle] = []
    sf = t.speed_factor
    for flow in t.flows:
        rate_per_s = flow.vehicles_per_hour / 3600.0 * density
        if rate_per_s <= 0:
            continue
        n_max = int(rate_per_s * horizon_s * 3 + 10)
        departs = np.cumsum(rng.exponential(1.0 / rate_per_s, size=n_max))
        departs = departs[departs < horizon_s]
        factors = _truncated_normal(rng, len(departs), sf.mean, sf.std, sf.min, sf.max)
        for k, (d, f) in enumerate(zip(departs, factors)):
            vehicles.append(PlannedVehicle(
                id=f"{flow.id}.{k}", route_id=route_id(flow.id), depart_s=round(float(d), 1),
                lane=flow.lane, depart_speed_mps=flow.depart_speed_mps, speed_factor=float(f)))
    leaders = []
    for i, spec in enumerate(t.slow_leaders):
        leaders.append(SlowLeader(id=f"slow.{i}", lane=spec.lane,
                                  pos_m=float(rng.uniform(*spec.ahead_m)),
                                  speed_factor=float(rng.uniform(*spec.speed_factor))))
    vehicles.sort(key=lambda v: (v.depart_s, v.id))
    return TrafficPlan(density=density, vehicles=tuple(vehicles), leaders=tuple(leaders))
