"""Robot model (1), its discretisation (4) and the auxiliary velocity loop."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import cont2discrete

from contract.model import RobotModel, VelocityPI


@pytest.mark.parametrize(("mass", "damping", "ts"), [(20.0, 10.0, 0.2), (5.0, 0.0, 0.1), (30.0, 60.0, 0.05)])
def test_zoh_matches_the_analytic_solution_of_1(mass, damping, ts):
    model = RobotModel(mass, damping)
    a, b = model.discrete(ts)
    x0 = np.array([1.0, -2.0, 0.3, -0.4])
    u = np.array([5.0, -3.0])
    x1 = a @ x0 + b @ u
    # m v' + d v = u with u held: v(t) = u/d + (v0 - u/d) e^{-d t/m}, q(t) = q0 + integral of v.
    for axis in range(2):
        v0, q0, f = x0[2 + axis], x0[axis], u[axis]
        if damping == 0.0:
            v = v0 + f / mass * ts
            q = q0 + v0 * ts + 0.5 * f / mass * ts**2
        else:
            tau = mass / damping
            v_inf = f / damping
            v = v_inf + (v0 - v_inf) * np.exp(-ts / tau)
            q = q0 + v_inf * ts + (v0 - v_inf) * tau * (1 - np.exp(-ts / tau))
        assert x1[2 + axis] == pytest.approx(v, rel=1e-12, abs=1e-12)
        assert x1[axis] == pytest.approx(q, rel=1e-12, abs=1e-12)
    ad, bd, *_ = cont2discrete((*model.continuous(), np.eye(4), np.zeros((4, 2))), ts, method="zoh")
    np.testing.assert_allclose(a, ad, atol=1e-12)
    np.testing.assert_allclose(b, bd, atol=1e-12)


def _pi(model, **kw):
    args = dict(kp=60.0, ki=120.0, rate_hz=50.0, u_max=10.0, du_max_per_ts=2.0, ts_s=0.2, v_max=0.5)
    args.update(kw)
    return VelocityPI(model, 3, **args)


def test_velocity_loop_tracks_a_setpoint_without_steady_state_error():
    model = RobotModel(20.0, 10.0)
    pi = _pi(model)
    a, b = model.velocity_step(pi.dt_s)
    v = np.zeros((3, 2))
    target = np.array([[0.3, -0.2], [0.0, 0.1], [-0.45, 0.45]])
    for _ in range(1500):
        v = a * v + b * pi.force(target, v)
    np.testing.assert_allclose(v, target, atol=1e-6)


def test_velocity_loop_respects_force_slew_and_velocity_bounds():
    model = RobotModel(20.0, 10.0)
    pi = _pi(model)
    a, b = model.velocity_step(pi.dt_s)
    v = np.zeros((3, 2))
    u_prev = np.zeros((3, 2))
    rng = np.random.default_rng(0)
    target = np.zeros((3, 2))
    for step in range(2000):
        if step % 50 == 0:
            target = rng.uniform(-2.0, 2.0, (3, 2))
        u = pi.force(target, v)
        assert np.abs(u).max() <= 10.0 + 1e-12
        assert np.abs(u - u_prev).max() <= 2.0 * pi.dt_s / 0.2 + 1e-12
        v = a * v + b * u
        assert np.abs(v).max() <= 0.5 + 1e-12
        u_prev = u


def test_integrator_does_not_wind_up_while_saturated():
    """After a long unreachable setpoint, a reachable one is met without a long overshoot."""
    model = RobotModel(20.0, 10.0)
    pi = _pi(model)
    a, b = model.velocity_step(pi.dt_s)
    v = np.zeros((3, 2))
    for _ in range(1000):  # 20 s asking for 5 m/s: force saturates, v hits the guard
        v = a * v + b * pi.force(np.full((3, 2), 5.0), v)
    target = np.full((3, 2), 0.2)
    peak = 0.0
    for _ in range(500):
        v = a * v + b * pi.force(target, v)
        peak = max(peak, float(v.max()))
    assert np.abs(v - target).max() < 1e-3
    assert peak <= 0.5 + 1e-12
