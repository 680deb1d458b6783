"""The scripted stochastic driver: one aggressiveness in [0, 1] shapes how it drives every scenario.

It drives like a simple human model, only through steer/throttle/brake:
- lateral: pure pursuit on the centre line of a chosen lane chain (`paths`);
- longitudinal: IDM+ towards a desired speed limited by the curvature ahead,
  following whatever is in its corridor (`idm`);
- junctions: gap acceptance against the foe movements that have the right of
  way over its own (`sim.junction`'s `yields_to`: SUMO's junction logic and, at
  a traffic signal, the links' states): it stops at the junction entry and waits
  until each such foe's time-to-arrival at its conflict zone exceeds both a
  critical gap and the ego's own time to clear the zone plus a post-encroachment
  margin; waiting long makes it less picky. Where it has the right of way it
  drives through (only a vehicle already inside the junction stops it);
- traffic signals: it stops for red, and for amber when it can stop with no
  harder braking than `amber_stop_decel_mps2`, or when the line would only be
  reached after a short amber has ended and a hard stop still can be made (else
  it goes on, and keeps going: `sim.signals.stops_at_amber`);
  a permissive green (`g`) is a give-way like any other;
- multi-lane roads: overtakes a slow leader when the target lane's front and
  rear gaps allow it, and moves back once it is far enough past.
Aggressiveness moves all of these (`style`); the episode seed jitters them and
drives a small temporally correlated noise on acceleration and steering.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from stage_sumo.drivers.control import TrackingConfig, combine, speed_control, track_path
from stage_sumo.drivers.crossing import time_to_clear
from stage_sumo.drivers.lane_gaps import gap_path, lane_change_safe
from stage_sumo.drivers.paths import NoRouteFromLane, lane_neighbours, route_lane_path, vehicles_on_path
from stage_sumo.drivers.style import PRESET_AGGRESSIVENESS, DriverStyle, style_for
from stage_sumo.sim.ego import Action
from stage_sumo.sim.idm import free_road_accel, interaction_accel, stop_accel
from stage_sumo.sim.junction import MERGE_CLEAR_M, JunctionModel, traffic_accel, watched_junctions
from stage_sumo.sim.lanes import LanePath
from stage_sumo.sim.roadmap import RoadMap
from stage_sumo.sim.signals import AMBER_STATES, GREEN_STATES, RED_STATES, stops_at_amber

_STYLE_STREAM = 0x57A1E
_NOISE_STREAM = 0x0015E


@dataclass(frozen=True)
class ScriptedDriverConfig:
    """Settings shared by every style (the style itself lives in `DriverStyle`)."""

    perception_range_m: float = 150.0
    """Vehicles farther than this are ignored (the world reports those within `WorldConfig.context_range_m`,
    150 m, and the policy's history is drawn from the same radius: a shadow expert decides on nothing the
    learner cannot see)."""
    decision_distance_m: float = 40.0
    """Gap acceptance starts when the ego's front is this close to a junction entry."""
    stop_line_margin_m: float = 0.5
    """The ego's front stops this far before the junction entry."""
    commit_distance_m: float = 1.0
    """With the gap accepted, the driver commits to the junction (no more checks) this close to its stop point."""
    stop_tolerance_m: float = 0.3
    """A stop point counts as reachable with braking that overshoots it by at most this."""
    waiting_speed_mps: float = 0.5
    """Slower than this before a junction is waiting (the impatience clock runs)."""
    amber_stop_decel_mps2: float = 3.0
    """Stop for amber when that takes no harder braking than this (the 3.0 m/s², 10 ft/s², that ITE's amber
    interval is designed for); else go on through, and keep going if it turns red before the line."""
    signal_decision_margin_m: float = 10.0
    """A signal is heeded from the amber stopping distance plus this (or `decision_distance_m`, if farther)."""
    hard_brake_fraction: float = 0.75
    """Share of the car's maximum braking a driver is willing to use to stop for a refused gap."""
    stopped_foe_speed_mps: float = 1.0
    """Foes slower than this are waiting for their turn; they only block while inside a conflict zone."""
    accel_window_steps: int = 3
    """Foes' accelerations are estimated from their speed this many steps ago (world history)."""
    merge_clear_m: float = MERGE_CLEAR_M
    """A merge is cleared once the ego's rear is this far into the merge zone."""
    impatience_per_s: float = 0.02
    """After `patience_s` of waiting, the critical gap and margin shrink by this fraction per second..."""
    impatience_floor: float = 0.5
    """...down to this fraction of the driver's own values (a cautious driver stays more cautious)..."""
    min_critical_gap_s: float = 2.5
    min_post_encroachment_s: float = 0.6
    """...and never below these absolute floors (competence beats impatience)."""
    leader_range_m: float = 80.0
    slow_leader_range_m: float = 50.0
    """An overtaking decision looks at the leader within this distance."""
    lane_change_min_remaining_m: float = 70.0
    """No lane change this close to the goal or to a junction."""
    lane_change_ttc_s: float = 4.0
    """Closing vehicles in the target lane must be at least this far away in time."""
    lane_change_cooldown_s: float = 3.0
    lane_change_lean_m: float = 0.4
    """The overtake's patience counts as spent once the car is already this far left of its lane's centre, toward
    the passing lane (the drivers' own lane keeping stays within 0.31 m on 99.9 % of the steps): a car that a
    policy's drift or DART noise has started pulling out is taken over if the lane is safe, not steered back
    because a timer it cannot see has not run out. Without it a DAgger shadow expert labels the same drifting
    state "steer back" or "go over" by its hidden timer, and the policy learns the average, a drift."""
    lane_change_max_rear_decel_mps2: float = 3.0
    """A lane change must not make the new follower brake harder than this (MOBIL's safety criterion, with the
    traffic's own car-following model, SUMO's IDM, and its parameters); well below the conflict limit (IDM
    decel + 1.5), since IDM brakes harder than its first reaction while the gap is still short..."""
    lane_change_cross_s: float = 1.0
    """...and it is checked on the gap left when the ego is over the line, this long after starting (at the
    speed its current braking leaves it, and counting followers still on the lane that feeds the target lane)."""
    lane_change_done_lateral_m: float = 0.4
    lane_change_done_heading_rad: float = 0.05
    """A lane change is finished within this offset from, and this angle to, the target lane's centre line..."""
    lane_change_abort_lateral_m: float = 1.75
    """...and, while still this far from it, aborted if the target lane stops being safe by the strict measure:"""
    lane_change_abort_ttc_s: float = 1.5
    lane_change_abort_headway_fraction: float = 0.3
    """time-to-collision at least this, and this fraction of the style's headways."""
    speed_preview_m: float = 30.0
    """Extra distance beyond the braking distance in which curves and stops are anticipated."""
    projection_window_m: float = 10.0
    """The ego is re-located on its path within this distance of where it was (no jumps to a crossing lane)."""
    noise_min_speed_mps: float = 1.0
    """Acceleration noise is off below this speed (a stopped car does not creep)..."""
    follow_noise_fraction: float = 0.5
    """...and scaled by this while following a leader."""
    noise_correlation_s: float = 1.0
    tracking: TrackingConfig = field(default_factory=TrackingConfig)


@dataclass
class JunctionDecision:
    """What the driver did at one junction (for logs and tests)."""

    junction: str
    step: int
    accepted_gap_s: float
    """Smallest foe time-to-arrival over the conflicts when the ego committed (inf: nobody coming)."""
    waited_s: float
    forced: bool = False
    """Committed because it could no longer stop, not because the gap was accepted."""


@dataclass
class _PathData:
    path: LanePath
    junctions: list[JunctionModel]
    profile_s: np.ndarray
    profile_kappa: np.ndarray
    profile_limit: np.ndarray
    gap_path: LanePath
    """`path` with the lanes that feed its first lane in front of it: the lane-change gaps are measured on it."""
    stop_lines: dict[str, float] = field(default_factory=dict)
    """Junction -> arc length on `path` of the world's stop line for the ego's link there (signalised only)."""


class ScriptedDriver:
    """A stochastic scripted driver; `aggressiveness=None` with name 'mixed' draws it per episode."""

    def __init__(self, name: str = "normal", aggressiveness: float | None = None,
                 config: ScriptedDriverConfig | None = None):
        if aggressiveness is None and name != "mixed":
            if name not in PRESET_AGGRESSIVENESS:
                raise ValueError(f"unknown scripted driver {name!r}")
            aggressiveness = PRESET_AGGRESSIVENESS[name]
        if aggressiveness is not None and not (math.isfinite(aggressiveness) and 0.0 <= aggressiveness <= 1.0):
            raise ValueError(f"aggressiveness must be in [0, 1], got {aggressiveness!r}")
        self.name = name
        self._fixed_aggressiveness = aggressiveness
        self.aggressiveness = float("nan") if aggressiveness is None else float(aggressiveness)
        self.config = config or ScriptedDriverConfig()
        self._path_cache: dict[tuple[str, tuple[str, ...]], _PathData] = {}
        self.style: DriverStyle | None = None

    # -- episode ------------------------------------------------------------------
    def reset(self, world, seed: int) -> None:
        rng = np.random.default_rng([int(seed), _STYLE_STREAM])
        a = self._fixed_aggressiveness if self._fixed_aggressiveness is not None else float(rng.uniform(0.0, 1.0))
        self.aggressiveness = float(a)
        self.style = style_for(a, rng)
        self._noise_rng = np.random.default_rng([int(seed), _NOISE_STREAM])
        self._accel_noise = 0.0
        self._steer_noise = 0.0
        rm = world.roadmap
        if any(key[0] != str(rm.net_file) for key in self._path_cache):
            self._path_cache.clear()  # another map (a map per episode): paths of the old one are dead weight
        lane = world.state.lane_id
        if lane not in rm.lanes or rm.lanes[lane].internal or rm.lanes[lane].edge_id not in rm.route_edges:
            lane = rm.default_lane_path()[0]
        self._turn_prefs = self._turn_preferences(rm, lane)
        try:
            path = route_lane_path(rm, lane, self._turn_prefs)
        except NoRouteFromLane:  # started (or taken over) on a lane the route does not go on from
            path = route_lane_path(rm, rm.default_lane_path()[0], self._turn_prefs)
        self._set_path(rm, path, world)
        self._source: _PathData | None = None
        self._committed: set[str] = set()
        self._amber_stop: dict[str, bool] = {}
        """Junction -> what it decided when it first saw amber there (stop, or go on: too close to stop
        comfortably); no second thoughts while the amber lasts, and a decision to go holds into the red."""
        self._wait_s = 0.0
        self._going = False
        self._slow_follow_s = 0.0
        self._overtaking = False
        self._cooldown_s = 0.0
        self.decisions: list[JunctionDecision] = []
        self.lane_changes = 0

    def _turn_preferences(self, rm: RoadMap, lane: str) -> dict[str, int]:
        """Target lane index per route edge where a turn may end in several lanes (wide or tight arc)."""
        prefs, current = {}, lane
        route = list(rm.route_edges)
        for nxt in route[route.index(rm.lanes[lane].edge_id) + 1:]:
            chains = [c for c in rm.lane_successors(current, nxt) if c]
            if not chains:
                break
            if len(chains) > 1:
                lengths = [rm.lane_path_line([i for i in c if i in rm.lanes]).length for c in chains]
                pick = chains[int(np.argmax(lengths) if self.style.wide_turn else np.argmin(lengths))]
                prefs[nxt] = int(pick[-1].rsplit("_", 1)[1])
            else:
                pick = chains[0]
            current = pick[-1]
        return prefs

    def _path_data(self, rm: RoadMap, path: LanePath, ego_width: float) -> _PathData:
        key = (str(rm.net_file), path.lane_ids)  # the built network's path names the network uniquely
        data = self._path_cache.get(key)
        if data is None:
            junctions = watched_junctions(rm, path, ego_width)
            s, kappa = path.curvature_profile
            limit = np.array([path.speed_limit_at(v) for v in s])
            data = _PathData(path, junctions, s, kappa, limit, gap_path(rm, path))
            self._path_cache[key] = data
        return data

    def _set_path(self, rm: RoadMap, path: LanePath, world) -> None:
        self._current = self._path_data(rm, path, world.params.width_m)
        self.s = path.line.project(world.ego.x, world.ego.y).s

    # -- control --------------------------------------------------------------------
    def act(self, world) -> Action:
        st, ego, p = world.state, world.ego, world.params
        dt = world.config.step_length_s
        cfg, sty = self.config, self.style
        traffic = st.traffic
        near = (np.hypot(traffic.x - ego.x, traffic.y - ego.y) < cfg.perception_range_m) if len(traffic) else None
        window = cfg.projection_window_m
        self.s = self._current.path.line.project(ego.x, ego.y, self.s - window, self.s + window).s
        self._cooldown_s = max(0.0, self._cooldown_s - dt)
        self._plan_lane(world, near)
        accel, binding = self._longitudinal(world, near)

        # Temporally correlated noise (Ornstein-Uhlenbeck), off while holding at a stop so it never creeps.
        theta = dt / cfg.noise_correlation_s
        self._accel_noise += -theta * self._accel_noise + sty.accel_noise_mps2 * math.sqrt(2 * theta) * self._noise_rng.normal()
        self._steer_noise += -theta * self._steer_noise + sty.steer_noise * math.sqrt(2 * theta) * self._noise_rng.normal()
        if binding == "free" and ego.speed > cfg.noise_min_speed_mps:
            accel += self._accel_noise
        elif binding == "follow" and ego.speed > cfg.noise_min_speed_mps:
            accel += cfg.follow_noise_fraction * self._accel_noise
        accel = float(np.clip(accel, -p.max_brake_mps2, sty.max_accel_mps2))

        tracking = cfg.tracking
        if self._source is not None:  # lane change: the cross-track gain sets how briskly it moves over
            tracking = TrackingConfig(preview_s=tracking.preview_s, cross_track_gain=sty.lane_change_gain,
                                      softening_mps=tracking.softening_mps)
        steer, self.s = track_path(ego, self._current.path.line, p, tracking, s_hint=self.s)
        steer += self._steer_noise
        target = max(0.0, ego.speed + accel * dt)
        throttle, brake = speed_control(ego.speed, target, p, accel_target=accel)
        return combine(steer, throttle, brake)

    # -- longitudinal ------------------------------------------------------------------
    def _longitudinal(self, world, near) -> tuple[float, str]:
        """The IDM+ acceleration (the smallest of free road, stop line and leaders) and which term set it."""
        sty, p = self.style, world.params
        v = world.ego.speed
        half = p.length_m / 2
        s = self.s
        self._approach = None
        stop_front = self._junction_stop(world, near)
        desired = self._preview_speed(s, v)
        if self._approach is not None:  # not committed yet: reach the stop line no faster than the approach speed
            line, v_line = self._approach
            desired = min(desired, math.sqrt(v_line ** 2 + 2 * sty.comfortable_decel_mps2 * max(line - (s + half), 0.0)))
        terms = {"free": free_road_accel(v, desired, sty.max_accel_mps2)}
        if stop_front is not None:
            d = stop_front - (s + half)
            terms["stop"] = min(stop_accel(v, d, sty.comfortable_decel_mps2, p.max_brake_mps2),
                                free_road_accel(v, math.sqrt(2 * sty.comfortable_decel_mps2 * max(d, 0.0)), sty.max_accel_mps2))
        terms["follow"] = self._follow_accel(world, near)
        binding = min(terms, key=terms.get)
        return terms[binding], binding

    def _preview_speed(self, s: float, v: float) -> float:
        """Desired speed now: the cruise speed, capped so every curve ahead is reached at its own speed."""
        sty, d = self.style, self._current
        horizon = v * v / (2 * sty.comfortable_decel_mps2) + self.config.speed_preview_m
        lo = np.searchsorted(d.profile_s, s - 1.0)
        hi = np.searchsorted(d.profile_s, s + horizon, side="right")
        ps = d.profile_s[lo:hi]
        if len(ps) == 0:
            return float(d.profile_limit[-1] * sty.desired_speed_factor)
        v_allowed = np.minimum(d.profile_limit[lo:hi] * sty.desired_speed_factor,
                               np.sqrt(sty.lateral_accel_mps2 / np.maximum(d.profile_kappa[lo:hi], 1e-4)))
        dist = np.maximum(ps - s, 0.0)
        return float(np.min(np.sqrt(v_allowed ** 2 + 2 * sty.comfortable_decel_mps2 * dist)))

    def _follow_accel(self, world, near) -> float:
        """IDM+ interaction with everything in the corridor ahead (both lanes while changing lanes)."""
        sty, p, ego = self.style, world.params, world.ego
        traffic = world.state.traffic
        if len(traffic) == 0:
            return math.inf
        best = math.inf
        paths = [self._current] + ([self._source] if self._source is not None else [])
        for data in paths:
            s_ego = self.s if data is self._current else data.path.line.project(ego.x, ego.y).s
            pv = vehicles_on_path(data.path, traffic, p.width_m, near=near)
            ahead = np.flatnonzero(pv.s > s_ego)
            for k in ahead:
                gap = pv.s[k] - s_ego - p.length_m / 2 - pv.half_extent_along[k]
                if gap > self.config.leader_range_m:
                    continue
                a = interaction_accel(ego.speed, gap, float(pv.along_speed[k]), sty.max_accel_mps2,
                                      sty.comfortable_decel_mps2, sty.time_headway_s, sty.min_gap_m)
                best = min(best, a)
        return best

    # -- junctions --------------------------------------------------------------------
    def _junction_stop(self, world, near) -> float | None:
        """Arc length where the ego's front must stop for the next junction, or None to drive on."""
        cfg, p = self.config, world.params
        v, half = world.ego.speed, p.length_m / 2
        front = self.s + half
        jm = next((j for j in self._current.junctions if j.junction not in self._committed and j.exit_s > self.s - half), None)
        if jm is None:
            return None
        stop_front = self._stop_line_s(world, jm) - cfg.stop_line_margin_m
        dist = stop_front - front
        look = cfg.decision_distance_m
        if jm.signal is not None:
            look = max(look, v * v / (2 * cfg.amber_stop_decel_mps2) + cfg.signal_decision_margin_m)
        if dist > look:
            self._wait_s = 0.0
            self._going = False
            return None
        signals = getattr(world, "signals", None)
        state_of = signals.state_of if signals is not None and signals.any else None
        signal = jm.signal_state(state_of) if state_of is not None else ""
        if signal in GREEN_STATES:
            self._amber_stop.pop(jm.junction, None)  # the next amber is a new decision (and this one is over)
        running_amber = self._amber_stop.get(jm.junction) is False
        if signal and signal in AMBER_STATES and jm.junction not in self._amber_stop:
            seen = world.state.signal
            amber_left = seen.amber_left_s if seen.tls_id == jm.signal[0] else math.inf
            self._amber_stop[jm.junction] = self._stops_for_signal(signal, dist, v, p, amber_left)
        if signal and not running_amber and (signal in RED_STATES or self._amber_stop.get(jm.junction)):
            if signal in AMBER_STATES or self._stops_for_signal(signal, dist, v, p):
                self._going = False
                return stop_front
        yields = jm.yields_to(state_of)
        go, min_tta = self._gap_ok(world, jm, near, yields)
        if not running_amber and any(yields[c.foe] for c in jm.conflicts):
            self._approach = (stop_front, self.style.approach_speed_mps)  # a give-way: arrive ready to stop
        braking = v * v / (2 * cfg.hard_brake_fraction * p.max_brake_mps2)
        if not go and self._going and dist < v * v / (2 * self.style.comfortable_decel_mps2):
            # Already rolling in on an accepted gap: a new foe only stops it if even the bare
            # safety floor is violated, instead of a late stop on the line.
            go = self._gap_ok(world, jm, near, yields, floor_only=True)[0]
        self._going = go
        if go:
            if dist <= cfg.commit_distance_m:
                self._commit(world, jm, min_tta, forced=False)
            return None
        if v < cfg.waiting_speed_mps:
            self._wait_s += world.config.step_length_s
        tol = cfg.stop_tolerance_m
        if dist >= braking - tol:
            return stop_front
        first_zone = (jm.conflicts[0].ego_in_s if jm.conflicts else jm.entry_s) - tol
        if front <= first_zone + tol:
            return first_zone  # too late for the line, still short of the first conflict zone
        self._commit(world, jm, min_tta, forced=True)  # already in a zone: clearing it is the safe move
        return None

    def _stop_line_s(self, world, jm: JunctionModel) -> float:
        """Where on its path the ego's front must stop short of: the junction entry, or at a signal the
        world's own stop line for its link (`sim.signals`: the one the red-light check judges), on the path."""
        data = self._current
        s = data.stop_lines.get(jm.junction)
        if s is None:
            s = jm.entry_s
            signals = getattr(world, "signals", None)
            link = signals.link(*jm.signal) if jm.signal is not None and signals is not None else None
            if link is not None:
                s = data.path.line.project(link.stop_x, link.stop_y, jm.entry_s - 20.0, jm.entry_s + 20.0).s
            data.stop_lines[jm.junction] = s
        return s

    def _stops_for_signal(self, signal: str, dist: float, v: float, p, amber_left_s: float = math.inf) -> bool:
        """Red: stop wherever the car still can; amber: where a comfortable stop is possible, or a hard one
        where the line would only be reached in the red (`sim.signals.stops_at_amber`)."""
        cfg = self.config
        tol = cfg.stop_tolerance_m
        if signal in RED_STATES:
            return dist >= v * v / (2 * p.max_brake_mps2) - tol
        return stops_at_amber(v, dist + tol, dist + cfg.stop_line_margin_m, amber_left_s,
                              cfg.amber_stop_decel_mps2, cfg.hard_brake_fraction * p.max_brake_mps2)

    def _commit(self, world, jm: JunctionModel, min_tta: float, forced: bool) -> None:
        self._committed.add(jm.junction)
        self.decisions.append(JunctionDecision(jm.junction, world.state.step, min_tta, self._wait_s, forced))
        self._wait_s = 0.0
        self._going = False

    def _gap_ok(self, world, jm: JunctionModel, near, yields: list[bool],
                floor_only: bool = False) -> tuple[bool, float]:
        """Is every conflict zone free long enough for the ego to clear it? Also the smallest foe arrival.

        Only foes the ego must give way to (`yields`, per foe path) count, and vehicles already
        inside the junction. `floor_only` checks only the competence floor (minimum critical gap and margin).
        """
        cfg, sty, p = self.config, self.style, world.params
        traffic = world.state.traffic
        if near is not None and len(traffic):
            traffic = traffic.subset(near)
        accel = traffic_accel(world.history, traffic, world.config.step_length_s, cfg.accel_window_steps)
        arrivals = jm.arrivals(traffic, accel=accel, stopped_speed_mps=cfg.stopped_foe_speed_mps, yield_to=yields)
        impatience = min(1.0 - cfg.impatience_floor, max(0.0, self._wait_s - sty.patience_s) * cfg.impatience_per_s)
        critical = max(cfg.min_critical_gap_s, sty.critical_gap_s * (1.0 - impatience))
        margin = max(cfg.min_post_encroachment_s, sty.post_encroachment_s * (1.0 - impatience))
        if floor_only:
            critical, margin = cfg.min_critical_gap_s, cfg.min_post_encroachment_s
        v, half = world.ego.speed, p.length_m / 2
        turn_speed = self._junction_speed(jm)
        ok, min_tta = True, math.inf
        for c, arrival in zip(jm.conflicts, arrivals):
            # A crossing is clear once the rear is out of the zone; a merge once the rear is a little way
            # into the shared lane: the foe then arrives behind the ego and follows it.
            clear_s = (c.ego_in_s + cfg.merge_clear_m if c.merge else c.ego_out_s) + half
            if self.s >= clear_s:
                continue  # already through this zone
            min_tta = min(min_tta, arrival.time_s)
            if math.isinf(arrival.time_s):
                continue
            t_clear = time_to_clear(jm.entry_s - (self.s + half), clear_s - self.s, v, sty.max_accel_mps2,
                                    sty.comfortable_decel_mps2, turn_speed)
            if arrival.time_s < max(critical, t_clear + margin):
                ok = False
        return ok, min_tta

    def _junction_speed(self, jm: JunctionModel) -> float:
        d, sty = self._current, self.style
        lo, hi = np.searchsorted(d.profile_s, [jm.entry_s, jm.exit_s])
        kappa = d.profile_kappa[lo:max(hi, lo + 1)]
        limit = d.profile_limit[lo:max(hi, lo + 1)] * sty.desired_speed_factor
        return float(np.min(np.minimum(limit, np.sqrt(sty.lateral_accel_mps2 / np.maximum(kappa, 1e-4)))))

    # -- lanes ---------------------------------------------------------------------------
    def _plan_lane(self, world, near) -> None:
        """Start, finish or abort a lane change (overtaking a slow leader, then moving back)."""
        cfg, sty, p = self.config, self.style, world.params
        rm, ego, traffic = world.roadmap, world.ego, world.state.traffic
        dt = world.config.step_length_s
        path = self._current.path
        k = path.lane_index_at(self.s)
        lane = rm.lanes[path.lane_ids[k]]
        if self._source is not None:  # changing lanes: finished?
            window = cfg.projection_window_m
            lateral = path.line.project(ego.x, ego.y, self.s - window, self.s + window).lateral
            if abs(lateral) < cfg.lane_change_done_lateral_m and abs(world.state.heading_error) < cfg.lane_change_done_heading_rad:
                self._source = None
                self._cooldown_s = cfg.lane_change_cooldown_s
            elif abs(lateral) > cfg.lane_change_abort_lateral_m and not self._lane_safe(world, self._current, near, strict=True):
                self._set_path(rm, self._source.path, world)  # abort: back to where we came from
                self._source = None
                self._overtaking = False
                self._cooldown_s = cfg.lane_change_cooldown_s
            return
        lanes = rm.lanes_of_edge(lane.edge_id)
        if lane.internal or len(lanes) < 2 or self._cooldown_s > 0:
            return
        goal_left = rm.goal_s - (rm.start_s + world.state.progress_m)
        junction_left = min([j.entry_s - self.s for j in self._current.junctions if j.entry_s > self.s], default=math.inf)
        if min(goal_left, junction_left) < cfg.lane_change_min_remaining_m:
            return
        cruise = lane.speed_limit * sty.desired_speed_factor
        pv = vehicles_on_path(path, traffic, p.width_m, near=near)
        front, _ = lane_neighbours(pv, self.s)
        slow = (front is not None and pv.s[front] - self.s < cfg.slow_leader_range_m
                and pv.along_speed[front] < cruise * (1.0 - sty.overtake_speed_gain))
        self._slow_follow_s = self._slow_follow_s + dt if slow else 0.0
        inner = -1 if rm.lefthand else 1  # overtakes pass on the left, in left-hand traffic on the right
        passing, back = rm.neighbour_lane(lane, inner), rm.neighbour_lane(lane, -inner)
        if not self._overtaking and slow and passing is not None and (
                self._slow_follow_s >= sty.overtake_patience_s
                or inner * self._leaning_left(world) >= cfg.lane_change_lean_m):
            self._try_change(world, passing.id, near, overtaking=True)
        elif self._overtaking and back is not None:
            try:
                target = self._path_data(rm, route_lane_path(rm, back.id, self._turn_prefs), p.width_m)
            except NoRouteFromLane:
                return  # the route goes on from this lane only: it stays
            pv_t = vehicles_on_path(target.gap_path, traffic, p.width_m, near=near)
            s_t = target.gap_path.line.project(ego.x, ego.y).s
            f, r = lane_neighbours(pv_t, s_t)
            front_slow = f is not None and pv_t.s[f] - s_t < cfg.slow_leader_range_m and \
                pv_t.along_speed[f] < cruise * (1.0 - sty.overtake_speed_gain)
            rear_far = r is None or s_t - pv_t.s[r] - p.length_m / 2 - pv_t.half_extent_along[r] >= sty.return_gap_m
            if not front_slow and rear_far:
                self._try_change(world, back.id, near, overtaking=False)

    def _leaning_left(self, world) -> float:
        """How far left of its current path's centre line the ego is (m; negative: right of it)."""
        window = self.config.projection_window_m
        return self._current.path.line.project(world.ego.x, world.ego.y, self.s - window, self.s + window).lateral

    def _try_change(self, world, lane_id: str, near, overtaking: bool) -> None:
        rm, p = world.roadmap, world.params
        try:
            target = self._path_data(rm, route_lane_path(rm, lane_id, self._turn_prefs), p.width_m)
        except NoRouteFromLane:
            return  # the route cannot be driven on from that lane
        if not self._lane_safe(world, target, near, strict=False):
            return
        self._source = self._current
        self._current = target
        self.s = target.path.line.project(world.ego.x, world.ego.y).s
        self._overtaking = overtaking
        self._slow_follow_s = 0.0
        self.lane_changes += 1

    def _lane_safe(self, world, target: _PathData, near, strict: bool) -> bool:
        """Front and rear gaps in the target lane: headways by style, or only the bare minimum when `strict`."""
        return lane_change_safe(world, target.gap_path, self.style, self.config, near, strict)
