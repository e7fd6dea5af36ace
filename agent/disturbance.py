"""Disturbance estimates for offset-free MPC (Pannocchia and Rawlings 2003; Maeder, Borrelli
and Morari 2009): each robot's model augmented with a constant unmodelled input, estimated by
a steady-state Kalman filter from what the agent measures, its pose frames, and what it
applied, its own commands.

SDMPC (model 4 augmented with a force d, per axis, state z = [q; v; d]):

    z(k+1) = [[1, a_qv, b_q], [0, a_vv, b_v], [0, 0, 1]] z(k) + [b_q; b_v; 0] u(k) + [0; 0; w(k)]
    y(k)   = [q; v] + noise                      (the pose frame's position and velocity)

IDMPC (the single integrator of (12) augmented with a velocity offset δ, per axis, z = [q; δ]):

    z(k+1) = [[1, T_s], [0, 1]] z(k) + [T_s; 0] ū(k) + [0; w(k)],    y(k) = q + noise

w is the random walk that lets the disturbance change (its std per T_s is the tuning, in the
fleet file's ``controller.offset_free``); the measurement noise is the pose frame's. Both
filters' gains are solved once (discrete algebraic Riccati equation) in ``__init__``; a step
is one prediction and one correction. Each estimate is clipped to its bound after the
correction, so a wrong one (a collision, a bad frame) can shift the prediction only so far;
the controllers' force and velocity bounds stay hard constraints whatever it is.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are

from contract.config.fleet import OffsetFreeConfig
from contract.model import RobotModel


def kalman_gain(a: np.ndarray, c: np.ndarray, w: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Steady-state gain L (n, p) of the filter z+ = z- + L (y - C z-) for z(k+1) = A z + noise(W),
    y = C z + noise(V): P = the prior covariance from the DARE, L = P C' (C P C' + V)^-1."""
    p = solve_discrete_are(a.T, c.T, w, v)
    return p @ c.T @ np.linalg.inv(c @ p @ c.T + v)


class _AxisFilter:
    """Shared mechanics: one filter per axis (both axes alike), state z (n, 2), columns x / y."""

    def __init__(self, a: np.ndarray, b: np.ndarray, c: np.ndarray, gain: np.ndarray, bound: float,
                 n_robots: int = 1) -> None:
        self.a, self.b, self.c, self.gain, self.bound = a, b, c, gain, bound
        self.n_state = a.shape[0]
        self.z = np.zeros((n_robots, self.n_state, 2))
        self.k: int | None = None
        # Error dynamics of the estimate, e(k+1) = (I - L C) A e(k): their slowest mode (test).
        self.error_dynamics = (np.eye(self.n_state) - gain @ c) @ a

    def _step(self, k: int, measured: np.ndarray, applied: np.ndarray) -> None:
        """measured (R, p, 2), applied (R, 2): one prediction from step k-1 and one correction.
        A frame that does not follow the last one restarts the states at the measurement and
        keeps the disturbance (it changes slowly; the states do not)."""
        p = self.c.shape[0]
        if self.k is None or k != self.k + 1:
            self.z[:, :p] = measured
            if self.k is None:
                self.z[:, p:] = 0.0
        else:
            prior = np.einsum("ij,rjx->rix", self.a, self.z) + self.b[None, :, None] * applied[:, None, :]
            innovation = measured - np.einsum("ij,rjx->rix", self.c, prior)
            self.z = prior + np.einsum("ij,rjx->rix", self.gain, innovation)
            np.clip(self.z[:, -1], -self.bound, self.bound, out=self.z[:, -1])
        self.k = k


class ForceObserver(_AxisFilter):
    """Robot's unmodelled force d [N] for SDMPC, from its measured state and applied force.

    Parameters
    ----------
    model : RobotModel
        Model (1), discretised at ``ts_s`` exactly as the controller's (4).
    ts_s : float
        T_s [s].
    cfg : OffsetFreeConfig
        Noise levels (the tuning) and the bound |d|_inf <= force_max_n.
    """

    def __init__(self, model: RobotModel, ts_s: float, cfg: OffsetFreeConfig) -> None:
        a4, b4 = model.discrete(ts_s)
        # Per axis (x): q = state 0, v = state 2; the model is the same on both axes.
        a = np.array([[1.0, a4[0, 2], b4[0, 0]], [0.0, a4[2, 2], b4[2, 0]], [0.0, 0.0, 1.0]])
        b = np.array([b4[0, 0], b4[2, 0], 0.0])
        c = np.eye(3)[:2]
        w = np.diag([0.0, 0.0, cfg.force_walk_n**2])
        v = np.diag([cfg.position_noise_m**2, cfg.velocity_noise_m_s**2])
        super().__init__(a, b, c, kalman_gain(a, c, w, v), cfg.force_max_n)

    def update(self, k: int, x: np.ndarray, u_applied: np.ndarray) -> np.ndarray:
        """Take frame k's state x = [q; v] (4,) and the force applied since frame k-1 (2,);
        return the estimate d (2,) [N]."""
        measured = np.asarray(x, dtype=float).reshape(2, 2)  # rows q, v; columns x, y
        self._step(k, measured[None], np.asarray(u_applied, dtype=float)[None])
        return self.estimate

    @property
    def estimate(self) -> np.ndarray:
        """d (2,) [N], world frame."""
        return self.z[0, 2].copy()


class VelocityOffsetObserver(_AxisFilter):
    """Every robot's velocity offset δ [m/s] for IDMPC: how far its motion between two frames
    differs from the commanded velocity's (the velocity loop's lag, an unmodelled push).

    Each agent runs it for all N robots from the same pose frames and the same commanded
    velocities (ū(t-1) of every robot, which Algorithm 2 exchanges), so all agents agree.

    Parameters
    ----------
    n_robots : int
        N.
    ts_s : float
        T_s [s].
    cfg : OffsetFreeConfig
        Noise levels (the tuning) and the bound |δ|_inf <= velocity_max_m_s.
    """

    def __init__(self, n_robots: int, ts_s: float, cfg: OffsetFreeConfig) -> None:
        a = np.array([[1.0, ts_s], [0.0, 1.0]])
        b = np.array([ts_s, 0.0])
        c = np.eye(2)[:1]
        w = np.diag([0.0, cfg.velocity_walk_m_s**2])
        v = np.array([[cfg.position_noise_m**2]])
        super().__init__(a, b, c, kalman_gain(a, c, w, v), cfg.velocity_max_m_s, n_robots)

    def update(self, k: int, positions: np.ndarray, v_applied: np.ndarray) -> np.ndarray:
        """Take frame k's positions (N, 2) and the velocities commanded since frame k-1 (N, 2);
        return the offsets δ (N, 2) [m/s]."""
        self._step(k, np.asarray(positions, dtype=float)[:, None, :], np.asarray(v_applied, dtype=float))
        return self.estimate

    @property
    def estimate(self) -> np.ndarray:
        """δ (N, 2) [m/s], world frame."""
        return self.z[:, 1].copy()
