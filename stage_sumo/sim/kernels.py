"""Compiled inner loops of the per-step measures (numba), where numpy's per-call cost is the whole cost.

Why compiled: with the 2-10 vehicles a step has in range, a vectorised step is a few hundred numpy
calls on arrays of a few dozen elements, and the calls, not the arithmetic, are what it costs
(`stage-sumo bench --part safety`: ~800 µs a step on `left_turn`, 91 % of a world step, after two rounds
of numpy work; README "Benchmark"). A loop that visits each (time, vehicle) pair once and stops at a
vehicle's first contact does the same arithmetic in microseconds.

Same numbers as numpy, bit for bit: every kernel takes the trigonometry precomputed by numpy (np.cos /
np.sin of the headings, so no libm difference enters) and does the remaining multiplications, additions
and comparisons in the order the numpy expressions do (no fastmath, so no reassociation or fused
multiply-add). tests/test_safety_equivalence.py holds the monitor that uses them to the plain-numpy
reference (`sim/safety_reference.py`) on recorded SUMO episodes; tests/test_kernels.py checks each kernel
against its numpy expression on random inputs.

Compiled on first use and cached on disk beside this file (numba's `cache=True`; a read-only install
falls back to numba's user cache directory, and with no writable place at all each process compiles for
itself: `compiled`), so a process pays the compilation (~6 s for all kernels) once per install.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def compiled(**options):
    """numba's njit with its on-disk cache where numba finds a writable place for one (beside the source, or
    the user's cache directory); where it finds none (a read-only install and home) numba refuses `cache=True`
    outright, and the kernel is compiled in each process instead."""
    def decorate(function):
        try:
            return njit(cache=True, **options)(function)
        except RuntimeError:  # "cannot cache function ...: no locator available"
            return njit(**options)(function)
    return decorate

# Corner signs (length, width) counter-clockwise from front-left, as `geometry._CORNER_SIGNS`.
_SL = (1.0, -1.0, -1.0, 1.0)
_SW = (1.0, 1.0, -1.0, -1.0)


@compiled(inline="always")
def _corners(x, y, c, s, half_length, half_width, out):
    """`geometry.box_corners` of one box into out[4, 2], with cos/sin given."""
    for k in range(4):
        lx = half_length * _SL[k]
        ly = half_width * _SW[k]
        out[k, 0] = lx * c - ly * s + x
        out[k, 1] = lx * s + ly * c + y


@compiled(inline="always")
def _separated_on(ax, ay, a, b) -> bool:
    """Do boxes a and b [4, 2] project apart on the axis (ax, ay)? (`boxes_overlap_pairwise`'s test)"""
    a_min = a_max = ax * a[0, 0] + ay * a[0, 1]
    b_min = b_max = ax * b[0, 0] + ay * b[0, 1]
    for k in range(1, 4):
        pa = ax * a[k, 0] + ay * a[k, 1]
        pb = ax * b[k, 0] + ay * b[k, 1]
        a_min, a_max = min(a_min, pa), max(a_max, pa)
        b_min, b_max = min(b_min, pb), max(b_max, pb)
    return a_max < b_min or b_max < a_min


@compiled()
def boxes_touch(a, b) -> bool:
    """Separating-axis test of two boxes [4, 2] (`geometry.boxes_overlap_pairwise` for one pair)."""
    for box in (a, b):
        for e in range(2):
            ax = box[e + 1, 0] - box[e, 0]
            ay = box[e + 1, 1] - box[e, 1]
            if _separated_on(ax, ay, a, b):
                return False
    return True


@compiled()
def project_onto_polyline(x, y, start_x, start_y, dir_x, dir_y, seg_len, cum_s, seg_heading):
    """`lanes.project_points_reference` point by point: (s, lateral, direction, distance) [N] of each point's
    nearest foot on the polyline (segments from (start_x, start_y) along (dir_x, dir_y), `seg_len` long;
    the first segment wins a tie, as np.argmin)."""
    n, m = len(x), len(seg_len)
    s, lateral, direction, distance = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for p in range(n):
        best, best_i, best_t, best_rx, best_ry = np.inf, 0, 0.0, 0.0, 0.0
        for i in range(m):
            rx = x[p] - start_x[i]
            ry = y[p] - start_y[i]
            t = min(max(rx * dir_x[i] + ry * dir_y[i], 0.0), seg_len[i])
            dx = rx - t * dir_x[i]
            dy = ry - t * dir_y[i]
            d2 = dx * dx + dy * dy
            if d2 < best:
                best, best_i, best_t, best_rx, best_ry = d2, i, t, rx, ry
        s[p] = cum_s[best_i] + best_t
        lateral[p] = dir_x[best_i] * best_ry - dir_y[best_i] * best_rx
        direction[p] = seg_heading[best_i]
        distance[p] = np.sqrt(best)
    return s, lateral, direction, distance


@compiled(inline="always")
def interp_one(v, xp, fp):
    """np.interp(v, xp, fp) for one value, NumPy's own steps (its edge cases and the slope it forms)."""
    last = len(xp) - 1
    if v > xp[last]:
        return fp[last]
    if v < xp[0]:
        return fp[0]
    j = np.searchsorted(xp, v, side="right") - 1  # xp[j] <= v < xp[j + 1]
    if j >= last or xp[j] == v:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    out = slope * (v - xp[j]) + fp[j]
    if np.isnan(out):
        out = slope * (v - xp[j + 1]) + fp[j + 1]
        if np.isnan(out) and fp[j] == fp[j + 1]:
            out = fp[j]
    return out


@compiled(inline="always")
def _along_pose(s, cum_s, point_x, point_y, seg_cos, seg_sin):
    """The point at arc length s of a polyline, straight on past its end, and its segment's index
    (`safety_reference.along`'s definition, one value)."""
    inside = min(s, cum_s[len(cum_s) - 1])
    seg = min(max(np.searchsorted(cum_s, inside, side="right") - 1, 0), len(seg_cos) - 1)
    beyond = s - inside
    return (interp_one(inside, cum_s, point_x) + beyond * seg_cos[seg],
            interp_one(inside, cum_s, point_y) + beyond * seg_sin[seg], seg)


@compiled()
def poses_along(s0, speed, times, cum_s, point_x, point_y, seg_heading, seg_cos, seg_sin):
    """Poses (x, y, heading) [T, N] along a polyline from arc lengths s0 [N] at constant speeds [N], straight on
    past its end; seg_cos / seg_sin: numpy's cos / sin of `seg_heading`."""
    n_t, n = len(times), len(s0)
    x, y, h = np.empty((n_t, n)), np.empty((n_t, n)), np.empty((n_t, n))
    for t in range(n_t):
        for j in range(n):
            x[t, j], y[t, j], seg = _along_pose(s0[j] + speed[j] * times[t], cum_s, point_x, point_y, seg_cos, seg_sin)
            h[t, j] = seg_heading[seg]
    return x, y, h


@compiled()
def ego_in_corridors(ego_x, ego_y, ego_cos, ego_sin, ego_half_length, ego_half_width, ego_reach,
                     x, y, cos_h, sin_h, math_cos, math_sin, length, width, speed,
                     min_lookahead_m, lookahead_s, margin_m):
    """`safety._ego_in_corridor` (its definition and arithmetic): per vehicle, is the ego's box in the corridor
    ahead of it with nobody nearer in that corridor. cos_h / sin_h: numpy's cos / sin of the headings (the
    corridor boxes); math_cos / math_sin: Python math's (the vehicle frames, as `to_ego_frame`)."""
    n = len(x)
    hit = np.zeros(n, dtype=np.bool_)
    ego = np.empty((4, 2))
    corridor = np.empty((4, 2))
    _corners(ego_x, ego_y, ego_cos, ego_sin, ego_half_length, ego_half_width, ego)
    for j in range(n):
        look = max(min_lookahead_m, speed[j] * lookahead_s)
        start = length[j] / 2
        dx, dy = ego_x - x[j], ego_y - y[j]
        ahead = dx * cos_h[j] + dy * sin_h[j]
        across = -dx * sin_h[j] + dy * cos_h[j]
        if not (ahead > start - ego_reach and ahead < start + look + ego_reach
                and abs(across) < width[j] / 2 + margin_m + ego_reach):
            continue
        cx = x[j] + (start + look / 2) * cos_h[j]
        cy = y[j] + (start + look / 2) * sin_h[j]
        _corners(cx, cy, cos_h[j], sin_h[j], look / 2, (width[j] + 2 * margin_m) / 2, corridor)
        if not boxes_touch(ego, corridor):
            continue
        # Someone between the vehicle and the ego is the one it brakes for.
        c, s = math_cos[j], math_sin[j]
        ego_ahead = (ego_x - x[j]) * c + (ego_y - y[j]) * s
        blocked = False
        for i in range(n):
            if i == j:
                continue
            fx, fy = x[i] - x[j], y[i] - y[j]
            forward, left = fx * c + fy * s, fy * c - fx * s
            if forward > 0 and forward < ego_ahead and abs(left) < width[j] / 2 + 1.0:
                blocked = True
                break
        hit[j] = not blocked
    return hit


@compiled()
def area_occupancy(idx, s, x, y, cos_h, sin_h, length, foe_in_s, foe_out_s, area_s, area_x, area_y, reach_m):
    """`JunctionModel.in_area` for the located vehicles idx [K] at arc lengths s [K] of the foe path: which
    occupy the conflict area (on the foe path within [foe_in_s, foe_out_s] and with their rear, centre or
    front within reach_m of the ego path's sampled points) and the arc length of the nearest sampled point
    (zeros if none is on the foe path's interval). cos_h / sin_h: numpy's, of every vehicle's heading."""
    n, n_p = len(idx), len(area_x)
    inside = np.zeros(n, dtype=np.bool_)
    where = np.zeros(n)
    any_on = False
    for i in range(n):
        half = length[idx[i]] / 2
        inside[i] = s[i] + half >= foe_in_s and s[i] - half <= foe_out_s
        any_on = any_on or inside[i]
    if not any_on:
        return inside, where
    for i in range(n):
        j = idx[i]
        half = length[j] / 2
        best, best_p = np.inf, 0
        for along in (-1.0, 0.0, 1.0):  # rear, centre, front; the first wins a tie
            a = along * half
            px = x[j] + a * cos_h[j]
            py = y[j] + a * sin_h[j]
            d_min, p_min = np.inf, 0
            for p in range(n_p):
                d = np.hypot(px - area_x[p], py - area_y[p])
                if d < d_min:
                    d_min, p_min = d, p
            if d_min < best:
                best, best_p = d_min, p_min
        where[i] = area_s[best_p]
        inside[i] = inside[i] and best <= reach_m
    return inside, where


@compiled()
def on_path(x, y, heading, pick, match_lateral_m, match_heading_rad, path_length,
            start_x, start_y, dir_x, dir_y, seg_len, cum_s, seg_heading):
    """Which vehicles `pick` drive on a path (`JunctionModel.locate`): projected within `match_lateral_m` of it,
    heading within `match_heading_rad` of it (wrapped as `geometry.wrap_angle`), strictly between its ends;
    returns the mask over `pick` and each vehicle's arc length."""
    s, lateral, direction, _ = project_onto_polyline(x[pick], y[pick], start_x, start_y, dir_x, dir_y, seg_len,
                                                     cum_s, seg_heading)
    ok = np.zeros(len(pick), dtype=np.bool_)
    for i in range(len(pick)):
        turn = (heading[pick[i]] - direction[i] + np.pi) % (2 * np.pi) - np.pi
        ok[i] = (abs(lateral[i]) < match_lateral_m and abs(turn) < match_heading_rad
                 and s[i] > 1e-3 and s[i] < path_length - 1e-3)
    return ok, s


@compiled()
def gap_and_contact(ego_x, ego_y, fwd_cos, fwd_sin, box_cos, box_sin, ego_half_length, ego_half_width, ego_length,
                    gap_range_m, x, y, cos_h, sin_h, length, width):
    """`World._gap_and_collision`'s definition: (the nearest centre distance among the vehicles ahead within
    `gap_range_m`, inf if none; the first vehicle whose box overlaps the ego's, -1 if none). Only the vehicles
    whose centres are within their half lengths' sum + 3 m get a box test. fwd_cos / fwd_sin: Python math's of
    the ego heading (ahead or behind); box_cos / box_sin and cos_h / sin_h: numpy's (the boxes)."""
    gap, contact = np.inf, -1
    ego = np.empty((4, 2))
    other = np.empty((4, 2))
    _corners(ego_x, ego_y, box_cos, box_sin, ego_half_length, ego_half_width, ego)
    for j in range(len(x)):
        dx, dy = x[j] - ego_x, y[j] - ego_y
        dist = np.hypot(dx, dy)
        if dx * fwd_cos + dy * fwd_sin >= 0.0 and dist <= gap_range_m and dist < gap:
            gap = dist
        if contact < 0 and dist < (ego_length + length[j]) / 2 + 3.0:
            _corners(x[j], y[j], cos_h[j], sin_h[j], length[j] / 2, width[j] / 2, other)
            if boxes_touch(ego, other):
                contact = j
    return gap, contact


@compiled()
def project_onto_window(x, y, s_min, s_max, windowed, start_x, start_y, dir_x, dir_y, seg_len, cum_s, seg_heading):
    """`Polyline.project` of one point: (segment, foot's t along it, lateral, distance²); with `windowed`, only
    among the segments that overlap [s_min, s_max] (all of them if none does)."""
    m = len(seg_len)
    any_inside = False
    if windowed:
        for i in range(m):
            if not (cum_s[i + 1] < s_min or cum_s[i] > s_max):
                any_inside = True
                break
    best, best_i, best_t, best_lat = np.inf, 0, 0.0, 0.0
    first = True
    for i in range(m):
        rx = x - start_x[i]
        ry = y - start_y[i]
        t = min(max(rx * dir_x[i] + ry * dir_y[i], 0.0), seg_len[i])
        fx = start_x[i] + t * dir_x[i]
        fy = start_y[i] + t * dir_y[i]
        d2 = (x - fx) * (x - fx) + (y - fy) * (y - fy)
        if any_inside and (cum_s[i + 1] < s_min or cum_s[i] > s_max):
            d2 = np.inf
        if first or d2 < best:
            best, best_i, best_t, best_lat = d2, i, t, dir_x[i] * ry - dir_y[i] * rx
            first = False
    return best_i, best_t, best_lat, best


@compiled()
def match_segment(x, y, heading, start_x, start_y, dir_x, dir_y, seg_len, seg_heading, match_width, on_route):
    """`RoadMap.match_lane`'s scan over every lane segment: the segment whose centre line is within its match
    width of (x, y) and whose direction is within 90° of the heading, route lanes first, then the nearest
    (-1: none); with the point's lateral offset and the heading error there."""
    best, best_i, best_lat, best_err = np.inf, -1, 0.0, 0.0
    for i in range(len(seg_len)):
        rx = x - start_x[i]
        ry = y - start_y[i]
        t = min(max(rx * dir_x[i] + ry * dir_y[i], 0.0), seg_len[i])
        dist = np.hypot(rx - t * dir_x[i], ry - t * dir_y[i])
        err = (heading - seg_heading[i] + np.pi) % (2 * np.pi) - np.pi
        if dist <= match_width[i] and abs(err) < np.pi / 2:
            cost = dist - (100.0 if on_route[i] else 0.0)
            if cost < best:
                best, best_i, best_lat, best_err = cost, i, dir_x[i] * ry - dir_y[i] * rx, err
    return best_i, best_lat, best_err


@compiled()
def opposing_segment(x, y, heading, max_angle_rad, start_x, start_y, dir_x, dir_y, seg_len, seg_heading, half_width,
                     internal):
    """`RoadMap.opposing_lane`'s scan: the nearest normal-lane segment under (x, y) running against the heading
    by more than `max_angle_rad` (-1: none, or some segment under the point agrees with the heading); with
    the angle."""
    best, best_i, best_angle = np.inf, -1, 0.0
    for i in range(len(seg_len)):
        rx = x - start_x[i]
        ry = y - start_y[i]
        t = min(max(rx * dir_x[i] + ry * dir_y[i], 0.0), seg_len[i])
        dist = np.hypot(rx - t * dir_x[i], ry - t * dir_y[i])
        if dist <= half_width[i]:
            angle = abs((heading - seg_heading[i] + np.pi) % (2 * np.pi) - np.pi)
            if angle <= max_angle_rad:
                return -1, 0.0
            if not internal[i] and dist < best:
                best, best_i, best_angle = dist, i, angle
    return best_i, best_angle


@compiled()
def collision_course(times, ex, ey, ec, es, ego_half_length, ego_half_width, ego_reach, ego_speed, ego_cos, ego_sin,
                     x, y, cos_h, sin_h, speed, length, width, cand, line_of,
                     seg_start, seg_count, point_start, start_x, start_y, dir_x, dir_y, seg_len, seg_heading, seg_cos,
                     seg_sin, cum_s, point_x, point_y):
    """`safety.time_to_collision` for the candidates `cand` in one pass: (TTC [N] s, inf if none; DRAC [N]).

    The ego is at (ex, ey) with numpy's cos / sin (ec, es) of its heading at each of `times` [T]. Candidate
    cand[k] follows stacked polyline line_of[k] (`geometry.PolylineStack.arrays`) from its projection onto it
    at its speed, straight on past its end (`_along_pose`), or keeps its heading where line_of[k] < 0
    (`safety._ctrv` at zero turn rate); its box is tested against the ego's at each time within touching distance
    (the half diagonals' sum), the first contact being its TTC. DRAC for a TTC > 0: the relative speed (numpy's cos /
    sin of the vehicles' headings, math's of the ego's, ego_cos / ego_sin) over twice the TTC.
    """
    n, n_t = len(x), len(times)
    ttc = np.full(n, np.inf)
    drac = np.zeros(n)
    ox, oy, oc, os = np.empty(n_t), np.empty(n_t), np.empty(n_t), np.empty(n_t)
    one_x, one_y = np.empty(1), np.empty(1)
    ego = np.empty((4, 2))
    other = np.empty((4, 2))
    for k in range(len(cand)):
        j = cand[k]
        line = line_of[k]
        if line >= 0:
            s_lo, s_n, p_lo = seg_start[line], seg_count[line], point_start[line]
            cs = cum_s[p_lo:p_lo + s_n + 1]
            px, py = point_x[p_lo:p_lo + s_n + 1], point_y[p_lo:p_lo + s_n + 1]
            one_x[0], one_y[0] = x[j], y[j]
            s0 = project_onto_polyline(one_x, one_y, start_x[s_lo:s_lo + s_n], start_y[s_lo:s_lo + s_n],
                                       dir_x[s_lo:s_lo + s_n], dir_y[s_lo:s_lo + s_n], seg_len[s_lo:s_lo + s_n],
                                       cs, seg_heading[s_lo:s_lo + s_n])[0][0]
            line_cos, line_sin = seg_cos[s_lo:s_lo + s_n], seg_sin[s_lo:s_lo + s_n]
            for t in range(n_t):
                ox[t], oy[t], seg = _along_pose(s0 + speed[j] * times[t], cs, px, py, line_cos, line_sin)
                oc[t] = line_cos[seg]
                os[t] = line_sin[seg]
        else:
            for t in range(n_t):
                ox[t] = x[j] + speed[j] * times[t] * cos_h[j]
                oy[t] = y[j] + speed[j] * times[t] * sin_h[j]
                oc[t] = cos_h[j]
                os[t] = sin_h[j]
        reach = ego_reach + np.hypot(length[j], width[j]) / 2
        for t in range(n_t):
            if np.hypot(ox[t] - ex[t], oy[t] - ey[t]) <= reach:
                _corners(ex[t], ey[t], ec[t], es[t], ego_half_length, ego_half_width, ego)
                _corners(ox[t], oy[t], oc[t], os[t], length[j] / 2, width[j] / 2, other)
                if boxes_touch(ego, other):
                    ttc[j] = times[t]
                    break
    for j in range(n):
        if np.isfinite(ttc[j]) and ttc[j] > 0:
            vx = speed[j] * cos_h[j] - ego_speed * ego_cos
            vy = speed[j] * sin_h[j] - ego_speed * ego_sin
            drac[j] = np.hypot(vx, vy) / (2.0 * ttc[j])
    return ttc, drac


@compiled()
def step_summary(ttc, drac, decel, counts, in_path, speed, ego_speed, moving_mps, decel_limit, conflict_ttc_s,
                 in_conflict):
    """`SafetyMonitor.measure`'s reductions over a step's vehicles in one pass (numpy's tie rules: the first
    of equal maxima / minima). Fills `in_conflict` [N] (bool: forced to brake over the limit, or both moving on
    a TTC under `conflict_ttc_s`) and returns (the hardest-braking such braking vehicle, -1 if none; the
    soonest-TTC such close one, -1 if none; the argmin of the TTC; the hardest-braking vehicle that has the
    ego in its path, -1 if none; the largest DRAC). N >= 1; no input holds NaN."""
    hard_j, close_j, k, d = -1, -1, 0, -1
    max_drac = drac[0]
    ego_moving = ego_speed > moving_mps
    for j in range(len(ttc)):
        hard = counts[j] and decel[j] > decel_limit
        close = speed[j] > moving_mps and ego_moving and ttc[j] < conflict_ttc_s
        in_conflict[j] = hard or close
        if hard and (hard_j < 0 or decel[j] > decel[hard_j]):
            hard_j = j
        if close and (close_j < 0 or ttc[j] < ttc[close_j]):
            close_j = j
        if ttc[j] < ttc[k]:
            k = j
        if drac[j] > max_drac:
            max_drac = drac[j]
        if in_path[j] and (d < 0 or decel[j] > decel[d]):
            d = j
    return hard_j, close_j, k, d, max_drac
