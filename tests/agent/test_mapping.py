"""Mapping from simulated range scans of known worlds (ray casting written here, independently)."""

from __future__ import annotations

import numpy as np
import pytest

from agent.mapping import Map, MappingConfig, pack_polygons, scan_to_world, unpack_polygons
from agent.planning import Path, path_blocked, plan
from contract.geometry import depth_in_convex, distance_to_convex, points_in_polygon, polygon_area
from tests.agent.rangescan import scan


def box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def covered(points: np.ndarray, polygons: list[np.ndarray], tol: float = 1e-9) -> np.ndarray:
    if not polygons:
        return np.zeros(len(points), dtype=bool)
    return np.any(np.stack([depth_in_convex(points, p) >= -tol for p in polygons]), axis=0)


def edge_samples(poly: np.ndarray, per_edge: int = 50) -> np.ndarray:
    t = np.linspace(0.0, 1.0, per_edge, endpoint=False)[:, None]
    return np.concatenate([a + t * (b - a) for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True)])


CORNERS = [np.array(p, dtype=float) for p in ((-1.0, -1.0), (2.0, -1.0), (2.0, 2.0), (-1.0, 2.0))]


def test_a_box_seen_from_its_corners_becomes_one_polygon_with_its_four_edges():
    true_box = box(0, 0, 1, 1)
    m = Map()
    rng = np.random.default_rng(1)
    for sensor in CORNERS:
        m.update(scan(sensor, [true_box], noise_m=0.005, rng=rng), sensor)
    assert len(m.polygons) == 1
    poly = m.polygons[0]
    # it holds the box's four edges (up to the absorbed band absorb_m + 3 sigma of noise) and
    # stays within pad + noise of them
    assert np.all(depth_in_convex(edge_samples(true_box), poly) >= -(m.config.absorb_m + 0.015))
    assert np.all(distance_to_convex(poly, true_box) <= 0.03 / np.cos(np.pi / 8) + 0.02)
    assert polygon_area(poly) == pytest.approx(1.0, abs=0.15)


def test_repeated_noisy_scans_do_not_make_the_map_grow():
    world = [box(0, 0, 1, 1), box(3, -1, 3.3, 2.5)]
    sensors = [np.array([1.8, 0.5]), np.array([-1.0, -1.0]), np.array([2.0, 2.5])]
    m = Map()
    rng = np.random.default_rng(2)
    for sensor in sensors * 3:
        m.update(scan(sensor, world, noise_m=0.01, rng=rng), sensor)
    count, area = len(m.polygons), sum(polygon_area(p) for p in m.polygons)
    absorbed = m.points_absorbed
    for sensor in sensors * 10:
        m.update(scan(sensor, world, noise_m=0.01, rng=rng), sensor)
    assert len(m.polygons) == count
    assert sum(polygon_area(p) for p in m.polygons) <= area * 1.03
    assert m.points_absorbed > absorbed + 2000
    assert all(len(p) <= m.config.max_vertices for p in m.polygons)


def test_points_inside_a_known_polygon_add_nothing():
    m = Map()
    sensor = np.array([-1.0, -1.0])
    assert m.update(scan(sensor, [box(0, 0, 1, 1)]), sensor)
    revision = m.revision
    inside = np.array([[0.0, 0.5], [0.5, 0.0], [0.01, 0.3]])
    assert not m.update(inside, sensor)
    assert m.revision == revision


def test_a_u_seen_from_inside_keeps_its_interior_free_and_covers_its_walls():
    u_walls = [box(0, 0, 3, 0.2), box(0, 0.2, 0.2, 2.0), box(2.8, 0.2, 3.0, 2.0)]
    m = Map()
    rng = np.random.default_rng(3)
    for sensor in (np.array([1.5, 2.6]), np.array([1.5, 1.5]), np.array([0.8, 0.8]), np.array([2.2, 0.8])):
        m.update(scan(sensor, u_walls, noise_m=0.005, rng=rng), sensor)
    gx, gy = np.meshgrid(np.linspace(0.45, 2.55, 15), np.linspace(0.45, 1.9, 10))
    interior = np.column_stack([gx.ravel(), gy.ravel()])
    assert not np.any(covered(interior, m.polygons))
    faces = np.concatenate(
        [
            np.column_stack([np.linspace(0.25, 2.75, 40), np.full(40, 0.2)]),
            np.column_stack([np.full(30, 0.2), np.linspace(0.25, 1.95, 30)]),
            np.column_stack([np.full(30, 2.8), np.linspace(0.25, 1.95, 30)]),
        ]
    )
    assert np.all(covered(faces, m.polygons, tol=0.01))


def test_a_non_convex_obstacle_becomes_several_convex_pieces_and_its_notch_stays_free():
    ell = np.array([[0, 0], [3, 0], [3, 1], [1, 1], [1, 3], [0, 3]], dtype=float)
    m = Map()
    for sensor in (np.array([2.5, 2.5]), np.array([1.8, 1.8]), np.array([-1.0, -1.0])):
        m.update(scan(sensor, [ell], range_m=6.0), sensor)
    assert len(m.polygons) >= 2
    notch = np.column_stack([np.linspace(1.2, 2.8, 9), np.linspace(1.2, 2.8, 9)])
    assert not np.any(covered(notch, m.polygons))
    # every convex piece lies inside the L (within pad)
    for poly in m.polygons:
        arms = (box(0, 0, 3, 1), box(0, 0, 1, 3))
        near = np.minimum(*(distance_to_convex(poly, arm) for arm in arms))
        inside = points_in_polygon(poly, ell) | (near <= 0.06)
        assert np.all(inside)


def test_never_forgets_an_obstacle():
    m = Map()
    a = box(0, 0, 1, 1)
    s1 = np.array([-1.0, 0.5])
    m.update(scan(s1, [a]), s1)
    before = m.polygons
    s2 = np.array([10.0, 0.5])  # far away: the first box is out of range
    m.update(scan(s2, [a, box(11, 0, 12, 1)]), s2)
    assert len(m.polygons) == 2
    for old in before:
        assert any(np.all(depth_in_convex(old, new) >= -1e-9) for new in m.polygons)


def test_without_sensor_positions_walls_become_straight_pieces_that_cover_every_point():
    m = Map(MappingConfig(free_cell_m=0.0))
    pts = scan(np.array([1.5, 1.5]), [box(0, 0, 3, 0.2), box(0, 0.2, 0.2, 3.0)])
    assert m.update(pts)
    assert np.all(covered(pts, m.polygons))
    assert not covered(np.array([[1.0, 1.0]]), m.polygons)[0]


def test_bad_input_shapes_raise_and_missing_returns_are_skipped():
    m = Map()
    with pytest.raises(ValueError, match="points_world"):
        m.update(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="sensor_world"):
        m.update(np.zeros((3, 2)), np.zeros(3))
    assert not m.update(np.array([[np.inf, 0.0], [np.nan, 1.0]]))
    assert m.points_nonfinite == 2
    with pytest.raises(ValueError, match="pad_m"):
        MappingConfig(pad_m=0.0)


def test_exploring_an_unknown_wall_replans_and_reaches_the_goal_without_touching_it():
    # Unknown space is free: the straight attempt is blocked by a wall seen on the way, the
    # robot replans around it, and never comes closer than its clearance minus the map's error.
    wall = box(3.0, -2.5, 3.4, 1.5)
    world = [wall, box(6.0, 1.0, 6.5, 4.0)]
    clearance, step_m = 0.5, 0.2
    m = Map()
    pos, goal = np.array([0.0, 0.0]), np.array([8.0, 0.5])
    path = plan(pos, goal, m.polygons, clearance)
    replans, closest = 0, np.inf
    for _ in range(200):
        m.update(scan(pos, world, range_m=3.0), pos)
        if path_blocked(path, m.polygons, clearance):
            path = plan(pos, goal, m.polygons, clearance)
            assert path is not None
            replans += 1
        # move step_m along the path; the rest of it is still to be travelled
        s = min(step_m, path.length_m)
        pos = path.point_at(s)
        path = Path(np.vstack([pos, path.points_m[np.searchsorted(path.cumulative_m, s, side="right") :]]))
        closest = min(closest, min(float(distance_to_convex(pos[None], w)[0]) for w in world))
        if np.hypot(*(pos - goal)) < 1e-9:
            break
    assert np.allclose(pos, goal)
    assert replans >= 1
    assert closest >= clearance - 0.05


def test_packed_polygons_unpack_to_the_same_map_and_bad_packs_are_rejected():
    m = Map()
    for sensor in CORNERS[:2]:
        m.update(scan(sensor, [box(0, 0, 1, 1), box(3, 0, 4, 2)]), sensor)
    vertices, counts = pack_polygons(m.polygons)
    back = unpack_polygons(vertices, counts)
    assert len(back) == len(m.polygons)
    assert all(np.array_equal(a, b) for a, b in zip(back, m.polygons, strict=True))
    assert unpack_polygons(*pack_polygons([])) == []
    with pytest.raises(ValueError, match="counts"):
        unpack_polygons(vertices, counts + 1)
    with pytest.raises(ValueError, match="counts"):
        unpack_polygons(np.zeros((2, 2)), np.array([2]))
    bad = vertices.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        unpack_polygons(bad, counts)


def test_scan_to_world_drops_no_returns_and_teammates():
    angles = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2])
    ranges = np.array([1.0, 4.0, 2.0, np.nan])  # 4.0 = range_max: nothing seen
    pose = np.array([1.0, 1.0, np.pi / 2])  # facing +y
    pts = scan_to_world(angles, ranges, 4.0, pose, origin_offset_m=0.1)
    assert np.allclose(pts, [[1.0, 2.1], [1.0, -1.1]])
    pts = scan_to_world(angles, ranges, 4.0, pose, origin_offset_m=0.1,
                        teammates_m=np.array([[1.0, 2.3]]), teammate_radius_m=0.25)
    assert np.allclose(pts, [[1.0, -1.1]])
    with pytest.raises(ValueError, match="ranges_m"):
        scan_to_world(angles, ranges[:2], 4.0, pose)
