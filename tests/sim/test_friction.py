"""Eq. (2) and the plate carried by accelerating robots: creep and sliding against the law's analytic
consequences."""

from dataclasses import replace

import numpy as np
import pytest

from contract.config.fleet import FleetConfig
from contract.config.scenario import load_scenario
from contract.messages import Command, CommandMode
from sim.friction import creep_slip_speed, friction_force, friction_force_and_jacobian, friction_jacobian
from sim.simulator import Simulator

G1, G2 = 0.5, 100.0


def test_friction_is_zero_at_zero_slip_and_saturates_at_gamma1_times_normal_force():
    f = friction_force(np.array([[0.0, 0.0], [3.0, 4.0]]), np.array([10.0, 10.0]), G1, G2)
    assert np.array_equal(f[0], [0.0, 0.0])
    assert f[1] == pytest.approx(G1 * 10.0 * np.array([0.6, 0.8]), rel=1e-12)


def test_friction_follows_the_slip_direction_with_tanh_magnitude():
    v = np.array([[0.003, -0.004]])
    f = friction_force(v, np.array([20.0]), G1, G2)
    assert np.linalg.norm(f) == pytest.approx(G1 * np.tanh(G2 * 0.005) * 20.0, rel=1e-12)
    assert f[0, 0] * v[0, 1] - f[0, 1] * v[0, 0] == pytest.approx(0.0, abs=1e-15)


def test_jacobian_matches_central_finite_differences():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(5, 2)) * np.array([[1e-4], [1e-3], [1e-2], [0.1], [1.0]])
    fn = rng.uniform(5, 50, 5)
    jac = friction_jacobian(v, fn, G1, G2)
    h = 1e-8
    for k in range(2):
        dv = np.zeros(2)
        dv[k] = h
        fd = (friction_force(v + dv, fn, G1, G2) - friction_force(v - dv, fn, G1, G2)) / (2 * h)
        assert np.allclose(jac[:, :, k], fd, rtol=1e-5, atol=1e-6)
    f2, j2 = friction_force_and_jacobian(v, fn, G1, G2)
    assert np.allclose(f2, friction_force(v, fn, G1, G2)) and np.allclose(j2, jac)


def _undamped_plate_sim() -> tuple[Simulator, FleetConfig]:
    sc = load_scenario("plate_hold")
    fleet = replace(sc.fleet, robot=replace(sc.fleet.robot, damping_ns_per_m=0.0))
    sim = Simulator(fleet, sc.start_m, plate=sc.plate, physics=sc.physics)
    return sim, fleet


def _forces(sim: Simulator, accel: float, friction_share: np.ndarray) -> list[Command]:
    u = sim.model.mass_kg * accel + friction_share
    return [Command(i, 0, CommandMode.FORCE, np.array([u[i], 0.0]), np.zeros(2)) for i in range(sim.n)]


def test_robots_accelerating_below_gamma1_g_carry_the_plate_with_the_predicted_creep():
    sim, _ = _undamped_plate_sim()
    a = 1.0  # [m/s^2] < gamma1 g = 4.9
    share = sim.plate.mass_kg * a * sim.plate_state.normal_force_n / sim.plate.weight_n
    slips = []
    for _ in range(3):  # 0.6 s accelerating
        rec = sim.advance(_forces(sim, a, share))
        slips.append(rec.plate.slip_m_s[:, :, 0])
    expected = creep_slip_speed(a, G1, G2)
    creep = np.concatenate(slips)[50:]  # after the ~2 ms friction transient
    assert creep == pytest.approx(expected, rel=0.10)
    plate_accel = np.diff(rec.plate.velocity[:, 0]) / sim.dt_s
    assert plate_accel == pytest.approx(a, rel=0.02)
    for _ in range(3):  # constant speed: no more slip
        rec = sim.advance(_forces(sim, 0.0, np.zeros(sim.n)))
    assert np.abs(rec.plate.slip_m_s[-100:]).max() < 0.01 * expected
    assert not sim.plate_state.dropped


def test_robots_accelerating_above_gamma1_g_leave_the_plate_behind_as_eq2_predicts():
    sim, _ = _undamped_plate_sim()
    a = 7.0  # > gamma1 g = 4.905
    sliding_share = G1 * sim.plate_state.normal_force_n  # saturated friction on each robot
    x0_robot, x0_plate = sim.positions[:, 0].copy(), sim.plate_state.pose[0]
    t = 0.4
    for _ in range(round(t / sim.ts_s)):
        sim.advance(_forces(sim, a, sliding_share))
    state = sim.plate_state
    assert not state.dropped
    plate_travel = state.pose[0] - x0_plate
    assert plate_travel == pytest.approx(0.5 * G1 * 9.81 * t**2, rel=0.10)  # the plate only gets gamma1 g
    lag = (sim.positions[:, 0] - x0_robot) - plate_travel
    assert lag == pytest.approx(np.full(sim.n, 0.5 * (a - G1 * 9.81) * t**2), rel=0.10)
    assert state.slip_distance_m == pytest.approx(lag, rel=0.10)
