"""Traffic signals on the ego's route: which signal governs its next link, what it shows, where the stop line is.

The road's facts about signals, in one place (beside `sim.junction`): the world
reads them every step into `WorldState.signal`, the observations encode them,
the safety monitor judges a crossing on red (`red_light`), and the scripted
driver looks up the state of the links of its own lane path here.

A signalised link is a SUMO connection with a `tl` (signal id) and a `linkIndex`
into that signal's state string; its stop line is the end of the incoming lane
(where SUMO's own vehicles stop), across the lane. Where a point stands relative
to it has one home, `RouteSignals.to_stop_line`, measured along that lane itself:
the red-light check, the observed distance and the scripted driver's stop target
all use it. (Not the route's reference path: that keeps to the lowest lane that
connects and steps sideways where the movement leaves from another lane, so a car
waiting on the turning lane projected onto it past the line.) States are SUMO's link characters:
`r` red, `u` red+amber, `y` amber, `G` green with priority, `g` green that must
yield (permissive), `s` green arrow after a stop, `o`/`O` off (no signal: the
junction's priority rules apply).

The phase offset of every signal is drawn from the episode seed at reset
(`randomize_offsets`), so the ego meets the signals in every phase across
episodes and the same seed meets the same one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stage_sumo.sim.ego import EgoState
from stage_sumo.sim.roadmap import Lane, RoadMap

RED_STATES = frozenset("ru")
"""Link states that forbid entering the junction."""
AMBER_STATES = frozenset("y")
"""Amber: stop if you can (comfortably), else go on."""
GREEN_STATES = frozenset("Ggs")
YIELD_STATES = frozenset("gs")
"""Green that still has to give way (a permissive left turn, a right-turn arrow after stopping)."""
STOP_STATES = RED_STATES | AMBER_STATES
OFF_STATES = frozenset("oO")
STOP_LINE_DEPTH_M = 1.0
"""Drawn depth (along the lane) of a stop line: two BEV pixels at 0.5 m/px, so no rotation leaves a gap."""
_OFFSET_STREAM = 0x516A1


def stops_at_amber(speed_mps: float, room_m: float, to_line_m: float, amber_left_s: float,
                   comfortable_decel_mps2: float, hard_decel_mps2: float) -> bool:
    """Whether a driver meeting an amber stops: where a comfortable stop (`room_m` to where it stops) is possible,
    and also where it is not but the line (`to_line_m` away) would only be reached after the amber has ended, if
    braking no harder than `hard_decel_mps2` still stops it. Why the second case: the comfortable rule alone
    assumes an amber long enough to clear the line from anywhere inside the comfortable stopping distance (3 s
    and more in SUMO's defaults); ambers of 1 s exist (RL benchmark networks), and a driver 17 m out at 12 m/s
    would run the red by its going on. The one rule of the scripted experts and the shield."""
    need = speed_mps * speed_mps / (2.0 * max(room_m, 0.01))
    if need <= comfortable_decel_mps2:
        return True
    return to_line_m > speed_mps * amber_left_s and need <= hard_decel_mps2


@dataclass(frozen=True)
class SignalLink:
    """One signalised connection from a lane of the route into the next route edge."""

    tls_id: str
    link_index: int
    from_lane: str
    via_lane: str
    """The first internal lane of the connection ('' if none)."""
    to_lane: str
    route_index: int
    """Index in the route of the edge the link leaves."""
    stop_s: float
    """Arc length of the stop line on the route reference path (how far ahead it is while the ego is still on
    an earlier edge; near it, `RouteSignals.to_stop_line` measures along the link's own lane)."""
    stop_x: float
    stop_y: float
    stop_heading: float
    """Lane direction at the stop line (rad)."""
    lane_width: float


@dataclass(frozen=True)
class SignalCrossing:
    """The ego's front passed a stop line at this step."""

    tls_id: str
    link_index: int
    from_lane: str
    state: str
    """The link's state when the front crossed."""
    state_for_s: float
    """How long the link had shown that state (+inf: since before the ego appeared)."""


@dataclass(frozen=True)
class SignalStep:
    """The signal governing the ego's next link, at one step (no signal ahead: tls_id None)."""

    tls_id: str | None = None
    link_index: int = -1
    state: str = ""
    """SUMO's link state character ('' without a signal)."""
    distance_m: float = math.inf
    """From the ego's front to the stop line along the route (>= 0)."""
    stop_lines: tuple[SignalLink, ...] = ()
    """The stop lines of that approach whose links now say stop (red or amber): what the BEV draws."""
    crossed: SignalCrossing | None = None
    amber_left_s: float = math.inf
    """At amber, the seconds until the signal's phase ends (SUMO's next switch): ambers as short as 1 s exist (RL
    benchmark networks), and a driver too close to stop comfortably may still not reach the line in time."""

    @property
    def red(self) -> bool:
        return self.state in RED_STATES and self.state != ""

    @property
    def amber(self) -> bool:
        return self.state in AMBER_STATES and self.state != ""

    @property
    def green(self) -> bool:
        return self.state in GREEN_STATES and self.state != ""

    @property
    def must_yield(self) -> bool:
        """Green, but foes with priority go first (permissive)."""
        return self.state in YIELD_STATES and self.state != ""


class RouteSignals:
    """The signalised links along the ego's route and their states, step by step (`reset`, then `observe`)."""

    def __init__(self, roadmap: RoadMap):
        self.roadmap = roadmap
        rm = roadmap
        route = list(rm.route_edges)
        self.links: list[SignalLink] = []
        """Every signalised connection from a lane of a route edge into the next route edge."""
        for k, (a, b) in enumerate(zip(route, route[1:])):
            for lane in rm.net.getEdge(a).getLanes():
                for conn in lane.getOutgoing():
                    if conn.getTLSID() and conn.getTo().getID() == b:
                        link = self._link(conn, k)
                        if link is not None:
                            self.links.append(link)
        self.tls_ids = tuple(sorted({link.tls_id for link in self.links}))
        """The signals read every step: those of the route (its junctions' foes share them)."""
        self._default_lanes = frozenset(rm.default_lane_path())
        self.reset()

    def _link(self, conn, route_index: int) -> SignalLink | None:
        lane_id = conn.getFromLane().getID()
        lane = self.roadmap.lanes.get(lane_id)
        if lane is None:
            return None
        end = lane.line.points[-1]
        stop_s = self.roadmap.reference.project(*end).s
        return SignalLink(tls_id=conn.getTLSID(), link_index=int(conn.getTLLinkIndex()), from_lane=lane_id,
                          via_lane=conn.getViaLaneID() or "", to_lane=conn.getToLane().getID(),
                          route_index=route_index, stop_s=float(stop_s), stop_x=float(end[0]), stop_y=float(end[1]),
                          stop_heading=lane.line.heading_at(lane.line.length), lane_width=lane.width)

    @property
    def any(self) -> bool:
        """The route passes at least one signal."""
        return bool(self.links)

    def state_of(self, tls_id: str, link_index: int) -> str:
        """A link's state now ('' for a signal off the route, or before the first step)."""
        states = self._states.get(tls_id)
        return states[link_index] if states is not None and 0 <= link_index < len(states) else ""

    def state(self, link: SignalLink | None) -> str:
        return "" if link is None else self.state_of(link.tls_id, link.link_index)

    # -- episode ----------------------------------------------------------------------------
    def reset(self) -> None:
        self._states: dict[str, str] = {}
        self._changed_at: dict[str, np.ndarray] = {}
        self._route_index = 0
        self._approach: SignalLink | None = None

    def randomize_offsets(self, trafficlight, seed: int) -> dict[str, float]:
        """Start every signal at a point of its cycle drawn from the seed; returns tls id -> offset (s).

        Called right after SUMO (re)loads, before the warm-up: the phase and its remaining
        duration are set as if the program had run `offset` seconds.
        """
        rng = np.random.default_rng([int(seed), _OFFSET_STREAM])
        offsets = {}
        for tls in sorted(trafficlight.getIDList()):
            program = trafficlight.getProgram(tls)
            logics = trafficlight.getAllProgramLogics(tls)
            logic = next((lg for lg in logics if lg.programID == program), logics[0] if logics else None)
            durations = [float(p.duration) for p in logic.phases] if logic is not None else []
            cycle = sum(durations)
            if cycle <= 0:
                continue
            offset = float(rng.uniform(0.0, cycle))
            t, phase = offset, 0
            while t >= durations[phase]:
                t -= durations[phase]
                phase += 1
            trafficlight.setPhase(tls, phase)
            trafficlight.setPhaseDuration(tls, durations[phase] - t)
            offsets[tls] = offset
        return offsets

    def link(self, tls_id: str, link_index: int) -> SignalLink | None:
        """The route's signalised link with this signal and index (None if the route has none)."""
        return next((link for link in self.links if link.tls_id == tls_id and link.link_index == link_index), None)

    def to_stop_line(self, link: SignalLink, x: float, y: float) -> float:
        """Metres a point is short of the link's stop line (< 0: past it), along the lane the link leaves.

        Beside the lane, the arc length to its end; past the end, the signed distance across the line
        (along the lane's direction at its end). A point before the lane's start reads as the lane's length.
        """
        line = self.roadmap.lanes[link.from_lane].line
        left = line.length - line.project(x, y).s
        if left > 1e-6:
            return float(left)
        return float((link.stop_x - x) * math.cos(link.stop_heading) + (link.stop_y - y) * math.sin(link.stop_heading))

    def observe(self, t: float, ego: EgoState, front_s: float, lane: Lane | None, trafficlight,
                half_length_m: float, clock=None) -> SignalStep:
        """Read the signals (after a SUMO step) and place the ego relative to its next one.

        `front_s`: the ego's front on the route reference path (the distance to a stop line on a later
        edge); `lane`: the lane it is on; `half_length_m`: from its centre to its front; `clock`: SUMO's
        simulation time, called at an amber only (for `amber_left_s`; None: not measured).
        """
        self._read(t, trafficlight)
        if not self.links:
            return SignalStep()
        route = self.roadmap.route_edges
        if lane is not None and not lane.internal and lane.edge_id in route:
            self._route_index = max(self._route_index, route.index(lane.edge_id))
        fx = ego.x + half_length_m * math.cos(ego.heading)
        fy = ego.y + half_length_m * math.sin(ego.heading)
        crossed = None
        a = self._approach
        if a is not None and self._route_index >= a.route_index and self.to_stop_line(a, fx, fy) <= 0.0:
            # The front passed the stop line it was approaching: judge with the state it had then.
            state = self.state(a)
            since = self._changed_at[a.tls_id][a.link_index] if a.tls_id in self._changed_at else -math.inf
            crossed = SignalCrossing(a.tls_id, a.link_index, a.from_lane, state, float(t - since))
            self._route_index = max(self._route_index, a.route_index + 1)
        nxt = self._next_link(lane)
        self._approach = nxt
        if nxt is None:
            return SignalStep(crossed=crossed)
        state = self.state(nxt)
        stops = tuple(link for link in self.links
                      if link.route_index == nxt.route_index and link.tls_id == nxt.tls_id
                      and self.state(link) in STOP_STATES)
        stops = tuple({link.from_lane: link for link in stops}.values())  # one line per lane
        on_approach = self._route_index >= nxt.route_index  # on the edge the link leaves, or in its junction
        distance = self.to_stop_line(nxt, fx, fy) if on_approach else nxt.stop_s - front_s
        amber_left = math.inf
        if state in AMBER_STATES and clock is not None:
            amber_left = max(float(trafficlight.getNextSwitch(nxt.tls_id)) - clock(), 0.0)
        return SignalStep(tls_id=nxt.tls_id, link_index=nxt.link_index, state=state,
                          distance_m=max(distance, 0.0), stop_lines=stops, crossed=crossed, amber_left_s=amber_left)

    def _read(self, t: float, trafficlight) -> None:
        for tls in self.tls_ids:
            states = trafficlight.getRedYellowGreenState(tls)
            old = self._states.get(tls)
            if old is None:
                self._changed_at[tls] = np.full(len(states), -math.inf)
            elif old != states:
                changed = np.array([a != b for a, b in zip(old, states)] + [True] * (len(states) - len(old)))
                self._changed_at[tls] = np.where(changed[: len(states)], t, self._changed_at[tls][: len(states)])
            self._states[tls] = states

    def _next_link(self, lane: Lane | None) -> SignalLink | None:
        """The first signalised link ahead: from the ego's lane if it has one, else the nearest lane's.

        The links of the edges already left behind are passed: a crossing moves `_route_index` past its edge.
        """
        ahead = [link for link in self.links if link.route_index >= self._route_index]
        if not ahead:
            return None
        k = min(link.route_index for link in ahead)
        options = [link for link in ahead if link.route_index == k]
        own = lane.index if lane is not None and not lane.internal and lane.edge_id == self.roadmap.route_edges[k] else None
        if own is None:  # a later edge, or inside a junction: the route's own lane path
            options = [link for link in options if link.from_lane in self._default_lanes] or options
            return min(options, key=lambda link: link.link_index)
        return min(options, key=lambda link: (abs(self.roadmap.lanes[link.from_lane].index - own), link.link_index))
