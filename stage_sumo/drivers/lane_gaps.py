"""Whether the lane beside the ego has room for it: the scripted experts' lane-change gap rule, in one home.

The scripted driver starts a lane change only when this holds at its style's headways and aborts one
half done when it fails by the strict measure; the lane-change shield (`drivers.shield`) vetoes a
policy's pull-out into a lane where it fails at the boldest style's headways, the floor of every expert.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from stage_sumo.drivers.paths import feeding_lanes, lane_neighbours, vehicles_on_path
from stage_sumo.drivers.style import DriverStyle
from stage_sumo.sim.idm import traffic_follower_accel
from stage_sumo.sim.lanes import LanePath
from stage_sumo.sim.roadmap import RoadMap

if TYPE_CHECKING:
    from stage_sumo.drivers.scripted import ScriptedDriverConfig


def gap_path(roadmap: RoadMap, path: LanePath) -> LanePath:
    """`path` with the lanes that feed its first lane in front of it: a lane change's rear gap must see a
    follower still on the lane before (`paths.feeding_lanes`)."""
    feeders = feeding_lanes(roadmap, path.lane_ids[0])
    return LanePath.build(roadmap, [*feeders, *path.lane_ids]) if feeders else path


def lane_change_safe(world, target: LanePath, style: DriverStyle, config: ScriptedDriverConfig,
                     near: np.ndarray | None, strict: bool) -> bool:
    """Front and rear gaps on `target` (a `gap_path`) at the ego's position: at least `style`'s headways, no
    closing vehicle nearer in time than `config.lane_change_ttc_s`, and a new follower that need not brake
    harder than `config.lane_change_max_rear_decel_mps2` (MOBIL's safety criterion, with the traffic's own IDM).
    `strict`: only the bare minimum (a fraction of the headways, the abort time-to-collision), for a change
    already under way. `near`: the traffic rows to consider (None: all)."""
    p, ego = world.params, world.ego
    traffic = world.state.traffic
    pv = vehicles_on_path(target, traffic, p.width_m, near=near)
    s_t = target.line.project(ego.x, ego.y).s
    front, rear = lane_neighbours(pv, s_t)
    v = ego.speed
    ttc_min = config.lane_change_abort_ttc_s if strict else config.lane_change_ttc_s
    headway_scale = config.lane_change_abort_headway_fraction if strict else 1.0
    if front is not None:
        gap = pv.s[front] - s_t - p.length_m / 2 - pv.half_extent_along[front]
        vf = float(pv.along_speed[front])
        if gap < style.min_gap_m + v * style.lane_change_front_headway_s * headway_scale:
            return False
        if v > vf and gap / (v - vf) < ttc_min:
            return False
    if rear is not None:
        gap = s_t - pv.s[rear] - p.length_m / 2 - pv.half_extent_along[rear]
        vr = float(pv.along_speed[rear])
        if gap < style.min_gap_m + vr * style.lane_change_rear_headway_s * headway_scale:
            return False
        if vr > v and gap / (vr - v) < ttc_min:
            return False
        idm = world.scenario.traffic.idm
        # The ego is over the line `lane_change_cross_s` from now, at the speed its braking (a slow
        # leader in its own lane) leaves it; the follower is assumed to cruise at its desired speed
        # (at least the lane's limit), the most it brakes for a car cutting in.
        cross = config.lane_change_cross_s
        v_cross = max(v + min(ego.accel, 0.0) * cross, 0.0)
        gap_over_line = gap - (vr - (v + v_cross) / 2) * cross
        limit = target.speed_limit_at(float(pv.s[rear]))
        follower = traffic_follower_accel(vr, max(vr, limit), gap_over_line, v_cross, idm.accel, idm.decel,
                                          idm.tau, idm.min_gap, idm.delta)
        if not strict and follower < -config.lane_change_max_rear_decel_mps2:
            return False
    return True
