"""IDMPC (24) / Algorithm 2 against the centralized MPC and against its own guarantees."""

from __future__ import annotations

import numpy as np
import pytest

from agent.formation_model import FormationModel, formation_input_matrix, formation_state
from agent.idmpc import CentralController, IdmpcController
from contract.config.scenario import load_scenario
from tests.control.util import random_reference, with_idmpc


@pytest.fixture(scope="module")
def five():
    return load_scenario("formation_acquisition").fleet.with_scheme("idmpc")


def random_state(rng, fleet):
    """Positions spread over a few metres, previous velocities strictly inside v_max."""
    n, vmax = fleet.n, fleet.robot.v_max_m_s
    positions = rng.uniform(0.0, 8.0, (n, 2))
    v_prev = rng.uniform(-0.6, 0.6, (n, 2)) * vmax
    return positions, v_prev, random_reference(rng, fleet)


def run_jacobi(ctrls, k, positions, reference, rounds):
    for c in ctrls:
        c.begin_step(k, positions, reference)
    for _ in range(rounds):
        sent = [c.solve_round().iterate for c in ctrls]
        for c in ctrls:
            for it in sent:
                c.receive(it)


def test_formation_dynamics_12_move_com_and_relative_positions_consistently():
    """x̄' = B̄_2 ū must equal the derivative of (9) computed from the robot velocities."""
    rng = np.random.default_rng(0)
    n = 5
    u = rng.normal(size=(n, 2))
    x = rng.normal(size=(n, 2))
    dt = 1e-3
    numeric = (formation_state(x + dt * u) - formation_state(x)) / dt
    np.testing.assert_allclose(formation_input_matrix(n) @ u.ravel(), numeric, atol=1e-9)


def test_condensed_prediction_matches_stepping_the_delta_u_system_17(five):
    rng = np.random.default_rng(1)
    model = FormationModel(five)
    n, h, ts = five.n, five.controller.horizon, five.controller.ts_s
    positions, v_prev, ref = random_state(rng, five)
    du = rng.normal(0, 0.05, (n, h, 2))
    # Step (17) literally: ū(k) = ū(k-1) + Δū(k), x(k+1) = x(k) + T_s ū(k).
    x, v, ys = positions.copy(), v_prev.copy(), []
    for k in range(h - 1):
        v = v + du[:, k]
        x = x + ts * v
        ys.append(formation_state(x)[2 * n :])
    y0 = formation_state(positions)[2 * n :]
    predicted = np.tile(y0, h - 1) + model.psi @ v_prev.ravel() + model.theta @ du.reshape(-1)
    np.testing.assert_allclose(predicted, np.concatenate(ys), atol=1e-12)


@pytest.mark.parametrize(("seed", "weights"),
                         [(0, "diagonal"), (1, "diagonal"), (2, "diagonal"), (3, "full")])
def test_jacobi_iterations_reach_the_centralized_solution(five, seed, weights):
    """n_max = 200 Jacobi rounds with the 1/N convex combination match the central MPC. With
    diagonal Q, R each robot's (24) is solved per axis; with full ones (the axes coupled) whole."""
    rng = np.random.default_rng(10 + seed)
    if weights == "full":
        five = with_idmpc(five, q=np.array([[10.0, 3.0], [3.0, 6.0]]),
                          r=np.array([[50.0, 10.0], [10.0, 30.0]]))
    model = FormationModel(five)
    positions, v_prev, ref = random_state(rng, five)
    central = CentralController(five, model)
    central.v_prev[:] = v_prev
    expected = central.step(positions, ref)
    assert not expected.fallback
    ctrls = [IdmpcController(i, five, model) for i in range(five.n)]
    assert all(c.qp.split == (weights == "diagonal") for c in ctrls)
    for c in ctrls:
        c.reset(v_prev)
    run_jacobi(ctrls, 0, positions, ref, rounds=200)
    got = np.array([c.velocity_command() for c in ctrls])
    np.testing.assert_allclose(got, expected.velocities, atol=1e-3)
    # The central solution is unconstrained-by-saturation at some robots: the match is not
    # only where both sit on the same bound.
    assert np.any(np.abs(expected.velocities) < five.robot.v_max_m_s - 1e-3)


@pytest.mark.parametrize("seed", range(4))
def test_each_round_is_never_worse_than_the_shifted_candidate(five, seed):
    """Algorithm 2's convex combination: J(u^{n+1}) <= J(u^n), in particular n_max = 1."""
    rng = np.random.default_rng(20 + seed)
    model = FormationModel(five)
    ctrls = [IdmpcController(i, five, model) for i in range(five.n)]
    positions, _, ref = random_state(rng, five)
    run_jacobi(ctrls, 0, positions, ref, rounds=3)  # a previous step's iterates
    # Next step from perturbed positions: the shifted sequences are the candidate u^0.
    positions = positions + rng.normal(0, 0.05, positions.shape)
    for c in ctrls:
        c.begin_step(1, positions, ref)
    v_prev = ctrls[0].v_prev.copy()
    costs = [model.cost(ctrls[0].u.reshape(-1), positions, v_prev, ref)]
    for _ in range(4):
        sent = [c.solve_round().iterate for c in ctrls]
        for c in ctrls:
            for it in sent:
                c.receive(it)
        costs.append(model.cost(ctrls[0].u.reshape(-1), positions, v_prev, ref))
        np.testing.assert_allclose(ctrls[1].u, ctrls[0].u, atol=0)  # everyone agrees
    assert all(b <= a + 1e-9 * max(1.0, abs(a)) for a, b in zip(costs, costs[1:], strict=False))
    assert costs[1] < costs[0]


def test_every_iterate_satisfies_the_velocity_constraints_of_24(five):
    rng = np.random.default_rng(30)
    model = FormationModel(five)
    ctrls = [IdmpcController(i, five, model) for i in range(five.n)]
    positions, v_prev, ref = random_state(rng, five)
    for c in ctrls:
        c.reset(v_prev)
    for k in range(3):
        run_jacobi(ctrls, k, positions, ref, rounds=2)
        for c in ctrls:
            v = c.planned_velocities()
            assert np.abs(v[:-1]).max() <= five.robot.v_max_m_s + 1e-6
            assert np.abs(v[-1]).max() <= 1e-6  # terminal ū_i(t+H-1) = 0


def test_a_missing_iterate_keeps_the_previous_one(five):
    """Data that does not arrive leaves the receiver on the candidate (counted by the caller)."""
    rng = np.random.default_rng(40)
    model = FormationModel(five)
    ctrls = [IdmpcController(i, five, model) for i in range(five.n)]
    positions, _, ref = random_state(rng, five)
    for c in ctrls:
        c.begin_step(0, positions, ref)
    before = ctrls[0].u[3].copy()
    sent = [c.solve_round().iterate for c in ctrls]
    for it in sent:
        if it.robot != 3:
            ctrls[0].receive(it)
    np.testing.assert_array_equal(ctrls[0].u[3], before)
    assert not ctrls[0].receive(sent[0])  # its own iterate is not taken
    stale = sent[3]
    ctrls[0].begin_step(1, positions, ref)
    assert not ctrls[0].receive(stale)  # an iterate of another step is not taken
