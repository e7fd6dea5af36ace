"""SDMPC's local problem (8): constraints, KKT conditions, and an independent solve."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import quadprog

from agent.sdmpc import SdmpcController, assumed_positions, shift_inputs, shift_states
from contract.messages import Plan
from contract.model import RobotModel
from tests.control.util import act_force_n, random_reference


def random_problem(rng: np.random.Generator, fleet, index: int):
    """A random robot state within the bounds, random neighbour plans and a reference."""
    rc, h, n = fleet.robot, fleet.controller.horizon, fleet.n
    positions = rng.uniform(0.0, 8.0, (n, 2))
    x0 = np.concatenate([positions[index], rng.uniform(-0.8, 0.8, 2) * rc.v_max_m_s])
    u_prev = rng.uniform(-0.5, 0.5, 2) * rc.u_max_n
    plans = {}
    for j in range(n):
        if j != index:
            states = np.zeros((h + 1, 4))
            states[:, 0:2] = positions[j] + np.cumsum(rng.normal(0, 0.05, (h + 1, 2)), axis=0)
            plans[j] = Plan(j, 0, states, np.zeros((h, 2)))
    assumed = assumed_positions(index, 0, plans, positions, h)
    return x0, u_prev, assumed, random_reference(rng, fleet)


def cost_from_paper(u_flat, x0, assumed, reference, ctrl: SdmpcController, a, b):
    """J_i of (7) written literally: simulate (4), form c^ (6), sum the four terms.

    ``u_flat`` (..., 2H): any leading dimensions are a batch of input sequences (one cost each)."""
    n, i, h = ctrl.n, ctrl.index, ctrl.horizon
    u = u_flat.reshape(u_flat.shape[:-1] + (h, 2))
    x = np.broadcast_to(x0, u.shape[:-2] + (4,)).astype(u.dtype)

    def quad(e, m):  # e' m e over the last axis
        return np.einsum("...a,ab,...b->...", e, m, e)

    total = 0.0
    for k in range(h):  # k = t .. t+H-1
        r_i = x[..., 0:2]
        others = [assumed[j, k] for j in range(n) if j != i]
        c_hat = (r_i + sum(others)) / n
        e_com = c_hat - reference.com[k]
        e_own = r_i - c_hat - reference.offsets[k, i]
        total = total + quad(e_com, ctrl.q_com) + quad(e_own, ctrl.q_form)
        for j, r_j in zip([j for j in range(n) if j != i], others, strict=True):
            e_j = r_j - c_hat - reference.offsets[k, j]
            total = total + quad(e_j, ctrl.q_form)
        total = total + quad(u[..., k, :], ctrl.r)
        x = x @ a.T + u[..., k, :] @ b.T
    return total


def complex_step_gradient(f, z):
    """Exact gradient of a real-analytic function by the complex-step method (f takes a batch:
    all len(z) perturbed points in one call)."""
    dz = z.astype(complex) + 1e-30j * np.eye(z.size)
    return f(dz).imag / 1e-30


def paper_constraints(ctrl: SdmpcController, x0, u_prev, a, b):
    """The inequality and equality constraints of (8), by simulation, as SLSQP dicts."""
    h = ctrl.horizon

    def states(z):
        u = z.reshape(h, 2)
        xs = [x0]
        for k in range(h):
            xs.append(a @ xs[-1] + b @ u[k])
        return np.array(xs)

    def ineq(z):
        u = z.reshape(h, 2)
        du = np.diff(np.vstack([u_prev, u]), axis=0)
        v = states(z)[ctrl.v_steps, 2:4]
        return np.concatenate([
            (ctrl.u_max - np.abs(u)).ravel(),
            (ctrl.du_max - np.abs(du)).ravel(),
            (ctrl.v_max - np.abs(v)).ravel(),
        ])

    def eq(z):
        return states(z)[h, 2:4]

    return states, ineq, eq


@pytest.mark.parametrize("seed", range(6))
def test_local_qp_solution_satisfies_every_constraint_of_8(fleet, seed):
    rng = np.random.default_rng(seed)
    index = seed % fleet.n
    ctrl = SdmpcController(index, fleet)
    x0, u_prev, assumed, ref = random_problem(rng, fleet, index)
    res = ctrl.step(x0, u_prev, assumed, ref)
    assert not res.fallback, res.status
    a, b = RobotModel(fleet.robot.mass_kg, fleet.robot.damping_ns_per_m).discrete(fleet.controller.ts_s)
    states, ineq, eq = paper_constraints(ctrl, x0, u_prev, a, b)
    z = res.inputs.ravel()
    assert ineq(z).min() >= -1e-6
    assert np.abs(eq(z)).max() <= 1e-6
    np.testing.assert_allclose(res.states, states(z), atol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_local_qp_satisfies_kkt_conditions(fleet, seed):
    rng = np.random.default_rng(100 + seed)
    ctrl = SdmpcController(1, fleet)
    x0, u_prev, assumed, ref = random_problem(rng, fleet, 1)
    res = ctrl.step(x0, u_prev, assumed, ref)
    qp = ctrl.qp
    z = qp.solution  # the whole decision vector: the inputs, axis-major [u_x(0..H-1); u_y(0..H-1)]
    assert not res.fallback
    assert qp.split  # diagonal weights: (8) is solved as one problem per axis
    np.testing.assert_array_equal(res.inputs.T.ravel(), z)
    d, v = qp.duals(), qp.vectors
    # Stationarity: P z + c + A'y + G'(z_u - z_l) + (z_bu - z_bl) = 0.
    grad = qp.p @ z + v["c"] + qp.a.T @ d["y"] + qp.g.T @ (d["z_u"] - d["z_l"]) + (d["z_bu"] - d["z_bl"])
    assert np.abs(grad).max() <= 1e-6
    # Dual feasibility and complementarity (finite bounds only).
    gz = qp.g @ z
    for mult, slack in ((d["z_l"], gz - v["h_l"]), (d["z_u"], v["h_u"] - gz),
                        (d["z_bl"], z - v["x_l"]), (d["z_bu"], v["x_u"] - z)):
        assert mult.min() >= -1e-9
        finite = np.isfinite(slack)
        assert np.abs(mult[finite] * slack[finite]).max(initial=0.0) <= 1e-6
    assert np.abs(qp.a @ z - v["b"]).max() <= 1e-6


def affine_map(fun, n):
    """(M, m0) with fun(z) = M z + m0, read off an affine function at the unit vectors."""
    m0 = fun(np.zeros(n))
    return np.column_stack([fun(np.eye(n)[m]) - m0 for m in range(n)]), m0


def coupled_weights(fleet):
    """The fleet with full (non-diagonal) SDMPC weights: the axes no longer decouple."""
    ctrl = fleet.controller
    sd = dataclasses.replace(ctrl.sdmpc, q_formation=np.array([[10.0, 4.0], [4.0, 6.0]]),
                             r_input=np.array([[0.01, 0.004], [0.004, 0.02]]))
    return dataclasses.replace(fleet, controller=dataclasses.replace(ctrl, sdmpc=sd))


@pytest.mark.parametrize(("seed", "weights"), [(0, "diagonal"), (1, "diagonal"), (2, "diagonal"),
                                               (3, "diagonal"), (4, "full"), (5, "full")])
def test_local_qp_matches_an_active_set_solve_of_7_and_8_written_from_the_paper(fleet, seed, weights):
    """Independent answer: the literal cost (7) and constraints (8), turned into matrices by
    exact complex-step derivatives and affine read-off, solved by quadprog (Goldfarb-Idnani).
    With diagonal weights (8) is solved per axis, with full ones as one problem."""
    rng = np.random.default_rng(200 + seed)
    index = (seed + 2) % fleet.n
    if weights == "full":
        fleet = coupled_weights(fleet)
    ctrl = SdmpcController(index, fleet)
    assert ctrl.qp.split == (weights == "diagonal")
    x0, u_prev, assumed, ref = random_problem(rng, fleet, index)
    res = ctrl.step(x0, u_prev, assumed, ref)
    a, b = RobotModel(fleet.robot.mass_kg, fleet.robot.damping_ns_per_m).discrete(fleet.controller.ts_s)
    nz = 2 * ctrl.horizon

    def f(z):
        return cost_from_paper(z, x0, assumed, ref, ctrl, a, b)

    g0 = complex_step_gradient(f, np.zeros(nz))
    hess = np.column_stack([complex_step_gradient(f, np.eye(nz)[m]) - g0 for m in range(nz)])
    hess = 0.5 * (hess + hess.T)
    states, _, eq = paper_constraints(ctrl, x0, u_prev, a, b)
    v_mat, v0 = affine_map(lambda z: states(z)[ctrl.v_steps, 2:4].ravel(), nz)
    e_mat, e0 = affine_map(eq, nz)
    d_mat, d0 = affine_map(lambda z: np.diff(np.vstack([u_prev, z.reshape(-1, 2)]), axis=0).ravel(), nz)
    eye = np.eye(nz)
    # quadprog: C' z >= b, the first meq rows equalities.
    c_rows = [e_mat, eye, -eye, d_mat, -d_mat, v_mat, -v_mat]
    b_rows = [-e0, -np.full(nz, ctrl.u_max), -np.full(nz, ctrl.u_max), -ctrl.du_max - d0,
              -ctrl.du_max + d0, -ctrl.v_max - v0, -ctrl.v_max + v0]
    z_ref = quadprog.solve_qp(hess, -g0, np.vstack(c_rows).T, np.concatenate(b_rows), meq=e_mat.shape[0])[0]
    # at the scale the robot acts on (tests/control/util.py): 1e-2 N, 1e-4 m/s within one T_s
    np.testing.assert_allclose(res.inputs.ravel(), z_ref, atol=act_force_n(fleet))
    assert f(res.inputs.ravel()) == pytest.approx(f(z_ref), rel=1e-9, abs=1e-9)


def test_infeasible_problem_falls_back_to_the_shifted_previous_plan(fleet):
    rng = np.random.default_rng(7)
    ctrl = SdmpcController(0, fleet)
    x0, u_prev, assumed, ref = random_problem(rng, fleet, 0)
    first = ctrl.step(x0, u_prev, assumed, ref)
    assert not first.fallback
    # Far beyond v_max with the input at its bound the other way: no input can stop it in H steps.
    fast = np.array([x0[0], x0[1], 40.0, -40.0])
    res = ctrl.step(fast, np.array([-fleet.robot.u_max_n, fleet.robot.u_max_n]), assumed, ref)
    assert res.fallback
    np.testing.assert_array_equal(res.inputs, shift_inputs(first.inputs))
    again = ctrl.step(x0, u_prev, assumed, ref)  # the solver recovers on the next normal step
    assert not again.fallback
    np.testing.assert_allclose(again.inputs, first.inputs, atol=1e-7)


def test_shifted_plan_holds_the_terminal_position_at_rest():
    states = np.arange(5 * 4, dtype=float).reshape(5, 4)
    shifted = shift_states(states)
    np.testing.assert_array_equal(shifted[:4], states[1:])
    np.testing.assert_array_equal(shifted[4], [states[4, 0], states[4, 1], 0.0, 0.0])
    twice = shift_states(states, 2)
    np.testing.assert_array_equal(twice[:3], states[2:])
    np.testing.assert_array_equal(twice[3:, 0:2], np.repeat(states[4:, 0:2], 2, axis=0))


def test_bad_input_shapes_are_rejected_with_the_array_named(fleet):
    ctrl = SdmpcController(0, fleet)
    rng = np.random.default_rng(1)
    x0, u_prev, assumed, ref = random_problem(rng, fleet, 0)
    with pytest.raises(ValueError, match="x0: expected shape"):
        ctrl.step(x0[:3], u_prev, assumed, ref)
    with pytest.raises(ValueError, match="assumed: expected shape"):
        ctrl.step(x0, u_prev, assumed[:, :3], ref)
