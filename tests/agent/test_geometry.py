"""Polygon primitives against analytic answers, scipy's Qhull and linear programming."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from contract.geometry import (
    EPS_M,
    circumscribing_polygon,
    clip_convex,
    convex_decomposition,
    convex_distance,
    convex_hull,
    convex_intersection_area,
    depth_in_convex,
    distance_to_convex,
    expand_polygon,
    farthest_split,
    halfplanes,
    is_convex_ccw,
    minkowski_sum_convex,
    point_segment_distance,
    points_in_convex,
    points_in_polygon,
    polygon_area,
    remove_vertex_enclosing,
    segment_enters_polygon,
    segments_enter_convex,
    segments_intersect,
)

BOX = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])

def _random_points(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-5, 5, size=(int(rng.integers(3, 30)), 2))


point_sets = st.integers(0, 2**31 - 1).map(_random_points)


def max_depth_along_segment(a: np.ndarray, b: np.ndarray, poly: np.ndarray) -> float:
    """Independent answer: max over t in [0, 1] of depth(a + t (b - a)), by linear programming.

    maximise z  s.t.  n_j . (a + t (b - a)) + z <= c_j,  0 <= t <= 1.
    """
    n, c = halfplanes(poly)
    a_ub = np.column_stack([n @ (b - a), np.ones(len(n))])
    b_ub = c - n @ a
    res = linprog([0.0, -1.0], A_ub=a_ub, b_ub=b_ub, bounds=[(0.0, 1.0), (None, None)], method="highs")
    assert res.status == 0
    return -res.fun


@settings(max_examples=40, deadline=None)
@given(point_sets)
def test_convex_hull_area_matches_qhull_and_contains_every_point(points):
    hull = convex_hull(points)
    assert is_convex_ccw(hull)
    assert polygon_area(hull) == pytest.approx(ConvexHull(points).volume, rel=1e-9)
    assert np.all(depth_in_convex(points, hull) >= -1e-9)
    # every hull vertex is an input point
    assert all(np.any(np.all(np.isclose(points, v, atol=0), axis=1)) for v in hull)


def test_convex_hull_drops_collinear_and_handles_degenerate_input():
    pts = np.array([[0, 0], [0.5, 0], [1, 0], [1, 1], [0, 1], [0, 0.5], [0.5, 0.5]], dtype=float)
    assert len(convex_hull(pts)) == 4
    assert len(convex_hull(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]))) == 2
    assert len(convex_hull(np.array([[3.0, 1.0], [3.0, 1.0]]))) == 1
    with pytest.raises(ValueError, match="points_m"):
        convex_hull(np.zeros((3, 3)))


def test_point_in_polygon_boundary_is_outside_and_l_shape_notch_is_free():
    inside = points_in_convex(np.array([[0.5, 0.5], [0.0, 0.5], [1.0, 1.0], [0.5, 1e-12], [2.0, 0.5]]), BOX)
    assert inside.tolist() == [True, False, False, False, False]
    ell = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)
    q = np.array([[0.5, 0.5], [1.5, 0.5], [0.5, 1.5], [1.5, 1.5], [1.0, 1.5], [1.5, 1.0]])
    assert points_in_polygon(q, ell).tolist() == [True, True, True, False, False, False]


def test_segment_pairs_classify_crossing_touching_collinear_and_disjoint():
    p = np.array
    assert segments_intersect(p([0.0, 0]), p([1.0, 1]), p([0.0, 1]), p([1.0, 0])) == (True, True)
    assert segments_intersect(p([0.0, 0]), p([1.0, 0]), p([1.0, 0]), p([2.0, 1])) == (True, False)
    assert segments_intersect(p([0.0, 0]), p([2.0, 0]), p([1.0, 0]), p([3.0, 0])) == (True, False)
    assert segments_intersect(p([0.0, 0]), p([1.0, 0]), p([2.0, 0]), p([3.0, 0])) == (False, False)
    assert segments_intersect(p([0.0, 0]), p([1.0, 0]), p([0.0, 1]), p([1.0, 1])) == (False, False)
    # a T whose stem stops within eps of the bar touches, but does not cross
    assert segments_intersect(p([0.0, 0]), p([2.0, 0]), p([1.0, 1]), p([1.0, 1e-12])) == (True, False)


def test_segments_along_edges_or_through_vertices_do_not_enter():
    a = np.array([[-1, 0], [0, 0], [-1, -1], [0, 1], [-1, 0.5], [0.0, 0.0]])
    b = np.array([[2, 0], [1, 0], [2, 2], [1, 0], [2, 0.5], [1.0, 1.0]])
    n, c = halfplanes(BOX)
    got = segments_enter_convex(a, b, n, c).tolist()
    # edge line, edge, diagonal through two vertices, diagonal, through middle, diagonal
    assert got == [False, False, True, True, True, True]
    # grazing a vertex from outside: touches (1, 1) only
    assert not segment_enters_polygon(np.array([0.0, 2.0]), np.array([2.0, 0.0]), BOX)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 2**31 - 1),
    st.floats(-3, 3),
    st.floats(-3, 3),
    st.floats(-3, 3),
    st.floats(-3, 3),
)
def test_segment_enters_iff_lp_depth_exceeds_eps(seed, ax, ay, bx, by):
    rng = np.random.default_rng(seed)
    poly = convex_hull(rng.uniform(-1.5, 1.5, size=(8, 2)))
    if len(poly) < 3:
        return
    a, b = np.array([ax, ay]), np.array([bx, by])
    depth = max_depth_along_segment(a, b, poly)
    if abs(depth - EPS_M) < 1e-7:
        return  # too close to the tolerance to compare two methods
    assert segment_enters_polygon(a, b, poly) == (depth > EPS_M)


@pytest.mark.parametrize("sides", [4, 8, 16])
@pytest.mark.parametrize("radius", [0.05, 0.4])
def test_expanded_polygon_contains_true_offset_and_exceeds_it_by_at_most_the_polygon_error(sides, radius):
    rng = np.random.default_rng(sides)
    for _ in range(10):
        poly = convex_hull(rng.uniform(-1, 1, size=(6, 2)))
        big = expand_polygon(poly, radius, sides)
        assert is_convex_ccw(big)
        # points exactly at distance radius: on the circles around vertices and along edges
        ang = np.linspace(0, 2 * np.pi, 720, endpoint=False)
        ring = (poly[:, None, :] + radius * np.stack([np.cos(ang), np.sin(ang)], 1)[None]).reshape(-1, 2)
        ring = ring[distance_to_convex(ring, poly) >= radius - 1e-9]
        assert np.all(depth_in_convex(ring, big) >= -1e-9)
        # no expanded vertex farther than radius / cos(pi / sides)
        assert np.all(distance_to_convex(big, poly) <= radius / np.cos(np.pi / sides) + 1e-9)


def test_axis_aligned_box_expands_by_exactly_the_radius_along_axes():
    big = expand_polygon(BOX, 0.3, 8)
    assert big[:, 0].min() == pytest.approx(-0.3) and big[:, 0].max() == pytest.approx(1.3)
    assert big[:, 1].min() == pytest.approx(-0.3) and big[:, 1].max() == pytest.approx(1.3)
    assert len(circumscribing_polygon(1.0, 8)) == 8
    with pytest.raises(ValueError, match="radius_m"):
        expand_polygon(BOX, -1.0)


@settings(max_examples=40, deadline=None)
@given(point_sets, point_sets)
def test_minkowski_sum_by_edge_merge_equals_the_hull_of_all_pairwise_sums(p, q):
    a, b = convex_hull(p), convex_hull(q)
    brute = convex_hull((a[:, None, :] + b[None, :, :]).reshape(-1, 2))
    got = minkowski_sum_convex(a, b)
    assert is_convex_ccw(got)
    assert len(got) == len(brute)
    assert np.allclose(np.sort(got, axis=0), np.sort(brute, axis=0), atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(point_sets, st.integers(4, 8))
def test_vertex_reduction_encloses_the_original(points, k):
    poly = expand_polygon(convex_hull(points), 0.1, 8)
    small = remove_vertex_enclosing(poly, k)
    assert len(small) <= k
    assert np.all(depth_in_convex(poly, small) >= -1e-9)


def test_intersection_area_and_distance_of_two_boxes():
    other = BOX + [0.5, 0.25]
    assert convex_intersection_area(BOX, other) == pytest.approx(0.5 * 0.75)
    assert convex_intersection_area(BOX, BOX + [2.0, 0.0]) == 0.0
    assert convex_distance(BOX, BOX + [3.0, 4.0]) == pytest.approx(np.hypot(2.0, 3.0))
    plus_a = np.array([[-2, -0.1], [2, -0.1], [2, 0.1], [-2, 0.1]], dtype=float)
    plus_b = plus_a[:, ::-1][::-1]
    assert convex_distance(plus_a, plus_b) == 0.0  # crossing with no vertex inside the other
    n, c = halfplanes(other)
    assert polygon_area(clip_convex(BOX, n, c)) == pytest.approx(0.375)


def test_farthest_split_cuts_an_l_at_its_corner():
    leg1 = np.column_stack([np.linspace(0, 2, 21), np.zeros(21)])
    leg2 = np.column_stack([np.zeros(21), np.linspace(0, 2, 21)])
    first, second, dev = farthest_split(np.vstack([leg1, leg2[1:]]))
    assert dev == pytest.approx(np.sqrt(2.0))
    for part in (first, second):
        assert np.all(np.abs(part[:, 0]) < 1e-12) or np.all(np.abs(part[:, 1]) < 1e-12)


def _star_polygon(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    k = int(rng.integers(4, 14))
    # one angle per sector of 2 pi / k: gaps below pi, so the origin is inside and it is simple
    ang = 2 * np.pi * (np.arange(k) + rng.uniform(0.05, 0.95, k)) / k
    rad = rng.uniform(0.3, 2.0, k)
    return np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_convex_decomposition_tiles_a_simple_polygon_with_convex_pieces(seed):
    poly = _star_polygon(seed)
    pieces = convex_decomposition(poly)
    assert all(is_convex_ccw(p) for p in pieces)
    assert sum(polygon_area(p) for p in pieces) == pytest.approx(abs(polygon_area(poly)), rel=1e-9)
    q = np.random.default_rng(seed).uniform(-2.0, 2.0, size=(400, 2))
    boundary = point_segment_distance(q, poly, np.roll(poly, -1, axis=0)).min(axis=1)
    inside = points_in_polygon(q, poly, eps=0.0) & (boundary > 1e-6)
    outside = ~points_in_polygon(q, poly, eps=0.0) & (boundary > 1e-6)
    depth = np.stack([depth_in_convex(q, p) for p in pieces])
    assert np.all(np.sum(depth >= -1e-9, axis=0)[inside] >= 1)  # the pieces cover the polygon
    assert np.all(np.sum(depth > 1e-6, axis=0) <= 1)  # without overlapping
    assert not np.any(np.sum(depth > 1e-6, axis=0)[outside])  # and nothing outside it


def test_convex_decomposition_of_an_l_gives_two_pieces_and_of_a_box_one():
    ell = np.array([[0, 0], [3, 0], [3, 1], [1, 1], [1, 3], [0, 3]], dtype=float)
    pieces = convex_decomposition(ell)
    assert len(pieces) == 2
    assert sum(polygon_area(p) for p in pieces) == pytest.approx(5.0)
    assert len(convex_decomposition(BOX[::-1])) == 1  # clockwise input is accepted
    bowtie = np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    with pytest.raises(ValueError, match="simple"):
        convex_decomposition(bowtie)
