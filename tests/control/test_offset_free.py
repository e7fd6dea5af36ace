"""Offset-free SDMPC (controller.offset_free): the force estimate against a constant push applied
in the simulator (physics.external_force_n), and the steady formation offset with and without it.

The offset without the estimate is checked against an independent answer: the fixed point of
the closed loop of Algorithm 1 with the *unconstrained* problem (8) solved in condensed form
(KKT system with the terminal equality, numpy), including every robot's memory of the others'
plans. At that fixed point every robot is at rest and applies u = -d, which is inside all
bounds, so it is also the fixed point of the constrained loop the agents run.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import quadprog

from agent.core import SdmpcAgent
from agent.disturbance import ForceObserver, VelocityOffsetObserver
from agent.formation_model import FormationModel, formation_state
from agent.reference import Reference
from agent.sdmpc import SdmpcController, shift_states
from contract.config.fleet import OffsetFreeConfig
from contract.config.world import PhysicsConfig
from contract.messages import PoseFrame
from contract.model import RobotModel
from palanquin.evidence import com_error, constraint_violation
from palanquin.runner import run
from sim.simulator import Simulator
from tests.control.test_sdmpc import affine_map, complex_step_gradient, cost_from_paper, random_problem
from tests.control.util import random_reference

PUSH = {"r1": np.array([1.5, -0.8]), "r3": np.array([-0.6, 1.2])}  # [N], small: no bound is active
SETPOINT = np.array([5.0, 5.0])


def offset_free(fleet, on: bool):
    ctrl = fleet.controller
    of = dataclasses.replace(ctrl.offset_free, sdmpc=on)
    return dataclasses.replace(fleet, controller=dataclasses.replace(ctrl, offset_free=of))


def pushed_scenario(base, on: bool, push=PUSH):
    """formation_acquisition from near the places (a 20 s transient), with constant pushes."""
    fleet = offset_free(base.fleet, on)
    start = SETPOINT + fleet.offsets_m + np.array([[0.2, -0.1], [-0.1, 0.15], [0.1, 0.1], [-0.15, -0.1]])
    physics = dataclasses.replace(base.physics, external_force_n=dict(push))
    return dataclasses.replace(base, fleet=fleet, start_m=start, physics=physics)


@pytest.fixture(scope="module")
def settled(scenario):
    """The two closed loops after 20 s (SDMPC, constant pushes on r1 and r3; both settle to
    within 1e-8 m of their fixed points by then)."""
    return {on: run(pushed_scenario(scenario, on), duration_s=20.0) for on in (False, True)}


def formation_offset(result) -> np.ndarray:
    """(N, 2) q_i - mean q - r_i^Δ at the end of a run [m]."""
    p = result.positions[-1]
    return p - p.mean(axis=0) - result.offsets_ref[-1]


# -- the estimate ---------------------------------------------------------------------------
def test_the_force_estimate_converges_to_a_constant_push_within_5_percent_in_2_s(fleet):
    """Closed loop of four SDMPC agents on the simulator with pushes of 1-6 N: from 2 s (ten
    steps) on, every robot's estimate is within 5 % of the push it gets. The filter's error
    dynamics (I - L C) A have spectral radius 0.51 at the fleet's tuning: 0.51^10 = 1e-3."""
    fleet = offset_free(fleet, True)
    push = {"r1": np.array([4.0, -2.0]), "r2": np.array([0.0, 6.0]), "r3": np.array([-3.0, 0.0]),
            "r4": np.array([1.0, 1.0])}
    start = SETPOINT + fleet.offsets_m
    sim = Simulator(fleet, start, physics=PhysicsConfig(external_force_n=push))
    agents = [SdmpcAgent(i, fleet) for i in range(fleet.n)]
    ref = Reference.constant(SETPOINT, fleet.offsets_m, fleet.controller.horizon)
    truth = np.array([push[rid] for rid in fleet.ids])
    errors = []
    for k in range(16):
        frame = PoseFrame(k, k * fleet.controller.ts_s, sim.positions, np.zeros(fleet.n), sim.velocities,
                          np.ones(fleet.n), np.ones(fleet.n, bool))
        for a in agents:
            a.begin_step(frame, ref)
        for i in fleet.sdmpc_order():
            plan, _ = agents[i].solve()
            for j, other in enumerate(agents):
                if j != i:
                    other.receive(plan)
        commands = [a.command() for a in agents]
        errors.append(np.array([a.disturbance for a in agents]) - truth)
        sim.advance(commands)
    err = np.abs(np.array(errors))  # (steps, N, 2)
    rel = err.max(axis=2) / np.abs(truth).max(axis=1)
    assert rel[0].min() > 0.5  # it starts from zero
    assert rel[10:].max() < 0.05, rel.max(axis=1)
    radius = np.abs(np.linalg.eigvals(agents[0].observer.error_dynamics)).max()
    assert 0.0 < radius < 0.6


def test_the_estimate_is_clipped_and_the_bounds_stay_hard(scenario):
    """A push larger than the robot can hold (12 N against u_max = 10 N): the estimate stops at
    force_max_n and the applied forces, their rates and the velocities stay within bounds."""
    sc = pushed_scenario(scenario, True, {"r2": np.array([12.0, 0.0])})
    result = run(sc, duration_s=6.0)
    assert max(constraint_violation(result).values()) <= 1e-6
    obs = ForceObserver(RobotModel(20.0, 10.0), 0.2, OffsetFreeConfig(force_max_n=8.0))
    a, b = RobotModel(20.0, 10.0).discrete(0.2)
    x = np.zeros(4)
    for k in range(20):
        d = obs.update(k, x, np.zeros(2))
        x = a @ x + b @ np.array([12.0, -30.0])
    np.testing.assert_allclose(d, [8.0, -8.0])


# -- the affine terms against the problem written out ------------------------------------
_HESSIAN: dict[str, np.ndarray] = {}


@pytest.mark.parametrize("seed", range(3))
def test_sdmpc_with_a_force_estimate_solves_7_8_with_the_force_in_the_model(fleet, seed):
    """Independent answer: (7)-(8) with x(k+1) = A x + B (u + d) and effort ||u + d||_R (target
    u_s = -d), written by simulation in w = u + d (cost_from_paper of w), with the bounds on u
    (|w - d| <= u_max, the rate bounds from u_prev + d), solved by quadprog."""
    rng = np.random.default_rng(300 + seed)
    index = seed % fleet.n
    ctrl = SdmpcController(index, fleet)
    x0, u_prev, assumed, ref = random_problem(rng, fleet, index)
    d = rng.uniform(-6.0, 6.0, 2)
    res = ctrl.step(x0, u_prev, assumed, ref, d)
    assert not res.fallback
    a, b = RobotModel(fleet.robot.mass_kg, fleet.robot.damping_ns_per_m).discrete(fleet.controller.ts_s)
    h, nz = ctrl.horizon, 2 * ctrl.horizon
    dd = np.tile(d, h)

    def f(u):
        return cost_from_paper(u + dd, x0, assumed, ref, ctrl, a, b)

    def states(u):
        xs = [x0]
        for k in range(h):
            xs.append(a @ xs[-1] + b @ (u.reshape(h, 2)[k] + d))
        return np.array(xs)

    g0 = complex_step_gradient(f, np.zeros(nz))
    if "hess" not in _HESSIAN:  # (7)'s Hessian in U is the same for every robot, state and d
        cols = [complex_step_gradient(f, np.eye(nz)[m]) - g0 for m in range(nz)]
        _HESSIAN["hess"] = 0.5 * (np.column_stack(cols) + np.column_stack(cols).T)
    hess = _HESSIAN["hess"]
    v_mat, v0 = affine_map(lambda u: states(u)[ctrl.v_steps, 2:4].ravel(), nz)
    e_mat, e0 = affine_map(lambda u: states(u)[h, 2:4], nz)
    d_mat, d0 = affine_map(lambda u: np.diff(np.vstack([u_prev, u.reshape(-1, 2)]), axis=0).ravel(), nz)
    eye = np.eye(nz)
    c_rows = [e_mat, eye, -eye, d_mat, -d_mat, v_mat, -v_mat]
    b_rows = [-e0, -np.full(nz, ctrl.u_max), -np.full(nz, ctrl.u_max), -ctrl.du_max - d0,
              -ctrl.du_max + d0, -ctrl.v_max - v0, -ctrl.v_max + v0]
    u_ref = quadprog.solve_qp(hess, -g0, np.vstack(c_rows).T, np.concatenate(b_rows), meq=e_mat.shape[0])[0]
    np.testing.assert_allclose(res.inputs.ravel(), u_ref, atol=1e-5)
    np.testing.assert_allclose(res.states, states(res.inputs.ravel()), atol=1e-9)  # the plan it sends
    # d = 0 (and None) is the paper's problem exactly
    paper = SdmpcController(index, fleet).step(x0, u_prev, assumed, ref)
    zero = SdmpcController(index, fleet).step(x0, u_prev, assumed, ref, np.zeros(2))
    np.testing.assert_array_equal(paper.inputs, zero.inputs)


def test_idmpc_prediction_with_velocity_offsets_is_robots_moving_at_u_plus_offset(fleet):
    """J (23) from the condensed model with offsets δ equals J summed literally over robots
    that move at ū + δ, up to a constant in U (compared between two random U)."""
    rng = np.random.default_rng(5)
    fleet = fleet.with_scheme("idmpc")
    model = FormationModel(fleet)
    n, h, ts = fleet.n, fleet.controller.horizon, fleet.controller.ts_s
    positions, v_prev = rng.uniform(0.0, 8.0, (n, 2)), rng.uniform(-0.2, 0.2, (n, 2))
    ref, offset = random_reference(rng, fleet), rng.uniform(-0.1, 0.1, (n, 2))
    q, r = fleet.controller.idmpc.q, fleet.controller.idmpc.r

    def literal(du: np.ndarray) -> float:  # du (N, H, 2), robot-major as U
        x, v, total = positions.copy(), v_prev.copy(), 0.0
        for k in range(h):
            total += sum(du[i, k] @ r @ du[i, k] for i in range(n))
            v = v + du[:, k]
            x = x + ts * (v + offset)
            if k < h - 1:
                y = formation_state(x)[2 * n:].reshape(-1, 2)
                yd = np.vstack([ref.com[k + 1], -ref.offsets[k + 1]])
                total += sum(e @ q @ e for e in y - yd)
        return total

    u1, u2 = rng.normal(0, 0.05, (2, n, h, 2))
    lhs = (model.cost(u1.ravel(), positions, v_prev, ref, offset)
           - model.cost(u2.ravel(), positions, v_prev, ref, offset))
    assert lhs == pytest.approx(literal(u1) - literal(u2), rel=1e-9)
    assert model.cost(u1.ravel(), positions, v_prev, ref, None) != pytest.approx(
        model.cost(u1.ravel(), positions, v_prev, ref, offset), rel=1e-6)


def test_the_velocity_offset_estimate_converges_for_robots_moving_off_their_commands():
    """Robots that move at ū + δ (δ constant): every robot's estimate within 5 % from 2 s on."""
    rng = np.random.default_rng(9)
    n, ts = 5, 0.2
    obs = VelocityOffsetObserver(n, ts, OffsetFreeConfig())
    delta = rng.uniform(-0.15, 0.15, (n, 2))
    x = rng.uniform(0, 5, (n, 2))
    v = np.zeros((n, 2))
    for k in range(20):
        est = obs.update(k, x, v)
        if k >= 10:
            np.testing.assert_allclose(est, delta, atol=0.05 * np.abs(delta).max())
        v = rng.uniform(-0.3, 0.3, (n, 2))  # the velocities commanded for the next period
        x = x + ts * (v + delta)


# -- the steady formation offset ------------------------------------------------------------
def test_with_the_estimate_a_constant_push_leaves_no_formation_offset(settled):
    result = settled[True]
    assert np.abs(formation_offset(result)).max() < 1e-3
    assert com_error(result)[-1] < 1e-3
    assert np.abs(result.velocities[-1]).max() < 1e-6  # settled, not passing through
    assert np.abs(formation_offset(result)).max() < 1e-6  # in fact to far below the 1 mm asked


def test_without_the_estimate_the_offset_is_the_closed_loop_fixed_point(settled, scenario):
    result = settled[False]
    assert np.abs(result.velocities[-1]).max() < 1e-6
    expected_positions = unconstrained_fixed_point(scenario.fleet, PUSH, SETPOINT)
    off = expected_positions - expected_positions.mean(axis=0) - scenario.fleet.offsets_m
    assert np.abs(off).max() > 0.02  # the push leaves a visible offset ...
    np.testing.assert_allclose(formation_offset(result), off, atol=1e-6)  # ... and this is it
    np.testing.assert_allclose(result.positions[-1], expected_positions, atol=1e-6)


# -- the independent answer -----------------------------------------------------------------
def unconstrained_fixed_point(fleet, push: dict, setpoint: np.ndarray) -> np.ndarray:
    """Robot positions (N, 2) at the fixed point of Algorithm 1's closed loop without
    inequality constraints, with constant pushes d_i the controllers do not know.

    The loop is affine in z = (robot states (N, 4), every robot's last plan (N, H+1, 4)):
    z+ = M z + m. M and m are read off by evaluating the map at 0 and at unit vectors (exact
    for an affine map), and the fixed point is the solution of (I - M) z = m.
    """
    n, ctrl, rc = fleet.n, fleet.controller, fleet.robot
    h = ctrl.horizon
    a, b = RobotModel(rc.mass_kg, rc.damping_ns_per_m).discrete(ctrl.ts_s)
    d = np.array([push.get(rid, np.zeros(2)) for rid in fleet.ids])
    offsets = fleet.offsets_m
    cfg = ctrl.sdmpc
    # Condensed prediction x(k) = Phi_k x0 + Gam_k U, k = 0..H.
    phi = [np.eye(4)]
    gam = [np.zeros((4, 2 * h))]
    for k in range(h):
        phi.append(a @ phi[-1])
        g = a @ gam[-1]
        g[:, 2 * k: 2 * k + 2] += b
        gam.append(g)
    # (7) as terms alpha r_i(k) + beta(k): COM (1/N), own place (1 - 1/N), each neighbour's (-1/N).
    alphas = [(1.0 / n, cfg.q_com), (1.0 - 1.0 / n, cfg.q_formation)]
    alphas += [(-1.0 / n, cfg.q_formation)] * (n - 1)
    h_r = 2.0 * sum(al**2 * q for al, q in alphas)
    phi_all, gam_all = np.array(phi), np.array(gam)  # (H+1, 4, 4), (H+1, 4, 2H)

    # Unconstrained (8): the Hessian in U and the terminal row v(H) = 0 do not depend on the data.
    gq = np.array([gam[k][0:2] for k in range(1, h)])  # (H-1, 2, 2H): r_i(k) from U
    pq = np.array([phi[k][0:2] for k in range(1, h)])  # (H-1, 2, 4): r_i(k) from x0
    hess = 2.0 * np.kron(np.eye(h), cfg.r_input) + np.einsum("kai,ab,kbj->ij", gq, h_r, gq)
    e = gam[h][2:4]
    kkt_inv = np.linalg.inv(np.block([[hess, e.T], [e, np.zeros((2, 2))]]))

    def plan(i: int, x0: np.ndarray, assumed: np.ndarray) -> np.ndarray:
        """Unconstrained (8) for robot i: inputs (H, 2) from the KKT system."""
        others = [j for j in range(n) if j != i]
        s = assumed[others, 1:h].sum(axis=0)  # (H-1, 2)
        betas = [s / n - setpoint, -s / n - offsets[i]]
        betas += [assumed[j, 1:h] - s / n - offsets[j] for j in others]
        g_r = 2.0 * sum(be @ (al * q).T for (al, q), be in zip(alphas, betas, strict=True))  # (H-1, 2)
        lin = np.einsum("kai,ka->i", gq, (pq @ x0) @ h_r.T + g_r)
        sol = kkt_inv @ np.concatenate([-lin, -phi[h][2:4] @ x0])
        return sol[: 2 * h].reshape(h, 2)

    def step(z: np.ndarray) -> np.ndarray:
        x = z[: 4 * n].reshape(n, 4)
        old = z[4 * n:].reshape(n, h + 1, 4)
        new = np.empty_like(old)
        u0 = np.empty((n, 2))
        for i in fleet.sdmpc_order():  # earlier robots' plans of this step, later ones' shifted
            done = set(fleet.sdmpc_order()[: fleet.sdmpc_order().index(i)])
            assumed = np.array([new[j, :, 0:2] if j in done else shift_states(old[j])[:, 0:2]
                                for j in range(n)])
            u = plan(i, x[i], assumed)
            new[i] = phi_all @ x[i] + gam_all @ u.ravel()
            u0[i] = u[0]
        x_next = x @ a.T + (u0 + d) @ b.T
        return np.concatenate([x_next.ravel(), new.ravel()])

    dim = 4 * n + n * (h + 1) * 4
    m = step(np.zeros(dim))
    jac = np.column_stack([step(e) - m for e in np.eye(dim)])
    z = np.linalg.solve(np.eye(dim) - jac, m)
    np.testing.assert_allclose(step(z), z, atol=1e-9)  # it is a fixed point
    return z[: 4 * n].reshape(n, 4)[:, 0:2]
