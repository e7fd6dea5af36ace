"""Normal forces of the plate on unilateral supports: statics, lift-off and complementarity."""

from itertools import combinations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contract.geometry import convex_hull
from contract.support import aligned, supports_hold
from sim.contact import UnilateralContactSolver
from sim.fem import PlateMaterial
from sim.plate import FlexiblePlate

PLATE = FlexiblePlate((2.0, 1.3), 15.0, PlateMaterial(8e9, 0.3, 0.012), (20, 13))
W = PLATE.weight_n


def rigid_three_point_forces(points: np.ndarray) -> np.ndarray:
    """Statically determinate: sum F = W, sum F x = sum F y = 0 about the COM."""
    g = np.vstack([np.ones(3), points[:, 0], points[:, 1]])
    return np.linalg.solve(g, [W, 0.0, 0.0])


def test_three_supports_carry_the_statically_determinate_forces():
    rng = np.random.default_rng(1)
    done = 0
    while done < 10:
        pts = rng.uniform([-0.95, -0.6], [0.95, 0.6], (3, 2))
        if not supports_hold(pts, np.zeros(2), tol_m=0.05)[0]:
            continue
        sol = PLATE.normal_forces(pts)
        assert sol.solved
        assert sol.force_n == pytest.approx(rigid_three_point_forces(pts), rel=1e-9, abs=1e-9 * W)
        done += 1


def test_four_symmetric_supports_each_carry_a_quarter_of_the_weight():
    pts = np.array([[-0.8, -0.5], [0.8, -0.5], [0.8, 0.5], [-0.8, 0.5]])
    sol = PLATE.normal_forces(pts)
    assert sol.force_n == pytest.approx(np.full(4, W / 4), rel=1e-9)


def test_normal_forces_always_sum_to_the_weight():
    rng = np.random.default_rng(2)
    for m in (3, 4, 5, 6, 8):
        extra = rng.uniform([-1, -0.65], [1, 0.65], (m - 3, 2))
        pts = np.vstack([[[-0.9, -0.6], [0.9, -0.6], [0.0, 0.6]], extra])
        sol = PLATE.normal_forces(pts)
        assert sol.solved and sol.force_n.sum() == pytest.approx(W, rel=1e-9)
        assert sol.force_n.min() >= 0.0 and sol.gap_m.min() >= 0.0


def test_support_beyond_what_the_others_carry_lifts_off_with_zero_force_and_a_gap():
    # Three supports leave a 0.2 m overhang at x < -0.8; the plate's sag between them turns the
    # overhang upward, so a fourth tip at the edge there is left with a gap.
    three = np.array([[-0.8, 0.5], [-0.8, -0.5], [0.8, 0.0]])
    pts = np.vstack([three, [[-0.99, 0.0]]])
    sol = PLATE.normal_forces(pts)
    assert sol.solved
    assert sol.force_n[3] == 0.0 and not sol.active[3]
    assert sol.gap_m[3] > 1e-5
    assert sol.complementarity < 1e-9
    assert sol.force_n[:3] == pytest.approx(rigid_three_point_forces(three), rel=1e-9)


def brute_force(f, q, g, b):
    """Enumerate active sets; return the one satisfying all LCP conditions."""
    m = len(q)
    for k in range(3, m + 1):
        for act in combinations(range(m), k):
            a = list(act)
            kkt = np.block([[f[np.ix_(a, a)], g[:, a].T], [g[:, a], np.zeros((3, 3))]])
            try:
                z = np.linalg.solve(kkt, np.r_[-q[a], b])
            except np.linalg.LinAlgError:
                continue
            lam = np.zeros(m)
            lam[a] = z[:k]
            gap = f @ lam + q + g.T @ z[k:]
            if lam.min() >= -1e-9 * b[0] and np.delete(gap, a).min(initial=0.0) >= -1e-12:
                return lam
    raise AssertionError("no active set satisfies the LCP")


def test_piqp_solution_equals_brute_force_active_set_enumeration():
    rng = np.random.default_rng(3)
    solver = UnilateralContactSolver()
    for _ in range(8):
        pts = rng.uniform([-1, -0.65], [1, 0.65], (6, 2))
        if not supports_hold(pts, np.zeros(2), tol_m=0.05)[0]:
            continue
        f, d = PLATE.flexibility(pts)
        heights = rng.uniform(-2e-3, 2e-3, 6)  # uneven tips make lift-offs likely
        g = np.vstack([np.ones(6), pts[:, 0], pts[:, 1]])
        sol = solver.solve(f, d - heights, g, PLATE.load, guess_active=np.zeros(6, bool))
        assert sol.solved and sol.method == "piqp"
        assert sol.force_n == pytest.approx(brute_force(f, d - heights, g, PLATE.load), abs=1e-7 * W)
        assert sol.complementarity < 1e-9


def test_centre_of_mass_outside_the_supports_is_infeasible():
    pts = np.array([[0.2, -0.5], [0.9, -0.5], [0.5, 0.5]])
    sol = PLATE.normal_forces(pts, guess_active=np.zeros(3, bool))
    assert not sol.solved
    assert supports_hold(pts, np.zeros(2)) == (False, "centre of mass outside the support polygon")


def test_aligned_supports_do_not_hold():
    pts = np.array([[-0.8, 0.0], [0.0, 0.0], [0.8, 0.0]])
    assert supports_hold(pts, np.zeros(2)) == (False, "supports aligned")


def test_flexibility_is_symmetric_and_positive_on_equilibrated_loads():
    pts = np.array([[-0.8, 0.5], [-0.8, -0.5], [0.8, -0.5], [0.8, 0.5], [0.0, 0.0], [0.33, 0.12]])
    f, _ = PLATE.flexibility(pts)
    assert np.allclose(f, f.T)
    g = np.vstack([np.ones(6), pts[:, 0], pts[:, 1]])
    null = np.linalg.svd(g)[2][3:].T  # loads with no net force or moment
    assert np.linalg.eigvalsh(null.T @ f @ null).min() > 0.0


def com_margin_m(points: np.ndarray) -> float:
    """Distance from the COM (origin) to the nearest edge of the points' convex hull."""
    hull = convex_hull(points)
    e = np.roll(hull, -1, axis=0) - hull
    return float(np.min((e[:, 0] * -hull[:, 1] - e[:, 1] * -hull[:, 0]) / np.linalg.norm(e, axis=1)))


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-0.65, 0.65)), min_size=3, max_size=8),
    st.lists(st.floats(-3e-3, 3e-3), min_size=8, max_size=8),
)
def test_any_support_set_that_can_hold_the_plate_satisfies_statics_and_complementarity(points, heights):
    pts = np.array(points)
    if not supports_hold(pts, np.zeros(2), tol_m=0.05)[0] or com_margin_m(pts) < 0.02:
        return  # (a COM on the support polygon's edge balances on a line: degenerate)
    sol = PLATE.normal_forces(pts, np.array(heights[: len(pts)]), guess_active=np.ones(len(pts), bool))
    assert sol.solved
    assert sol.force_n.sum() == pytest.approx(W, rel=1e-9)
    assert np.abs(sol.force_n @ pts).max() < 1e-9 * W  # no moment about the COM
    assert sol.force_n.min() >= 0.0 and sol.gap_m.min() >= 0.0
    carrying = sol.force_n > 1e-6 * W
    if carrying.sum() >= 3 and not aligned(pts[carrying]):
        assert sol.complementarity < 1e-9  # exact: polished on its active set
    else:  # balanced on a point or a line (the simulator drops the plate): PIQP's tolerance
        assert sol.complementarity < 1e-6
