"""Rounded corners of the reference (navigation.timing.corner_reserve_m, issue 15): the arcs stay
within the reserve of the planned path, measured by brute force, and the reference takes them
within its acceleration bound, measured as the second difference of the points it sends."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.planning import Path
from agent.timing import TimingConfig, TrajectoryTimer, round_corners
from contract.geometry import point_segment_distance

TS, H = 0.2, 20


def distance_to_polyline(points_m: np.ndarray, polyline_m: np.ndarray) -> np.ndarray:
    """(M,) each point's distance to the polyline (K, 2)."""
    return point_segment_distance(points_m, polyline_m[:-1], polyline_m[1:]).min(axis=1)


def dense(path: Path, step_m: float = 0.002) -> np.ndarray:
    return path.point_at(np.linspace(0.0, path.length_m, int(path.length_m / step_m) + 2))


polylines = st.lists(st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)), min_size=3, max_size=7).map(
    lambda pts: np.array(pts, dtype=float))


@settings(max_examples=60, deadline=None)
@given(polylines, st.floats(0.005, 0.1), st.floats(0.02, 0.2))
def test_rounded_corners_stay_within_the_reserve_of_the_polyline_and_keep_its_ends(pts, reserve_m, a_m_s2):
    rounded, radius, source = round_corners(pts, reserve_m, a_m_s2=a_m_s2, ts_s=TS)
    assert np.allclose(rounded[0], pts[0]) and np.allclose(rounded[-1], pts[-1])
    assert len(radius) == len(rounded) == len(source) and np.all(np.diff(source) >= 0)
    # every point of the rounded polyline within the reserve of the original (brute force)
    assert distance_to_polyline(dense(Path(rounded)), pts).max() <= reserve_m * (1 + 1e-9) + 1e-12
    # an arc vertex lies on a circle of its radius: three consecutive arc points' circumradius
    for i in range(1, len(rounded) - 1):
        if np.isfinite(radius[i - 1:i + 2]).all() and (source[i - 1:i + 2] == source[i]).all():
            a, b, c = rounded[i - 1], rounded[i], rounded[i + 1]
            area2 = abs((b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0])
            if area2 > 1e-12:
                circum = np.linalg.norm(b - a) * np.linalg.norm(c - b) * np.linalg.norm(c - a) / (2 * area2)
                assert abs(circum - radius[i]) <= 1e-6 * max(1.0, radius[i])


def test_a_right_angle_uses_its_reserve_and_a_kept_vertex_stays_sharp():
    pts = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [6.0, 3.0]])
    rounded, radius, _ = round_corners(pts, 0.03)
    deviation = distance_to_polyline(dense(Path(rounded)), pts).max()
    assert 0.015 <= deviation <= 0.03 + 1e-12  # uses the reserve, within it
    assert np.isfinite(radius).sum() >= 2 * 7  # two arcs of 90 degrees in chords of at most 15
    kept, _, _ = round_corners(pts, 0.03, sharp=np.array([False, True, False, False]))
    assert any(np.allclose(p, [3.0, 0.0]) for p in kept) and not any(np.allclose(p, [3.0, 3.0]) for p in kept)
    assert np.array_equal(round_corners(pts, 0.0)[0], pts)


def test_the_reference_takes_rounded_corners_within_its_acceleration_bound():
    # Sharp, the reference turns by 90 degrees in one period at the corner speed: a discrete
    # acceleration of sqrt(2) v_c / T = 0.35 m/s^2 (7 a) and more at the second corner, against
    # a = 0.05. Rounded, it runs on arcs of radius R at most sqrt(a R) fast (centripetal within a)
    # and brakes along them to the corner speed at their middle (tangential within a): together
    # at most sqrt(2) a.
    pts = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [0.5, 5.0]])
    peak = {}
    for reserve_m in (0.0, 0.03):
        cfg = TimingConfig(v_max_m_s=0.25, a_max_m_s2=0.05, corner_reserve_m=reserve_m)
        timer = TrajectoryTimer(np.zeros(2), TS, H, cfg, path=pts)
        refs = np.array([timer.step()[0] for _ in range(400)])
        assert timer.done and np.allclose(refs[-1], pts[-1])
        acc = np.linalg.norm(refs[2:] - 2 * refs[1:-1] + refs[:-2], axis=1) / TS**2
        peak[reserve_m] = acc.max() / cfg.a_max_m_s2
        assert distance_to_polyline(refs, pts).max() <= reserve_m + 1e-9
    assert peak[0.0] > 6.0 and peak[0.03] <= np.sqrt(2.0), peak
