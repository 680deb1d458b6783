"""Plane geometry: oriented boxes (collision detection), frames, angles and polylines.

Every expected value is worked out by hand from the geometry of the set-up, not by the
functions under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from stage_sumo.sim.geometry import (
    Polyline, box_corners, boxes_overlap, boxes_overlap_pairwise, heading_to_sumo_angle, sumo_angle_to_heading, to_ego_frame, wrap_angle,
)

CAR_L, CAR_W = 4.5, 1.8


def _overlap(a: tuple, b: tuple) -> bool:
    """Do car boxes a = (x, y, heading) and b = (x, y, heading) intersect?"""
    box = box_corners(*a, CAR_L, CAR_W)[0]
    return bool(boxes_overlap(box, box_corners(*b, CAR_L, CAR_W))[0])


# -- oriented boxes ------------------------------------------------------------------
def test_box_corners_of_an_axis_aligned_and_a_rotated_box():
    corners = box_corners(10.0, 20.0, 0.0, 4.0, 2.0)
    assert corners.shape == (1, 4, 2)
    np.testing.assert_allclose(corners[0], [[12, 21], [8, 21], [8, 19], [12, 19]], atol=1e-12)
    # Facing north (+y): the front-left corner is up and to the west.
    north = box_corners(0.0, 0.0, math.pi / 2, 4.0, 2.0)[0]
    np.testing.assert_allclose(north, [[-1, 2], [-1, -2], [1, -2], [1, 2]], atol=1e-12)


def test_box_corners_vectorised_over_boxes():
    corners = box_corners([0.0, 5.0], [0.0, -5.0], [0.0, math.pi], [2.0, 6.0], [1.0, 2.0])
    assert corners.shape == (2, 4, 2)
    np.testing.assert_allclose(corners[1], [[2, -6], [8, -6], [8, -4], [2, -4]], atol=1e-12)


@pytest.mark.parametrize("b, hit, what", [
    ((4.0, 0.0, 0.0), True, "rear-end, 0.5 m overlap"),
    ((4.6, 0.0, 0.0), False, "rear-end, 0.1 m apart"),
    ((0.0, 1.7, 0.0), True, "side by side, 0.1 m overlap"),
    ((0.0, 1.9, 0.0), False, "side by side, 0.1 m apart"),
    ((4.0, 0.0, math.pi), True, "oncoming, head-on"),
    ((3.0, 1.0, math.pi), True, "oncoming, offset head-on"),
    ((0.0, 3.0, math.pi), False, "oncoming, in the next lane"),
    ((2.0, 2.0, math.pi / 2), True, "crossing: its flank into our front-left"),
    ((3.0, 3.2, -math.pi / 2), False, "crossing: its front 0.1 m short of our front-left corner"),
    ((3.0, 0.0, math.pi / 2), True, "crossing: T-bone, 0.15 m into our front"),
    ((3.5, 0.0, math.pi / 4), True, "junction: 45 degrees across our front"),
])
def test_boxes_overlap_in_every_direction(b, hit, what):
    assert _overlap((0.0, 0.0, 0.0), b) is hit, what
    assert _overlap(b, (0.0, 0.0, 0.0)) is hit, f"{what} (seen from the other car)"


def test_rotated_boxes_whose_bounding_boxes_overlap_but_they_do_not():
    # Two thin boxes at +45 and -45 degrees, side by side: their axis-aligned boxes overlap,
    # only the rotated (separating) axes tell them apart.
    a = box_corners(0.0, 0.0, math.pi / 4, 10.0, 0.5)[0]
    b = box_corners(3.0, -3.0, math.pi / 4, 10.0, 0.5)[0]
    assert not boxes_overlap(a, b[None])[0]
    c = box_corners(0.15, -0.15, math.pi / 4, 10.0, 0.5)[0]  # 0.21 m apart sideways, 0.5 m wide
    assert boxes_overlap(a, c[None])[0]


def test_diamond_corner_into_a_box_edge():
    # A square rotated 45 degrees whose corner reaches 0.2 m into an axis-aligned square, and one
    # whose corner stops 0.2 m short: only the diamond's own axes separate the second pair.
    square = box_corners(0.0, 0.0, 0.0, 2.0, 2.0)[0]
    half_diag = math.sqrt(2.0)
    into = box_corners(1.0 + half_diag - 0.2, 0.0, math.pi / 4, 2.0, 2.0)
    short = box_corners(1.0 + half_diag + 0.2, 0.0, math.pi / 4, 2.0, 2.0)
    assert boxes_overlap(square, into).tolist() == [True]
    assert boxes_overlap(square, short).tolist() == [False]
    # Corner to corner along the diagonal: the two squares' nearest corners are 0.2 m apart.
    corner = box_corners(2.0 + 0.2 / math.sqrt(2), 2.0 + 0.2 / math.sqrt(2), 0.0, 2.0, 2.0)
    assert boxes_overlap(square, corner).tolist() == [False]


def test_boxes_overlap_is_vectorised_and_handles_no_others():
    ego = box_corners(0.0, 0.0, 0.0, CAR_L, CAR_W)[0]
    others = box_corners([4.0, 10.0, 0.0, -4.0], [0.0, 0.0, 1.9, 0.0], [0.0, 0.0, 0.0, math.pi], CAR_L, CAR_W)
    assert boxes_overlap(ego, others).tolist() == [True, False, False, True]
    empty = boxes_overlap(ego, np.zeros((0, 4, 2)))
    assert empty.shape == (0,) and empty.dtype == bool


# -- frames and angles -----------------------------------------------------------------
def test_wrap_angle_into_minus_pi_to_pi():
    np.testing.assert_allclose(wrap_angle([0.0, 3 * math.pi / 2, -3 * math.pi / 2, 2 * math.pi + 0.1, math.pi]),
                               [0.0, -math.pi / 2, math.pi / 2, 0.1, -math.pi], atol=1e-12)


@pytest.mark.parametrize("sumo_deg, heading", [(0.0, math.pi / 2), (90.0, 0.0), (180.0, -math.pi / 2),
                                               (270.0, -math.pi), (45.0, math.pi / 4)])
def test_sumo_compass_angles_and_headings(sumo_deg, heading):
    assert sumo_angle_to_heading(sumo_deg) == pytest.approx(heading)
    assert heading_to_sumo_angle(heading) == pytest.approx(sumo_deg % 360.0)


def test_heading_to_sumo_angle_stays_in_0_to_360():
    assert heading_to_sumo_angle(math.pi) == pytest.approx(270.0)       # west
    assert heading_to_sumo_angle(-math.pi / 4) == pytest.approx(135.0)  # south-east
    assert heading_to_sumo_angle(3 * math.pi) == pytest.approx(270.0)


def test_to_ego_frame_x_forward_y_left():
    # A pose at (10, 5) facing north: a point 3 m north is 3 m ahead, a point 2 m west is 2 m left.
    pts = to_ego_frame(np.array([[10.0, 8.0], [8.0, 5.0], [11.0, 4.0]]), 10.0, 5.0, math.pi / 2)
    np.testing.assert_allclose(pts, [[3, 0], [0, 2], [-1, -1]], atol=1e-12)
    batched = to_ego_frame(np.zeros((2, 3, 2)), 1.0, 0.0, 0.0)
    assert batched.shape == (2, 3, 2)
    np.testing.assert_allclose(batched[..., 0], -1.0)


# -- polylines ---------------------------------------------------------------------------
L_SHAPE = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])


def test_polyline_lengths_and_duplicate_points():
    line = Polyline(np.array([[0.0, 0.0], [0.0, 0.0], [3.0, 4.0], [3.0, 4.0 + 1e-9], [3.0, 10.0]]))
    assert line.length == pytest.approx(11.0)
    assert len(line.points) == 3
    with pytest.raises(ValueError):
        Polyline(np.array([[1.0, 1.0], [1.0, 1.0]]))


def test_polyline_projection_signed_lateral_and_arc_length():
    line = Polyline(L_SHAPE)
    left = line.project(4.0, 1.5)
    assert (left.s, left.lateral, left.direction, left.distance) == pytest.approx((4.0, 1.5, 0.0, 1.5))
    right = line.project(10.5, 6.0)  # right of the northbound leg
    assert (right.s, right.lateral, right.direction, right.distance) == pytest.approx((16.0, -0.5, math.pi / 2, 0.5))
    before = line.project(-3.0, 0.0)  # before the start: the foot point is the first point
    assert before.s == pytest.approx(0.0) and before.distance == pytest.approx(3.0)


def test_polyline_projection_within_an_arc_length_window():
    # A U-turn: the point is nearest to the first leg, but the window asks about the return leg.
    line = Polyline(np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 4.0], [0.0, 4.0]]))
    assert line.project(5.0, 1.0).s == pytest.approx(5.0)
    back = line.project(5.0, 1.0, s_min=30.0, s_max=44.0)
    assert back.s == pytest.approx(20.0 + 4.0 + 15.0)
    assert back.distance == pytest.approx(3.0) and back.lateral == pytest.approx(3.0)
    # A window that lies beyond the line falls back to the whole line.
    assert line.project(5.0, 1.0, s_min=100.0, s_max=200.0).s == pytest.approx(5.0)


def test_polyline_sample_and_heading():
    line = Polyline(L_SHAPE)
    np.testing.assert_allclose(line.sample([0.0, 5.0, 10.0, 15.0, 20.0, 99.0, -1.0]),
                               [[0, 0], [5, 0], [10, 0], [10, 5], [10, 10], [10, 10], [0, 0]], atol=1e-12)
    assert line.heading_at(5.0) == pytest.approx(0.0)
    assert line.heading_at(15.0) == pytest.approx(math.pi / 2)
    assert line.heading_at(99.0) == pytest.approx(math.pi / 2)
    assert line.heading_at(-5.0) == pytest.approx(0.0)


def test_polyline_offset_keeps_the_distance_at_corners():
    line = Polyline(L_SHAPE)
    left = line.offset(1.0)  # left of an east-then-north line: north of the first leg, west of the second
    np.testing.assert_allclose(left, [[0, 1], [9, 1], [9, 10]], atol=1e-9)
    right = line.offset(-2.0)
    np.testing.assert_allclose(right, [[0, -2], [12, -2], [12, 10]], atol=1e-9)
    straight = Polyline(np.array([[0.0, 0.0], [5.0, 0.0]])).offset(0.5)
    np.testing.assert_allclose(straight, [[0, 0.5], [5, 0.5]], atol=1e-12)


# -- edge cases the mutation run found unguarded ---------------------------------------------
def test_boxes_that_just_touch_are_in_contact():
    ego = box_corners(0.0, 0.0, 0.0, CAR_L, CAR_W)[0]
    bumper_to_bumper = box_corners([CAR_L, -CAR_L], [0.0, 0.0], [0.0, 0.0], CAR_L, CAR_W)
    assert boxes_overlap(ego, bumper_to_bumper).tolist() == [True, True]


def test_to_ego_frame_at_an_oblique_heading_and_on_integer_input():
    # Heading 30 degrees: the unit point along the heading is (1, 0); the one 90 degrees left of it is (0, 1).
    h = math.radians(30.0)
    pts = to_ego_frame(np.array([[2 + math.cos(h), 1 + math.sin(h)], [2 - math.sin(h), 1 + math.cos(h)]]), 2, 1, h)
    np.testing.assert_allclose(pts, [[1, 0], [0, 1]], atol=1e-12)
    ints = to_ego_frame(np.array([[3, 1]]), 2, 1, h)  # integer input still gives exact metres
    np.testing.assert_allclose(ints, [[math.cos(h), -math.sin(h)]], atol=1e-12)


def test_polyline_with_short_segments_and_its_error_message():
    line = Polyline(np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.3]]))
    assert len(line.points) == 3 and line.length == pytest.approx(0.8)
    with pytest.raises(ValueError, match="^a polyline needs two distinct points$"):
        Polyline(np.array([[0.0, 0.0]]))


def test_polyline_projection_beyond_the_end_and_with_one_sided_windows():
    line = Polyline(L_SHAPE)
    beyond = line.project(10.0, 15.0)  # past the end: the foot point is the last point
    assert beyond.s == pytest.approx(20.0) and beyond.distance == pytest.approx(5.0)
    u_turn = Polyline(np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 4.0], [0.0, 4.0]]))
    # Nearest to the return leg, but the window ends on the first leg.
    assert u_turn.project(5.0, 3.0, s_max=10.0).s == pytest.approx(5.0)
    assert u_turn.project(5.0, 3.0).s == pytest.approx(39.0)
    # Nearest to the first leg, but the window starts on the return leg.
    assert u_turn.project(5.0, 1.0, s_min=30.0).s == pytest.approx(39.0)


def test_polyline_heading_at_a_vertex_is_the_next_segments():
    assert Polyline(L_SHAPE).heading_at(10.0) == pytest.approx(math.pi / 2)


def test_polyline_offset_with_left_and_right_corners_and_a_hairpin():
    # East, north, then north-east: a 90 degree left corner and a 45 degree right one. One metre to the
    # left: x = 9 along the northbound leg meets the north-east leg's offset line at y = 10 + sqrt(2) - 1.
    bends = Polyline(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [20.0, 20.0]]))
    r = 1.0 / math.sqrt(2.0)
    np.testing.assert_allclose(bends.offset(1.0), [[0, 1], [9, 1], [9, 10 + math.sqrt(2) - 1], [20 - r, 20 + r]],
                               atol=1e-9)
    # A 90 degree corner, then a hairpin (174 degrees): the hairpin's mitre is capped at distance / 0.3
    # instead of running off to infinity; the ordinary corner is unaffected by it.
    hairpin = Polyline(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [9.0, 0.0]]))
    offset = hairpin.offset(1.0)
    np.testing.assert_allclose(offset[1], [9, 1], atol=1e-9)
    assert math.hypot(offset[2][0] - 10.0, offset[2][1] - 10.0) == pytest.approx(1.0 / 0.3, rel=1e-6)
    assert offset[2][1] < 10.0  # pulled back inside the bend


def test_boxes_overlap_pairwise_compares_box_i_with_box_i():
    a = box_corners([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], CAR_L, CAR_W)
    b = box_corners([4.0, 10.0, 3.0], [0.0, 0.0, 0.0], [0.0, 0.0, math.pi / 2], CAR_L, CAR_W)
    assert boxes_overlap_pairwise(a, b).tolist() == [True, False, True]
    empty = boxes_overlap_pairwise(np.zeros((0, 4, 2)), np.zeros((0, 4, 2)))
    assert empty.shape == (0,) and empty.dtype == bool
