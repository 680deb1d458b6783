"""Junction geometry: where the ego's path crosses or merges with other movements, who has the right of way, when foes arrive.

The road's facts about a junction, in one place: the scripted driver's gap
acceptance, the world's safety measures (`sim.safety`) and the episode
metrics all read them from here.

The conflicts are found geometrically from the SUMO network (every movement
through the same junction whose centre line comes within a car's width of the
ego's), so the same code serves the unprotected left turn, the right turn onto
a two-lane road and any other scenario. Edge priorities (read from the built network) only decide whose braking may be
read as giving way; the right of way proper (`foe_has_priority`) is SUMO's own
junction logic (the `<request>` response matrix of the built network), and at a
traffic signal the links' states decide it (`yields_to`): a foe on red does not
come, a green with priority (`G`) goes before a permissive one (`g`).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from stage_sumo.sim.geometry import Polyline
from stage_sumo.sim.kernels import area_occupancy, on_path
from stage_sumo.sim.lanes import LanePath, project_points
from stage_sumo.sim.netfiles import open_xml
from stage_sumo.sim.roadmap import RoadMap

SAMPLE_STEP_M = 0.25
APPROACH_M = 3.0
"""Conflict search starts this far before a junction..."""
DEPARTURE_M = 12.0
"""...and ends this far after it (a merge zone reaches into the outgoing lane)."""


def junction_of(lane_id: str) -> str:
    """SUMO internal lane ':C_11_0' belongs to junction 'C'."""
    return lane_id[1:].rsplit("_", 2)[0]


@dataclass(frozen=True)
class Conflict:
    """One foe movement's conflict zone, as arc-length intervals on both paths."""

    foe: int
    """Index into `JunctionModel.foe_paths`."""
    ego_in_s: float
    ego_out_s: float
    foe_in_s: float
    foe_out_s: float
    merge: bool
    """The foe ends in the ego's outgoing lane (it will become a leader or a follower)."""


@dataclass(frozen=True)
class FoeArrival:
    """The most urgent foe of a conflict right now."""

    time_s: float
    """Time until its front reaches the conflict zone (0 = inside it, inf = none coming)."""
    vehicle_id: str | None


MATCH_LATERAL_M = 1.6
MATCH_HEADING_RAD = math.radians(40.0)
"""A vehicle is on a foe path within this distance of it and this angle to it (`JunctionModel.locate`)."""
MERGE_CLEAR_M = 2.0
"""A merge is cleared once the ego's rear is this far into the merge zone: a foe then arrives behind the ego
and follows it (the scripted drivers' rule, `ScriptedDriverConfig.merge_clear_m`; `JunctionAhead.clear_m`)."""
STOPPED_FOE_SPEED_MPS = 1.0
"""A foe slower than this is waiting, not coming (`JunctionModel.arrivals`)."""

NO_ARRIVAL = FoeArrival(math.inf, None)
"""Nobody coming to a conflict (shared: a FoeArrival is immutable)."""


@dataclass(frozen=True)
class JunctionAhead:
    """What a driver approaching a give-way needs to know, as the world measures it (`JunctionModel.ahead`).

    The policy observes it (`observations.spec.JUNCTION_FEATURES`): at the left turn the oncoming car it must
    wait for is one of eight vehicles in the history, 60-140 m away, and the learned driver did not tell
    "brake, it reaches the conflict area in 4 s" from "go, it is 9 s away" (docs/results/issue11). The
    scripted expert decides on exactly this time, so the policy is given it as a number.
    """

    distance_m: float = math.inf
    """Path metres from the ego's front to the first conflict area it has not cleared (0 inside one;
    inf: no junction movement ahead on the ego's lane)."""
    priority_arrival_s: float = math.inf
    """Seconds until the first vehicle the ego must give way to (or one already clearing the junction)
    reaches one of those areas at its current speed (0: in one now; inf: none within the world's view)."""
    give_way: bool = False
    """One of those areas is shared with a movement that has the right of way over the ego's now."""
    next_priority_arrival_s: float = math.inf
    """The same for the next such vehicle, another than that first one: what the ego faces once the first has
    passed (inf: nobody else). At the left turn a car often follows the one in the area by a second or two;
    with the first time alone a driver cannot tell "go as it clears" from "wait for the one behind it"."""
    clear_m: float = math.inf
    """Path metres the ego's front still travels until it is clear of those areas: its rear out of each crossing
    area, `MERGE_CLEAR_M` into each merge area (the scripted drivers' rule; `drivers.shield` times the crossing
    with it)."""


class JunctionModel:
    """The conflicts of one junction on the ego's lane path, and the foes approaching them."""

    def __init__(self, roadmap: RoadMap, path: LanePath, entry_s: float, exit_s: float,
                 ego_width_m: float, foe_width_m: float = 1.8, clearance_m: float = 0.4):
        self.entry_s, self.exit_s = entry_s, exit_s
        k = path.lane_index_at(entry_s + 1e-3)
        self.junction = junction_of(path.lane_ids[k])
        incoming_edge = roadmap.lanes[path.lane_ids[max(k - 1, 0)]].edge_id
        outgoing_lane = next((path.lane_ids[j] for j in range(k, len(path.lane_ids)) if not path.internal[j]), None)
        self.foe_paths: list[LanePath] = []
        self.foe_yields: list[bool] = []
        """Per foe path: it comes from a road of lower priority than the ego's, so it must give way."""
        self.foe_has_priority: list[bool] = []
        """Per foe path: SUMO's junction logic makes the ego's movement yield to it."""
        self.foe_must_yield: list[bool] = []
        """Per foe path: SUMO's junction logic makes it yield to the ego's movement."""
        priorities = edge_priorities(str(roadmap.net_file))
        ego_priority = priorities.get(incoming_edge, 0)
        ego_link = _link(roadmap, path.lane_ids[max(k - 1, 0)], path.lane_ids[k], outgoing_lane)
        self.signal = _signal(ego_link)
        """(signal id, link index) of the ego's movement, None if it is unsignalised."""
        self.foe_signals: list[tuple[str, int] | None] = []
        for chain in _movements(roadmap, self.junction):
            foe_edge = roadmap.lanes[chain[0]].edge_id
            if foe_edge == incoming_edge:
                continue  # same road as the ego: those are leaders and followers, not foes
            self.foe_paths.append(LanePath.build(roadmap, chain))
            self.foe_yields.append(priorities.get(foe_edge, 0) < ego_priority)
            foe_link = _link(roadmap, chain[0], chain[1], chain[-1])
            self.foe_has_priority.append(_forbids(roadmap, foe_link, ego_link))
            self.foe_must_yield.append(_forbids(roadmap, ego_link, foe_link))
            self.foe_signals.append(_signal(foe_link))
        threshold = ego_width_m / 2 + foe_width_m / 2 + clearance_m
        ego_s = np.arange(entry_s - APPROACH_M, exit_s + DEPARTURE_M, SAMPLE_STEP_M)
        ego_s = ego_s[(ego_s >= 0) & (ego_s <= path.length)]
        ego_pts = path.line.sample(ego_s)
        ego_sub = Polyline(ego_pts)
        conflicts = []
        for i, foe in enumerate(self.foe_paths):
            (f_in, f_out), = foe.junctions[:1] or [(0.0, 0.0)]
            foe_s = np.arange(max(f_in - APPROACH_M, 0.0), min(f_out + DEPARTURE_M, foe.length), SAMPLE_STEP_M)
            foe_pts = foe.line.sample(foe_s)
            if len(foe_pts) < 2:
                continue
            foe_sub = Polyline(foe_pts)
            d_ego = project_points(foe_sub, ego_pts[:, 0], ego_pts[:, 1])[3]
            hit = np.flatnonzero(d_ego < threshold)
            if not len(hit):
                continue
            d_foe = project_points(ego_sub, foe_pts[:, 0], foe_pts[:, 1])[3]
            hit_f = np.flatnonzero(d_foe < threshold)
            merge = outgoing_lane is not None and foe.lane_ids[-1] == outgoing_lane
            conflicts.append(Conflict(
                foe=i, ego_in_s=float(ego_s[hit[0]]), ego_out_s=float(ego_s[hit[-1]]),
                foe_in_s=float(foe_s[hit_f[0]]) if len(hit_f) else float(foe_s[0]),
                foe_out_s=float(foe_s[hit_f[-1]]) if len(hit_f) else float(foe_s[-1]), merge=merge))
        self.conflicts = sorted(conflicts, key=lambda c: c.ego_in_s)
        self.ego_line = path.line
        self.area_reach_m = threshold
        """A vehicle whose axis comes this close to the ego's path inside a conflict's interval is in that area."""
        self._area_points: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        """Conflict k -> arc lengths of the ego path's points sampled across it, their x and their y (made once)."""
        self._conflict_foes = sorted({c.foe for c in self.conflicts})
        self._conflicts_by_foe: dict[int, list[int]] = {}
        """Foe path -> its conflicts' indices, in the order of `conflicts` (`arrivals`)."""
        for k, c in enumerate(self.conflicts):
            self._conflicts_by_foe.setdefault(c.foe, []).append(k)
        self._foes_of_lane: dict[str, list[int]] = {}
        """Lane id -> the conflicting foe paths that run on it (`locate` looks each vehicle's lane up once)."""
        for f in self._conflict_foes:
            for lane_id in self.foe_paths[f].lane_ids:
                self._foes_of_lane.setdefault(lane_id, []).append(f)

    def in_area(self, k: int, traffic, idx: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which of the located vehicles (`idx`, `s` from `locate`) occupy conflict area k right now,
        and where on the ego's path (arc length) each comes closest to it.

        On the foe's path within the conflict's interval, and near the ego's path within
        its interval: a vehicle that shares its first lane with the foe movement but goes
        elsewhere is on the foe path without being in the area.
        """
        c = self.conflicts[k]
        if not len(idx):
            return np.zeros(0, dtype=bool), np.zeros(0)
        if k not in self._area_points:
            area_s = np.arange(c.ego_in_s, c.ego_out_s + SAMPLE_STEP_M, SAMPLE_STEP_M)
            area = self.ego_line.sample(area_s)
            self._area_points[k] = (area_s, np.ascontiguousarray(area[:, 0]), np.ascontiguousarray(area[:, 1]))
        return area_occupancy(np.asarray(idx, dtype=np.int64), np.asarray(s, dtype=np.float64), traffic.x, traffic.y,
                              traffic.heading_cos, traffic.heading_sin, traffic.length, c.foe_in_s, c.foe_out_s,
                              *self._area_points[k], self.area_reach_m)

    def signal_state(self, state_of) -> str:
        """The ego movement's signal state now ('' unsignalised); `state_of(tls_id, link_index) -> str`."""
        return state_of(*self.signal) if self.signal is not None else ""

    def yields_to(self, state_of=None) -> list[bool]:
        """Per foe path: must the ego's movement give way to it now?

        Unsignalised (or a signal that is off): SUMO's junction logic (`foe_has_priority`).
        Signalised: a foe on red does not come; a higher green goes first (`G` and amber,
        which a foe is clearing on, before a permissive `g`/`s`); between equals SUMO's
        logic decides. `state_of(tls_id, link_index) -> str` reads the signals (None: no signals).
        """
        if state_of is None or (self.signal is None and not any(self.foe_signals)):
            return list(self.foe_has_priority)
        ego_rank = _rank(self.signal_state(state_of))
        out = []
        for i, sig in enumerate(self.foe_signals):
            foe_state = state_of(*sig) if sig is not None else ""
            foe_rank = _rank(foe_state)
            if foe_state in _RED:
                out.append(False)
            elif ego_rank is None or foe_rank is None or ego_rank == foe_rank:
                out.append(self.foe_has_priority[i])
            else:
                out.append(foe_rank > ego_rank)
        return out

    @property
    def entry_area_s(self) -> float:
        """Arc length (on the ego's path) where the first conflict area begins."""
        return self.conflicts[0].ego_in_s

    def locate(self, traffic, match_lateral_m: float = MATCH_LATERAL_M,
               match_heading_rad: float = MATCH_HEADING_RAD) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Foe path index -> (traffic positions on it, their centre's arc length), for foes with a conflict.

        A vehicle on a lane that several movements start from (straight on, or
        turning) is placed on all of them: nobody outside it knows where it goes.
        """
        out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        if len(traffic) == 0:
            return out
        lane_ids = getattr(traffic, "lane_ids", None)
        known = lane_ids is not None and any(lane_ids)  # SUMO says which lane: only those on the foe's lanes
        if known:
            on_foe: dict[int, list[int]] = {f: [] for f in self._conflict_foes}
            for j, lane in enumerate(lane_ids):
                for f in self._foes_of_lane.get(lane, ()):
                    on_foe[f].append(j)
        for foe_index in self._conflict_foes:
            foe = self.foe_paths[foe_index]
            pick = np.array(on_foe[foe_index], dtype=int) if known else np.arange(len(traffic))
            if not len(pick):
                out[foe_index] = (pick, np.zeros(0))
                continue
            ok, s = on_path(traffic.x, traffic.y, traffic.heading, pick, match_lateral_m, match_heading_rad, foe.length,
                            *foe.line.segment_arrays)
            out[foe_index] = (pick[ok], s[ok])
        return out

    def arrivals(self, traffic, accel: np.ndarray | None = None, stopped_speed_mps: float = STOPPED_FOE_SPEED_MPS,
                 match_lateral_m: float = MATCH_LATERAL_M, match_heading_rad: float = MATCH_HEADING_RAD,
                 priority_only: bool = False, yield_to: list[bool] | None = None,
                 located: dict | None = None) -> list[FoeArrival]:
        """For each conflict (same order as `conflicts`), the foe that reaches it first.

        A vehicle on a lane that several movements start from (straight on, or
        turning) is counted on all of them: the ego cannot know where it goes.
        A foe slower than `stopped_speed_mps` is waiting and only a problem while
        it stands inside the zone. A moving foe is assumed to keep its speed;
        only a foe that must give way (minor road) is also assumed to keep braking
        if it brakes (`accel`, m/s², per vehicle), so that one slowing down to
        stop at its line reads as yielding. A foe with priority that brakes is
        more likely slowing for its own turn, so its braking is not trusted.
        `priority_only` leaves out the foes the ego does not have to yield to (`foe_has_priority`);
        `yield_to` (per foe path, e.g. `yields_to()`) does so with the signals' say, except for vehicles
        already past their own stop line (inside the junction), which still count: having the right of
        way is no reason to drive into someone clearing the junction.
        `located`: this step's `locate(traffic)` with the default matching, when the caller has it already.
        """
        out = [NO_ARRIVAL] * len(self.conflicts)
        if len(traffic) == 0 or not self.conflicts:
            return out
        for k, t, j in self._foe_times(traffic, accel, stopped_speed_mps, match_lateral_m, match_heading_rad,
                                       priority_only, yield_to, located):
            if t < out[k].time_s:
                out[k] = FoeArrival(t, traffic.ids[j])
        return out

    def _foe_times(self, traffic, accel: np.ndarray | None = None, stopped_speed_mps: float = STOPPED_FOE_SPEED_MPS,
                   match_lateral_m: float = MATCH_LATERAL_M, match_heading_rad: float = MATCH_HEADING_RAD,
                   priority_only: bool = False, yield_to: list[bool] | None = None, located: dict | None = None):
        """(conflict index, arrival time, traffic position) of every located foe that is coming to a conflict
        (`arrivals`' rules), foe path by foe path, vehicle by vehicle, conflict by conflict."""
        if located is None:
            located = self.locate(traffic, match_lateral_m, match_heading_rad)
        # Python floats, converted once: the loop below visits a handful of scalars, and numpy's scalar
        # indexing cost more than the arithmetic (the values and their IEEE arithmetic are the same).
        lengths, speeds = traffic.length.tolist(), traffic.speed.tolist()
        for foe_index, conflict_ids in self._conflicts_by_foe.items():
            if priority_only and not self.foe_has_priority[foe_index]:
                continue
            clearing_only = yield_to is not None and not yield_to[foe_index]
            foe_entry = self.foe_paths[foe_index].junctions[0][0] if self.foe_paths[foe_index].junctions else 0.0
            trust_braking = self.foe_yields[foe_index] and accel is not None
            idx, s_on = located[foe_index]
            for j, s_j in zip(idx.tolist(), s_on.tolist()):
                front = s_j + lengths[j] / 2
                rear = s_j - lengths[j] / 2
                v = speeds[j]
                a = min(float(accel[j]), 0.0) if trust_braking else 0.0
                for k in conflict_ids:
                    c = self.conflicts[k]
                    if rear > c.foe_out_s:
                        continue  # already through
                    if front >= c.foe_in_s:
                        t = 0.0
                    elif v < stopped_speed_mps or (clearing_only and front < foe_entry):
                        continue
                    else:
                        t = arrival_time(c.foe_in_s - front, v, a)
                    yield k, t, j

    def ahead(self, front_s: float, rear_s: float, traffic, yield_to: list[bool],
              located: dict | None = None) -> JunctionAhead:
        """The junction as seen by an ego whose front and rear are at these arc lengths of its path.

        Only the conflict areas the ego's rear has not left count. Foes keep their speed (no braking is
        trusted: a policy should not bet on a foe stopping), as for `JunctionRecord.accepted_gap_s`;
        `yield_to` per foe path (`yields_to()`), foes without the right of way only while clearing the junction;
        `located` as for `arrivals`.
        """
        remaining = [k for k, c in enumerate(self.conflicts) if rear_s <= c.ego_out_s]
        if not remaining:
            return JunctionAhead()
        distance = max(0.0, min(self.conflicts[k].ego_in_s for k in remaining) - front_s)
        first = {}  # traffic position -> its soonest arrival at a remaining area
        if len(traffic):
            counted = set(remaining)
            for k, t, j in self._foe_times(traffic, yield_to=yield_to, located=located):
                if k in counted and t < first.get(j, math.inf):
                    first[j] = t
        times = sorted(first.values())
        arrival = times[0] if times else math.inf
        following = times[1] if len(times) > 1 else math.inf
        give_way = any(yield_to[self.conflicts[k].foe] for k in remaining)
        clear = max(0.0, max((c.ego_in_s + MERGE_CLEAR_M if c.merge else c.ego_out_s) - rear_s
                             for c in (self.conflicts[k] for k in remaining)))
        return JunctionAhead(distance, arrival, give_way, following, clear)


def watched_junctions(roadmap: RoadMap, path: LanePath, ego_width_m: float) -> list[JunctionModel]:
    """The junctions of `path` a driver must watch: those with a conflict area or a signal (a plain join of
    two edges is none)."""
    models = (JunctionModel(roadmap, path, a, b, ego_width_m) for a, b in path.junctions)
    return [m for m in models if m.conflicts or m.signal is not None]


def arrival_time(distance_m: float, speed_mps: float, accel_mps2: float) -> float:
    """Time to cover a distance at constant acceleration (inf if a braking vehicle stops short of it)."""
    if accel_mps2 > -0.3:  # measurement noise: treat as constant speed
        return distance_m / speed_mps
    disc = speed_mps * speed_mps + 2.0 * accel_mps2 * distance_m
    if disc <= 0.0:
        return math.inf
    return (speed_mps - math.sqrt(disc)) / -accel_mps2


@lru_cache(maxsize=16)
def edge_priorities(net_file: str) -> dict[str, int]:
    """Edge id -> SUMO road priority, read from a built .net.xml (RoadMap does not keep it)."""
    out = {}
    with open_xml(net_file) as f:
        for _, elem in ET.iterparse(f, events=("end",)):
            if elem.tag == "edge":
                if elem.get("function") != "internal" and elem.get("priority") is not None:
                    out[elem.get("id")] = int(elem.get("priority"))
                elem.clear()
    return out


def _link(roadmap: RoadMap, from_lane: str, via_or_to: str, to_lane: str | None):
    """The sumolib connection of a movement (None if the network has no such connection)."""
    lane = roadmap.net.getLane(from_lane)
    for conn in lane.getOutgoing():
        if conn.getViaLaneID() == via_or_to or (to_lane is not None and conn.getToLane().getID() == to_lane
                                               and not conn.getViaLaneID()):
            return conn
    return next((c for c in lane.getOutgoing() if to_lane is not None and c.getToLane().getID() == to_lane), None)


_RED = frozenset("ru")


def _rank(state: str) -> int | None:
    """Signal precedence of a link state: green with priority or amber 2, permissive green 1, none/off None."""
    if state in ("G", "y"):
        return 2
    if state in ("g", "s"):
        return 1
    return None


def _signal(conn) -> tuple[str, int] | None:
    """(signal id, link index) of a sumolib connection, None if unsignalised."""
    if conn is None or not conn.getTLSID():
        return None
    return conn.getTLSID(), int(conn.getTLLinkIndex())


UNREGULATED_TYPES = frozenset({"unregulated"})
"""Junction types without right-of-way rules: SUMO's vehicles cross them without yielding to anyone, and the
network holds no foe matrix for them."""


def _forbids(roadmap: RoadMap, prohibitor, prohibited) -> bool:
    """SUMO's right of way: must `prohibited` (a connection) yield to `prohibitor`? Never at a junction without
    rules (`UNREGULATED_TYPES`): sumolib's lookup in its empty request table was a KeyError, ending the episode
    of any route through one (a netgenerate spider's centre on the way to the junction it turns at)."""
    if prohibitor is None or prohibited is None:
        return False
    node = prohibited.getFrom().getToNode()
    if node.getType() in UNREGULATED_TYPES:
        return False
    return bool(node.forbids(prohibitor, prohibited))


def traffic_accel(history, traffic, step_length_s: float, window: int = 3) -> np.ndarray:
    """Each vehicle's acceleration (m/s²) over the last `window` steps of a world history; 0 if unseen."""
    accel = np.zeros(len(traffic))
    if len(history) <= window:
        return accel
    past = history[-1 - window].traffic
    speed_then = dict(zip(past.ids, past.speed))
    dt = window * step_length_s
    for j, vid in enumerate(traffic.ids):
        v0 = speed_then.get(vid)
        if v0 is not None:
            accel[j] = (traffic.speed[j] - v0) / dt
    return accel


def _movements(roadmap: RoadMap, junction: str) -> list[list[str]]:
    """Every lane chain through `junction`: [incoming lane, internal lanes..., outgoing lane]."""
    chains = []
    edges = sorted({lane.edge_id for lane in roadmap.lanes.values() if not lane.internal})
    for lane in roadmap.lanes.values():
        if lane.internal:
            continue
        for edge in edges:
            for chain in roadmap.lane_successors(lane.id, edge):
                inner = [c for c in chain[:-1] if c in roadmap.lanes]
                if inner and junction_of(inner[0]) == junction:
                    chains.append([lane.id, *[c for c in chain if c in roadmap.lanes]])
    return chains
