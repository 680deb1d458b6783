"""The co-simulation world: one SUMO (libsumo, or TraCI + sumo-gui) plus the project's ego.

Per step: the ego's bicycle model integrates the action, the pose is written
into SUMO with `moveToXY(keepRoute=3)` so IDM traffic sees and reacts to it,
SUMO advances the traffic, and the world reads the traffic back through one
context subscription around the ego (per-vehicle queries are slow over TraCI).
Collisions are detected here with oriented boxes, because SUMO does not reliably
report junction collisions of remote-controlled vehicles; beside them the
surrogate safety measures (TTC, DRAC, PET, forced braking) and the `conflict`,
`wrong_way` and `red_light` events come from `sim.safety`, every step; the signal
governing the ego's next link is read by `sim.signals`.

One process holds one SUMO: libsumo is a process-wide singleton.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import traci.constants as tc

from stage_sumo.errors import UserError
from stage_sumo.sim.ego import Action, EgoParams, EgoState, step_bicycle
from stage_sumo.sim.kernels import gap_and_contact
from stage_sumo.sim.geometry import heading_to_sumo_angle, numpy_cos_sin
from stage_sumo.sim.netbuild import build_network
from stage_sumo.sim.roadmap import RoadMap
from stage_sumo.sim.safety import SafetyEvent, SafetyMonitor, SafetyStep
from stage_sumo.sim.idm import traffic_follower_accel
from stage_sumo.sim.scenario import IdmSpec, Scenario, load_scenario
from stage_sumo.sim.signals import RouteSignals, SignalStep
from stage_sumo.sim.sumo_home import sumo_binary
from stage_sumo.sim.traffic import (EGO_ID, EGO_TYPE, IDM_TYPE, additional_file, plan_traffic, route_id,
                                   traffic_additional_files)

OUTCOMES = ("completed", "collision", "off_road", "wrong_way", "off_route", "red_light", "conflict", "timeout",
            "sumo_error")
"""Episode outcomes. `off_route`: the ego entered an edge that is not on its route; `wrong_way`: its centre
is on a lane running against its heading; `red_light`: its front crossed a stop line on red; `conflict`: it
made a vehicle with the right of way (or a follower) brake harder than the scenario's limit, or its TTC fell
below the threshold (docs/safety.md)."""
FAILURE_OUTCOMES = ("collision", "off_road", "wrong_way", "off_route", "red_light", "conflict", "sumo_error")
"""Outcomes that end the safely driven mileage (the strict Average Completion Rate)."""
LENIENT_FAILURE_OUTCOMES = ("collision", "off_road", "off_route", "sumo_error")
"""The failures counted before safety was measured (the lenient Average Completion Rate)."""

SPAWN_CLEAR_M = 12.0
"""Background vehicles this close to the spawn point are removed when the ego appears..."""
SPAWN_FOLLOWER_CHECK_M = 80.0
SPAWN_MIN_GAP_M = 5.0
SPAWN_FOLLOWER_DECEL_MPS2 = 2.0
"""...and so is a follower up to 80 m behind in its lane that would need more than this to keep 5 m..."""
SPAWN_FAR_CHECK_M = 300.0
"""...and one up to this far behind that would brake harder than a conflict (a motorway: 34 m/s closing on an
ego appearing at 6 m/s braked at 9 m/s² from 80 m behind, a conflict charged to the ego at t = 0.1 s)."""

_SUBSCRIBED = (tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_LENGTH, tc.VAR_WIDTH, tc.VAR_ACCELERATION,
               tc.VAR_LANE_ID)


@dataclass(frozen=True)
class WorldConfig:
    """Simulation settings shared by every scenario."""

    step_length_s: float = 0.1
    """10 Hz, as the paper's MetaDrive setup."""
    gap_range_m: float = 50.0
    """`gap` is +inf when no vehicle ahead is closer than this."""
    context_range_m: float = 150.0
    """Radius of the traffic subscription around the ego: everything any driver, observation or safety
    measure knows of the traffic. It must cover the gap a cautious driver accepts: at 50 km/h a 10 s gap
    is 140 m of oncoming road, and with 100 m the scripted conservative driver committed at the left
    turn on gaps it could not see (an oncoming car entered the view just after, reached the conflict area
    4 s after the ego), and the junction's `accepted_gap_s` could not measure gaps beyond ~7 s."""
    sumo_extra_args: tuple[str, ...] = ()
    conflict_ends_episode: bool | None = None
    """Override of the scenario's `safety.conflict_ends_episode` (None: the scenario's; False: record only)."""
    wrong_way_ends_episode: bool = True
    """False: wrong-way driving is only recorded (`WorldState.safety.wrong_way`), as before it was measured;
    the evaluation uses it for the lenient completion rate."""
    red_light_ends_episode: bool | None = None
    """Override of the scenario's `safety.red_light_ends_episode` (None: the scenario's; False: record only)."""


@dataclass
class TrafficSnapshot:
    """Other vehicles near the ego at one step (centres, not SUMO's front bumpers)."""

    ids: list[str]
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    length: np.ndarray
    width: np.ndarray
    accel: np.ndarray | None = None
    """SUMO's acceleration of each vehicle over the last step (m/s², < 0 braking); zeros if not given."""
    lane_ids: list[str] | None = None
    """The lane SUMO has each vehicle on ("" if not given)."""

    def __post_init__(self):
        if self.accel is None:
            self.accel = np.zeros(len(self.ids))
        if self.lane_ids is None:
            self.lane_ids = [""] * len(self.ids)

    @classmethod
    def empty(cls) -> "TrafficSnapshot":
        z = np.zeros(0)
        return cls([], z, z, z, z, z, z, z, [])

    def subset(self, index: np.ndarray) -> "TrafficSnapshot":
        """The vehicles at positions `index` (an int array or a boolean mask)."""
        idx = np.flatnonzero(index) if np.asarray(index).dtype == bool else np.asarray(index, dtype=int)
        return TrafficSnapshot(ids=[self.ids[i] for i in idx], x=self.x[idx], y=self.y[idx], heading=self.heading[idx],
                               speed=self.speed[idx], length=self.length[idx], width=self.width[idx],
                               accel=self.accel[idx], lane_ids=[self.lane_ids[i] for i in idx])

    def __len__(self) -> int:
        return len(self.ids)

    @cached_property
    def index(self) -> dict[str, int]:
        """Vehicle id -> position in the arrays (the reference history and the scripts look vehicles up by id)."""
        return {vid: i for i, vid in enumerate(self.ids)}

    @cached_property
    def heading_cos(self) -> np.ndarray:
        """numpy's cos of the headings, made once per snapshot (every compiled measure reads it)."""
        return np.cos(self.heading)

    @cached_property
    def heading_sin(self) -> np.ndarray:
        """numpy's sin of the headings, made once per snapshot."""
        return np.sin(self.heading)


@dataclass
class WorldState:
    """Everything the world reports after a step."""

    step: int
    t: float
    ego: EgoState
    action: Action
    lane_id: str
    lane_index: int
    lane_offset: float
    heading_error: float
    dist_left_edge: float
    dist_right_edge: float
    speed_limit: float
    gap: float
    progress_m: float
    progress_fraction: float
    traffic: TrafficSnapshot
    outcome: str | None = None
    collided_with: str | None = None
    safety: SafetyStep = field(default_factory=SafetyStep)
    """This step's surrogate safety measures (TTC, DRAC, PET, forced braking, conflict, wrong way)."""
    event: SafetyEvent | None = None
    """The conflict, wrong-way or red-light event that ended the episode (who, when, the measured value)."""
    signal: SignalStep = field(default_factory=SignalStep)
    """The signal governing the ego's next link: its state and the distance to its stop line."""

    @property
    def done(self) -> bool:
        return self.outcome is not None

    @property
    def failure(self) -> str | None:
        """The failure at this step, recorded or ending: a failing outcome, else `wrong_way`, `red_light` or
        `conflict`."""
        if self.outcome in FAILURE_OUTCOMES:
            return self.outcome
        if self.safety.wrong_way is not None:
            return "wrong_way"
        if self.safety.red_light is not None:
            return "red_light"
        if self.safety.conflict is not None:
            return "conflict"
        return None


def spawn_blockers(x: float, y: float, heading: float, speed: float, ego_length_m: float,
                   vehicles: list[tuple[str, float, float, float, float]], idm: IdmSpec | None = None,
                   conflict_decel_mps2: float | None = None) -> list[str]:
    """The vehicles an ego appearing at centre (x, y), `heading` (rad) and `speed` would hit or force to brake
    hard, in the order given. `vehicles`: (id, front x, front y, SUMO angle in degrees, speed) each.

    Overlapping the spawn point (`SPAWN_CLEAR_M`) would be an unavoidable collision; a vehicle close behind
    in the ego's lane (within 30 degrees of its heading, < 2 m across, up to `SPAWN_FOLLOWER_CHECK_M`
    behind its rear) that is faster than the ego would have to brake harder than comfortable to keep
    `SPAWN_MIN_GAP_M` (a conflict that no driver of the ego could avoid); closer than that gap it goes
    whatever its speed. With the traffic's `idm`, so does a follower whose own IDM (SUMO's model, cruising at
    its speed) would brake harder than its comfortable deceleration behind the new ego: the kinematic
    check alone let a car 15.5 m behind at 14.6 m/s stay and brake at 9 m/s² for an ego doing 9. Given
    `conflict_decel_mps2`, a follower farther back (up to `SPAWN_FAR_CHECK_M`) goes where it would brake harder
    than that, kinematically or by its IDM: at motorway speeds the 80 m are too short.
    """
    cos_h, sin_h = math.cos(heading), math.sin(heading)
    far_limit = SPAWN_FAR_CHECK_M if conflict_decel_mps2 is not None else SPAWN_FOLLOWER_CHECK_M
    blockers = []
    for vid, px, py, angle, vehicle_speed in vehicles:
        dx, dy = px - x, py - y
        if math.hypot(dx, dy) < SPAWN_CLEAR_M:
            blockers.append(vid)
            continue
        behind = -(dx * cos_h + dy * sin_h) - ego_length_m / 2
        across = abs(-dx * sin_h + dy * cos_h)
        same_way = math.cos(math.radians(90.0 - angle) - heading) > math.cos(math.radians(30.0))
        if not (same_way and across < 2.0 and 0.0 < behind < far_limit):
            continue
        closing = vehicle_speed - speed
        room = behind - SPAWN_MIN_GAP_M
        if behind >= SPAWN_FOLLOWER_CHECK_M:  # far behind: only a follower that would brake as hard as a conflict
            kinematic = closing * closing / (2.0 * room) if closing > 0.0 else 0.0
            own = -traffic_follower_accel(vehicle_speed, vehicle_speed, behind, speed, idm.accel, idm.decel, idm.tau,
                                          idm.min_gap, idm.delta) if idm is not None else 0.0
            if max(kinematic, own) > conflict_decel_mps2:
                blockers.append(vid)
            continue
        if room <= 0.0 or (closing > 0.0 and closing * closing / (2.0 * room) > SPAWN_FOLLOWER_DECEL_MPS2):
            blockers.append(vid)
        elif idm is not None and traffic_follower_accel(
                vehicle_speed, vehicle_speed, behind, speed, idm.accel, idm.decel, idm.tau, idm.min_gap,
                idm.delta) < -idm.decel:
            blockers.append(vid)  # its IDM would brake harder than comfortable (9 m/s² at 15.5 m, 14.6 vs 9 m/s)
    return blockers


def _first_line(err: Exception) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def _sumo_module(gui: bool):
    if gui:
        import traci

        return traci
    import libsumo

    return libsumo


class World:
    """A scenario in SUMO with a project-integrated ego; `reset(seed)` then `step(action)`."""

    def __init__(self, scenario: Scenario | str, config: WorldConfig | None = None, gui: bool = False,
                 ego_params: EgoParams | None = None):
        self.scenario = load_scenario(scenario) if isinstance(scenario, str) else scenario
        self.config = config or WorldConfig()
        self.gui = gui
        self.net_file = build_network(self.scenario)
        self.roadmap = RoadMap(self.net_file, self.scenario)
        self.params = ego_params or EgoParams(length_m=self.scenario.ego.length_m, width_m=self.scenario.ego.width_m)
        self.sumo = _sumo_module(gui)
        self._fatal_error = getattr(self.sumo, "FatalTraCIError", RuntimeError)
        self._started = False
        self.state: WorldState | None = None
        # The whole episode (cleared at reset): each reader takes the steps it needs (the observations'
        # history_steps, a driver's acceleration window), so no second history length can disagree with them.
        self.history: deque[WorldState] = deque()
        self.safety = SafetyMonitor(self.roadmap, self.scenario.safety, self.params,
                                    self.scenario.traffic.idm.decel, self.config.step_length_s)
        ends = self.config.conflict_ends_episode
        self.conflict_ends_episode = self.scenario.safety.conflict_ends_episode if ends is None else ends
        ends = self.config.red_light_ends_episode
        self.red_light_ends_episode = self.scenario.safety.red_light_ends_episode if ends is None else ends
        self.signals = RouteSignals(self.roadmap)
        if self.signals.any:
            self.safety.signal_state_of = self.signals.state_of
        self.signal_offsets: dict[str, float] = {}
        """Each signal's phase offset (s) drawn for this episode (empty: none, or `signals.random_offset` off)."""
        self._additional_files = traffic_additional_files(self.scenario)
        """The scenario's additional files, their rerouters kept to the traffic (`sim.traffic`)."""

    # -- life cycle -----------------------------------------------------------
    def _sumo_args(self, seed: int, density: float) -> list[str]:
        # The scenario's own additional files first: vehicle types they define are then known to ours and to
        # the route files. Route-file traffic is scaled by the episode's density draw, as the flows are.
        additional = [*self._additional_files, additional_file(self.scenario)]
        routes = ["-r", ",".join(str(f) for f in self.scenario.route_files),
                  "--scale", f"{density:.6f}"] if self.scenario.route_files else []
        return [
            "-n", str(self.net_file), "-a", ",".join(str(f) for f in additional), *routes,
            "--begin", str(self.scenario.traffic.begin_s),
            "--step-length", str(self.config.step_length_s),
            "--seed", str(int(seed) % (2**31)),
            "--no-step-log", "true", "--no-warnings", "true",
            "--collision.action", "none",        # the world detects and reports collisions itself
            "--time-to-teleport", "-1",          # never teleport jammed vehicles away
            "--default.action-step-length", str(self.config.step_length_s),
            *self.config.sumo_extra_args,
        ]

    def _start(self, seed: int, density: float) -> None:
        args = self._sumo_args(seed, density)
        if self.gui:
            args += ["--start", "true", "--quit-on-end", "true", "--delay", "100"]
        if not self._started:
            binary = sumo_binary("sumo-gui" if self.gui else "sumo")
            try:
                self.sumo.start([binary] + args)
            except Exception as err:  # SUMO reports bad networks / options here
                raise UserError(f"SUMO could not load scenario '{self.scenario.name}' ({self._files_named()}): "
                                f"{_first_line(err)}") from None
            self._started = True
        else:
            try:
                self.sumo.load(args)
            except self.sumo.TraCIException as err:
                raise UserError(f"SUMO could not load scenario '{self.scenario.name}' ({self._files_named()}): "
                                f"{_first_line(err)}") from None

    def _files_named(self) -> str:
        s = self.scenario
        return ", ".join(str(f) for f in (self.net_file, *s.additional_files, *s.route_files))

    def close(self) -> None:
        if self._started:
            try:
                self.sumo.close()
            except Exception:
                pass
            self._started = False

    @property
    def max_steps(self) -> int:
        """The scenario's time limit in steps of this world's step length."""
        return int(round(self.scenario.episode_length_s / self.config.step_length_s))

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- episode ------------------------------------------------------------------
    def reset(self, seed: int) -> WorldState:
        """Start a new episode: traffic warms up, then the ego appears at its spawn point."""
        plan = plan_traffic(self.scenario, seed)
        self._start(seed, plan.density)
        self.signal_offsets = {}
        if self.scenario.signals.random_offset:
            self.signal_offsets = self.signals.randomize_offsets(self.sumo.trafficlight, seed)
        rng = np.random.default_rng([int(seed), 0xE90])
        begin_s = self.scenario.traffic.begin_s
        veh = self.sumo.vehicle
        for pv in plan.vehicles:
            # A fixed departure speed above the vehicle's desired speed is a fatal SUMO error.
            depart_speed = "max" if pv.depart_speed_mps is None else f"{pv.depart_speed_mps * min(pv.speed_factor, 1.0):.2f}"
            veh.add(pv.id, pv.route_id, typeID=IDM_TYPE, depart=f"{begin_s + pv.depart_s:.1f}",
                    departLane=str(pv.lane) if pv.lane is not None else "best",
                    departSpeed=depart_speed, departPos="base")
            veh.setSpeedFactor(pv.id, pv.speed_factor)
        warmup_s = self.scenario.traffic.warmup_s
        if warmup_s > 0:
            self.sumo.simulationStep(begin_s + warmup_s)  # runs up to this simulation time

        x, y, heading = self.roadmap.spawn_pose()
        speed = float(rng.uniform(*self.scenario.ego.depart_speed_mps))
        self._remove_blockers(x, y, heading, speed)
        ego_spec = self.scenario.ego
        veh.add(EGO_ID, route_id(EGO_ID), typeID=EGO_TYPE, depart="now",
                departLane=str(ego_spec.depart_lane), departPos=f"{ego_spec.depart_pos_m + ego_spec.length_m / 2:.2f}",
                departSpeed=f"{speed:.2f}")
        for leader in plan.leaders:
            veh.add(leader.id, route_id(EGO_ID), typeID=IDM_TYPE, depart="now", departLane=str(leader.lane),
                    departPos=f"{ego_spec.depart_pos_m + leader.pos_m:.2f}", departSpeed="desired")
            veh.setSpeedFactor(leader.id, leader.speed_factor)
        self.ego = EgoState(x=x, y=y, heading=heading, speed=speed)
        self.history.clear()
        self._s_last = self.roadmap.start_s
        self._step = 0
        self.safety.reset()
        self.signals.reset()
        self._place_ego_and_step(first=True)
        for leader in plan.leaders:  # slow leaders keep their lane: they are the reason to overtake
            if leader.id in self.sumo.vehicle.getIDList():
                veh.setLaneChangeMode(leader.id, 0)
                veh.setSpeed(leader.id, -1)
        self.state = self._observe(Action(), outcome=None)
        self.history.append(self.state)
        return self.state

    def _remove_blockers(self, x: float, y: float, heading: float, speed: float) -> None:
        """Remove the background vehicles that the ego's appearance would hit or force to brake hard
        (`spawn_blockers`)."""
        veh = self.sumo.vehicle
        vehicles = [(vid, *veh.getPosition(vid), veh.getAngle(vid), veh.getSpeed(vid)) for vid in veh.getIDList()
                    if vid != EGO_ID]
        idm = self.scenario.traffic.idm
        limit = self.scenario.safety.conflict_decel_limit(idm.decel)  # as the safety monitor judges a conflict
        for vid in spawn_blockers(x, y, heading, speed, self.params.length_m, vehicles, idm, limit):
            veh.remove(vid)

    def _place_ego_and_step(self, first: bool = False) -> bool:
        """Write the ego pose into SUMO and advance the traffic one step; False if SUMO lost the ego."""
        ego, p = self.ego, self.params
        front_x = ego.x + p.length_m / 2 * math.cos(ego.heading)
        front_y = ego.y + p.length_m / 2 * math.sin(ego.heading)
        veh = self.sumo.vehicle
        try:
            if first:
                self.sumo.simulationStep()  # inserts the ego
                # ...and whatever departs in the same step (a flow's vehicle entering the ego's road just behind
                # it, at full speed): the check before the insertion could not see those.
                self._remove_blockers(ego.x, ego.y, ego.heading, ego.speed)
                veh.setSpeedMode(EGO_ID, 0)
                veh.setLaneChangeMode(EGO_ID, 0)
                veh.subscribeContext(EGO_ID, tc.CMD_GET_VEHICLE_VARIABLE, self.config.context_range_m, list(_SUBSCRIBED))
            # keepRoute=3 = 2 (the exact pose) + 1 (matched to a lane of the ego's own route). With 2 alone
            # SUMO re-routes the ego onto whatever lane is nearest (inside the right turn: the W2C -> C2E
            # connection), and junction foes yield to the ego only along the route SUMO holds for it.
            veh.moveToXY(EGO_ID, "", -1, front_x, front_y, heading_to_sumo_angle(ego.heading), 3)
            veh.setPreviousSpeed(EGO_ID, ego.speed)
            self.sumo.simulationStep()
        except self.sumo.TraCIException:
            return False
        except self._fatal_error:
            self.close()  # SUMO is gone; the next reset starts a new one
            return False
        return True

    def step(self, action: Action | np.ndarray | list) -> WorldState:
        """Apply one action for one step (0.1 s) and report the new state."""
        if self.state is None:
            raise RuntimeError("call reset(seed) before step()")
        if self.state.done:
            raise RuntimeError(f"the episode is over ({self.state.outcome}); call reset(seed)")
        if not isinstance(action, Action):
            action = Action.from_array(action)
        action = action.validated()
        self.ego = step_bicycle(self.ego, action, self.params, self.config.step_length_s)
        self._step += 1
        ok = self._place_ego_and_step()
        self.state = self._observe(action, outcome=None if ok else "sumo_error")
        self.history.append(self.state)
        return self.state

    # -- measurement ----------------------------------------------------------------
    def _read_traffic(self) -> TrafficSnapshot:
        results = self.sumo.vehicle.getContextSubscriptionResults(EGO_ID) or {}
        ids = [vid for vid in results if vid != EGO_ID]
        if not ids:
            return TrafficSnapshot.empty()
        rows = [results[vid] for vid in ids]
        # One array from a list of tuples (a row assignment per vehicle cost more than the reading), one
        # contiguous row per quantity (what the compiled kernels read).
        data = np.array([(*r[tc.VAR_POSITION][:2], r[tc.VAR_ANGLE], r[tc.VAR_SPEED], r[tc.VAR_LENGTH], r[tc.VAR_WIDTH],
                          r[tc.VAR_ACCELERATION]) for r in rows], dtype=np.float64).T.copy()
        heading = np.radians(90.0 - data[2])
        cos_h, sin_h = np.cos(heading), np.sin(heading)
        half = data[4] / 2
        snapshot = TrafficSnapshot(ids=ids, x=data[0] - half * cos_h, y=data[1] - half * sin_h, heading=heading,
                                   speed=data[3], length=data[4], width=data[5], accel=data[6],
                                   lane_ids=[r[tc.VAR_LANE_ID] for r in rows])
        snapshot.__dict__.update(heading_cos=cos_h, heading_sin=sin_h)  # the cached properties, already made here
        return snapshot

    def _observe(self, action: Action, outcome: str | None) -> WorldState:
        ego = self.ego
        rm = self.roadmap
        traffic = self._read_traffic() if outcome is None else TrafficSnapshot.empty()
        match = rm.match_lane(ego.x, ego.y, ego.heading)
        lane = match.lane
        if lane is not None and not lane.internal:
            to_left, to_right = rm.road_borders(lane)
            left, right = to_left - match.lateral, to_right + match.lateral
        elif lane is not None:
            left, right = lane.width / 2 - match.lateral, lane.width / 2 + match.lateral
        else:
            left = right = 0.0
        speed_limit = lane.speed_limit if lane is not None else (self.state.speed_limit if self.state else 13.89)

        proj = rm.reference.project(ego.x, ego.y, self._s_last - 15.0, self._s_last + 15.0)
        self._s_last = max(self._s_last, proj.s) if proj.distance < 10.0 else self._s_last
        progress = min(max(self._s_last - rm.start_s, 0.0), rm.route_length)  # np.clip's value; a scalar's np.clip cost 4 us

        gap, collided = self._gap_and_collision(traffic)
        t = round(self._step * self.config.step_length_s, 6)
        signal = SignalStep()
        if outcome is None:
            front_s = self._s_last + self.params.length_m / 2
            signal = self.signals.observe(t, ego, front_s, lane, self.sumo.trafficlight, self.params.length_m / 2,
                                          self.sumo.simulation.getTime)
        safety = SafetyStep() if outcome is not None else self.safety.measure(t, ego, lane, traffic, signal)
        event = None
        if outcome is None:
            if collided is not None:
                outcome = "collision"
            elif not rm.on_drivable(ego.x, ego.y):
                outcome = "off_road"
            elif safety.wrong_way is not None and self.config.wrong_way_ends_episode:
                outcome, event = "wrong_way", safety.wrong_way
            elif lane is not None and not lane.internal and lane.edge_id not in rm.route_edges:
                outcome = "off_route"
            elif safety.red_light is not None and self.red_light_ends_episode:
                outcome, event = "red_light", safety.red_light
            elif safety.conflict is not None and self.conflict_ends_episode:
                outcome, event = "conflict", safety.conflict
            elif self._s_last >= rm.goal_s:
                outcome = "completed"
            elif self._step >= self.max_steps:
                outcome = "timeout"
        return WorldState(
            step=self._step, t=t, ego=ego, action=action,
            lane_id=lane.id if lane else "", lane_index=lane.index if lane else -1,
            lane_offset=match.lateral, heading_error=match.heading_error,
            dist_left_edge=max(left, 0.0), dist_right_edge=max(right, 0.0), speed_limit=speed_limit,
            gap=gap, progress_m=progress, progress_fraction=progress / rm.route_length,
            traffic=traffic, outcome=outcome, collided_with=collided, safety=safety, event=event, signal=signal)

    def _gap_and_collision(self, traffic: TrafficSnapshot) -> tuple[float, str | None]:
        if len(traffic) == 0:
            return math.inf, None
        ego, p = self.ego, self.params
        gap, contact = gap_and_contact(ego.x, ego.y, math.cos(ego.heading), math.sin(ego.heading),
                                       *numpy_cos_sin(ego.heading), p.length_m / 2,
                                       p.width_m / 2, p.length_m, self.config.gap_range_m, traffic.x, traffic.y,
                                       traffic.heading_cos, traffic.heading_sin, traffic.length, traffic.width)
        collided = traffic.ids[contact] if contact >= 0 else None
        return gap, collided
