"""Robot-robot separation (agent/separation.py, issue 14).

- the constrained local QPs, SDMPC (8) and IDMPC (24) with the half-planes (S1)-(S2), against
  an independent solve (the problem written from the model by simulation, quadprog) on random
  situations (hypothesis): the same solution, every constraint met, the penalty exact;
- closed loop in process (the real AgentNode and SimNode): a head-on swap of two robots and a
  swap of four through the centre, every scheme: every goal reached, the true gaps never below
  d_min - tolerance; without the constraint the same swaps end in contact;
- where no pair comes within the activation distance, runs with the constraint on and off are
  bit-identical.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import quadprog
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from agent.formation_model import FormationModel
from agent.idmpc import IdmpcController
from agent.reference import Reference
from agent.sdmpc import SdmpcController
from contract.config.fleet import RobotSpec
from contract.config.scenario import ReferenceConfig, load_scenario
from contract.model import RobotModel
from palanquin.runner import run
from tests.control.test_sdmpc import affine_map, complex_step_gradient, cost_from_paper, paper_constraints
from tests.control.util import act_force_n


@pytest.fixture(scope="module")
def fleet():
    return load_scenario("formation_acquisition").fleet


# -- the constrained QP against an independent solve ---------------------------------------------
def _normal(v: np.ndarray, turn: float) -> np.ndarray:
    """The unit vector of v turned counter-clockwise by ``turn`` (written apart from the code)."""
    angle = np.arctan2(v[1], v[0]) + turn
    return np.array([np.cos(angle), np.sin(angle)])


def _half_planes(fleet, index, guess, obstacles, positions_of, nz, unconstrained):
    """(S1) from its definition: the neighbours whose positions come within the activation
    distance of ``guess`` — or, if there is none, of the plan ``unconstrained()`` (H+1, 2), the
    solution without the constraint; per step t = 1..H the row n' (p_i(t) - p_j(t)) >= d_min +
    γ t T_s, linearised at ``guess``, with ``positions_of`` z -> (H+1, 2) affine; as
    (C (rows, nz), b (rows,), the neighbours)."""
    sep = fleet.controller.separation

    def close(traj):
        return [j for j in range(fleet.n) if j != index
                and np.linalg.norm(traj - obstacles[j], axis=1).min() < sep.activation_m]

    near = close(guess) or close(unconstrained())
    h = guess.shape[0] - 1
    pos_mat, pos0 = affine_map(lambda z: positions_of(z)[1:].ravel(), nz)  # (2H, nz), (2H,): t = 1..H
    rows, rhs = [], []
    for j in near:
        for t in range(1, h + 1):
            n = _normal(guess[t] - obstacles[j, t], sep.turn_rad)
            rows.append(n @ pos_mat[2 * t - 2 : 2 * t])
            d_t = fleet.separation_m + sep.tighten_m_s * t * fleet.controller.ts_s  # tightened ahead
            rhs.append(d_t + n @ obstacles[j, t] - n @ pos0[2 * t - 2 : 2 * t])
    return np.array(rows), np.array(rhs), near


def _solve_with_quadprog(hess, grad, c_eq, b_eq, c_in, b_in, sep_rows, sep_rhs, groups, weight):
    """min 1/2 z'Hz + g'z (+ weight sum s + 1e-3/2 |s|^2 with slacks) s.t. C_eq z = b_eq,
    C_in z >= b_in, sep_rows z + s_group >= sep_rhs, s >= 0 (groups None: hard rows, no slack).
    The small quadratic on s (1e-3 per m^2 against weight 1e3 per m: it moves the penalty's
    price by < 1e-6 at s = 0.5 m) only makes quadprog's Hessian positive definite. Returns
    (z, s) — for the hard problem (z, its half-planes' multipliers) — or None if the hard
    problem is infeasible."""
    nz = hess.shape[0]
    if groups is None:
        c = np.vstack([c_eq, c_in, sep_rows]) if len(sep_rows) else np.vstack([c_eq, c_in])
        b = np.concatenate([b_eq, b_in, sep_rhs]) if len(sep_rows) else np.concatenate([b_eq, b_in])
        try:
            sol = quadprog.solve_qp(hess, -grad, c.T, b, meq=c_eq.shape[0])
        except ValueError:  # "constraints are inconsistent, no solution"
            return None
        return sol[0], sol[4][len(b) - len(sep_rhs):]  # z, the half-planes' multipliers
    m = groups
    per = len(sep_rhs) // m
    big_h = np.zeros((nz + m, nz + m))
    big_h[:nz, :nz] = hess
    big_h[nz:, nz:] = 1e-3 * np.eye(m)
    big_g = np.concatenate([grad, np.full(m, weight)])

    def pad(c):
        return np.hstack([c, np.zeros((c.shape[0], m))])

    slack_cols = np.kron(np.eye(m), np.ones((per, 1)))
    c = np.vstack([pad(c_eq), pad(c_in), np.hstack([sep_rows, slack_cols]), np.hstack([np.zeros((m, nz)),
                                                                                     np.eye(m)])])
    b = np.concatenate([b_eq, b_in, sep_rhs, np.zeros(m)])
    x = quadprog.solve_qp(big_h, -big_g, c.T, b, meq=c_eq.shape[0])[0]
    return x[:nz], x[nz:]


situations = st.fixed_dictionaries({
    "seed": st.integers(0, 2**31 - 1),
    "gap_m": st.floats(0.05, 0.9),  # where the neighbour passes: overlapping (0.05) .. inactive (> 0.8)
    "bearing": st.floats(-np.pi, np.pi),
    "closing": st.floats(0.0, 1.0),  # the neighbour's speed towards robot i, as a share of v_max
    "speed": st.floats(0.0, 0.9),  # robot i's speed, as a share of v_max
})


def _sdmpc_situation(fleet, s):
    """Robot 0 at rest or moving, its previous plan a straight line at its velocity; robot 1
    passing ``gap_m`` from robot 0's position, moving towards it; the others anywhere."""
    rng = np.random.default_rng(s["seed"])
    h, ts, vmax = fleet.controller.horizon, fleet.controller.ts_s, fleet.robot.v_max_m_s
    pos = rng.uniform(2.0, 6.0, 2)
    vel = s["speed"] * vmax * _normal(np.array([1.0, 0.0]), rng.uniform(-np.pi, np.pi))
    x0 = np.concatenate([pos, vel])
    t = np.arange(h + 1)[:, None] * ts
    guess = pos + t * vel
    obstacles = np.repeat(rng.uniform(0.0, 8.0, (fleet.n, 1, 2)), h + 1, axis=1)
    away = _normal(np.array([1.0, 0.0]), s["bearing"])
    start = pos + away * (fleet.robot.diameter_m + s["gap_m"])
    obstacles[1] = start - t * s["closing"] * vmax * away
    obstacles[0] = guess
    u_prev = rng.uniform(-0.5, 0.5, 2) * fleet.robot.u_max_n
    ref = Reference.constant(pos + rng.uniform(-2.0, 2.0, 2), fleet.offsets_m, h)
    return x0, u_prev, guess, obstacles, ref


def _exact_where_rho_exceeds_the_multipliers(hess, grad, hard, z, z_ref, s_ref, slack_m, m, weight, atol):
    """The exact-penalty theorem behind (S2), checked where the hard problem is feasible: if ρ
    exceeds every neighbour's summed multipliers of the hard problem's half-planes (from
    quadprog), the soft problem has the hard solution and no slack. Where it does not (the
    room nearly gone: the multipliers grow without bound, past any fixed ρ), the soft problem
    may buy slack, but its optimum never costs more than the hard solution with s = 0."""
    z_hard, lam = hard
    per_neighbour = lam.reshape(m, -1).sum(axis=1)
    if per_neighbour.max() < 0.9 * weight:
        event("penalty exact")
        assert slack_m <= 1e-6, (slack_m, per_neighbour)
        np.testing.assert_allclose(z, z_hard, atol=atol)
    else:
        event("penalty below the hard multipliers")

        def cost(v):
            return 0.5 * v @ hess @ v + grad @ v

        assert cost(z_ref) + weight * s_ref.sum() <= cost(z_hard) + 1e-6 * max(1.0, abs(cost(z_hard)))


_HESSIANS: dict[int, np.ndarray] = {}


def _paper_hessian(fleet, f, nz: int) -> np.ndarray:
    """The Hessian of (7) (constant: (7) is quadratic in U with fixed weights), by complex-step
    derivatives of the literal cost, once per fleet."""
    if id(fleet) not in _HESSIANS:
        g0 = complex_step_gradient(f, np.zeros(nz))
        hess = np.column_stack([complex_step_gradient(f, np.eye(nz)[m]) - g0 for m in range(nz)])
        _HESSIANS[id(fleet)] = 0.5 * (hess + hess.T)
    return _HESSIANS[id(fleet)]


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(s=situations)
def test_separated_sdmpc_qp_matches_an_independent_solve(fleet, s):
    """(8) with (S2) against quadprog on the problem written from the model: (7) literally,
    (8) and the half-planes by simulating (4). When the hard problem is feasible the slack is
    zero and the solution is the hard one (the penalty is exact); the plan keeps the predicted
    distance >= d_min - slack to every neighbour it was given."""
    ctrl = SdmpcController(0, fleet)
    x0, u_prev, guess, obstacles, ref = _sdmpc_situation(fleet, s)
    res = ctrl.step(x0, u_prev, obstacles, ref, obstacles=obstacles, guess=guess)
    assert not res.fallback, res.status
    a, b = RobotModel(fleet.robot.mass_kg, fleet.robot.damping_ns_per_m).discrete(fleet.controller.ts_s)
    h = ctrl.horizon
    nz = 2 * h

    def f(z):
        return cost_from_paper(z, x0, obstacles, ref, ctrl, a, b)

    g0 = complex_step_gradient(f, np.zeros(nz))
    hess = _paper_hessian(fleet, f, nz)
    states, _, eq = paper_constraints(ctrl, x0, u_prev, a, b)
    v_mat, v0 = affine_map(lambda z: states(z)[ctrl.v_steps, 2:4].ravel(), nz)
    e_mat, e0 = affine_map(eq, nz)
    d_mat, d0 = affine_map(lambda z: np.diff(np.vstack([u_prev, z.reshape(-1, 2)]), axis=0).ravel(), nz)
    eye = np.eye(nz)
    c_in = np.vstack([eye, -eye, d_mat, -d_mat, v_mat, -v_mat])
    b_in = np.concatenate([-np.full(nz, ctrl.u_max), -np.full(nz, ctrl.u_max), -ctrl.du_max - d0,
                           -ctrl.du_max + d0, -ctrl.v_max - v0, -ctrl.v_max + v0])
    def paper_solution():
        return quadprog.solve_qp(hess, -g0, np.vstack([e_mat, c_in]).T, np.concatenate([-e0, b_in]),
                                 meq=e_mat.shape[0])[0]

    sep_rows, sep_rhs, near = _half_planes(fleet, 0, guess, obstacles, lambda z: states(z)[:, 0:2], nz,
                                           lambda: states(paper_solution())[:, 0:2])
    assert sorted(res.neighbours) == near
    weight = fleet.controller.separation.slack_weight
    z = res.inputs.ravel()
    event(f"neighbours constrained: {len(near)}")
    if not near:  # inactive: the paper's problem, on the per-axis path
        np.testing.assert_allclose(z, paper_solution(), atol=act_force_n(fleet))
        return
    z_ref, s_ref = _solve_with_quadprog(hess, g0, e_mat, -e0, c_in, b_in, sep_rows, sep_rhs, len(near),
                                        weight)
    np.testing.assert_allclose(z, z_ref, atol=act_force_n(fleet))
    assert res.slack_m == pytest.approx(s_ref.max(), abs=1e-4)
    # Every constraint of (8) and (S2) holds for the plan.
    assert (c_in @ z - b_in).min() >= -1e-6 and np.abs(e_mat @ z + e0).max() <= 1e-6
    assert (sep_rows @ z - sep_rhs).min() >= -res.slack_m - 1e-6
    for j in near:  # and so does the distance itself (S1 implies it)
        assert np.linalg.norm(res.states[1:, 0:2] - obstacles[j, 1:], axis=1).min() >= \
            fleet.separation_m - res.slack_m - 1e-6
    hard = _solve_with_quadprog(hess, g0, e_mat, -e0, c_in, b_in, sep_rows, sep_rhs, None, weight)
    event("hard problem feasible" if hard is not None else
          f"hard problem infeasible, slack {res.slack_m:.1g} m")
    if hard is not None:
        _exact_where_rho_exceeds_the_multipliers(hess, g0, hard, z, z_ref, s_ref, res.slack_m, len(near),
                                                 weight, act_force_n(fleet))


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(s=situations)
def test_separated_idmpc_round_matches_an_independent_solve(fleet, s):
    """One Jacobi round of (24) with (S2)-(S3) against quadprog: the cost is the formation
    model's J (23) with the others' iterates fixed; the velocity constraints, the half-planes
    (positions with the velocity loop's lag, integrated exactly) and the brake-safe row are
    written here, in time-major order."""
    fleet = fleet.with_scheme("idmpc")
    rng = np.random.default_rng(s["seed"])
    n, h, ts, vmax = fleet.n, fleet.controller.horizon, fleet.controller.ts_s, fleet.robot.v_max_m_s
    model = FormationModel(fleet)
    ctrl = IdmpcController(0, fleet, model)
    positions = rng.uniform(2.0, 6.0, (n, 2))
    away = _normal(np.array([1.0, 0.0]), s["bearing"])
    positions[1] = positions[0] + away * (fleet.robot.diameter_m + s["gap_m"])
    v_prev = rng.uniform(-0.6, 0.6, (n, 2)) * vmax
    v_prev[1] = -s["closing"] * 0.6 * vmax * away
    ctrl.reset(v_prev)
    ref = Reference.constant(positions.mean(axis=0) + rng.uniform(-1.0, 1.0, 2), fleet.offsets_m, h)
    for j in range(1, n):  # every neighbour heard from in the step before: their iterates count
        ctrl._heard[j] = 0
    measured = v_prev + rng.uniform(-0.1, 0.1, (n, 2))  # the velocity loop lags the commands
    ctrl.begin_step(1, positions, ref, stale=(), velocities=measured)
    u_before = ctrl.u.copy()
    tau = fleet.robot.mass_kg / (fleet.controller.pi.kp_ns_per_m + fleet.robot.damping_ns_per_m)

    def lagged(p0, v0, v_cmd_prev, du):
        """Positions (H+1, 2) of a robot whose velocity relaxes to the commanded one with time
        constant tau, integrated exactly over each period (written apart from the code)."""
        out, p, v = [p0], p0.astype(du.dtype), v0.astype(du.dtype)
        cmd = v_cmd_prev + np.cumsum(du, axis=0)
        for l in range(h):
            e = v - cmd[l]
            p = p + ts * cmd[l] + tau * (1.0 - np.exp(-ts / tau)) * e
            v = cmd[l] + np.exp(-ts / tau) * e
            out.append(p)
        return np.array(out)

    pred = np.array([lagged(positions[j], measured[j], ctrl.v_prev[j], u_before[j]) for j in range(n)])
    r = ctrl.solve_round()
    assert not r.fallback, r.status
    u_star = n * (ctrl.u[0] - (1.0 - 1.0 / n) * u_before[0])  # undo the convex combination
    nz = 2 * h

    # J (23) in robot 0's Δū with the others' iterates fixed: the formation model's 1/2 U'PU + c'U
    # (checked against stepping (17) and the central MPC in tests/control/test_idmpc.py).
    blk = model.block(0)
    u_all = u_before.reshape(-1)
    c_full = model.linear_term(positions, ctrl.v_prev, ref)
    hess = model.p[blk, blk]
    g0 = c_full[blk] + model.p[blk, :] @ np.where(np.isin(np.arange(u_all.size), np.r_[blk]), 0.0, u_all)

    def velocities(z):
        return ctrl.v_prev[0] + np.cumsum(z.reshape(h, 2), axis=0)

    def positions_of(z):
        return lagged(positions[0], measured[0], ctrl.v_prev[0], z.reshape(h, 2))

    v_mat, v0 = affine_map(lambda z: velocities(z)[:-1].ravel(), nz)
    e_mat, e0 = affine_map(lambda z: velocities(z)[-1], nz)
    c_in = np.vstack([v_mat, -v_mat])
    b_in = np.concatenate([-vmax - v0, -vmax + v0])
    def paper_solution():
        return quadprog.solve_qp(hess, -g0, np.vstack([e_mat, c_in]).T, np.concatenate([-e0, b_in]), meq=2)[0]

    sep_rows, sep_rhs, near = _half_planes(fleet, 0, pred[0], pred, positions_of, nz,
                                           lambda: positions_of(paper_solution()))
    if near:  # (S3): per neighbour, the approach speed commanded now brakes within half the room left
        rows, rhs = list(sep_rows.reshape(len(near), h, nz)), list(sep_rhs.reshape(len(near), h))
        a_brake = 0.5 * fleet.robot.u_max_n / fleet.robot.mass_kg
        for m, j in enumerate(near):
            d0 = np.linalg.norm(positions[0] - positions[j])
            n0 = (positions[0] - positions[j]) / d0
            v_row, v_off = affine_map(lambda z, n0=n0: np.array([n0 @ velocities(z)[0]]), nz)
            rows[m] = np.vstack([rows[m], v_row])
            rhs[m] = np.append(rhs[m], -np.sqrt(a_brake * max(d0 - fleet.separation_m, 0.0)) - v_off[0])
        sep_rows, sep_rhs = np.vstack(rows), np.concatenate(rhs)
    assert sorted(r.neighbours) == near
    weight = fleet.controller.separation.slack_weight
    tol = 1e-3 * fleet.robot.v_max_m_s  # Δū [m/s]
    event(f"neighbours constrained: {len(near)}")
    if not near:
        np.testing.assert_allclose(u_star.ravel(), paper_solution(), atol=tol)
        return
    # kept apart, |Δū| <= u_max / M T_s / 2 too (a plan the velocity loop can follow)
    du_max = 0.5 * fleet.robot.u_max_n / fleet.robot.mass_kg * ts
    c_in = np.vstack([c_in, np.eye(nz), -np.eye(nz)])
    b_in = np.concatenate([b_in, np.full(2 * nz, -du_max)])
    z_ref, s_ref = _solve_with_quadprog(hess, g0, e_mat, -e0, c_in, b_in, sep_rows, sep_rhs, len(near),
                                        weight)
    np.testing.assert_allclose(u_star.ravel(), z_ref, atol=tol)
    assert r.slack_m == pytest.approx(s_ref.max(), abs=1e-4)
    assert (sep_rows @ u_star.ravel() - sep_rhs).min() >= -r.slack_m - 1e-6
    hard = _solve_with_quadprog(hess, g0, e_mat, -e0, c_in, b_in, sep_rows, sep_rhs, None, weight)
    event("hard problem feasible" if hard is not None else "hard problem infeasible")
    if hard is not None:
        _exact_where_rho_exceeds_the_multipliers(hess, g0, hard, u_star.ravel(), z_ref, s_ref, r.slack_m,
                                                 len(near), weight, tol)


# -- closed loop: swaps ----------------------------------------------------------------------------
def _swap(scheme: str, offsets, starts, com, duration_s: float, separation: bool = True):
    """formation_acquisition's fleet and model with the given formation, start and COM setpoint."""
    base = load_scenario("formation_acquisition")
    robots = tuple(RobotSpec(f"r{i + 1}", i + 1, np.array(o, dtype=float)) for i, o in enumerate(offsets))
    fleet = dataclasses.replace(base.fleet, robots=robots).with_scheme(scheme).with_separation(separation)
    return dataclasses.replace(base, fleet=fleet, start_m=np.array(starts, dtype=float),
                               reference=ReferenceConfig(np.array(com, dtype=float)), duration_s=duration_s)


def true_gaps_m(result) -> float:
    """The smallest centre distance of any two robots over the run, at the sampling instants
    and at every sub-period of the simulator in between (positions integrated from its
    sub-period velocities)."""
    pos, sub_v = result.positions, result.sub_velocities  # (K+1, N, 2), (K, n_sub+1, N, 2)
    ts = result.fleet.controller.ts_s
    dt = ts / (sub_v.shape[1] - 1)
    inner = pos[:-1, None] + np.concatenate(
        [np.zeros_like(sub_v[:, :1]), np.cumsum(0.5 * (sub_v[:, 1:] + sub_v[:, :-1]) * dt, axis=1)], axis=1)
    every = np.concatenate([inner.reshape(-1, *pos.shape[1:]), pos[-1:]])
    n = pos.shape[1]
    i, j = np.triu_indices(n, 1)
    return float(np.linalg.norm(every[:, i] - every[:, j], axis=2).min())


HEAD_ON = dict(offsets=[[-1.0, 0.0], [1.0, 0.0]], starts=[[6.0, 5.0], [4.0, 5.0]], com=[5.0, 5.0])
FOUR_SWAP = dict(offsets=[[-0.8, 0.8], [-0.8, -0.8], [0.8, -0.8], [0.8, 0.8]],
                 starts=[[5.8, 4.2], [5.8, 5.8], [4.2, 5.8], [4.2, 4.2]], com=[5.0, 5.0])
SWAPS = {"head-on": (HEAD_ON, 16.0), "four through the centre": (FOUR_SWAP, 16.0)}
# The gap tolerance below d_min: SDMPC plans with the simulator's own model (1), so only the
# solver's tolerance separates plan and truth (< 1 mm; 2 mm allowed). IDMPC and the central MPC
# plan velocities that the robots' PI loop follows; their half-planes predict that loop as a
# first-order lag (agent/idmpc.py, lagged_position_maps), which leaves ~1 mm per period while
# accelerating and up to 8 mm per period while the loop saturates at u_max: 3 cm allowed, inside
# the 5 cm margin (the true gap must stay above the diameter: no contact).
GAP_TOLERANCE_M = {"sdmpc": 0.002, "idmpc": 0.03, "central": 0.03}
# Not met: IDMPC with n_max = 1 in the four-robot swap. Each robot applies 1/N of its new plan
# per step (Algorithm 2's convex combination), so the others' iterates keep coming at the
# centre while each one's own braking builds up at a quarter of the rate; the half-planes
# become infeasible (slack up to 0.27 m) and the robots touch (gap 0.14-0.28 m) and stand
# at the centre. SDMPC (sequential: the later robot yields to the earlier one's new plan) and
# the central MPC pass the same swap.
IDMPC_FOUR_SWAP = ("IDMPC n_max = 1, four-robot swap: the 1/N convex combination brakes too slowly "
                   "for the half-planes (docs/results.md, Faults)")


# The central MPC solves every robot's problem in every agent (4 x 160 variables per step): its
# head-on swap is left out for suite time (the four-robot swap has the same pairs and more).
SWAP_SCHEMES = {"head-on": ("sdmpc", "idmpc"), "four through the centre": ("sdmpc", "idmpc", "central")}


@pytest.fixture(scope="module")
def swap_runs():
    out = {}
    for name, (case, duration) in SWAPS.items():
        for scheme in SWAP_SCHEMES[name]:
            # ends once the COM is at its goal and every robot at rest for 0.4 s (a deadlock at
            # the centre too, with the COM at its goal: the goals below are then missed)
            out[name, scheme] = run(_swap(scheme, duration_s=duration, **case), settle_s=0.4)
    return out


@pytest.mark.parametrize(("name", "scheme"), [(n, s) for n, schemes in SWAP_SCHEMES.items() for s in schemes])
def test_swaps_keep_the_robots_apart_and_reach_every_goal(swap_runs, name, scheme, request):
    if (name, scheme) == ("four through the centre", "idmpc"):
        request.applymarker(pytest.mark.xfail(reason=IDMPC_FOUR_SWAP, strict=True))
    result = swap_runs[name, scheme]
    fleet = result.fleet
    gap = true_gaps_m(result)
    assert gap >= fleet.separation_m - GAP_TOLERANCE_M[scheme], (name, scheme, gap)
    assert gap > fleet.robot.diameter_m
    final = result.positions[-1]
    goal = np.asarray(result.scenario.reference.com_m) + fleet.offsets_m
    assert np.abs(final - goal).max() < 0.05, (name, scheme, final - goal)  # no deadlock: every goal
    assert result.fallback.sum() == 0


def test_without_the_constraint_the_swaps_end_in_contact():
    """The tests above can fail: the same swap with the paper's problems drives through."""
    case, duration = SWAPS["four through the centre"]
    result = run(_swap("sdmpc", duration_s=8.0, separation=False, **case))
    assert true_gaps_m(result) < result.fleet.robot.diameter_m


# -- inactive: bit-identical ---------------------------------------------------------------------
@pytest.mark.parametrize("scheme", ["sdmpc", "idmpc", "central"])
def test_a_run_where_no_pair_comes_close_is_bit_identical_with_and_without_the_constraint(scheme):
    """formation_acquisition's formation, started in formation and sent 1.7 m away: the closest pair
    stays 1.2 m apart (> activation_m = 0.8 m), so no half-plane is ever built and every step takes
    the per-axis path: the trajectories are the same to the bit."""
    offsets = load_scenario("formation_acquisition").fleet.offsets_m
    case = dict(offsets=offsets, starts=offsets + [3.0, 3.0], com=[4.2, 4.2])
    on, off = (run(_swap(scheme, duration_s=4.0, separation=sep, **case)) for sep in (True, False))
    assert true_gaps_m(on) > on.fleet.controller.separation.activation_m
    assert np.abs(on.positions[-1] - on.positions[0]).max() > 0.3  # they moved
    np.testing.assert_array_equal(on.positions, off.positions)
    np.testing.assert_array_equal(on.commands_v, off.commands_v)
    np.testing.assert_array_equal(on.forces, off.forces)
