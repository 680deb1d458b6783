"""Shapes and meanings of the policy observations (the single source of truth)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

BASE_EGO_FEATURES = (
    "speed_mps", "accel_mps2", "yaw_rate_radps", "lane_offset_m", "heading_error_rad",
    "dist_left_edge_m", "dist_right_edge_m", "speed_limit_mps", "progress_fraction",
)
SIGNAL_FEATURES = ("signal_red", "signal_amber", "signal_green", "signal_must_yield", "stop_line_m")
"""The signal governing the ego's next link (`WorldState.signal`), appended to the ego vector with
`traffic_signals`: one-hot-ish flags (red = red or red+amber; green = any green; must_yield = a permissive
green `g`/`s`, set with green), all 0 without a signal within `signal_range_m`; and the metres from the
ego's front to its stop line, `signal_range_m` when there is none that near."""
JUNCTION_FEATURES = ("junction_m", "priority_arrival_s", "junction_give_way")
"""The junction movement ahead (`WorldState.safety.junction`, `sim.junction.JunctionAhead`), appended to the ego
vector with `junction_features`: path metres from the ego's front to its next conflict area (0 inside it),
seconds until a vehicle it must give way to reaches that area (0: one is in it), and 1 when that area is a
give-way now; `junction_range_m`, `priority_horizon_s` and 0 with no conflict area that near, the time capped
at `priority_horizon_s`."""
NEXT_ARRIVAL_FEATURES = ("next_priority_arrival_s",)
"""After `JUNCTION_FEATURES` with `next_arrival`: seconds until the next vehicle the ego must give way to, another
than the one `priority_arrival_s` times, reaches that area (`JunctionAhead.next_priority_arrival_s`), capped as
`priority_arrival_s` is (and `priority_horizon_s` with no conflict area near)."""
SIGNAL_EGO_FEATURES = BASE_EGO_FEATURES + SIGNAL_FEATURES
"""The ego vector of spec version 3 and 4."""
JUNCTION_EGO_FEATURES = SIGNAL_EGO_FEATURES + JUNCTION_FEATURES
"""The ego vector of spec version 5."""
EGO_FEATURES = JUNCTION_EGO_FEATURES + NEXT_ARRIVAL_FEATURES
"""The ego vector of the default (current) spec."""
BASE_BEV_CHANNELS = ("drivable", "lane_markings", "route", "vehicles")
BEV_CHANNELS = BASE_BEV_CHANNELS + ("stop_line",)
"""BEV channels of the default spec: `stop_line` draws the stop lines of the next signal's approach whose
links say stop (red or amber), `sim.signals.STOP_LINE_DEPTH_M` deep across each lane."""
HISTORY_FEATURES = ("x_m", "y_m", "heading_rad", "speed_mps")
OBSERVATION_SPEC_VERSION = 6
"""Bumped when a default shape or meaning changes (written to every manifest as `observation_spec_version`).
2: `history_vehicles` 4 -> 8 (the [9, 10, 4] history; see ObservationConfig.history_vehicles).
3: traffic signals: the ego vector gains `SIGNAL_FEATURES` ([14]) and the BEV the `stop_line` channel
([5, 64, 64]); see ObservationConfig.traffic_signals. Checkpoints and datasets of earlier versions keep
their shapes: `observation_config_for` rebuilds the config their spec describes.
4: the history's vehicles come from 150 m around the ego instead of 100 (`ObservationConfig.history_range_m`,
the spec's `history.range_m`); no shape changes, so a spec without `range_m` is one of 100 m.
5: the ego vector gains `JUNCTION_FEATURES` ([17]): the time until a vehicle the ego must give way to reaches
its next conflict area, which the learned driver could not read off the history (ObservationConfig.junction_features).
6: the ego vector gains `NEXT_ARRIVAL_FEATURES` ([18]): the same time for the next vehicle after that one
(ObservationConfig.next_arrival)."""
LEGACY_HISTORY_RANGE_M = 100.0
"""The history range of specs before version 4, which do not record one: the world's context radius then."""


@dataclass(frozen=True)
class ObservationConfig:
    """Sizes of the observations (defaults follow the paper's MetaDrive setup where it has one)."""

    bev_size_px: int = 64
    """BEV raster is bev_size_px x bev_size_px."""
    bev_resolution_m: float = 0.5
    """Metres per BEV pixel."""
    bev_ego_row_fraction: float = 0.75
    """The ego sits this far down the image, so more of the road ahead is visible."""
    lidar_beams: int = 72
    lidar_range_m: float = 50.0
    route_points: int = 10
    route_spacing_m: float = 5.0
    history_steps: int = 10
    history_vehicles: int = 8
    """Nearest other vehicles in the history. The paper's 5 x 10 x 4 (ego + 4) misses priority
    vehicles the ego must yield to: at the left turn, of the (step, oncoming vehicle arriving at
    the conflict zone within 4 s) events before the ego enters, the 4 nearest include it in 89.9 %,
    the 24 m BEV in 25.4 %, the 50 m lidar in 57.2 % (missed ones: median 72 m away); the 8 nearest
    include it in 100 % (scripts/measure_yield_visibility.py, 8 episodes, docs/results/perception)."""
    history_range_m: float = 150.0
    """...among those within this distance of the ego (centre to centre). The world's context radius
    (`WorldConfig.context_range_m`), so the policy sees every vehicle the scripted expert decides on: a
    conservative driver's gap at the left turn needs ~10 s of oncoming road, 140 m at 50 km/h, and with
    100 m it committed on gaps it could not see (docs/results/issue11). Specs before version 4: 100 m."""
    traffic_signals: bool = True
    """Observe the signal of the ego's next link: `SIGNAL_FEATURES` in the ego vector and the `stop_line`
    BEV channel (spec version 3). False: the version-2 ego vector and BEV, for checkpoints trained on them."""
    signal_range_m: float = 100.0
    """A signal whose stop line is farther than this is not observed (the traffic's context range)."""
    junction_features: bool = True
    """Observe the junction movement ahead: `JUNCTION_FEATURES` in the ego vector (spec version 5). False: the
    version-4 ego vector, for checkpoints trained on it."""
    next_arrival: bool = True
    """With `junction_features`: also `NEXT_ARRIVAL_FEATURES` (spec version 6). At the left turn the bundled
    spec-5 model drove off as the oncoming car in the conflict area cleared it, into the car a second behind,
    where its expert braked: the first arrival reads 0 s either way (docs/results/issue11). False: the
    version-5 ego vector, for checkpoints trained on it."""
    junction_range_m: float = 100.0
    """A conflict area farther along the path than this is not observed (`junction_m` is capped here): the
    scripted drivers decide on a give-way from 40 m before it (`ScriptedDriverConfig.decision_distance_m`),
    and the approach slows down before that."""
    priority_horizon_s: float = 15.0
    """`priority_arrival_s` is capped here: the most cautious critical gap of the scripted drivers is 7 s, so
    longer times change no decision, and the cap keeps "none coming" (inf) a finite input."""

    def __post_init__(self):
        if self.bev_size_px < 8 or self.bev_resolution_m <= 0 or not 0 < self.bev_ego_row_fraction < 1:
            raise ValueError("bev_size_px >= 8, bev_resolution_m > 0 and 0 < bev_ego_row_fraction < 1 are required")
        if min(self.lidar_beams, self.route_points, self.history_steps) < 1 or self.history_vehicles < 0:
            raise ValueError("lidar_beams, route_points and history_steps must be >= 1")
        if not self.signal_range_m > 0:
            raise ValueError("signal_range_m must be > 0")
        if not self.history_range_m > 0:
            raise ValueError("history_range_m must be > 0")
        if not (self.junction_range_m > 0 and self.priority_horizon_s > 0):
            raise ValueError("junction_range_m and priority_horizon_s must be > 0")

    @property
    def ego_features(self) -> tuple[str, ...]:
        base = SIGNAL_EGO_FEATURES if self.traffic_signals else BASE_EGO_FEATURES
        if not self.junction_features:
            return base
        return base + JUNCTION_FEATURES + (NEXT_ARRIVAL_FEATURES if self.next_arrival else ())

    @property
    def bev_channels(self) -> tuple[str, ...]:
        return BEV_CHANNELS if self.traffic_signals else BASE_BEV_CHANNELS

    def to_dict(self) -> dict:
        return asdict(self)


def observation_spec(config: ObservationConfig | None = None) -> dict[str, dict]:
    """name -> {column, shape, dtype, description}: stored in every dataset manifest."""
    c = config or ObservationConfig()
    n = c.bev_size_px
    return {
        "bev": {
            "column": "obs_bev", "shape": [len(c.bev_channels), n, n], "dtype": "uint8",
            "description": (f"bird's-eye raster, heading up (row 0 farthest ahead), {c.bev_resolution_m} m/px, ego at row "
                            f"{int(n * c.bev_ego_row_fraction)} column {n // 2}; channels {list(c.bev_channels)}; values 0/255"
                            + ("; stop_line: the next signal's stop lines while they say stop (red or amber)"
                               if c.traffic_signals else "")),
        },
        "lidar": {
            "column": "obs_lidar", "shape": [c.lidar_beams], "dtype": "float32",
            "description": (f"m to the first vehicle box or road edge, beam i at i*{360 / c.lidar_beams:g} deg "
                            f"counter-clockwise from the heading, capped at {c.lidar_range_m} m"),
        },
        "ego": {
            "column": "obs_ego", "shape": [len(c.ego_features)], "dtype": "float32",
            "description": "ego state: " + ", ".join(c.ego_features)
                           + (f" (signal of the next link within {c.signal_range_m:g} m; stop_line_m capped there)"
                              if c.traffic_signals else "")
                           + (f" (next conflict area within {c.junction_range_m:g} m; junction_m capped there; "
                              f"priority_arrival_s{' and next_priority_arrival_s' if c.next_arrival else ''} capped at "
                              f"{c.priority_horizon_s:g} s)" if c.junction_features else ""),
        },
        "route": {
            "column": "obs_route", "shape": [c.route_points, 2], "dtype": "float32",
            "description": f"next {c.route_points} route centreline points every {c.route_spacing_m} m, ego frame (x fwd, y left), m",
        },
        "history": {
            "column": "obs_history", "shape": [1 + c.history_vehicles, c.history_steps, len(HISTORY_FEATURES)],
            "dtype": "float32", "range_m": c.history_range_m,
            "description": (f"entity (0 ego, then the nearest vehicles now within {c.history_range_m:g} m) x time "
                            f"(oldest first, last = now) x {list(HISTORY_FEATURES)} in the ego frame now; zeros where absent"),
        },
    }


def observation_config_for(spec: dict, owner: str = "the checkpoint") -> ObservationConfig:
    """The ObservationConfig that reproduces an observation spec (a checkpoint's or a dataset's; sizes from its shapes).

    A spec of version 2 or earlier (ego vector [9], BEV of 4 channels) gets the observations it was
    made with, without the traffic-signal entries of version 3 (`ObservationConfig.traffic_signals`); one
    without the history's `range_m` (version 3 or earlier) the 100 m history it was made with; one whose
    ego vector lacks `JUNCTION_FEATURES` (version 4 or earlier) no junction entries, and one without
    `NEXT_ARRIVAL_FEATURES` (version 5) no next arrival.
    `owner` names whose spec it is in the error raised when this version cannot produce it.
    """
    from stage_sumo.errors import UserError

    bev = spec["bev"]["shape"]
    history = spec["history"]["shape"]
    ego_size = int(spec["ego"]["shape"][0])
    signals = int(bev[0]) != len(BASE_BEV_CHANNELS)
    spec5 = len(SIGNAL_EGO_FEATURES if signals else BASE_EGO_FEATURES) + len(JUNCTION_FEATURES)
    spec6 = spec5 + len(NEXT_ARRIVAL_FEATURES)
    junction = ego_size in (spec5, spec6)
    # Without junction features the flag means nothing: left at its default, so the config equals the one made so.
    next_arrival = ego_size != spec5
    config = ObservationConfig(bev_size_px=int(bev[1]), lidar_beams=int(spec["lidar"]["shape"][0]),
                               route_points=int(spec["route"]["shape"][0]), history_steps=int(history[1]),
                               history_vehicles=int(history[0]) - 1, traffic_signals=signals,
                               history_range_m=history_range_of(spec), junction_features=junction,
                               next_arrival=next_arrival)
    mine = observation_spec(config)
    for name, entry in spec.items():
        if name not in mine or list(mine[name]["shape"]) != list(entry["shape"]):
            raise UserError(f"{owner} expects observation '{name}' shaped {entry['shape']}, "
                            "which this version of stage-sumo does not produce")
    return config


def history_range_of(spec: dict) -> float:
    """The history range of an observation spec (`LEGACY_HISTORY_RANGE_M` for one that records none)."""
    return float(spec["history"].get("range_m", LEGACY_HISTORY_RANGE_M))


def observation_spec_version_of(spec: dict) -> int:
    """The `OBSERVATION_SPEC_VERSION` whose defaults `spec` has (6: the next arrival; 5: junction features;
    4: 150 m history; 3: signals; 2: 8-vehicle history; 1)."""
    ego_size, bev_channels = int(spec["ego"]["shape"][0]), int(spec["bev"]["shape"][0])
    if ego_size == len(EGO_FEATURES) and bev_channels == len(BEV_CHANNELS):
        return OBSERVATION_SPEC_VERSION
    if ego_size == len(JUNCTION_EGO_FEATURES) and bev_channels == len(BEV_CHANNELS):
        return 5
    if ego_size == len(SIGNAL_EGO_FEATURES) and bev_channels == len(BEV_CHANNELS):
        return 4 if history_range_of(spec) == ObservationConfig.history_range_m else 3
    return 2 if int(spec["history"]["shape"][0]) == 1 + ObservationConfig.history_vehicles else 1
