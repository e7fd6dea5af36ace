"""The robot model shared by the controllers and the simulator.

Equation (1) of the paper, per robot and per axis (M, D diagonal, here equal on both axes):

    M q'' + D q' = u        state x = [q; q'] in R^4, input u (force) in R^2

Discretised with zero-order hold at T_s (equation 4): x(k+1) = A x(k) + B u(k).
The simulator integrates the same model, so controller and plant differ only where a
scenario says so (a named parameter), never by accident.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm


@dataclass(frozen=True)
class RobotModel:
    """Point mass with viscous damping, eq. (1).

    Parameters
    ----------
    mass_kg : float
        M (same on both axes) [kg].
    damping_ns_per_m : float
        D (same on both axes) [N s/m].
    """

    mass_kg: float
    damping_ns_per_m: float

    def continuous(self) -> tuple[np.ndarray, np.ndarray]:
        """(A_c (4, 4), B_c (4, 2)) of x' = A_c x + B_c u."""
        a = np.zeros((4, 4))
        a[0:2, 2:4] = np.eye(2)
        a[2:4, 2:4] = -self.damping_ns_per_m / self.mass_kg * np.eye(2)
        b = np.zeros((4, 2))
        b[2:4, :] = np.eye(2) / self.mass_kg
        return a, b

    def discrete(self, ts_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Zero-order-hold discretisation (4): (A (4, 4), B (4, 2)) for a step of ts_s."""
        return zoh(*self.continuous(), ts_s)

    def velocity_step(self, dt_s: float) -> tuple[float, float]:
        """Scalars (a, b) of the exact velocity update v(t+dt) = a v(t) + b u for a held force."""
        m, d = self.mass_kg, self.damping_ns_per_m
        if d == 0.0:
            return 1.0, dt_s / m
        a = float(np.exp(-d / m * dt_s))
        return a, (1.0 - a) / d


def zoh(a_c: np.ndarray, b_c: np.ndarray, ts_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation via the matrix exponential of [[A, B], [0, 0]]."""
    n, m = b_c.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = a_c
    block[:n, n:] = b_c
    e = expm(block * ts_s)
    return e[:n, :n], e[:n, n:]


class VelocityPI:
    """The auxiliary PI velocity loop (Section 3.2) with anti-windup and force bounds.

    Turns velocity setpoints (IDMPC, central MPC) into propulsion forces for model (1). It
    runs at ``rate_hz`` and holds each force for one period. Per period the force is

        u = kp (v_des - v) + ki * integral(v_des - v) + D v_des      (PI + damping feed-forward)

    then limited, in this order, to the force bound |u| <= u_max, the slew bound
    |u - u_prev| <= du_max * dt / T_s (so over one T_s the change is at most du_max, the
    same rate bound SDMPC obeys) and a velocity guard. The guard bounds the velocity the
    robot would reach if the force were ramped down at the slew rate from now on: with
    e = u - D v0 > 0 and v' = (u - D v)/M <= (u - D v0)/M while v >= v0,

        v_peak <= v0 + dt/M (e + e^2 / (2 slew))   so   e <= slew (sqrt(1 + 2 M (v_max - v0) / (dt slew)) - 1)

    which keeps |v| <= v_max at all times without fighting the slew bound on the way. The
    integrator is frozen while the output is limited (conditional integration: no wind-up).

    All arrays have shape (N, 2): one row per robot.
    """

    def __init__(
        self,
        model: RobotModel,
        n_robots: int,
        *,
        kp: float,
        ki: float,
        rate_hz: float,
        u_max: float,
        du_max_per_ts: float,
        ts_s: float,
        v_max: float,
    ) -> None:
        self.model = model
        self.kp, self.ki = kp, ki
        self.dt_s = 1.0 / rate_hz
        self.u_max, self.v_max = u_max, v_max
        self.slew = du_max_per_ts * self.dt_s / ts_s
        self.a, self.b = model.velocity_step(self.dt_s)
        self.integral = np.zeros((n_robots, 2))
        self.u_prev = np.zeros((n_robots, 2))

    def force(self, v_des: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Force for the next period, (N, 2), given setpoints and measured velocities (N, 2)."""
        err = v_des - v
        raw = self.kp * err + self.ki * self.integral + self.model.damping_ns_per_m * v_des
        u = np.clip(raw, -self.u_max, self.u_max)
        u = np.clip(u, self.u_prev - self.slew, self.u_prev + self.slew)
        d, m, dt, s = self.model.damping_ns_per_m, self.model.mass_kg, self.dt_s, self.slew
        room_hi = np.maximum(self.v_max - v, 0.0)
        room_lo = np.maximum(self.v_max + v, 0.0)
        hi = d * v + s * (np.sqrt(1.0 + 2.0 * m * room_hi / (dt * s)) - 1.0)
        lo = d * v - s * (np.sqrt(1.0 + 2.0 * m * room_lo / (dt * s)) - 1.0)
        u = np.clip(np.minimum(np.maximum(u, lo), hi), -self.u_max, self.u_max)
        limited = np.abs(u - raw) > 1e-12
        self.integral += np.where(limited, 0.0, err * self.dt_s)
        self.u_prev = u
        return u
