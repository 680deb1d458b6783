"""Surrogate safety measures of the ego, every step: TTC, DRAC, PET, forced braking, conflicts, wrong way.

Facts about the world, measured beside collisions and read by everyone else
(drivers, collect metrics, drive reports, eval): nobody recomputes them.
Definitions and thresholds are in docs/safety.md; in short:

- **TTC** (time-to-collision): the first time at which the ego's box and another
  vehicle's box would overlap if both kept their speed on their current paths:
  the other vehicles on their lanes, the ego on its junction movement inside a
  junction, else on its lane (a lane change in progress ends in the lane it
  heads for), searched up to `ttc_horizon_s`; +inf if never.
- **DRAC** (deceleration rate to avoid a crash): |relative velocity| / (2 TTC),
  the constant deceleration of the relative motion that stops it at contact (for
  a follower this is the classic Δv² / (2 gap)).
- **PET** (post-encroachment time) at the junction's conflict areas: the time
  from one road user leaving a conflict area to the other entering it.
- **forced braking** (`max_decel_caused`): the hardest deceleration, read from
  SUMO's own vehicle state (`VAR_ACCELERATION`), of any vehicle that has the ego
  in its path: the ego in the corridor ahead of it with nobody in between, or the
  ego inside a junction conflict area the vehicle is heading into.

SUMO's `device.ssm` is not used: it sees the moveToXY-placed ego only through the
lane SUMO mapped it onto (see docs/safety.md for what it misses), and it reports
through an output file at the end of each encounter, not per step.

A `conflict` is braking harder than the scenario's limit by a vehicle that has the
right of way over the ego (or follows it), or a TTC below the threshold while both move.
A `red_light` is the ego's front crossing a stop line whose signal has shown red for
longer than the scenario's grace time (the crossing itself is `sim.signals`' fact).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from stage_sumo.sim.ego import EgoParams, EgoState
from stage_sumo.sim.geometry import Polyline, PolylineStack, numpy_cos_sin, wrap_angle
from stage_sumo.sim.junction import JunctionAhead, JunctionModel
from stage_sumo.sim.kernels import collision_course, ego_in_corridors, poses_along, step_summary
from stage_sumo.sim.lanes import LanePath
from stage_sumo.sim.roadmap import Lane, RoadMap
from stage_sumo.sim.scenario import SafetySpec
from stage_sumo.sim.signals import RED_STATES, SignalStep

TTC_STEP_S = 0.1
"""Resolution of the TTC search (one simulation step)."""
PATH_MIN_LOOKAHEAD_M = 10.0
PATH_LOOKAHEAD_S = 4.0
"""A vehicle's path is the corridor ahead of its front, max(10 m, 4 s at its speed) long..."""
PATH_MARGIN_M = 0.3
"""...and its width plus this on each side."""
FOLLOWER_ANGLE_RAD = math.radians(60.0)
"""A vehicle with the ego in its path and within this angle of the ego's heading is following it."""
STOP_ZONE_M = 20.0
"""`stopped_before_junction` looks at the last this many metres (ego front) before the first conflict area."""
JUNCTION_WATCH_BEFORE_M = 50.0
"""Foes are placed on the conflict areas' paths (PET, junction braking) from this far before the junction."""


@dataclass(frozen=True)
class SafetyEvent:
    """A conflict, a wrong-way drive or a red light run: who or what, when, and the measured value."""

    kind: str
    """"conflict", "wrong_way" or "red_light"."""
    t: float
    measure: str
    """"decel_mps2" (the other vehicle's braking), "ttc_s", "heading_diff_deg" (wrong way), or "red_for_s"
    (how long the signal had shown red when the ego's front crossed its stop line; null: since before the ego
    appeared)."""
    value: float
    vehicle_id: str | None = None
    """The other vehicle (conflicts)."""
    lane_id: str | None = None
    """The lane driven against (wrong way), or the lane whose stop line was crossed (red light)."""
    signal_id: str | None = None
    """The traffic signal run (red light)."""

    def as_dict(self) -> dict:
        out = {"kind": self.kind, "t": round(self.t, 3), "measure": self.measure, "value": _finite(self.value, 3),
               "vehicle_id": self.vehicle_id, "lane_id": self.lane_id}
        if self.signal_id is not None:
            out["signal_id"] = self.signal_id
        return out


@dataclass(frozen=True)
class SafetyStep:
    """The safety measures at one step."""

    min_ttc_s: float = math.inf
    ttc_vehicle: str | None = None
    max_drac_mps2: float = 0.0
    max_decel_caused: float = 0.0
    """Hardest braking (m/s², >= 0) of a vehicle that has the ego in its path."""
    decel_vehicle: str | None = None
    pet_s: float = math.nan
    """A post-encroachment time completed at this step (NaN: none)."""
    conflict: SafetyEvent | None = None
    """This step is in conflict (whether or not the episode ends on it)."""
    wrong_way: SafetyEvent | None = None
    red_light: SafetyEvent | None = None
    """The ego's front crossed a stop line on red at this step (whether or not the episode ends on it)."""
    junction: JunctionAhead = field(default_factory=JunctionAhead)
    """The junction movement the ego is on or approaching (from its lane before the junction): how far
    its next conflict area is and when a vehicle it must give way to gets there (the policy observes it)."""


@dataclass
class JunctionRecord:
    """The ego's behaviour at the first junction conflict area of its route (None: never got there)."""

    entry_speed: float | None = None
    """m/s when its front entered the first conflict area."""
    stopped_before_junction: bool | None = None
    """Slower than `stopped_speed_mps` in the last `STOP_ZONE_M` before that area (None: no junction)."""
    accepted_gap_s: float | None = None
    """Time to arrival of the nearest priority vehicle at the conflict areas at entry (+inf: none)."""


@dataclass
class _Movement:
    """One way through a junction of the route, with its conflicts."""

    path: LanePath
    model: JunctionModel
    first: bool
    """The first junction of the route (the one `JunctionRecord` describes)."""


@dataclass
class _Tally:
    """Episode accumulators."""

    record: JunctionRecord = field(default_factory=JunctionRecord)
    min_ttc_s: float = math.inf
    max_drac_mps2: float = 0.0
    max_decel_caused: float = 0.0
    min_pet_s: float = math.inf
    conflicts: int = 0
    red_lights: int = 0
    events: list = field(default_factory=list)
    in_conflict_with: set = field(default_factory=set)


class SafetyMonitor:
    """Measures one episode's safety, step by step (`reset`, then `measure` after every world step)."""

    def __init__(self, roadmap: RoadMap, spec: SafetySpec, params: EgoParams, idm_decel_mps2: float,
                 step_length_s: float):
        self.roadmap, self.spec, self.params = roadmap, spec, params
        self.step_length_s = step_length_s
        self.decel_limit_mps2 = spec.conflict_decel_limit(idm_decel_mps2)
        self.signal_state_of = None
        """`sim.signals.RouteSignals.state_of` where the route has signals (the world sets it): who has the
        right of way at a signalised junction depends on the signals' states (`JunctionModel.yields_to`)."""
        self._movements = self._route_movements()
        self._lane_lines: dict = {}
        self._line_stack = PolylineStack()
        """The lane polylines `_lane_line` made, stacked for the compiled TTC (`_lane_path_index`)."""
        self._stack_index: dict[str, int] = {}
        """lane id -> its line's index in `_line_stack` (-1: not a lane of the map), filled as lanes are met."""
        self.reset()

    def _route_movements(self) -> dict[str, list[_Movement]]:
        """Incoming lane id -> every movement from it into the next route edge that has conflicts."""
        rm = self.roadmap
        out: dict[str, list[_Movement]] = {}
        route = list(rm.route_edges)
        first_junction = None
        for a, b in zip(route, route[1:]):
            for lane in rm.lanes_of_edge(a):
                for chain in rm.lane_successors(lane.id, b):
                    path = LanePath.build(rm, [lane.id, *chain])
                    if not path.junctions:
                        continue
                    entry, exit_ = path.junctions[0]
                    model = JunctionModel(rm, path, entry, exit_, self.params.width_m)
                    if not model.conflicts:
                        continue
                    first_junction = first_junction or model.junction
                    out.setdefault(lane.id, []).append(_Movement(path, model, model.junction == first_junction))
        return out

    @property
    def has_junction(self) -> bool:
        return bool(self._movements)

    def reset(self) -> None:
        self.tally = _Tally()
        if self._movements:
            self.tally.record.stopped_before_junction = False
        self._movement: _Movement | None = None
        self._s = 0.0
        self._entered: set[str] = set()
        self._zone_state: dict[tuple[str, int], list] = {}
        self._rear_passes: dict[str, tuple[list, list]] = {}

    # -- per step -----------------------------------------------------------------------------
    def measure(self, t: float, ego: EgoState, lane: Lane | None, traffic,
                signal: SignalStep | None = None) -> SafetyStep:
        """The measures at time t (s) for the ego on `lane` (None: on no lane) among `traffic`;
        `signal`: the world's signal step (its stop-line crossing is judged here)."""
        spec = self.spec
        wrong = self._wrong_way(t, ego)
        red = self._red_light(t, signal)
        movement = self._active_movement(ego, lane)
        ttc, drac = self._collision_course(ego, traffic, self._ego_path(ego, lane, movement), spec.ttc_horizon_s)
        located = self._locate(movement, traffic)
        # Who the tracked movement gives way to now, once a step (the forced braking and the junction ahead).
        yields = self._movement.model.yields_to(self.signal_state_of) if self._movement is not None else None
        decel, counts, vehicle_in_path = self._forced_braking(ego, traffic, movement, located, yields)
        pet = self._post_encroachment(t, movement, located, traffic)
        if movement is not None and movement.first:
            self._junction_record(ego, movement, traffic)

        junction = self._junction_ahead(traffic, yields, located if movement is not None else None)
        if not len(traffic):
            step = SafetyStep(pet_s=pet, wrong_way=wrong, red_light=red, junction=junction)
            self._tally_step(step, set())
            return step
        hard, close, k, d, max_drac, flags = self._summarise(ego, traffic, ttc, drac, decel, counts, vehicle_in_path)
        ids = traffic.ids
        in_conflict = {ids[j] for j in np.flatnonzero(flags).tolist()}
        conflict = None
        if hard >= 0:
            conflict = SafetyEvent("conflict", t, "decel_mps2", float(decel[hard]), vehicle_id=ids[hard])
        elif close >= 0:
            conflict = SafetyEvent("conflict", t, "ttc_s", float(ttc[close]), vehicle_id=ids[close])
        min_ttc = float(ttc[k])
        caused = float(decel[d]) if d >= 0 else 0.0
        step = SafetyStep(
            min_ttc_s=min_ttc, ttc_vehicle=ids[k] if math.isfinite(min_ttc) else None,
            max_drac_mps2=float(max_drac), max_decel_caused=caused,
            decel_vehicle=ids[d] if d >= 0 and caused > 0 else None,
            pet_s=pet, conflict=conflict, wrong_way=wrong, red_light=red, junction=junction)
        self._tally_step(step, in_conflict)
        return step

    def _junction_ahead(self, traffic, yields: list[bool] | None, located: dict | None) -> JunctionAhead:
        """`JunctionModel.ahead` for the movement `_active_movement` tracks, at any distance before it;
        `located`: this step's foes on it where `measure` placed them already (within the watch distance)."""
        m = self._movement
        if m is None:
            return JunctionAhead()
        half = self.params.length_m / 2
        return m.model.ahead(self._s + half, self._s - half, traffic, yields, located)

    def junction_ahead_other_turns(self, ego: EgoState, traffic) -> list[JunctionAhead]:
        """`SafetyStep.junction` for each other movement from the tracked movement's approach lane.

        Until the ego is in a conflict area the tracked movement is a guess (the one keeping the lane index,
        then the internal lane the ego's centre is on, and a tight and a wide turn's internal lanes overlap at
        their start): a driver may still turn into another lane of the next edge, where other vehicles have
        the right of way. For the give-way shield, which must hold a gap for whichever turn the policy takes;
        [] with no other movement. The ego is placed on each by projection."""
        m = self._movement
        if m is None:
            return []
        options = self._movements.get(m.path.lane_ids[0], [])
        if len(options) < 2:
            return []
        half = self.params.length_m / 2
        out = []
        for o in options:
            if o is m:
                continue
            s = o.path.line.project(ego.x, ego.y, self._s - 10.0, self._s + 10.0).s
            out.append(o.model.ahead(s + half, s - half, traffic, o.model.yields_to(self.signal_state_of)))
        return out

    def _tally_step(self, step: SafetyStep, in_conflict: set[str]) -> None:
        tl = self.tally
        tl.min_ttc_s = min(tl.min_ttc_s, step.min_ttc_s)
        tl.max_drac_mps2 = max(tl.max_drac_mps2, step.max_drac_mps2)
        tl.max_decel_caused = max(tl.max_decel_caused, step.max_decel_caused)
        if math.isfinite(step.pet_s):
            tl.min_pet_s = min(tl.min_pet_s, step.pet_s)
        new = in_conflict - tl.in_conflict_with  # one conflict per vehicle, however many steps it lasts
        if new and step.conflict is not None:
            tl.conflicts += len(new)
            tl.events.append(step.conflict)
        tl.in_conflict_with |= in_conflict
        if step.wrong_way is not None and not any(e.kind == "wrong_way" for e in tl.events):
            tl.events.append(step.wrong_way)
        if step.red_light is not None:  # one per stop line crossed
            tl.red_lights += 1
            tl.events.append(step.red_light)

    def _red_light(self, t: float, signal: SignalStep | None) -> SafetyEvent | None:
        crossed = signal.crossed if signal is not None else None
        if crossed is None or crossed.state not in RED_STATES or not crossed.state:
            return None
        if crossed.state_for_s <= self.spec.red_light_grace_s:
            return None
        return SafetyEvent("red_light", t, "red_for_s", crossed.state_for_s, lane_id=crossed.from_lane,
                           signal_id=crossed.tls_id)

    def _wrong_way(self, t: float, ego: EgoState) -> SafetyEvent | None:
        hit = self.roadmap.opposing_lane(ego.x, ego.y, ego.heading, math.radians(self.spec.wrong_way_angle_deg))
        if hit is None:
            return None
        lane, angle = hit
        return SafetyEvent("wrong_way", t, "heading_diff_deg", math.degrees(angle), lane_id=lane.id)

    def _lane_line(self, lane_id: str):
        """Polyline of a lane and, for an internal lane, of the way on into the normal lane it leads to."""
        line = self._lane_lines.get(lane_id)
        if line is None:
            line = self._lane_lines[lane_id] = self.roadmap.lane_path_line(self.roadmap.lanes_ahead(lane_id))
        return line

    def _ego_path(self, ego: EgoState, lane: Lane | None, movement: _Movement | None) -> EgoPath | None:
        """The path the ego keeps for the TTC: its junction movement inside a junction, else its lane.

        On a lane the ego keeps its speed along the lane and across it (its heading
        relative to the lane), and a sideways movement ends at the centre of the lane
        it heads for: its own lane's when drifting back to it, else the neighbour's on
        the same road (a lane change ends there, it does not sweep on over the next
        lane); with no neighbour that way it keeps its offset. Off every lane: None
        (heading and yaw rate, `time_to_collision`).
        """
        if movement is not None and lane is not None and lane.internal:
            return EgoPath(movement.path.line, self._s, ego.speed)
        if lane is None:
            return None
        line = self._lane_line(lane.id)
        proj = line.project(ego.x, ego.y)
        rel = wrap_angle(ego.heading - proj.direction)
        along, across = ego.speed * math.cos(rel), ego.speed * math.sin(rel)
        lateral = proj.lateral
        stop = lateral
        if across != 0.0:
            side = 1 if across > 0 else -1
            if side * lateral < 0.0:
                stop = 0.0  # back to the centre of its own lane
            else:
                beside = self.roadmap.neighbour_lane(lane, side)
                if beside is not None:
                    stop = side * (lane.width + beside.width) / 2
        return EgoPath(line, proj.s, along, lateral, across, stop)

    # -- the hot paths: `safety_reference.ReferenceSafetyMonitor` swaps in the straightforward versions that
    # these must reproduce exactly (tests/test_safety_equivalence.py; timed by `stage-sumo bench --part safety`).
    def _collision_course(self, ego: EgoState, traffic, ego_path: EgoPath | None, horizon_s: float):
        """(TTC, DRAC) per vehicle; the vehicles that cannot reach the ego within the horizon are culled once."""
        if len(traffic) == 0:
            return time_to_collision(ego, self.params, traffic, horizon_s, ego_path)
        cand = _reachable(ego, self.params, traffic, horizon_s)
        return time_to_collision(ego, self.params, traffic, horizon_s, ego_path, cand, self._lane_path_index(traffic, cand),
                                 self._line_stack)

    def _summarise(self, ego: EgoState, traffic, ttc, drac, decel, counts, in_path):
        """The step's reductions over its vehicles (`kernels.step_summary`): (hardest-braking vehicle forced over the
        limit, soonest-TTC close one, argmin TTC, hardest-braking one with the ego in its path, max DRAC,
        per-vehicle in-conflict flags); -1 where there is none."""
        spec = self.spec
        flags = np.empty(len(traffic), dtype=np.bool_)
        hard, close, k, d, max_drac = step_summary(ttc, drac, decel, counts, in_path, traffic.speed, ego.speed,
                                                   spec.moving_speed_mps, self.decel_limit_mps2, spec.conflict_ttc_s,
                                                   flags)
        return hard, close, k, d, max_drac, flags

    def _lane_path_index(self, traffic, cand: np.ndarray) -> np.ndarray:
        """Per candidate in `cand`: the `_line_stack` index of the polyline it follows, -1 for none.

        The lane is SUMO's own. On an internal lane the way on is known (the internal chain into
        one outgoing lane); on a normal lane it is that lane (which way it turns next is unknown,
        so straight on); off every lane of the map, straight on.
        """
        lane_ids, known = traffic.lane_ids, self._stack_index
        index = [known.get(lane_ids[j]) for j in cand.tolist()]
        if None in index:  # a lane seen for the first time (a few per episode): its line is stacked once
            lanes, stack = self.roadmap.lanes, self._line_stack
            for k, j in enumerate(cand.tolist()):
                if index[k] is None:
                    lane_id = lane_ids[j]
                    index[k] = known[lane_id] = stack.index(self._lane_line(lane_id)) if lane_id in lanes else -1
        return np.array(index, dtype=np.int64)

    def _in_corridor(self, ego: EgoState, traffic) -> np.ndarray:
        return _ego_in_corridor(ego, self.params, traffic)

    def _locate(self, movement: _Movement | None, traffic) -> dict:
        if movement is None or len(traffic) == 0:
            return {}
        return movement.model.locate(traffic)

    def _in_area(self, jm: JunctionModel, k: int, traffic, idx: np.ndarray, s: np.ndarray):
        return jm.in_area(k, traffic, idx, s)

    def _active_movement(self, ego: EgoState, lane: Lane | None) -> _Movement | None:
        """The junction movement the ego is on or heading into (kept while it is inside the junction)."""
        if lane is not None and not lane.internal:
            options = self._movements.get(lane.id)
            if options:
                pick = next((m for m in options if _lane_index(m.path.lane_ids[-1]) == lane.index), options[0])
                if pick is not self._movement:
                    self._movement = pick
                    self._s = pick.path.line.project(ego.x, ego.y).s
            elif self._movement is not None and lane.id not in self._movement.path.lane_ids:
                self._movement = None
        elif lane is not None and lane.internal and (self._movement is None or lane.id not in self._movement.path.lane_ids):
            for options in self._movements.values():
                match = next((m for m in options if lane.id in m.path.lane_ids), None)
                if match is not None:
                    self._movement = match
                    self._s = match.path.line.project(ego.x, ego.y).s
                    break
        m = self._movement
        if m is not None:
            self._s = m.path.line.project(ego.x, ego.y, self._s - 10.0, self._s + 10.0).s
            if self._s < m.model.entry_s - JUNCTION_WATCH_BEFORE_M:
                return None
        return m

    def _forced_braking(self, ego: EgoState, traffic, movement: _Movement | None, located: dict,
                        yields: list[bool] | None):
        """Per vehicle: its braking (m/s², >= 0), whether it counts for a conflict, whether the ego is in its path;
        `yields`: `JunctionModel.yields_to` of the movement (given whenever `movement` is)."""
        n = len(traffic)
        if n == 0:
            z = np.zeros(0)
            return z, z.astype(bool), z.astype(bool)
        decel = np.maximum(-traffic.accel, 0.0)
        in_path = self._in_corridor(ego, traffic)
        follows = in_path & (np.abs(wrap_angle(traffic.heading - ego.heading)) < FOLLOWER_ANGLE_RAD)
        priority = np.zeros(n, dtype=bool)
        must_yield = np.zeros(n, dtype=bool)
        if movement is not None:
            half = self.params.length_m / 2
            front, rear = self._s + half, self._s - half
            jm = movement.model
            for c in jm.conflicts:
                idx, s = located.get(c.foe, _NOBODY_LOCATED)
                if not len(idx):
                    continue
                if yields[c.foe]:
                    priority[idx] = True
                if jm.foe_must_yield[c.foe]:
                    must_yield[idx] = True
                ego_inside = front >= c.ego_in_s and rear <= c.ego_out_s
                if not ego_inside:
                    continue
                look = np.maximum(PATH_MIN_LOOKAHEAD_M, traffic.speed[idx] * PATH_LOOKAHEAD_S)
                foe_front, foe_rear = s + traffic.length[idx] / 2, s - traffic.length[idx] / 2
                coming = (foe_rear <= c.foe_out_s) & (foe_front >= c.foe_in_s - look)
                in_path[idx[coming]] = True
        counts = in_path & (follows | priority | ~must_yield)
        return decel, counts, in_path

    def _post_encroachment(self, t: float, movement: _Movement | None, located: dict, traffic) -> float:
        """PET completed at this step over the active movement's conflict areas (NaN if none).

        Ego first: from the ego's rear passing the point of its path where the other vehicle
        enters the area, to that entry (a merge area is long; its whole length is no measure).
        Other vehicle first: from it leaving the area to the ego's front entering it.
        """
        if movement is None:
            return math.nan
        half = self.params.length_m / 2
        front, rear = self._s + half, self._s - half
        jm = movement.model
        key_base = "|".join(movement.path.lane_ids)
        passes = self._rear_passes.setdefault(key_base, ([], []))
        if not passes[1] or rear > passes[1][-1]:
            passes[0].append(t)
            passes[1].append(rear)
        pet = math.nan
        for k, c in enumerate(jm.conflicts):
            state = self._zone_state.setdefault((key_base, k), [False, False, None])  # ego in, foe in, foe left
            ego_in = front >= c.ego_in_s and rear <= c.ego_out_s
            idx, s = located.get(c.foe, _NOBODY_LOCATED)
            inside, where = self._in_area(jm, k, traffic, idx, s)
            foe_in = bool(inside.any())
            was_ego, was_foe, foe_left = state
            if ego_in and not was_ego and not foe_in and foe_left is not None:
                pet = _min_nan(pet, t - foe_left)
            if foe_in and not was_foe and not ego_in:
                point = float(where[inside].min())
                if passes[1] and passes[1][-1] >= point:
                    pet = _min_nan(pet, t - float(np.interp(point, passes[1], passes[0])))
            if was_foe and not foe_in:
                foe_left = t
            self._zone_state[(key_base, k)] = [ego_in, foe_in, foe_left]
        return pet

    def _junction_record(self, ego: EgoState, movement: _Movement, traffic) -> None:
        rec = self.tally.record
        if movement.model.junction in self._entered:
            return
        front = self._s + self.params.length_m / 2
        to_area = movement.model.entry_area_s - front
        if to_area > 0:
            if to_area <= STOP_ZONE_M and ego.speed < self.spec.stopped_speed_mps:
                rec.stopped_before_junction = True
            return
        self._entered.add(movement.model.junction)
        rec.entry_speed = float(ego.speed)
        if self.signal_state_of is None:
            arrivals = movement.model.arrivals(traffic, accel=None, priority_only=True)
        else:
            arrivals = movement.model.arrivals(traffic, accel=None, yield_to=movement.model.yields_to(self.signal_state_of))
        rec.accepted_gap_s = float(min([a.time_s for a in arrivals] + [math.inf]))

    # -- episode ------------------------------------------------------------------------------
    def report(self) -> dict:
        """The episode's safety and junction behaviour, JSON-ready (see docs/safety.md for units and nulls)."""
        tl, rec = self.tally, self.tally.record
        return {
            "entry_speed": _finite(rec.entry_speed, 3),
            "stopped_before_junction": rec.stopped_before_junction,
            "accepted_gap_s": None if rec.accepted_gap_s is None else round(min(rec.accepted_gap_s, GAP_CAP_S), 3),
            "max_decel_caused": round(tl.max_decel_caused, 3),
            "min_ttc_s": _finite(tl.min_ttc_s, 3),
            "max_drac_mps2": round(tl.max_drac_mps2, 3),
            "min_pet_s": _finite(tl.min_pet_s, 3),
            "conflicts": int(tl.conflicts),
            "red_lights": int(tl.red_lights),
            "safety_events": [e.as_dict() for e in tl.events],
        }


_NOBODY_LOCATED = (np.zeros(0, dtype=np.int64), np.zeros(0))
"""`JunctionModel.locate`'s entry for a foe path nobody is on (shared: empty, so nothing ever writes to it)."""


GAP_CAP_S = 30.0
"""`accepted_gap_s` in reports when no priority vehicle was coming (+inf; JSON has no infinity)."""
REPORT_KEYS = ("entry_speed", "stopped_before_junction", "accepted_gap_s", "max_decel_caused", "min_ttc_s",
               "max_drac_mps2", "min_pet_s", "conflicts", "red_lights")
"""The per-episode safety numbers every report carries (plus the list `safety_events`)."""


@dataclass(frozen=True)
class EgoPath:
    """The way the ego keeps for the TTC: along a polyline at `along_mps` from arc length `s0_m`, and across
    it from `lateral_m` at `across_mps` (+ = left) until the offset `stop_m`; straight on past the line's end."""

    line: Polyline
    s0_m: float
    along_mps: float
    lateral_m: float = 0.0
    across_mps: float = 0.0
    stop_m: float = 0.0

    def poses(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, heading) [T] at the given times (s)."""
        x, y, h = (a[:, 0] for a in _along(self.line, np.array([self.s0_m]), np.array([self.along_mps]), times))
        if self.across_mps == 0.0:
            return x, y, h
        moving = times < (self.stop_m - self.lateral_m) / self.across_mps
        lateral = np.where(moving, self.lateral_m + self.across_mps * times, self.stop_m)
        x = x - lateral * np.sin(h)
        y = y + lateral * np.cos(h)
        return x, y, h + np.where(moving, math.atan2(self.across_mps, self.along_mps), 0.0)


def time_to_collision(ego: EgoState, params: EgoParams, traffic, horizon_s: float,
                      ego_path: EgoPath | None = None, cand: np.ndarray | None = None,
                      line_of: np.ndarray | None = None, lines: PolylineStack | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per vehicle: TTC (s, +inf if no contact within the horizon) and DRAC (m/s², 0 without a TTC).

    Everyone keeps its speed on its current path. A vehicle follows its lane (`line_of`: per
    candidate, the index in `lines` of its lane's polyline, -1 off any lane; straight on past the
    lane's end); one without keeps its heading. The ego follows `ego_path` (its lane, or its
    junction movement; `SafetyMonitor._ego_path`); without one (off every lane) it keeps its heading
    and yaw rate. The boxes are tested every `TTC_STEP_S`; vehicles that cannot meet the ego within the
    horizon even head-on are skipped first (`cand`: those that can, if already known), and only the
    times at which the centres come within touching distance get a box test (`kernels.collision_course`;
    `safety_reference.time_to_collision` is the numpy definition).
    """
    n = len(traffic)
    if n == 0:
        return np.full(0, math.inf), np.zeros(0)
    if cand is None:
        cand = _reachable(ego, params, traffic, horizon_s)
    if not len(cand):
        return np.full(n, math.inf), np.zeros(n)
    if line_of is None:
        line_of, lines = np.full(len(cand), -1, dtype=np.int64), PolylineStack()
    times = _ttc_times(horizon_s)
    if ego_path is not None:
        ex, ey, eh = ego_path.poses(times)
    else:
        ex, ey, eh = _ctrv(ego.x, ego.y, ego.heading, ego.speed, ego.yaw_rate, times)   # [T]
    return collision_course(times, np.ascontiguousarray(ex), np.ascontiguousarray(ey), np.cos(eh), np.sin(eh),
                            params.length_m / 2, params.width_m / 2, math.hypot(params.length_m, params.width_m) / 2,
                            ego.speed, math.cos(ego.heading), math.sin(ego.heading), traffic.x, traffic.y,
                            traffic.heading_cos, traffic.heading_sin, traffic.speed, traffic.length,
                            traffic.width, cand, line_of, *lines.arrays)


_TIMES: dict[float, np.ndarray] = {}


def _ttc_times(horizon_s: float) -> np.ndarray:
    """The TTC search times 0, 0.1, ... horizon (s), made once per horizon (read-only)."""
    times = _TIMES.get(horizon_s)
    if times is None:
        times = _TIMES[horizon_s] = np.arange(0.0, horizon_s + 1e-9, TTC_STEP_S)
        times.flags.writeable = False
    return times


def _reachable(ego: EgoState, params: EgoParams, traffic, horizon_s: float) -> np.ndarray:
    """Positions of the vehicles that could touch the ego within the horizon, even driving straight at it."""
    reach = math.hypot(params.length_m, params.width_m) / 2 + np.hypot(traffic.length, traffic.width) / 2
    dist = np.hypot(traffic.x - ego.x, traffic.y - ego.y)
    return (dist <= reach + (ego.speed + traffic.speed) * horizon_s).nonzero()[0]


def _along(line, s0: np.ndarray, speed: np.ndarray, times: np.ndarray):
    """Poses [T, N] along a polyline from arc lengths s0 [N] at constant speeds [N], straight on past its end
    (compiled: `kernels.poses_along`; `safety_reference.along` is the numpy definition)."""
    return poses_along(np.asarray(s0, dtype=np.float64), np.asarray(speed, dtype=np.float64), times, line.cum_s,
                       *line.point_arrays, line.seg_heading, line.seg_cos, line.seg_sin)


def _ctrv(x, y, heading, speed, turn_rate, t):
    """Poses after t seconds at constant speed and turn rate (broadcasts over arrays)."""
    turn_rate = np.asarray(turn_rate, dtype=np.float64)
    h = heading + turn_rate * t
    straight = np.abs(turn_rate) < 1e-4
    safe = np.where(straight, 1.0, turn_rate)
    px = np.where(straight, x + speed * t * np.cos(heading), x + speed / safe * (np.sin(h) - np.sin(heading)))
    py = np.where(straight, y + speed * t * np.sin(heading), y + speed / safe * (np.cos(heading) - np.cos(h)))
    return px, py, np.broadcast_to(h, np.broadcast(px, py).shape)


def _ego_in_corridor(ego: EgoState, params: EgoParams, traffic) -> np.ndarray:
    """Per vehicle: the ego's box is in the corridor ahead of it, with no other vehicle nearer in that corridor
    (compiled: `kernels.ego_in_corridors`; `safety_reference.ego_in_corridor` is the numpy definition)."""
    if len(traffic) == 0:
        return np.zeros(0, dtype=bool)
    heading = traffic.heading.tolist()  # math.cos/sin for the vehicle frames, as `to_ego_frame`: the same bits
    return ego_in_corridors(ego.x, ego.y, *numpy_cos_sin(ego.heading),
                            params.length_m / 2, params.width_m / 2, math.hypot(params.length_m, params.width_m) / 2,
                            traffic.x, traffic.y, traffic.heading_cos, traffic.heading_sin,
                            np.array([math.cos(h) for h in heading]), np.array([math.sin(h) for h in heading]),
                            traffic.length, traffic.width, traffic.speed,
                            PATH_MIN_LOOKAHEAD_M, PATH_LOOKAHEAD_S, PATH_MARGIN_M)


def _lane_index(lane_id: str) -> int:
    return int(lane_id.rsplit("_", 1)[1])


def _min_nan(a: float, b: float) -> float:
    return b if math.isnan(a) else min(a, b)


def _finite(value: float | None, digits: int) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return round(float(value), digits)
