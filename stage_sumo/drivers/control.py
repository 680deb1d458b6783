"""Low-level controllers: pure-pursuit path tracking and a speed controller.

Scripted drivers and the trajectory-executing policy driver steer the ego only
through these, i.e. through steer/throttle/brake, never by teleporting it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stage_sumo.sim.ego import Action, EgoParams, EgoState
from stage_sumo.sim.geometry import Polyline


@dataclass(frozen=True)
class TrackingConfig:
    """Path tracking = curvature feed-forward + heading and cross-track feedback (Stanley-like).

    Pure pursuit alone cuts tight junction corners by about lookahead²/(2·radius), over a
    metre on a right turn; the feed-forward term removes that bias.
    """

    preview_s: float = 0.3
    """The curvature is read this many seconds ahead, to cover the steering response."""
    cross_track_gain: float = 1.0
    """Stanley gain k in atan(k·e / (v + softening))."""
    softening_mps: float = 1.0


def _chord_heading(path: Polyline, s: float, half_m: float = 1.0) -> float:
    a, b = path.sample([s - half_m, s + half_m])
    return math.atan2(b[1] - a[1], b[0] - a[0])


def path_curvature(path: Polyline, s: float, span_m: float = 1.5) -> float:
    """Signed curvature (1/m, + = left) from the heading change of two chords around s."""
    h1 = _chord_heading(path, s - span_m / 2, span_m / 2)
    h2 = _chord_heading(path, s + span_m / 2, span_m / 2)
    return math.atan2(math.sin(h2 - h1), math.cos(h2 - h1)) / span_m


@dataclass(frozen=True)
class TrackingErrors:
    """Where the ego stands relative to a path, as the path tracker sees it."""

    s: float
    """Arc length of its foot point on the path."""
    lateral: float
    """Its offset from the path (m, + = left)."""
    heading_error: float
    """The path's heading (a 2 m chord) less the direction the ego's centre of gravity moves (its heading plus
    the slip angle of a steady turn on the path's curvature ahead): + = the path turns left of it (rad)."""
    steer_feedforward: float
    """The wheel angle that steady turn takes (rad)."""


def tracking_errors(ego: EgoState, path: Polyline, params: EgoParams, config: TrackingConfig = TrackingConfig(),
                    s_hint: float | None = None) -> TrackingErrors:
    """The tracker's view of the ego on `path` (one home: `track_path` steers by it, the shield's road-keeping
    part judges a pull-out by it, so a polyline's segment corners and a turn's slip angle are not a drift)."""
    lo, hi = (-np.inf, np.inf) if s_hint is None else (s_hint - 10.0, s_hint + 10.0)
    proj = path.project(ego.x, ego.y, lo, hi)
    v = max(ego.speed, 0.0)
    kappa = path_curvature(path, min(proj.s + config.preview_s * v + 0.5, path.length))
    # The centre of gravity moves at heading + slip angle beta, so in a steady turn the body
    # heading lags the path tangent by beta; compare against that, not the raw tangent.
    beta_ff = math.asin(float(np.clip(kappa * params.rear_axle_to_cg_m, -1.0, 1.0)))
    delta_ff = math.atan(params.wheelbase_m / params.rear_axle_to_cg_m * math.tan(beta_ff))
    path_heading = _chord_heading(path, proj.s)
    err = path_heading - (ego.heading + beta_ff)
    return TrackingErrors(s=proj.s, lateral=proj.lateral, heading_error=math.atan2(math.sin(err), math.cos(err)),
                          steer_feedforward=delta_ff)


def track_path(ego: EgoState, path: Polyline, params: EgoParams, config: TrackingConfig = TrackingConfig(),
               s_hint: float | None = None) -> tuple[float, float]:
    """(steer in [-1, 1], s of the ego on the path) for following a polyline."""
    e = tracking_errors(ego, path, params, config, s_hint)
    cross_track = math.atan2(-config.cross_track_gain * e.lateral, max(ego.speed, 0.0) + config.softening_mps)
    delta = e.steer_feedforward + e.heading_error + cross_track
    return float(np.clip(delta / params.max_steer_rad, -1.0, 1.0)), e.s


def curvature_speed_limit(path: Polyline, s: float, horizon_m: float, max_lateral_accel_mps2: float) -> float:
    """Highest speed (m/s) that keeps lateral acceleration under the limit on the path ahead.

    Curvature is the heading change over 2 m windows, so polyline corners count as arcs.
    """
    ds = 1.0
    samples = np.arange(s, min(s + horizon_m, path.length) + ds, ds)
    if len(samples) < 3:
        return math.inf
    pts = path.sample(samples)
    d = np.diff(pts, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    curvature = np.abs(np.diff(heading)) / ds
    if len(curvature) >= 2:
        curvature = np.convolve(curvature, np.ones(2) / 2, mode="valid")
    kappa = float(curvature.max()) if len(curvature) else 0.0
    return math.inf if kappa < 1e-4 else math.sqrt(max_lateral_accel_mps2 / kappa)


@dataclass(frozen=True)
class SpeedControllerConfig:
    gain_per_mps: float = 0.5
    """Throttle (or brake) per m/s of speed error."""
    max_throttle: float = 1.0
    max_brake: float = 1.0
    hold_brake: float = 0.3
    """Brake applied to stay at a standstill when the target speed is zero."""


def speed_control(speed: float, target_speed: float, params: EgoParams, accel_target: float | None = None,
                  config: SpeedControllerConfig = SpeedControllerConfig()) -> tuple[float, float]:
    """(throttle, brake) to reach a target speed, with an optional acceleration feed-forward (m/s²)."""
    if target_speed <= 0.05 and speed < 0.3:
        return 0.0, config.hold_brake
    error = target_speed - speed
    accel = config.gain_per_mps * 2.0 * error if accel_target is None else accel_target + config.gain_per_mps * error
    if accel >= 0:
        fade = max(0.05, 1.0 - (speed / params.max_speed_mps) ** 2)
        throttle = (accel + params.drag_mps2) / (params.max_accel_mps2 * fade)
        return float(np.clip(throttle, 0.0, config.max_throttle)), 0.0
    brake = (-accel - params.drag_mps2) / params.max_brake_mps2
    return 0.0, float(np.clip(brake, 0.0, config.max_brake))


def combine(steer: float, throttle: float, brake: float) -> Action:
    return Action(float(np.clip(steer, -1, 1)), float(np.clip(throttle, 0, 1)), float(np.clip(brake, 0, 1)))
