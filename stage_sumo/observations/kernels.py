"""Compiled inner loops of the fast observation builder (numba): the BEV gather and box raster, the lidar march.

Why compiled, and why the numbers do not change: as `sim/kernels.py` says for the safety measures. Each
kernel does, per pixel or per sample, the arithmetic the vectorised numpy expressions it replaced did, in
the same order, with the trigonometry computed outside (Python's math, as before), so the BEV is bit-equal
to the reference (tests/test_observation_equivalence.py) and the lidar is the same march.
"""

from __future__ import annotations

import numpy as np

from stage_sumo.sim.kernels import compiled, interp_one


@compiled()
def bev_map_layers(layers, fwd_rows, left_cols, cos_k, sin_k, col_offset, row_offset, drivable_bit,
                   marking_shift, route_shift, out):
    """The static road layers of the BEV: out[0..2, n * n] (0/1) from the world raster `layers` [H, W].

    Pixel (r, c) samples raster column int(fwd[r] cos_k + col_offset + left[c] (-sin_k)) and row
    int(fwd[r] (-sin_k) + row_offset + left[c] (-cos_k)) (cos_k, sin_k: the ego heading's cos and sin over
    the raster resolution; offsets in raster pixels), clipped into the raster as np.take(mode="clip") does.
    """
    height, width = layers.shape
    last = height * width - 1
    flat = layers.reshape(-1)
    n = len(fwd_rows)
    for r in range(n):
        col_base = fwd_rows[r] * cos_k + col_offset
        row_base = fwd_rows[r] * -sin_k + row_offset
        for c in range(n):
            col = np.int64(col_base + left_cols[c] * -sin_k)
            row = np.int64(row_base + left_cols[c] * -cos_k)
            index = min(max(row * width + col, 0), last)
            bits = flat[index]
            p = r * n + c
            out[0, p] = bits & drivable_bit
            out[1, p] = (bits >> marking_shift) & 1
            out[2, p] = (bits >> route_shift) & 1


@compiled()
def rasterise_boxes(fwd_rows, left_cols, ego_row, res, ego_x, ego_y, ego_cos, ego_sin, x, y, cos_rel, sin_rel,
                    length, width, layer):
    """Set layer [n, n] (bool) where a pixel centre lies inside an oriented box.

    Box i: centre (x, y) in the world, taken into the ego frame by the ego pose (ego_cos, ego_sin: math's cos
    and sin of its heading, as `to_ego_frame`), heading relative to the ego (cos_rel, sin_rel: math's), its
    length and width; only the pixels of the square window around its bounding circle are tested.
    """
    n = len(fwd_rows)
    half_n = n // 2
    for i in range(len(x)):
        dx, dy = x[i] - ego_x, y[i] - ego_y
        rel_f, rel_l = dx * ego_cos + dy * ego_sin, dy * ego_cos - dx * ego_sin
        radius = np.hypot(length[i], width[i]) / 2
        half_length, half_width = length[i] / 2, width[i] / 2
        r0 = np.int64(np.floor(ego_row - (rel_f + radius) / res))
        r1 = np.int64(np.ceil(ego_row - (rel_f - radius) / res)) + 1
        c0 = np.int64(np.floor(half_n - (rel_l + radius) / res))
        c1 = np.int64(np.ceil(half_n - (rel_l - radius) / res)) + 1
        if r1 <= 0 or r0 >= n or c1 <= 0 or c0 >= n:
            continue
        for r in range(max(r0, 0), min(r1, n)):
            du = fwd_rows[r] - rel_f
            for c in range(max(c0, 0), min(c1, n)):
                dv = left_cols[c] - rel_l
                u = du * cos_rel[i] + dv * sin_rel[i]
                v = -du * sin_rel[i] + dv * cos_rel[i]
                if abs(u) <= half_length and abs(v) <= half_width:
                    layer[r, c] = True


@compiled()
def road_edge_distances(layers, ray_x, ray_y, march, k, row_offset, col_offset, drivable_bit, range_m):
    """Per beam: the march distance of its first off-road sample (`range_m` if none).

    Sample (b, m) sits at raster row int(ray_y[b] (-k) march[m] + row_offset) and column
    int(ray_x[b] k march[m] + col_offset) (k = 1 / resolution), clipped into the raster.
    """
    height, width = layers.shape
    last = height * width - 1
    flat = layers.reshape(-1)
    out = np.full(len(ray_x), range_m)
    for b in range(len(ray_x)):
        dr = ray_y[b] * -k
        dc = ray_x[b] * k
        for m in range(len(march)):
            row = np.int64(dr * march[m] + row_offset)
            col = np.int64(dc * march[m] + col_offset)
            if flat[min(max(row * width + col, 0), last)] & drivable_bit == 0:
                out[b] = march[m]
                break
    return out


@compiled(inline="always")
def _minimum(a, b):
    """np.minimum of two floats (NaN propagates)."""
    if a != a or b != b:
        return np.nan
    return a if a <= b else b


@compiled(inline="always")
def _maximum(a, b):
    """np.maximum of two floats (NaN propagates)."""
    if a != a or b != b:
        return np.nan
    return a if a >= b else b


@compiled()
def ray_box_distances(ox, oy, ray_x, ray_y, box_x, box_y, cos_h, sin_h, half_length, half_width):
    """Per ray from (ox, oy): the distance to the nearest oriented box it hits (inf: none), by the slab test
    in each box's frame, as `ReferenceObservationBuilder._ray_boxes` writes it (cos_h / sin_h: numpy's)."""
    out = np.full(len(ray_x), np.inf)
    for k in range(len(box_x)):
        ch, sh = cos_h[k], sin_h[k]
        o_u = (ox - box_x[k]) * ch + (oy - box_y[k]) * sh
        o_v = -(ox - box_x[k]) * sh + (oy - box_y[k]) * ch
        for b in range(len(ray_x)):
            d_u = ray_x[b] * ch + ray_y[b] * sh
            d_v = -ray_x[b] * sh + ray_y[b] * ch
            t1u, t2u = _divide(-half_length[k] - o_u, d_u), _divide(half_length[k] - o_u, d_u)
            t1v, t2v = _divide(-half_width[k] - o_v, d_v), _divide(half_width[k] - o_v, d_v)
            t_near = _maximum(_minimum(t1u, t2u), _minimum(t1v, t2v))
            t_far = _minimum(_maximum(t1u, t2u), _maximum(t1v, t2v))
            front = _maximum(t_near, 0.0)
            if t_far >= front and np.isfinite(t_near) and front < out[b]:
                out[b] = front
    return out


@compiled(inline="always")
def _divide(a, b):
    """a / b as numpy divides floats: ±inf for a non-zero over zero, NaN for zero over zero."""
    if b == 0.0:
        if a == 0.0 or a != a:
            return np.nan
        return np.inf if (a > 0) == (np.copysign(1.0, b) > 0) else -np.inf
    return a / b


@compiled()
def write_track_rows(ring, stamps, slots, column, position, x, y, heading, speed, ego_x, ego_y, ego_heading, ego_speed):
    """One snapshot into the history ring (`observations.tracks`): the ego's (x, y, heading, speed) into slot
    0 and vehicle j's into slots[j], all at `column`, each cell stamped with the snapshot's `position`."""
    ring[0, column, 0] = ego_x
    ring[0, column, 1] = ego_y
    ring[0, column, 2] = ego_heading
    ring[0, column, 3] = ego_speed
    stamps[0, column] = position
    for j in range(len(slots)):
        s = slots[j]
        ring[s, column, 0] = x[j]
        ring[s, column, 1] = y[j]
        ring[s, column, 2] = heading[j]
        ring[s, column, 3] = speed[j]
        stamps[s, column] = position


@compiled()
def history_from_tracks(ring, stamps, slots, position, ego_x, ego_y, cos_h, sin_h, ego_heading, out):
    """The history [E, T, 4] (float32, zeroed by the caller) of entities `slots` [E] (-1: none) from the
    ring: time k holds the snapshot at position `position - T + 1 + k` where its cell carries that stamp,
    in the current ego frame: position rotated by (cos_h, sin_h) (math's), heading relative to the ego
    wrapped to [-pi, pi) as `geometry.wrap_angle`, speed as it is (the reference's arithmetic)."""
    two_pi = 2 * np.pi
    steps = out.shape[1]
    first = position - steps + 1
    for k in range(steps):
        q = first + k
        if q < 0:
            continue
        column = q % steps
        for e in range(len(slots)):
            s = slots[e]
            if s < 0 or stamps[s, column] != q:
                continue
            dx = ring[s, column, 0] - ego_x
            dy = ring[s, column, 1] - ego_y
            out[e, k, 0] = dx * cos_h + dy * sin_h
            out[e, k, 1] = dy * cos_h - dx * sin_h
            out[e, k, 2] = (ring[s, column, 2] - ego_heading + np.pi) % two_pi - np.pi
            out[e, k, 3] = ring[s, column, 3]


@compiled()
def route_points(s_now, offsets, cum_s, point_x, point_y, ego_x, ego_y, cos_h, sin_h):
    """The route ahead in the ego frame, float32 [P, 2]: the reference line's points at arc lengths
    s_now + offsets (clamped to the line), interpolated as np.interp, rotated by (cos_h, sin_h) (math's)."""
    length = cum_s[len(cum_s) - 1]
    out = np.empty((len(offsets), 2), dtype=np.float32)
    for k in range(len(offsets)):
        along = min(max(s_now + offsets[k], 0.0), length)
        dx = interp_one(along, cum_s, point_x) - ego_x
        dy = interp_one(along, cum_s, point_y) - ego_y
        out[k, 0] = dx * cos_h + dy * sin_h
        out[k, 1] = dy * cos_h - dx * sin_h
    return out


@compiled()
def lidar_scan(layers, beam_cos, beam_sin, cos_h, sin_h, march, k, row_offset, col_offset, drivable_bit, range_m,
               ego_x, ego_y, x, y, box_cos, box_sin, length, width):
    """The lidar, float32 [B]: per beam (rotated into the world by the ego heading's cos_h, sin_h: math's)
    the nearer of its road edge (`road_edge_distances`) and the vehicle boxes it hits (`ray_box_distances`,
    the vehicles whose centres are nearer than the range + their length), capped at the range."""
    ray_x = beam_cos * cos_h - beam_sin * sin_h
    ray_y = beam_cos * sin_h + beam_sin * cos_h
    dist = road_edge_distances(layers, ray_x, ray_y, march, k, row_offset, col_offset, drivable_bit, range_m)
    near = np.zeros(len(x), dtype=np.bool_)
    for j in range(len(x)):
        near[j] = np.hypot(x[j] - ego_x, y[j] - ego_y) < range_m + length[j]
    if near.any():
        boxes = ray_box_distances(ego_x, ego_y, ray_x, ray_y, x[near], y[near], box_cos[near], box_sin[near],
                                  length[near] / 2, width[near] / 2)
        for b in range(len(dist)):
            dist[b] = _minimum(dist[b], boxes[b])
    out = np.empty(len(dist), dtype=np.float32)
    for b in range(len(dist)):
        out[b] = _minimum(dist[b], range_m)
    return out
