"""Visibility-graph planning against known worlds, linear programming and a brute-force grid search."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from agent.formation import planning_clearance_m
from agent.planning import Path, Replanner, expand_all, free_arc_length, path_blocked, plan
from contract.geometry import convex_hull, halfplanes

FIVE = np.array([[-0.8, 0.5], [-0.8, -0.5], [0.8, -0.5], [0.8, 0.5], [0.0, 0.0]])


def box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def max_depth(a: np.ndarray, b: np.ndarray, poly: np.ndarray) -> float:
    """Deepest point of segment a-b inside a convex polygon, by linear programming (independent
    of the planner's clipping): max z s.t. n_j . (a + t (b - a)) + z <= c_j, 0 <= t <= 1."""
    n, c = halfplanes(poly)
    res = linprog(
        [0.0, -1.0],
        A_ub=np.column_stack([n @ (b - a), np.ones(len(n))]),
        b_ub=c - n @ a,
        bounds=[(0.0, 1.0), (None, None)],
        method="highs",
    )
    assert res.status == 0
    return -res.fun


def assert_path_avoids(path: Path, expanded: list[np.ndarray], tol: float = 1e-7) -> None:
    for a, b in zip(path.points_m[:-1], path.points_m[1:], strict=True):
        for poly in expanded:
            assert max_depth(a, b, poly) <= tol, (a, b, poly)


def outside_lower_bound(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """max_j (n_j . p - c_j): a lower bound of the Euclidean distance to a convex polygon."""
    n, c = halfplanes(poly)
    return np.max(points @ n.T - c[None, :], axis=1)


def grid_path_length(
    start: np.ndarray, goal: np.ndarray, expanded: list[np.ndarray], lo: float, hi: float, h: float
) -> float:
    """Brute force: Dijkstra on an 8-connected grid of nodes at least h from every expanded
    polygon (so every grid edge, of length <= h sqrt 2, stays outside: the distance to a convex
    set is 1-Lipschitz), with start and goal joined to nearby nodes by LP-checked segments.
    Returns the length of a genuine free path (inf if none)."""
    xs = np.arange(lo, hi + 1e-9, h)
    nx = len(xs)
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    free = np.ones(len(pts), dtype=bool)
    for poly in expanded:
        free &= outside_lower_bound(pts, poly) >= h
    idx = np.arange(len(pts)).reshape(nx, nx)
    rows, cols, w = [], [], []
    for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
        i0, i1 = max(0, -dx), nx - max(0, dx)
        j0, j1 = max(0, -dy), nx - max(0, dy)
        a = idx[i0:i1, j0:j1]
        b = idx[i0 + dx : i1 + dx, j0 + dy : j1 + dy]
        ok = free[a] & free[b]
        rows.append(a[ok])
        cols.append(b[ok])
        w.append(np.full(int(ok.sum()), h * np.hypot(dx, dy)))
    s_id, g_id = len(pts), len(pts) + 1
    for node_id, p in ((s_id, start), (g_id, goal)):
        near = np.flatnonzero(free & (np.hypot(*(pts - p).T) <= 2.0 * h))
        for q in near:
            if all(max_depth(p, pts[q], poly) <= 0.0 for poly in expanded):
                rows.append(np.array([node_id]))
                cols.append(np.array([q]))
                w.append(np.array([np.hypot(*(pts[q] - p))]))
    n = len(pts) + 2
    graph = coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    d = dijkstra(graph.tocsr(), directed=False, indices=s_id)
    return float(d[g_id])


# ---------------------------------------------------------------------------------------------
# Known small worlds
# ---------------------------------------------------------------------------------------------
def test_empty_map_gives_the_straight_line():
    p = plan(np.array([0.0, 0.0]), np.array([3.0, 4.0]), [], 0.5)
    assert p is not None and p.length_m == pytest.approx(5.0)
    assert len(p.points_m) == 2


@pytest.mark.parametrize("gap_m, through", [(2.0, True), (1.4, False)])
def test_two_boxes_path_goes_through_the_gap_iff_the_shrunken_formation_fits(gap_m, through):
    clearance = planning_clearance_m(FIVE, 0.6, robot_radius_m=0.185, margin_m=0.05)  # 0.80 m
    nominal = planning_clearance_m(FIVE, 1.0, robot_radius_m=0.185, margin_m=0.05)  # 1.18 m
    assert 2 * clearance < 2.0 < 2 * nominal  # the 2 m gap needs shrinking
    lower = box(4.0, -6.0, 5.0, 0.0)
    upper = box(4.0, gap_m, 5.0, 8.0)
    start, goal = np.array([0.0, gap_m / 2]), np.array([9.0, gap_m / 2])
    p = plan(start, goal, [lower, upper], clearance)
    assert p is not None
    assert_path_avoids(p, expand_all([lower, upper], clearance))
    if through:
        assert p.length_m == pytest.approx(9.0)
    else:
        assert p.length_m > 9.0 + 1.0
        x, y = p.points_m.T
        assert np.all((y < -6.0) | (y > 8.0) | (x < 4.0 - clearance) | (x > 5.0 + clearance))
    # the nominal formation never fits through either gap
    q = plan(start, goal, [lower, upper], nominal)
    assert q is not None and q.length_m > 9.0 + 1.0


def test_path_around_one_box_touches_the_expanded_corners_and_has_the_analytic_length():
    # Square [-1, 1]^2, clearance 0.5 with 4 sides: the expanded square is exactly [-1.5, 1.5]^2.
    p = plan(np.array([-3.0, 0.0]), np.array([3.0, 0.0]), [box(-1, -1, 1, 1)], 0.5, sides=4)
    assert p is not None
    expected = 2 * np.hypot(1.5, 1.5) + 3.0
    assert p.length_m == pytest.approx(expected, abs=1e-9)
    assert np.allclose(np.abs(p.points_m[1:-1]), 1.5)


def test_a_planned_path_is_not_blocked_by_its_own_map_and_is_blocked_by_a_new_box():
    obstacles = [box(2, -1, 3, 1), box(5, 0.5, 6, 3)]
    p = plan(np.array([0.0, 0.0]), np.array([8.0, 1.0]), obstacles, 0.4)
    assert p is not None
    assert not path_blocked(p, obstacles, 0.4)
    straight = Path(np.array([[0.0, 0.0], [8.0, 1.0]]))
    assert path_blocked(straight, obstacles, 0.4)
    wall = box(0.9, -10.0, 1.1, 10.0)  # across everything between start and goal
    assert path_blocked(p, [*obstacles, wall], 0.4)


def test_start_inside_an_expanded_polygon_leaves_by_the_shortest_exit():
    obstacles = [box(0, 0, 1, 1)]
    start = np.array([1.2, 0.5])  # 0.2 m from the box, clearance 0.5
    p = plan(start, np.array([4.0, 0.5]), obstacles, 0.5)
    assert p is not None
    assert np.allclose(p.points_m[1], [1.5, 0.5], atol=1e-5)
    assert not path_blocked(p, obstacles, 0.5)


def test_goal_inside_an_obstacle_or_enclosed_gives_no_path():
    assert plan(np.zeros(2), np.array([5.0, 0.5]), [box(4, 0, 6, 1)], 0.1) is None
    ring = [box(-3, -3, 3, -2), box(-3, 2, 3, 3), box(-3, -3, -2, 3), box(2, -3, 3, 3)]
    assert plan(np.array([8.0, 0.0]), np.zeros(2), ring, 0.2) is None


def test_overlapping_pieces_of_one_l_shaped_obstacle_leave_no_gap_between_them():
    # An L as two convex pieces sharing an edge: with clearance 0 the shared edge is a
    # zero-width gap; with any clearance the pieces overlap and the path goes around.
    pieces = [box(0, 0, 1, 3), box(1, 0, 3, 1)]
    p = plan(np.array([2.0, 2.0]), np.array([-1.0, -1.0]), pieces, 0.1)
    assert p is not None
    assert_path_avoids(p, expand_all(pieces, 0.1))
    assert p.length_m > np.hypot(3, 3) + 0.5


# ---------------------------------------------------------------------------------------------
# Properties on random worlds (pyvisgraph issues 42, 44, 48, 51)
# ---------------------------------------------------------------------------------------------
@st.composite
def worlds(draw):
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    polys = []
    for _ in range(draw(st.integers(1, 5))):
        centre = rng.uniform(1.0, 7.0, 2)
        radius = rng.uniform(0.3, 1.5)
        ang = rng.uniform(0, 2 * np.pi, int(rng.integers(3, 8)))
        hull = convex_hull(centre + radius * np.column_stack([np.cos(ang), np.sin(ang)]))
        if len(hull) >= 3:
            polys.append(hull)
    clearance = draw(st.sampled_from([0.0, 0.05, 0.2, 0.4]))
    start = rng.uniform(0.0, 8.0, 2)
    goal = rng.uniform(0.0, 8.0, 2)
    return polys, clearance, start, goal


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(worlds())
def test_random_worlds_path_is_free_no_longer_than_grid_path_and_exists_when_grid_finds_one(world):
    polys, clearance, start, goal = world
    expanded = expand_all(polys, clearance)
    for p in (start, goal):
        assume(all(outside_lower_bound(p[None], e)[0] > 0.02 for e in expanded))
    path = plan(start, goal, polys, clearance)
    grid = grid_path_length(start, goal, expanded, -0.5, 8.5, 0.1)
    if np.isfinite(grid):
        assert path is not None
        assert path.length_m <= grid + 1e-6
    if path is not None:
        assert np.allclose(path.points_m[0], start) and np.allclose(path.points_m[-1], goal)
        assert path.length_m >= np.hypot(*(goal - start)) - 1e-9
        assert_path_avoids(path, expanded)
        assert not path_blocked(path, polys, clearance)


@st.composite
def degenerate_worlds(draw):
    """Axis-aligned boxes on an integer lattice, half-integer start and goal, 4-sided expansion:
    collinear edges, shared vertices, touching boxes and start/goal on expanded boundaries."""
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    polys = []
    for _ in range(draw(st.integers(1, 6))):
        x0, y0 = rng.integers(0, 7, 2)
        w, h = rng.integers(1, 4, 2)
        polys.append(box(x0, y0, min(x0 + w, 8), min(y0 + h, 8)))
    clearance = draw(st.sampled_from([0.0, 0.5]))
    return polys, clearance, rng.integers(0, 17, 2) / 2.0, rng.integers(0, 17, 2) / 2.0


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(degenerate_worlds())
def test_lattice_worlds_with_exact_degeneracies_keep_paths_free_and_short(world):
    polys, clearance, start, goal = world
    expanded = expand_all(polys, clearance, sides=4)
    for p in (start, goal):
        assume(all(outside_lower_bound(p[None], e)[0] >= 0.0 for e in expanded))
    path = plan(start, goal, polys, clearance, sides=4)
    grid = grid_path_length(start, goal, expanded, -1.0, 9.0, 0.1)
    if np.isfinite(grid):
        assert path is not None and path.length_m <= grid + 1e-6
    if path is not None:
        assert_path_avoids(path, expanded)
        assert not path_blocked(path, polys, clearance, sides=4)


# ---------------------------------------------------------------------------------------------
# Where the formation may go at its present size; replanning
# ---------------------------------------------------------------------------------------------
def test_free_arc_length_is_where_the_path_first_meets_the_expanded_polygon():
    line = Path(np.array([[0.0, 0.0], [10.0, 0.0]]))
    block = [box(5.0, -1.0, 6.0, 1.0)]  # expanded by 0.5 with 4 sides: x in [4.5, 6.5]
    assert free_arc_length(line, 0.0, block, 0.5, sides=4) == pytest.approx(4.5)
    assert free_arc_length(line, 2.0, block, 0.5, sides=4) == pytest.approx(4.5)
    assert free_arc_length(line, 0.0, block, 0.5, sides=4) <= free_arc_length(line, 0.0, block, 0.3, sides=4)
    assert free_arc_length(line, 0.0, [], 0.5) == pytest.approx(10.0)
    # already inside (at depth 0.3): it may not go deeper, but it may leave
    assert free_arc_length(line, 4.8, block, 0.5, sides=4) == pytest.approx(4.8)
    back = Path(np.array([[4.8, 0.0], [0.0, 0.0]]))
    assert free_arc_length(back, 0.0, block, 0.5, sides=4) == pytest.approx(4.8)


def test_replanner_starts_straight_replans_when_blocked_and_prefers_the_nominal_clearance():
    start, goal = np.array([0.0, 1.0]), np.array([9.0, 1.0])
    rp = Replanner(goal, 0.3, nominal_clearance_m=0.6, detour_factor=1.2)
    assert rp.update(start, None, [])
    assert rp.path.length_m == pytest.approx(9.0) and rp.replans == 0
    assert not rp.update(start, rp.path, [])  # nothing changed
    # a gap of 1.0 m: only the 0.3 m clearance fits; the detour for 0.6 m is > 20 % longer
    walls = [box(4.0, -6.0, 5.0, 0.5), box(4.0, 1.5, 5.0, 8.0)]
    assert rp.update(start, rp.path, walls)
    assert rp.replans == 1 and rp.path.length_m == pytest.approx(9.0)
    assert rp.path_clearance_m == 0.3
    # a short wall: going around it with the nominal clearance costs little, so that is taken
    rp2 = Replanner(goal, 0.3, nominal_clearance_m=0.6, detour_factor=1.2)
    rp2.update(start, None, [box(4.0, 0.5, 5.0, 1.5)])
    assert rp2.path_clearance_m == 0.6
    assert not path_blocked(rp2.path, [box(4.0, 0.5, 5.0, 1.5)], 0.6)
    # unreachable goal: the old path stays and the failure is counted
    ring = [box(7, -1, 11, 0), box(7, 2, 11, 3), box(7, -1, 8, 3), box(10, -1, 11, 3)]
    old = rp2.path
    assert not rp2.update(start, rp2.path, ring)
    assert rp2.failures == 1 and rp2.path is old
