"""The reference implementation of the safety measures' hot paths: straightforward numpy, one vehicle or lane at a time.

Kept beside the fast monitor (`safety.py`) as the definition the fast one must reproduce,
as the observations keep `observations/reference.py`: `ReferenceSafetyMonitor` swaps these in
for the fast versions, and tests/test_safety_equivalence.py drives both over recorded real
SUMO episodes and requires every per-step measure and every episode report to be equal.
`stage-sumo bench --part safety` times both on the same recorded states (`record_frames`, `replay`).
Change both together.
"""

from __future__ import annotations

import math
import time

import numpy as np

from stage_sumo.sim.ego import EgoParams, EgoState
from stage_sumo.sim.geometry import box_corners, boxes_overlap, boxes_overlap_pairwise, to_ego_frame, wrap_angle
from stage_sumo.sim.junction import MATCH_HEADING_RAD, MATCH_LATERAL_M, SAMPLE_STEP_M, JunctionModel
from stage_sumo.sim.lanes import project_points_reference as project_points
from stage_sumo.sim.safety import (PATH_LOOKAHEAD_S, PATH_MARGIN_M, PATH_MIN_LOOKAHEAD_M, TTC_STEP_S, EgoPath,
                                   SafetyMonitor, _ctrv, _reachable)


class ReferenceSafetyMonitor(SafetyMonitor):
    """`SafetyMonitor` with the reference hot paths (slow; for the equivalence test and the benchmark)."""

    def _collision_course(self, ego: EgoState, traffic, ego_path: EgoPath | None, horizon_s: float):
        return time_to_collision(ego, self.params, traffic, horizon_s, ego_path, self._lane_paths(ego, traffic, horizon_s))

    def _in_corridor(self, ego: EgoState, traffic) -> np.ndarray:
        return ego_in_corridor(ego, self.params, traffic)

    def _locate(self, movement, traffic) -> dict:
        if movement is None or len(traffic) == 0:
            return {}
        return locate(movement.model, traffic)

    def _in_area(self, jm: JunctionModel, k: int, traffic, idx: np.ndarray, s: np.ndarray):
        return in_area(jm, k, traffic, idx, s)

    def _summarise(self, ego: EgoState, traffic, ttc, drac, decel, counts, in_path):
        return summarise(self.spec, self.decel_limit_mps2, ego, traffic, ttc, drac, decel, counts, in_path)

    def _lane_paths(self, ego: EgoState, traffic, horizon_s: float) -> dict:
        """Polyline of the lane ahead -> (vehicle positions on it, their arc lengths), for those that may meet the ego."""
        groups: dict[str, list[int]] = {}
        rm = self.roadmap
        for j in _reachable(ego, self.params, traffic, horizon_s):
            lane_id = traffic.lane_ids[j]
            if lane_id in rm.lanes:
                groups.setdefault(lane_id, []).append(int(j))
        out = {}
        for lane_id, idx in groups.items():
            line = self._lane_line(lane_id)
            idx = np.asarray(idx)
            out[lane_id] = (line, idx, project_points(line, traffic.x[idx], traffic.y[idx])[0])
        return out


def summarise(spec, decel_limit_mps2: float, ego: EgoState, traffic, ttc, drac, decel, counts, in_path):
    """`SafetyMonitor._summarise` in numpy (the expressions `measure` used before `kernels.step_summary`)."""
    both_move = (traffic.speed > spec.moving_speed_mps) & (ego.speed > spec.moving_speed_mps)
    hard = np.flatnonzero(counts & (decel > decel_limit_mps2))
    close = np.flatnonzero(both_move & (ttc < spec.conflict_ttc_s))
    flags = np.zeros(len(traffic), dtype=bool)
    flags[hard] = True
    flags[close] = True
    hard_j = int(hard[np.argmax(decel[hard])]) if len(hard) else -1
    close_j = int(close[np.argmin(ttc[close])]) if len(close) else -1
    path = np.flatnonzero(in_path)
    d = int(path[np.argmax(decel[path])]) if len(path) else -1
    return hard_j, close_j, int(np.argmin(ttc)), d, float(drac.max()), flags


def time_to_collision(ego: EgoState, params: EgoParams, traffic, horizon_s: float,
                      ego_path: EgoPath | None = None, paths: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """`safety.time_to_collision`, one lane and one hit at a time."""
    n = len(traffic)
    ttc = np.full(n, math.inf)
    drac = np.zeros(n)
    if n == 0:
        return ttc, drac
    reach = math.hypot(params.length_m, params.width_m) / 2 + np.hypot(traffic.length, traffic.width) / 2
    cand = _reachable(ego, params, traffic, horizon_s)
    if not len(cand):
        return ttc, drac
    times = np.arange(0.0, horizon_s + 1e-9, TTC_STEP_S)
    if ego_path is not None:
        ex, ey, eh = ego_path_poses(ego_path, times)
    else:
        ex, ey, eh = _ctrv(ego.x, ego.y, ego.heading, ego.speed, ego.yaw_rate, times)   # [T]
    # Everyone straight on first; those on a known lane then follow it.
    ox, oy, oh = (np.array(a, dtype=np.float64) for a in
                  _ctrv(traffic.x[cand], traffic.y[cand], traffic.heading[cand], traffic.speed[cand], 0.0, times[:, None]))
    column = {int(j): c for c, j in enumerate(cand)}
    for line, idx, s0 in (paths or {}).values():
        cols = [column[int(j)] for j in idx]
        ox[:, cols], oy[:, cols], oh[:, cols] = along(line, s0, traffic.speed[idx], times)
    near = np.hypot(ox - ex[:, None], oy - ey[:, None]) <= reach[cand][None, :]
    ti, ci = np.nonzero(near)
    if len(ti):
        ego_boxes = box_corners(ex[ti], ey[ti], eh[ti], np.full(len(ti), params.length_m), np.full(len(ti), params.width_m))
        j = cand[ci]
        other = box_corners(ox[ti, ci], oy[ti, ci], oh[ti, ci], traffic.length[j], traffic.width[j])
        hit = boxes_overlap_pairwise(ego_boxes, other)
        for t_idx, c_idx in zip(ti[hit], ci[hit]):  # np.nonzero is row-major: the first hit per vehicle is its TTC
            j = cand[c_idx]
            if math.isinf(ttc[j]):
                ttc[j] = times[t_idx]
    finite = np.isfinite(ttc) & (ttc > 0)
    if finite.any():
        vx = traffic.speed * np.cos(traffic.heading) - ego.speed * math.cos(ego.heading)
        vy = traffic.speed * np.sin(traffic.heading) - ego.speed * math.sin(ego.heading)
        drac[finite] = np.hypot(vx, vy)[finite] / (2.0 * ttc[finite])
    return ttc, drac


def along(line, s0: np.ndarray, speed: np.ndarray, times: np.ndarray):
    """`safety._along` in numpy: poses [T, N] along a polyline from arc lengths s0 [N] at constant speeds [N],
    straight on past its end."""
    s = s0[None, :] + speed[None, :] * times[:, None]
    inside = np.minimum(s, line.length)
    x = np.interp(inside, line.cum_s, line.points[:, 0])
    y = np.interp(inside, line.cum_s, line.points[:, 1])
    seg = np.minimum(np.maximum(np.searchsorted(line.cum_s, inside, side="right") - 1, 0), len(line.seg_len) - 1)
    heading = line.seg_heading[seg]
    beyond = s - inside
    return x + beyond * np.cos(heading), y + beyond * np.sin(heading), heading


def ego_path_poses(path: EgoPath, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`EgoPath.poses` on `along`."""
    x, y, h = (a[:, 0] for a in along(path.line, np.array([path.s0_m]), np.array([path.along_mps]), times))
    if path.across_mps == 0.0:
        return x, y, h
    moving = times < (path.stop_m - path.lateral_m) / path.across_mps
    lateral = np.where(moving, path.lateral_m + path.across_mps * times, path.stop_m)
    return x - lateral * np.sin(h), y + lateral * np.cos(h), h + np.where(moving, math.atan2(path.across_mps, path.along_mps), 0.0)


def ego_in_corridor(ego: EgoState, params: EgoParams, traffic) -> np.ndarray:
    """`safety._ego_in_corridor`, the vehicles in between checked one hit at a time."""
    n = len(traffic)
    hit = np.zeros(n, dtype=bool)
    look = np.maximum(PATH_MIN_LOOKAHEAD_M, traffic.speed * PATH_LOOKAHEAD_S)
    cos_h, sin_h = np.cos(traffic.heading), np.sin(traffic.heading)
    start = traffic.length / 2
    # Cheap bound first: the ego's centre near the corridor (its half diagonal around it).
    dx, dy = ego.x - traffic.x, ego.y - traffic.y
    ahead, across = dx * cos_h + dy * sin_h, -dx * sin_h + dy * cos_h
    ego_reach = math.hypot(params.length_m, params.width_m) / 2
    maybe = np.flatnonzero((ahead > start - ego_reach) & (ahead < start + look + ego_reach)
                           & (np.abs(across) < traffic.width / 2 + PATH_MARGIN_M + ego_reach))
    if not len(maybe):
        return hit
    cx = traffic.x[maybe] + (start[maybe] + look[maybe] / 2) * cos_h[maybe]
    cy = traffic.y[maybe] + (start[maybe] + look[maybe] / 2) * sin_h[maybe]
    corridors = box_corners(cx, cy, traffic.heading[maybe], look[maybe], traffic.width[maybe] + 2 * PATH_MARGIN_M)
    ego_box = box_corners(ego.x, ego.y, ego.heading, params.length_m, params.width_m)[0]
    hit[maybe] = boxes_overlap(ego_box, corridors)
    for j in np.flatnonzero(hit):
        # Someone between the vehicle and the ego is the one it brakes for.
        local = to_ego_frame(np.stack([traffic.x, traffic.y], axis=-1), traffic.x[j], traffic.y[j], traffic.heading[j])
        ego_ahead = to_ego_frame(np.array([[ego.x, ego.y]]), traffic.x[j], traffic.y[j], traffic.heading[j])[0, 0]
        between = (local[:, 0] > 0) & (local[:, 0] < ego_ahead) & (np.abs(local[:, 1]) < traffic.width[j] / 2 + 1.0)
        between[j] = False
        if between.any():
            hit[j] = False
    return hit


def in_area(jm: JunctionModel, k: int, traffic, idx: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`JunctionModel.in_area`, rear, centre and front one after another."""
    c = jm.conflicts[k]
    if not len(idx):
        return np.zeros(0, dtype=bool), np.zeros(0)
    half = traffic.length[idx] / 2
    on_foe = (s + half >= c.foe_in_s) & (s - half <= c.foe_out_s)
    if not on_foe.any():
        return on_foe, np.zeros(len(idx))
    area_s = np.arange(c.ego_in_s, c.ego_out_s + SAMPLE_STEP_M, SAMPLE_STEP_M)
    area = jm.ego_line.sample(area_s)
    cos_h, sin_h = np.cos(traffic.heading[idx]), np.sin(traffic.heading[idx])
    best = np.full(len(idx), np.inf)
    where = np.zeros(len(idx))
    for along in (-1.0, 0.0, 1.0):  # rear, centre, front of each vehicle
        px = traffic.x[idx] + along * half * cos_h
        py = traffic.y[idx] + along * half * sin_h
        d = np.hypot(px[:, None] - area[None, :, 0], py[:, None] - area[None, :, 1])
        i = d.argmin(axis=1)
        d_min = d[np.arange(len(idx)), i]
        closer = d_min < best
        best[closer], where[closer] = d_min[closer], area_s[i[closer]]
    return on_foe & (best <= jm.area_reach_m), where


def locate(jm: JunctionModel, traffic, match_lateral_m: float = MATCH_LATERAL_M,
           match_heading_rad: float = MATCH_HEADING_RAD) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """`JunctionModel.locate`, every foe path checked against every vehicle's lane."""
    out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    if len(traffic) == 0:
        return out
    lane_ids = getattr(traffic, "lane_ids", None)
    for foe_index in sorted({c.foe for c in jm.conflicts}):
        foe = jm.foe_paths[foe_index]
        if lane_ids is not None and any(lane_ids):  # SUMO says which lane: only those on the foe's lanes
            pick = np.array([j for j, lane in enumerate(lane_ids) if lane in foe.lane_set], dtype=int)
        else:
            pick = np.arange(len(traffic))
        if not len(pick):
            out[foe_index] = (pick, np.zeros(0))
            continue
        s, lateral, direction, _ = project_points(foe.line, traffic.x[pick], traffic.y[pick])
        ok = (np.abs(lateral) < match_lateral_m) & (np.abs(wrap_angle(traffic.heading[pick] - direction)) < match_heading_rad)
        ok &= (s > 1e-3) & (s < foe.length - 1e-3)
        out[foe_index] = (pick[ok], s[ok])
    return out


def record_frames(world, driver, seed: int, steps: int) -> tuple[list, list, float]:
    """Drive `steps` world steps from `reset(seed)` (a new episode whenever one ends) and keep what the monitor reads.

    Returns (frames, measured, step_s): frames (episode, t, ego, lane, traffic, signal step) for `replay`,
    the world's own per-step measures, and the mean CPU time of a world step (s; the driver not counted).
    A replay has no live signals (`SafetyMonitor.signal_state_of`): record on unsignalised routes.
    """
    frames, measured, step_s, episode = [], [], 0.0, 0
    state = world.reset(seed)
    driver.reset(world, seed)
    for k in range(steps + 1):
        ego = state.ego
        frames.append((episode, state.t, ego, world.roadmap.match_lane(ego.x, ego.y, ego.heading).lane, state.traffic,
                       state.signal))
        measured.append(state.safety)
        if k == steps:
            break
        if state.done:
            episode += 1
            state = world.reset(seed + episode)
            driver.reset(world, seed + episode)
            continue
        action = driver.act(world)
        t0 = time.process_time()
        state = world.step(action)
        step_s += time.process_time() - t0
    return frames, measured, step_s / steps


def replay(monitor: SafetyMonitor, frames: list) -> tuple[list, list, float]:
    """Feed recorded frames to a monitor: (per-step measures, episode reports, mean CPU seconds per `measure`;
    CPU, not wall time: on a shared machine the wall clock mostly measures the other processes)."""
    steps, reports, current, spent = [], [], None, 0.0
    for episode, t, ego, lane, traffic, signal in frames:
        if episode != current:
            if current is not None:
                reports.append(monitor.report())
            monitor.reset()
            current = episode
        t0 = time.process_time()
        steps.append(monitor.measure(t, ego, lane, traffic, signal))
        spent += time.process_time() - t0
    reports.append(monitor.report())
    return steps, reports, spent / max(len(frames), 1)


def monitor_for(world, cls=SafetyMonitor) -> SafetyMonitor:
    """A fresh monitor of `cls` for a world's road map, scenario thresholds and ego."""
    return cls(world.roadmap, world.scenario.safety, world.params, world.scenario.traffic.idm.decel,
               world.config.step_length_s)
