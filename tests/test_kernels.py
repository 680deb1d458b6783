"""The compiled kernels against the numpy they replaced, on random inputs: equal bit for bit (lidar: 1e-9 m).

The equivalence tests (test_safety_equivalence, test_observation_equivalence) hold the monitor and the
builder to their references on recorded SUMO states; these cover the kernels one by one over inputs the
recordings rarely have (points beyond a polyline's ends, vertices hit exactly, rays parallel to a box's
side, crowds, boxes that touch).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from stage_sumo.observations.kernels import ray_box_distances
from stage_sumo.observations.reference import ReferenceObservationBuilder
from stage_sumo.sim.ego import EgoParams, EgoState
from stage_sumo.sim.geometry import Polyline, PolylineStack, box_corners, boxes_overlap
from stage_sumo.sim.kernels import area_occupancy, gap_and_contact
from stage_sumo.sim.lanes import project_points, project_points_reference
from stage_sumo.sim.safety import EgoPath, _along, _ego_in_corridor, _reachable, time_to_collision
from stage_sumo.sim.safety_reference import along, ego_in_corridor
from stage_sumo.sim.safety_reference import time_to_collision as reference_time_to_collision
from stage_sumo.sim.world import TrafficSnapshot


def random_line(rng) -> Polyline:
    points = np.cumsum(rng.normal(0, 6, (int(rng.integers(2, 30)), 2)), axis=0) + rng.uniform(-500, 500, 2)
    return Polyline(points)


def random_traffic(rng, n: int, around=(0.0, 0.0), spread: float = 25.0) -> TrafficSnapshot:
    return TrafficSnapshot(ids=[f"v{j}" for j in range(n)], x=around[0] + rng.uniform(-spread, spread, n),
                           y=around[1] + rng.uniform(-spread, spread, n), heading=rng.uniform(-math.pi, math.pi, n),
                           speed=rng.uniform(0, 15, n), length=rng.uniform(3, 12, n), width=rng.uniform(1.5, 2.6, n),
                           accel=rng.uniform(-8, 1, n), lane_ids=[""] * n)


def assert_same(a, b):
    for u, v in zip(a, b):
        np.testing.assert_array_equal(u, v)


def test_projection_equals_numpy():
    rng = np.random.default_rng(0)
    for _ in range(300):
        line = random_line(rng)
        k = int(rng.integers(1, 20))
        picks = rng.integers(0, len(line.points), k)
        x = line.points[picks, 0] + rng.normal(0, 8, k)
        y = line.points[picks, 1] + rng.normal(0, 8, k)
        x[:2], y[:2] = line.points[picks[:2], 0], line.points[picks[:2], 1]  # on a vertex: a tie between segments
        assert_same(project_points(line, x, y), project_points_reference(line, x, y))


def test_poses_along_a_line_equal_numpy():
    rng = np.random.default_rng(1)
    times = np.arange(0.0, 4.0 + 1e-9, 0.1)
    for _ in range(200):
        line = random_line(rng)
        n = int(rng.integers(1, 8))
        s0 = rng.uniform(-2.0, line.length + 5.0, n)
        s0[0] = line.cum_s[int(rng.integers(0, len(line.cum_s)))]  # exactly on a vertex
        speed = rng.uniform(0, 20, n)
        assert_same(_along(line, s0, speed, times), along(line, s0, speed, times))


def test_time_to_collision_equals_the_reference():
    """The compiled TTC (poses along stacked lane lines or straight on, first contact, DRAC) against
    `safety_reference.time_to_collision`, on random lanes and traffic around an ego that follows a path."""
    rng = np.random.default_rng(2)
    params = EgoParams()
    hits = 0
    for _ in range(150):
        ego_line = random_line(rng)
        s0 = float(rng.uniform(0, ego_line.length))
        x0, y0 = ego_line.sample([s0])[0]
        ego = EgoState(x=float(x0), y=float(y0), heading=ego_line.heading_at(s0), speed=float(rng.uniform(0, 15)))
        path = EgoPath(ego_line, s0, ego.speed, float(rng.normal(0, 0.5)), float(rng.choice([0.0, rng.normal(0, 1)])),
                       float(rng.normal(0, 1.5)))
        traffic = random_traffic(rng, int(rng.integers(1, 12)), around=(ego.x, ego.y), spread=float(rng.uniform(5, 40)))
        lines = [Polyline(np.stack([traffic.x[j] + np.cumsum(rng.normal(1, 3, 8)), traffic.y[j] + np.cumsum(rng.normal(0, 3, 8))], 1))
                 for j in range(len(traffic))]
        on_lane = rng.random(len(traffic)) < 0.7
        cand = _reachable(ego, params, traffic, 4.0)
        stack = PolylineStack()
        line_of = np.array([stack.index(lines[j]) if on_lane[j] else -1 for j in cand], dtype=np.int64)
        paths = {f"lane{j}": (lines[j], np.array([j]), project_points_reference(lines[j], traffic.x[[j]], traffic.y[[j]])[0])
                 for j in cand if on_lane[j]}
        got = time_to_collision(ego, params, traffic, 4.0, path, cand, line_of, stack)
        want = reference_time_to_collision(ego, params, traffic, 4.0, path, paths)
        assert_same(got, want)
        hits += int(np.isfinite(got[0]).sum())
    assert hits > 50  # the inputs do collide


def numpy_gap_and_collision(ego: EgoState, params: EgoParams, traffic, gap_range_m: float):
    """`World._gap_and_collision` as numpy wrote it before the kernel."""
    dx, dy = traffic.x - ego.x, traffic.y - ego.y
    dist = np.hypot(dx, dy)
    ahead = dx * math.cos(ego.heading) + dy * math.sin(ego.heading) >= 0.0
    cand = ahead & (dist <= gap_range_m)
    gap = float(dist[cand].min()) if cand.any() else math.inf
    near = np.flatnonzero(dist < (params.length_m + traffic.length) / 2 + 3.0)
    if len(near):
        ego_box = box_corners(ego.x, ego.y, ego.heading, params.length_m, params.width_m)[0]
        hit = boxes_overlap(ego_box, box_corners(traffic.x[near], traffic.y[near], traffic.heading[near],
                                                 traffic.length[near], traffic.width[near]))
        if hit.any():
            return gap, int(near[np.flatnonzero(hit)[0]])
    return gap, -1


def test_gap_and_contact_equal_numpy():
    rng = np.random.default_rng(3)
    params = EgoParams()
    contacts = 0
    for _ in range(300):
        ego = EgoState(x=float(rng.uniform(-50, 50)), y=float(rng.uniform(-50, 50)),
                       heading=float(rng.uniform(-math.pi, math.pi)), speed=5.0)
        traffic = random_traffic(rng, int(rng.integers(1, 12)), around=(ego.x, ego.y), spread=float(rng.uniform(4, 60)))
        heading = np.array([ego.heading])
        got = gap_and_contact(ego.x, ego.y, math.cos(ego.heading), math.sin(ego.heading), float(np.cos(heading)[0]),
                              float(np.sin(heading)[0]), params.length_m / 2, params.width_m / 2, params.length_m, 50.0,
                              traffic.x, traffic.y, np.cos(traffic.heading), np.sin(traffic.heading), traffic.length,
                              traffic.width)
        assert got == numpy_gap_and_collision(ego, params, traffic, 50.0)
        contacts += got[1] >= 0
    assert contacts > 20


def test_corridors_equal_the_reference_in_crowds():
    rng = np.random.default_rng(4)
    params = EgoParams()
    found = 0
    for _ in range(300):
        ego = EgoState(x=0.0, y=0.0, heading=float(rng.uniform(-math.pi, math.pi)), speed=5.0)
        traffic = random_traffic(rng, int(rng.integers(1, 25)), spread=float(rng.uniform(8, 40)))
        got = _ego_in_corridor(ego, params, traffic)
        np.testing.assert_array_equal(got, ego_in_corridor(ego, params, traffic))
        found += int(got.sum())
    assert found > 50


def test_area_occupancy_equals_numpy():
    rng = np.random.default_rng(5)
    occupied = 0
    for _ in range(300):
        n, k, p = int(rng.integers(1, 10)), int(rng.integers(1, 6)), int(rng.integers(1, 30))
        traffic = random_traffic(rng, n, spread=20.0)
        idx = np.sort(rng.choice(n, size=min(k, n), replace=False)).astype(np.int64)
        s = rng.uniform(0, 40, len(idx))
        foe_in, foe_out = sorted(rng.uniform(5, 35, 2))
        area = rng.uniform(-20, 20, (p + 1, 2))
        area[-1] = area[0]  # a point sampled twice: the first of equals wins, as np.argmin
        area_s = np.sort(rng.uniform(0, 30, p + 1))
        got = area_occupancy(idx, s, traffic.x, traffic.y, traffic.heading_cos, traffic.heading_sin, traffic.length,
                             foe_in, foe_out, area_s, area[:, 0].copy(), area[:, 1].copy(), 2.5)
        # JunctionModel.in_area's numpy, as written before the kernel: rear, centre, front at once [3, n, P].
        half = traffic.length[idx] / 2
        on_foe = (s + half >= foe_in) & (s - half <= foe_out)
        if not on_foe.any():
            want = on_foe, np.zeros(len(idx))
        else:
            heading = traffic.heading[idx]
            along_axis = np.array([-1.0, 0.0, 1.0])[:, None] * half[None, :]
            px = traffic.x[idx][None, :] + along_axis * np.cos(heading)[None, :]
            py = traffic.y[idx][None, :] + along_axis * np.sin(heading)[None, :]
            d = np.hypot(px[..., None] - area[None, None, :, 0], py[..., None] - area[None, None, :, 1])
            i = d.argmin(axis=2)
            d_min = np.take_along_axis(d, i[..., None], axis=2)[..., 0]
            point = d_min.argmin(axis=0)
            vehicles = np.arange(len(idx))
            want = on_foe & (d_min[point, vehicles] <= 2.5), area_s[i[point, vehicles]]
        assert_same(got, want)
        occupied += int(got[0].sum())
    assert occupied > 20


@pytest.mark.parametrize("parallel", [False, True])
def test_ray_boxes_equal_the_reference(parallel):
    rng = np.random.default_rng(6 + parallel)
    angles = np.arange(72) * (2 * math.pi / 72)
    for _ in range(100):
        heading = float(rng.uniform(-math.pi, math.pi))
        ray_x = np.cos(angles) * math.cos(heading) - np.sin(angles) * math.sin(heading)
        ray_y = np.cos(angles) * math.sin(heading) + np.sin(angles) * math.cos(heading)
        traffic = random_traffic(rng, int(rng.integers(1, 10)), spread=30.0)
        if parallel:  # boxes aligned with the axes and rays along them: zero direction components, 0 / 0 slabs
            traffic.heading[:] = 0.0
            ray_x, ray_y = np.cos(angles), np.sin(angles)
            ray_x[np.abs(ray_x) < 1e-12], ray_y[np.abs(ray_y) < 1e-12] = 0.0, 0.0
        near = np.ones(len(traffic), dtype=bool)
        t = SimpleNamespace(x=traffic.x, y=traffic.y, heading=traffic.heading, length=traffic.length, width=traffic.width)
        want = ReferenceObservationBuilder._ray_boxes(0.0, 0.0, ray_x, ray_y, t, near)
        got = ray_box_distances(0.0, 0.0, ray_x, ray_y, traffic.x, traffic.y, np.cos(traffic.heading),
                                np.sin(traffic.heading), traffic.length / 2, traffic.width / 2)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
        assert np.isfinite(got).any()


def numpy_project(line: Polyline, x: float, y: float, s_min: float = -np.inf, s_max: float = np.inf):
    """`Polyline.project` as numpy wrote it before the kernel: (s, lateral, direction, distance)."""
    a = line.points[:-1]
    rel_x, rel_y = x - a[:, 0], y - a[:, 1]
    t = np.minimum(np.maximum(rel_x * line.seg_dir[:, 0] + rel_y * line.seg_dir[:, 1], 0.0), line.seg_len)
    fx, fy = a[:, 0] + t * line.seg_dir[:, 0], a[:, 1] + t * line.seg_dir[:, 1]
    dist2 = (x - fx) ** 2 + (y - fy) ** 2
    if np.isfinite(s_min) or np.isfinite(s_max):
        outside = (line.cum_s[1:] < s_min) | (line.cum_s[:-1] > s_max)
        if not outside.all():
            dist2 = np.where(outside, np.inf, dist2)
    i = int(np.argmin(dist2))
    return (float(line.cum_s[i] + t[i]), float(line.seg_dir[i, 0] * rel_y[i] - line.seg_dir[i, 1] * rel_x[i]),
            float(line.seg_heading[i]), math.sqrt(dist2[i]))


def test_point_projection_equals_numpy():
    rng = np.random.default_rng(8)
    for _ in range(500):
        line = random_line(rng)
        x, y = line.points[int(rng.integers(0, len(line.points)))] + rng.normal(0, 6, 2)
        window = [(-np.inf, np.inf), tuple(np.sort(rng.uniform(-5, line.length + 5, 2))),
                  (line.length + 10.0, line.length + 20.0)][int(rng.integers(0, 3))]  # none, some, outside every one
        p = line.project(x, y, *window)
        assert (p.s, p.lateral, p.direction, p.distance) == numpy_project(line, x, y, *window)


@pytest.fixture(scope="module")
def left_turn_roadmap():
    from stage_sumo.sim.world import World
    with World("left_turn") as world:
        yield world.roadmap


def test_lane_matching_equals_numpy(left_turn_roadmap):
    """`match_lane` and `opposing_lane` against their numpy scans, at random poses over the real network."""
    rm = left_turn_roadmap
    rng = np.random.default_rng(9)
    lanes = list(rm.lanes.values())
    matched = opposing = 0
    for _ in range(400):
        lane = lanes[int(rng.integers(0, len(lanes)))]
        s = float(rng.uniform(0, lane.line.length))
        x, y = lane.line.sample([s])[0] + rng.normal(0, 1.5, 2)
        heading = lane.line.heading_at(s) + float(rng.choice([0.0, math.pi])) + float(rng.normal(0, 0.4))
        m = rm.match_lane(x, y, heading)
        # match_lane's numpy scan, as written before the kernel
        rel_x, rel_y = x - rm._seg_a[:, 0], y - rm._seg_a[:, 1]
        t = np.minimum(np.maximum(rel_x * rm._seg_dir[:, 0] + rel_y * rm._seg_dir[:, 1], 0.0), rm._seg_len)
        dist = np.hypot(rel_x - t * rm._seg_dir[:, 0], rel_y - t * rm._seg_dir[:, 1])
        err = (heading - rm._seg_heading + np.pi) % (2 * np.pi) - np.pi
        ok = (dist <= rm._seg_match_width) & (np.abs(err) < math.pi / 2)
        if not ok.any():
            assert m.lane is None
        else:
            i = int(np.argmin(np.where(ok, dist - 100.0 * rm._seg_on_route, np.inf)))
            lateral = rm._seg_dir[i, 0] * rel_y[i] - rm._seg_dir[i, 1] * rel_x[i]
            assert (m.lane, m.lateral, m.heading_error) == (rm._lane_list[rm._seg_owner[i]], float(lateral), float(err[i]))
            matched += 1
        # opposing_lane's
        got = rm.opposing_lane(x, y, heading, math.radians(120.0))
        under = np.flatnonzero(dist <= rm._seg_half_width)
        angle = np.abs((heading - rm._seg_heading[under] + np.pi) % (2 * np.pi) - np.pi)
        normal = [k for k in range(len(under)) if not rm._lane_list[rm._seg_owner[under[k]]].internal]
        if not len(under) or np.any(angle <= math.radians(120.0)) or not normal:
            assert got is None
        else:
            k = min(normal, key=lambda i: dist[under[i]])
            assert got == (rm._lane_list[rm._seg_owner[under[k]]], float(angle[k]))
            opposing += 1
    assert matched > 150 and opposing > 30


def test_kernels_compile_without_a_writable_cache(monkeypatch):
    """Where numba finds no place to cache (a read-only install and home) it refuses `cache=True`; `compiled`
    then compiles per process instead of failing at import."""
    from numba.core import caching

    from stage_sumo.sim.kernels import compiled

    monkeypatch.setattr(caching.CacheImpl, "_locator_classes", [])

    def add_one(x):
        return x + 1

    with pytest.raises(RuntimeError, match="no locator"):
        from numba import njit
        njit(cache=True)(add_one)
    assert compiled()(add_one)(1) == 2


def test_the_step_summary_equals_numpy_ties_and_empty_sets_included():
    from stage_sumo.sim.kernels import step_summary
    from stage_sumo.sim.scenario import SafetySpec
    from stage_sumo.sim.safety_reference import summarise

    spec, limit = SafetySpec(), 6.0
    rng = np.random.default_rng(11)
    seen = {"hard": 0, "close": 0, "no_path": 0}
    for _ in range(2000):
        n = int(rng.integers(1, 12))
        traffic = random_traffic(rng, n)
        traffic.speed[rng.random(n) < 0.3] = spec.moving_speed_mps  # at the threshold: not moving
        ego = EgoState(x=0.0, y=0.0, heading=0.0, speed=float(rng.choice([0.0, spec.moving_speed_mps, 8.0])))
        ttc = np.where(rng.random(n) < 0.5, np.inf, rng.choice([0.0, 0.5, spec.conflict_ttc_s, 2.0], n))
        drac = rng.choice([0.0, 1.0, 3.0], n)
        decel = rng.choice([0.0, limit, 7.0, 9.0], n)  # repeated values: numpy's first-of-ties rule decides
        counts, in_path = rng.random(n) < 0.5, rng.random(n) < 0.4
        flags = np.empty(n, dtype=np.bool_)
        got = step_summary(ttc, drac, decel, counts, in_path, traffic.speed, ego.speed, spec.moving_speed_mps,
                           limit, spec.conflict_ttc_s, flags)
        want = summarise(spec, limit, ego, traffic, ttc, drac, decel, counts, in_path)
        assert tuple(got) == want[:5]
        np.testing.assert_array_equal(flags, want[5])
        seen["hard"] += want[0] >= 0
        seen["close"] += want[1] >= 0
        seen["no_path"] += want[3] < 0
    assert min(seen.values()) > 100  # every branch taken, often
