"""A shield around a learned driver: the scripted experts' competence floor, enforced at give-ways, at traffic
lights, behind leaders and at lane changes, and a start where the policy stalls.

Why: trained by imitation, the policy now and then drives into a give-way on a gap that none of its
experts would take (in the bundled model's evaluation the left-turn conflicts were gaps of 1.0-2.4 s,
`accepted_gap_s`, where every scripted style waits for at least 2.5 s and for the time it needs to
clear the junction plus 0.6 s, `ScriptedDriverConfig`'s floors), or pulls out in front of a car in
the next lane that no expert would cut in front of (most of its straight-road conflicts). A deployed
stack does not leave those decisions to a network that is right most of the time: it checks them
against a rule and vetoes them (a safety filter, or runtime assurance, around a learned controller).

* `GiveWayShield` only ever brakes, and only before a give-way: while a vehicle the ego must give way
  to arrives at the conflict area sooner than that floor, and the ego can still stop before the area,
  it brakes to stop there (at least as hard as the policy does, its steer untouched).
* `LaneChangeShield` only ever steers, and only while the ego pulls toward the lane beside it: where
  that lane fails the experts' gap rule (`drivers.lane_gaps`) at the boldest style's headways, it
  steers the ego back to its own lane's centre line (throttle and brake untouched).
* `FollowingShield` only ever brakes: where the boldest expert's IDM+ would brake behind the car ahead.
* `StartOffShield` only ever adds throttle, and only to an ego that has stood for seconds with nothing to
  wait for (no give-way within the most cautious expert's gap, no queue, no red): the policy's stall.
* `SignalShield` only ever brakes, and only before a red light, or an amber it could stop at comfortably.
* `RoadKeepingShield` only ever steers, and only where the policy's steer, held for half a second, would take
  the ego over its lane's line toward no lane of its road (the edge, the oncoming side, off its movement
  inside a junction): it steers along the route's lane chain as the experts do.
* `Shield` is all six, the one `--shield` turns on.

Everywhere else, and above the floors, the policy's action passes unchanged, so the style knob still sets
the gap and the overtakes. They read what the world measures (`WorldState.safety.junction`, the lane match).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from stage_sumo.drivers.control import track_path, tracking_errors
from stage_sumo.drivers.crossing import time_to_travel
from stage_sumo.drivers.lane_gaps import gap_path, lane_change_safe
from stage_sumo.drivers.paths import NoRouteFromLane, lane_neighbours, route_lane_path, vehicles_on_path
from stage_sumo.drivers.scripted import ScriptedDriverConfig
from stage_sumo.drivers.style import STYLE_JITTER, DriverStyle, style_for
from stage_sumo.sim.ego import Action, step_bicycle
from stage_sumo.sim.idm import interaction_accel
from stage_sumo.sim.lanes import LanePath
from stage_sumo.sim.signals import stops_at_amber

SHIELD_HELP = ("brake where the policy would take a give-way gap no scripted expert takes (under 2.5 s, or under its "
               "time to clear + 0.6 s) while it can still stop, and steer it back into its lane where it would pull "
               "out in front of a car no expert cuts in front of; brake behind a car it closes in on faster than any "
               "expert follows; stop it for red lights (and an amber it can stop at comfortably, or would not "
               "clear); steer it along its movement where its steer would take it over the road's edge or off the "
               "junction's path; start it off where it stands for seconds with nothing to wait for: the shield, "
               "docs/safety.md")
"""The `--shield` help of every command that drives a policy (drive, eval)."""

SHIELD_VERSION = 7
"""What the shield does, in a shielded eval job's key (bump it with any change to a rule: shielded results
rerun). 1: the give-way part alone, braking from the first short gap; 2: give-way as late as it can and for
every turn the ego can still take, following and lane change; 3: and the start-off part; 4: and the signal part;
5: and the short-amber rule; 6: following inside a junction too; 7: and the road-keeping part."""

_BOLDEST = style_for(1.0)
"""The most aggressive scripted style's mean parameters: the shield assumes the ego crosses as briskly as it."""


@dataclass(frozen=True)
class GiveWayShieldConfig:
    """The floor the shield enforces (the scripted experts' own, so it vetoes nothing an expert would do)."""

    min_gap_s: float = ScriptedDriverConfig.min_critical_gap_s
    """A priority vehicle closer in time than this is never a gap to take."""
    min_post_encroachment_s: float = ScriptedDriverConfig.min_post_encroachment_s
    """Nor is one that arrives less than this after the ego would be clear of the area."""
    crossing_accel_mps2: float = _BOLDEST.max_accel_mps2
    """The acceleration the crossing is timed with (the boldest expert's), from the ego's current speed."""
    response_s: float = 0.5
    """A braking ego goes on braking this long before it accelerates into a gap (its response)."""
    watch_distance_m: float = ScriptedDriverConfig.decision_distance_m
    """The shield watches from this close to the conflict area (the experts judge gaps from this far)."""
    stop_margin_m: float = ScriptedDriverConfig.stop_line_margin_m
    """Where the shield stops the ego: this far before the conflict area."""
    brake_from_mps2: float = _BOLDEST.comfortable_decel_mps2
    """The policy may approach as it likes until stopping there takes this much braking (the boldest style's
    comfortable deceleration, 3.5 m/s²: every expert that means to stop is braking by then)..."""
    brake_within_s: float = 1.0
    """...or until it is this many seconds from its stop point at its speed (close by, gentle braking is late);
    from there on the shield brakes at what the stop takes. The least intrusive veto: a policy that brakes in
    time is never touched."""
    hold_below_mps: float = ScriptedDriverConfig.waiting_speed_mps
    """Slower than this (waiting, or creeping up to the area) the ego is held where it is, however little room is
    left: no throttle, full brake (a policy that holds still of its own accord is not touched)."""
    every_turn: bool = True
    """Hold the gap for every turn the ego can still take from its approach lane, not only the one the world
    tracks (`SafetyMonitor.junction_ahead_other_turns`)."""
    max_stop_decel_mps2: float = 7.0
    """A stop before the area that needs harder braking than this (the ego's 8 m/s² less a margin for its
    response) is too late: the ego is committed, the policy drives on (braking inside the area would leave it
    standing in the priority vehicle's way). A policy that brakes hard on the approach and then goes for a gap
    that has shrunk meanwhile is still stopped where that is possible at all."""


class _ShieldPart:
    """What every part of the shield has: `filter(world, action) -> action`; `vetoes`, the steps it changed the
    action on (the episode's record); and what the drive window says it does, `veto_label` (`veto_short` where
    several parts act in one step)."""

    veto_label = veto_short = ""

    def __init__(self):
        self.vetoes: list[int] = []

    def reset(self) -> None:
        self.vetoes = []


class GiveWayShield(_ShieldPart):
    """Brakes where the policy would take a give-way gap under the experts' floor (`GiveWayShieldConfig`)."""

    veto_label = "braking for a give-way"
    veto_short = "give-way"

    def __init__(self, config: GiveWayShieldConfig | None = None):
        super().__init__()
        self.config = config or GiveWayShieldConfig()

    def required_gap_s(self, speed_mps: float, clear_m: float, speed_limit_mps: float,
                       accel_mps2: float = 0.0) -> float:
        """Seconds a priority vehicle must be away for the ego to cross now: the floor, or clearing + margin.

        An ego that is braking (`accel_mps2` < 0) keeps braking for `response_s` before it can accelerate:
        a policy that brakes on the approach and goes at the last moment needs the longer gap that takes."""
        c = self.config
        cap = max(speed_limit_mps, speed_mps)
        lag = 0.0
        if accel_mps2 < 0.0 and speed_mps > 0.0:
            lag = min(c.response_s, speed_mps / -accel_mps2)
            travelled = speed_mps * lag + 0.5 * accel_mps2 * lag * lag
            speed_mps, clear_m = speed_mps + accel_mps2 * lag, clear_m - travelled
        clearing = lag + time_to_travel(clear_m, speed_mps, c.crossing_accel_mps2, cap)
        return max(c.min_gap_s, clearing + c.min_post_encroachment_s)

    def _short_gap(self, junction, speed: float, speed_limit: float, accel: float) -> bool:
        """A give-way within the watch distance, the ego's front still before its area, and too short a gap."""
        return (junction.give_way and 0.0 < junction.distance_m <= self.config.watch_distance_m
                and junction.priority_arrival_s < self.required_gap_s(speed, junction.clear_m, speed_limit, accel))

    def filter(self, world, action: Action) -> Action:
        state = world.state
        speed, accel = world.ego.speed, world.ego.accel
        junction = state.safety.junction
        if not self._short_gap(junction, speed, state.speed_limit, accel):
            # The world tracks the turn that keeps the lane index; the policy may turn wide instead, into a
            # lane other traffic has the right of way on: the gap must hold for every turn it can still take.
            if not (self.config.every_turn and 0.0 < junction.distance_m <= self.config.watch_distance_m):
                return action
            others = world.safety.junction_ahead_other_turns(world.ego, state.traffic)
            junction = next((j for j in others if self._short_gap(j, speed, state.speed_limit, accel)), None)
            if junction is None:
                return action
        return _stop_short(self, world, action, junction.distance_m, self.config)


def _stop_short(part: _ShieldPart, world, action: Action, distance_m: float, c,
                hold_within_m: float = math.inf, slack_m: float = 0.0) -> Action:
    """The braking of a part that stops the ego before a place `distance_m` ahead of its front (a give-way's
    conflict area, a red light's stop line), by `c`'s rules (`GiveWayShieldConfig`'s stop fields): a waiting or
    creeping ego within `hold_within_m` of the place is held; a moving one is braked to stop `c.stop_margin_m`
    short of it (at it, where that takes too hard a stop), from the moment the boldest expert would be braking;
    where even the stop at the place takes more than `c.max_stop_decel_mps2`, it is committed and drives on.
    A policy braking hard enough to stop `slack_m` further on is left alone. Vetoes go to `part.vetoes`."""
    speed, step = world.ego.speed, int(world.state.step)
    if speed < c.hold_below_mps:  # waiting, or creeping: keep it where it is
        if action.throttle == 0.0 or distance_m > hold_within_m:
            return action
        part.vetoes.append(step)
        return Action(action.steer, 0.0, 1.0)
    room = distance_m - c.stop_margin_m
    if room <= 0.0 or speed * speed / (2.0 * room) > c.max_stop_decel_mps2:
        room = distance_m
    if room <= 0.0:
        return action
    decel = speed * speed / (2.0 * room)
    if decel > c.max_stop_decel_mps2:
        return action
    if decel < c.brake_from_mps2 and room >= speed * c.brake_within_s:
        return action  # not late yet: the policy may still brake of its own accord
    brake = min(1.0, decel / world.params.max_brake_mps2)
    enough = min(1.0, speed * speed / (2.0 * (room + slack_m)) / world.params.max_brake_mps2)
    if action.throttle == 0.0 and action.brake >= enough:
        return action  # it brakes enough of its own accord: nothing to veto
    part.vetoes.append(step)
    return Action(action.steer, 0.0, max(action.brake, brake))


_ROUTE_LANES: OrderedDict[str, dict] = OrderedDict()
"""Network -> lane id -> `_route_lanes`' answer (and ("movements", lane id) -> `_movements`'); the last
`_ROUTE_LANE_NETWORKS` networks. One cache for every shield in the process: a driver, and its shield, is made per
episode, and a cache of its own rebuilt the same paths each episode."""
_ROUTE_LANE_NETWORKS = 8


def _route_lanes(roadmap, lane_id: str) -> tuple:
    """(the route's lane chain from `lane_id`, its gap path `lane_gaps.gap_path`), cached per network.

    From a lane the route cannot be driven on from (on a real network: a straight-only lane beside the turning
    lane), the lane alone and no gap path: there is a leader on it to follow, but no lane to change into."""
    net = str(roadmap.net_file)
    lanes = _ROUTE_LANES.get(net)
    if lanes is None:
        lanes = _ROUTE_LANES[net] = {}
        while len(_ROUTE_LANES) > _ROUTE_LANE_NETWORKS:
            _ROUTE_LANES.popitem(last=False)
    else:
        _ROUTE_LANES.move_to_end(net)
    paths = lanes.get(lane_id)
    if paths is None:
        try:
            path = route_lane_path(roadmap, lane_id)
            paths = (path, gap_path(roadmap, path))
        except NoRouteFromLane:
            paths = (LanePath.build(roadmap, [lane_id]), None)
        lanes[lane_id] = paths
    return paths


def _route_lane(world):
    """The normal route lane the ego is matched to, or None (inside a junction, off the route, off the road)."""
    lane = world.roadmap.lanes.get(world.state.lane_id)
    if lane is None or lane.internal or lane.edge_id not in world.roadmap.route_edges:
        return None
    return lane


def _movements(roadmap, lane_id: str) -> tuple:
    """The route's lane chains from `lane_id` through the next junction, one per connection into the next route
    edge (a right turn may end in either lane of a two-lane road), the `_route_lanes` chain first; each goes on
    as `route_lane_path` from its target lane. Cached beside `_route_lanes`."""
    first = _route_lanes(roadmap, lane_id)[0]  # (and the network's cache, kept as `_route_lanes` keeps it)
    lanes, key = _ROUTE_LANES[str(roadmap.net_file)], ("movements", lane_id)
    found = lanes.get(key)
    if found is None:
        found = [first]
        route = list(roadmap.route_edges)
        k = route.index(roadmap.lanes[lane_id].edge_id)
        if k + 1 < len(route):
            for chain in roadmap.lane_successors(lane_id, route[k + 1]):
                if not chain or chain[-1] in first.lane_ids:
                    continue
                try:
                    rest = route_lane_path(roadmap, chain[-1]).lane_ids
                except NoRouteFromLane:
                    continue
                found.append(LanePath.build(roadmap, [lane_id, *chain[:-1], *rest]))
        found = lanes[key] = tuple(found)
    return found


class _RouteChain:
    """The route's lane chain the ego drives on: from the route lane it is matched to, or, inside a junction,
    one of the chains from the route lane it came from (`_movements`). Why: a part that is blind inside junctions
    misses what happens there (a queue just past a 10 m junction; a 135-degree corner the policy under-steers)."""

    def __init__(self):
        self.came_from: str | None = None

    def reset(self) -> None:
        self.came_from = None

    def _candidates(self, world):
        lane = _route_lane(world)
        if lane is not None:
            self.came_from = lane.id
            return lane, (_route_lanes(world.roadmap, lane.id)[0],)
        if self.came_from is None:
            return None, ()
        return None, _movements(world.roadmap, self.came_from)

    def path(self, world):
        """The chain from the ego's lane, or in a junction the first chain whose connection it is matched to
        (None if none: off the route, or on another movement's internal lane)."""
        lane, paths = self._candidates(world)
        if lane is not None:
            return paths[0]
        return next((p for p in paths if world.state.lane_id in p.lane_ids), None)

    def all(self, world) -> tuple:
        """(the route lane the ego is matched to, or None inside a junction; the chain from that lane, or in a
        junction every chain of its movement, empty off the route)."""
        return self._candidates(world)


def _near(world, range_m: float):
    traffic, ego = world.state.traffic, world.ego
    return np.hypot(traffic.x - ego.x, traffic.y - ego.y) < range_m if len(traffic) else None


@dataclass(frozen=True)
class LaneChangeShieldConfig:
    """When the ego counts as pulling out, and the rule its target lane must pass (the experts' own)."""

    pull_out_m: float = 0.5
    """The ego pulls toward the lane beside it once its lateral offset, `lookahead_s` ahead, is beyond this
    (the experts' own lane keeping stays within 0.31 m of the centre on 99.9 % of the steps)..."""
    lookahead_s: float = 0.5
    """...the offset extrapolated with the ego's lateral speed (speed x sin(heading error)), so a brisk swerve
    is caught before it is far out, while..."""
    min_outward_mps: float = 0.1
    """...moving outward at least this fast (not the heading's jitter as the ego settles back in its lane)..."""
    reaching_over_m: float = 0.9
    """...or it is this far from the centre and not coming back (its side reaching over the line: half a 3.5 m
    lane less half the ego's 1.8 m), however slowly it drifts..."""
    release_m: float = 0.3
    """...and once vetoed, it is held until it is back within this of its lane's centre (or the lane beside
    has become safe), so the policy's drift is not let out again at the next step."""
    road_lookahead_s: float = 0.5
    """The road-keeping part (`RoadKeepingShield`) holds the action this long to see where it takes the ego."""
    perception_range_m: float = ScriptedDriverConfig.perception_range_m
    """Vehicles farther than this are not considered (as the experts')."""
    rule: ScriptedDriverConfig = ScriptedDriverConfig()
    """The gap rule's time-to-collision, follower deceleration and crossing time (`drivers.lane_gaps`)."""


class LaneChangeShield(_ShieldPart):
    """Steers the ego back into its lane where it would pull out in front of a car no expert cuts in front of.

    The target lane's gaps are judged by `lane_gaps.lane_change_safe` at the boldest style's mean headways as
    the experts judge theirs: a new pull-out by the rule an expert starts a change by (a pull-out no expert
    would start is steered back), one under way by the strict rule an expert aborts by. Once the ego's centre
    has crossed the line it is in the new lane (the lane match says so) and coming to its centre: a change that
    far along is the policy's to finish. No lane beside (the road's edge) or a junction's internal lane: it has
    no say.
    """

    veto_label = "holding the lane"
    veto_short = "lane held"

    def __init__(self, config: LaneChangeShieldConfig | None = None):
        super().__init__()
        self.config = config or LaneChangeShieldConfig()
        self._held_side = self._under_way_side = 0

    def reset(self) -> None:
        super().reset()
        self._held_side = self._under_way_side = 0

    def pulling_side(self, state, speed_mps: float) -> int:
        """+1 pulling out to the left, -1 to the right, 0 keeping (or coming back to) the lane; a held ego stays
        held until it is back within `release_m` (the hysteresis)."""
        c = self.config
        lateral_speed = speed_mps * math.sin(state.heading_error)
        ahead = state.lane_offset + lateral_speed * c.lookahead_s
        side = 1 if ahead > 0 else -1
        outward = lateral_speed * side
        if (abs(ahead) > c.pull_out_m and outward > c.min_outward_mps) or \
                (abs(state.lane_offset) > c.reaching_over_m and outward >= 0.0):
            return side
        if self._held_side and state.lane_offset * self._held_side > c.release_m:
            return self._held_side
        return 0

    def filter(self, world, action: Action) -> Action:
        state, roadmap = world.state, world.roadmap
        lane = _route_lane(world)
        side = self.pulling_side(state, world.ego.speed) if lane is not None else 0
        beside = roadmap.neighbour_lane(lane, side) if side else None
        if beside is None:
            self._held_side = self._under_way_side = 0
            return action
        # A new pull-out must pass the rule an expert starts a change by; one under way, the one it aborts by.
        under_way = side == self._under_way_side
        near = _near(world, self.config.perception_range_m)
        target = _route_lanes(roadmap, beside.id)[1]
        if target is not None and lane_change_safe(world, target, _BOLDEST, self.config.rule, near, strict=under_way):
            self._held_side, self._under_way_side = 0, side
            return action
        own, _ = _route_lanes(roadmap, lane.id)
        steer, _ = track_path(world.ego, own.line, world.params)
        self._held_side, self._under_way_side = side, 0
        self.vetoes.append(int(state.step))
        return Action(steer, action.throttle, action.brake)


class RoadKeepingShield(_ShieldPart):
    """Steers the ego back along its route's lane chain where it would pull out toward a side with no car lane of
    its road beside it: over the road's edge, onto the oncoming carriageway, off its movement inside a junction.

    The pull-out is judged on the action: held for `road_lookahead_s` (the ego's own bicycle model), it would
    take the ego over its lane's line (`reaching_over_m`, 0.9 m from the centre of the chain, `_RouteChain`, so
    inside a junction too) and farther out than it is now; once vetoed, it is held until back within
    `release_m`. Not the lane-change part's extrapolation of the heading: around a junction the experts' own
    heading is 10-17 degrees off the lane's for a second (turning in, settling out) while they steer it back,
    which a heading extrapolation reads as a pull-out. The steer is the experts' path tracker along the chain
    (`control.track_path`); throttle and brake are the policy's.
    Where a lane of the road is beside, the lane-change part judges the move instead. Why: trained on three road
    families, the policy leaves the road on geometry it has not seen (sumo-rl's `simple`: it under-steers a
    135-degree corner and runs off it at 3 m/s; real networks: wrong-way and off-road episodes the other parts
    cannot see), where the experts, tracking the same chain, complete."""

    veto_label = "keeping to the road"
    veto_short = "road kept"

    def __init__(self, config: LaneChangeShieldConfig | None = None):
        super().__init__()
        self.config = config or LaneChangeShieldConfig()
        self._chain = _RouteChain()
        self._held_side = 0

    def reset(self) -> None:
        super().reset()
        self._chain.reset()
        self._held_side = 0

    def filter(self, world, action: Action) -> Action:
        lane, paths = self._chain.all(world)
        if not paths:
            self._held_side = 0
            return action
        ego, c, params = world.ego, self.config, world.params
        ahead = ego
        for _ in range(round(c.road_lookahead_s / world.config.step_length_s)):
            ahead = step_bicycle(ahead, action, params, world.config.step_length_s)
        # The chain the action keeps nearest to (a right turn may end in either lane of the road it enters).
        then, path = min(((tracking_errors(ahead, p.line, params).lateral, p) for p in paths),
                         key=lambda pair: abs(pair[0]))
        if abs(then) <= c.reaching_over_m and not self._held_side:
            return action  # the common case: nothing to look at further
        now = tracking_errors(ego, path.line, params).lateral
        side = 1 if then > 0 else -1
        if not (abs(then) > c.reaching_over_m and abs(then) > abs(now)) and \
                not (self._held_side and now * self._held_side > c.release_m):
            side = 0
        if side == 0 or (lane is not None and world.roadmap.neighbour_lane(lane, side) is not None):
            self._held_side = 0
            return action
        steer, _ = track_path(ego, path.line, world.params)
        self._held_side = side
        self.vetoes.append(int(world.state.step))
        return Action(steer, action.throttle, action.brake)


@dataclass(frozen=True)
class FollowingShieldConfig:
    """How close behind a leader the shield lets the ego drive: the boldest expert's following, less its jitter."""

    time_headway_s: float = _BOLDEST.time_headway_s * math.exp(-2 * STYLE_JITTER["time_headway_s"])
    min_gap_m: float = _BOLDEST.min_gap_m * math.exp(-2 * STYLE_JITTER["min_gap_m"])
    """The boldest style's headway and standstill gap, two standard deviations of their per-episode jitter
    shorter (0.77 s, 1.5 m): an expert of that episode keeps at least these."""
    max_accel_mps2: float = _BOLDEST.max_accel_mps2
    comfortable_decel_mps2: float = _BOLDEST.comfortable_decel_mps2
    """The IDM+ interaction term (`idm.interaction_accel`) is computed with the boldest style's own values."""
    min_braking_mps2: float = 0.5
    """The interaction term must ask for at least this deceleration before the shield acts (it is zero at the
    headway itself and slightly negative just inside it: no veto for a rounding of the gap)."""
    leader_range_m: float = ScriptedDriverConfig.leader_range_m
    perception_range_m: float = ScriptedDriverConfig.perception_range_m


class FollowingShield(_ShieldPart):
    """Brakes where the policy would close in on the car ahead faster than the boldest expert follows.

    The leader is the nearest vehicle ahead driving the ego's way on the route's chain from its lane; where the
    boldest expert's IDM+ would brake behind it, the shield brakes at least that hard (throttle off, steer
    untouched). Inside a junction the chain is the one from the route lane it came from, while the ego keeps to
    that chain's connection: a queue just past a junction is a leader while the ego crosses (cologne3: the policy
    went full throttle through a 10 m junction towards a car standing 12 m past it, and the part, blind there,
    braked on the far side too late). Off the route it has no say.
    """

    veto_label = "braking for the car ahead"
    veto_short = "car ahead"

    def __init__(self, config: FollowingShieldConfig | None = None):
        super().__init__()
        self.config = config or FollowingShieldConfig()
        self._chain = _RouteChain()

    def reset(self) -> None:
        super().reset()
        self._chain.reset()

    def required_decel_mps2(self, speed_mps: float, gap_m: float, leader_speed_mps: float) -> float:
        """The deceleration the boldest expert would brake with behind this leader (0: none)."""
        c = self.config
        accel = interaction_accel(speed_mps, gap_m, leader_speed_mps, c.max_accel_mps2, c.comfortable_decel_mps2,
                                  c.time_headway_s, c.min_gap_m)
        return -accel if accel <= -c.min_braking_mps2 else 0.0

    def filter(self, world, action: Action) -> Action:
        path = self._chain.path(world)
        if path is None or len(world.state.traffic) == 0:
            return action
        ego, p = world.ego, world.params
        pv = vehicles_on_path(path, world.state.traffic, p.width_m, near=_near(world, self.config.perception_range_m))
        s_ego = path.line.project(ego.x, ego.y).s
        front, _ = lane_neighbours(pv, s_ego)
        if front is None:
            return action
        gap = pv.s[front] - s_ego - p.length_m / 2 - pv.half_extent_along[front]
        if gap > self.config.leader_range_m:
            return action
        decel = self.required_decel_mps2(ego.speed, float(gap), float(pv.along_speed[front]))
        brake = min(1.0, decel / p.max_brake_mps2)
        if decel == 0.0 or (action.throttle == 0.0 and action.brake >= brake):
            return action
        self.vetoes.append(int(world.state.step))
        return Action(action.steer, 0.0, max(action.brake, brake))


@dataclass(frozen=True)
class SignalShieldConfig:
    """Where the shield stops the ego for a traffic light: the scripted experts' rule (`ScriptedDriver`), with the
    give-way part's braking (`GiveWayShieldConfig`'s stop fields: as late as the boldest expert brakes, held while
    waiting, never a stop harder than `max_stop_decel_mps2`)."""

    stop: GiveWayShieldConfig = field(default_factory=GiveWayShieldConfig)
    """The braking. Its `stop_margin_m` is the experts' margin before the stop line the red-light check judges."""
    amber_stop_decel_mps2: float = ScriptedDriverConfig.amber_stop_decel_mps2
    """At the first amber of a signal, the ego is stopped if that takes no harder braking than this (3 m/s², as the
    experts), or if at its speed it would reach the line only after the amber has ended and `stop`'s
    `max_stop_decel_mps2` still stops it (`sim.signals.stops_at_amber`: ambers of 1 s exist); else it goes on
    through that amber (entering on amber is no violation). A red that follows is a red again: stopped where it
    can be."""
    slack_m: float = 0.5
    """A policy that brakes hard enough to stop before the line itself (the margin short of it, or less) is left
    alone: the experts' own stop lands within a few centimetres of the margin, and a shield that asked for the
    last hundredth of brake would veto them on every red."""
    hold_within_m: float = 1.0
    """A waiting or creeping ego is held at a red light only this close to the stop line, the stop margin and
    half a metre (farther back it may creep up to where the experts stop)."""


class SignalShield(_ShieldPart):
    """Stops the ego for a red light, and for an amber it can still stop at comfortably (`SignalShieldConfig`).

    Why: the bundled policy was trained on unsignalised maps and drives through red lights at every style, on
    real networks with signals (docs/safety.md "Signals"); no deployed stack leaves the law to the network.
    It only ever brakes, and only while a signal ahead of the ego says stop; a red it can no longer stop for at
    `max_stop_decel_mps2` it drives through (the red-light check still counts it)."""

    veto_label = "stopping for a red light"
    veto_short = "signal"

    def __init__(self, config: SignalShieldConfig | None = None):
        super().__init__()
        self.config = config or SignalShieldConfig()
        self._amber: tuple[tuple[str | None, int], bool] | None = None
        """(signal link, goes on) decided at the first step of the present amber ahead; no second thoughts."""

    def reset(self) -> None:
        super().reset()
        self._amber = None

    def filter(self, world, action: Action) -> Action:
        c, signal = self.config, world.state.signal
        if not signal.amber:
            self._amber = None
            if not signal.red:
                return action
        else:
            link = (signal.tls_id, signal.link_index)
            if self._amber is None or self._amber[0] != link:
                stops = stops_at_amber(world.ego.speed, signal.distance_m - c.stop.stop_margin_m, signal.distance_m,
                                       signal.amber_left_s, c.amber_stop_decel_mps2, c.stop.max_stop_decel_mps2)
                self._amber = (link, not stops)
            if self._amber[1]:
                return action  # too close to stop comfortably when it turned amber: it goes on
        return _stop_short(self, world, action, signal.distance_m, c.stop, c.hold_within_m, c.slack_m)


@dataclass(frozen=True)
class StartOffShieldConfig:
    """When a stopped ego is started off for the policy: stopped a while, and nothing left to wait for."""

    stopped_below_mps: float = 0.3
    """Slower than this the ego counts as stopped..."""
    after_s: float = 4.0
    """...and after this long stopped with nothing to wait for, it is started off: the policy's own chance to go
    first (a scripted expert of any style goes at once on a gap as clear as `clear_for_s`)."""
    clear_for_s: float = style_for(0.0).critical_gap_s
    """Nothing to wait for: every vehicle the ego must give way to, for every turn it can still take, is at
    least this far from the conflict area in time (7 s, the most cautious expert's critical gap) and at least
    that expert's time to clear the junction from a standstill plus its margin (`cautious`)..."""
    cautious: DriverStyle = style_for(0.0)
    """...the most cautious scripted style (0.9 m/s², a 3 s margin: ~10 s for 20 m of junction): a gap it would
    take at once, before its impatience shortens its demands..."""
    min_leader_gap_m: float = 10.0
    """...the vehicle ahead is at least this far (a queue is something to wait for)..."""
    standing_range_m: float = 30.0
    standing_below_mps: float = 2.0
    """...no vehicle within `standing_range_m` that is not behind the ego stands or creeps (slower than
    `standing_below_mps`): one in or before the junction may be waiting for the ego, and the world's arrival
    times leave it out or far off (standing, it arrives nowhere; creeping at 1 m/s, 9 s away from 10 m), yet it
    starts, or speeds up, when the ego does..."""
    watch_distance_m: float = ScriptedDriverConfig.decision_distance_m
    """...(give-ways are looked for from this close, as the give-way part's)..."""
    throttle: float = 0.3
    """...and no signal says stop. Then the throttle is at least this (brake off, steer the policy's)..."""
    until_mps: float = 2.0
    """...until the ego is this fast (from there on a moving policy drives on) or there is something to wait for
    again; the give-way and following parts, after this one, still brake where a gap closes."""


class StartOffShield(_ShieldPart):
    """Starts off an ego the policy leaves standing with nothing to wait for (`StartOffShieldConfig`).

    Why: stopped at a give-way, the policy's conservative styles now and then do not go again: it copies the
    ego's own motion (standing still, it predicts standing still), and on an empty road its throttle and brake
    cancel out for the rest of the episode (docs/safety.md). The one part that adds throttle, and only where the
    road is clear by the most cautious expert's critical gap; the other parts act on its action after it.
    """

    veto_label = "starting off a stall"
    veto_short = "start-off"

    def __init__(self, config: StartOffShieldConfig | None = None):
        super().__init__()
        self.config = config or StartOffShieldConfig()
        c = self.config
        # The give-way part's gap rule, with the most cautious expert's floor, acceleration and margin.
        self._cautious_gap = GiveWayShield(GiveWayShieldConfig(
            min_gap_s=c.clear_for_s, min_post_encroachment_s=c.cautious.post_encroachment_s,
            crossing_accel_mps2=c.cautious.max_accel_mps2))
        self._stopped_since: float | None = None
        self._starting = False

    def reset(self) -> None:
        super().reset()
        self._stopped_since, self._starting = None, False

    def nothing_to_wait_for(self, world) -> bool:
        """No give-way within `clear_for_s` for any turn, no leader within `min_leader_gap_m`, nobody standing or
        creeping near ahead or beside (`standing_range_m`), no stop signal."""
        c, state = self.config, world.state
        if state.gap < c.min_leader_gap_m or state.signal.red or state.signal.amber or self._standing_near(world):
            return False
        junction = state.safety.junction
        if not (junction.give_way and 0.0 <= junction.distance_m <= c.watch_distance_m):
            return True
        if junction.priority_arrival_s < self.required_gap_s(junction.clear_m, state.speed_limit):
            return False
        others = world.safety.junction_ahead_other_turns(world.ego, state.traffic)
        return all(j.priority_arrival_s >= self.required_gap_s(j.clear_m, state.speed_limit)
                   for j in others if j.give_way)

    def required_gap_s(self, clear_m: float, speed_limit_mps: float) -> float:
        """The gap the most cautious expert takes at once from a standstill: its critical gap, or clearing + margin."""
        return self._cautious_gap.required_gap_s(0.0, clear_m if math.isfinite(clear_m) else 0.0, speed_limit_mps)

    def _standing_near(self, world) -> bool:
        traffic, ego, c = world.state.traffic, world.ego, self.config
        near = _near(world, c.standing_range_m)
        if near is None:
            return False
        ahead = (traffic.x - ego.x) * math.cos(ego.heading) + (traffic.y - ego.y) * math.sin(ego.heading)
        standing = near & (traffic.speed < c.standing_below_mps) & \
            (ahead > -world.params.length_m / 2)  # a car queued behind the ego waits for it, not it for them
        return bool(standing.any())

    def filter(self, world, action: Action) -> Action:
        c, state, speed = self.config, world.state, world.ego.speed
        if speed >= c.stopped_below_mps:
            self._stopped_since = None
            if not self._starting or speed >= c.until_mps:
                self._starting = False
                return action
        elif self._stopped_since is None:
            self._stopped_since = state.t
        waited = self._stopped_since is not None and state.t - self._stopped_since >= c.after_s
        if not (self._starting or waited) or not self.nothing_to_wait_for(world):
            self._starting = False
            return action
        self._starting = True
        if action.throttle >= c.throttle and action.brake == 0.0:
            return action  # it is going of its own accord
        self.vetoes.append(int(state.step))
        return Action(action.steer, max(action.throttle, c.throttle), 0.0)


class Shield:
    """The start-off, give-way, signal, following, lane-change and road-keeping parts in turn (`--shield`);
    `vetoes`: the steps any changed. The start-off part comes first: the braking parts then judge its throttle
    like the policy's; the road-keeping part last, so a lane the lane-change part held is judged as held."""

    def __init__(self, give_way: GiveWayShield | None = None, following: FollowingShield | None = None,
                 lane_change: LaneChangeShield | None = None, start_off: StartOffShield | None = None,
                 signal: SignalShield | None = None, road_keeping: RoadKeepingShield | None = None):
        self.start_off, self.give_way, self.signal = start_off or StartOffShield(), give_way or GiveWayShield(), \
            signal or SignalShield()
        self.following, self.lane_change = following or FollowingShield(), lane_change or LaneChangeShield()
        self.road_keeping = road_keeping or RoadKeepingShield()
        self.parts = (self.start_off, self.give_way, self.signal, self.following, self.lane_change, self.road_keeping)

    def reset(self) -> None:
        for part in self.parts:
            part.reset()

    def filter(self, world, action: Action) -> Action:
        for part in self.parts:
            action = part.filter(world, action)
        return action

    @property
    def vetoes(self) -> list[int]:
        return sorted({step for part in self.parts for step in part.vetoes})
