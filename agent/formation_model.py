"""The formation system of the iterative scheme (paper Section 3.2, equations 9-25).

Single-integrator robots x_i' = ū_i. The artificial formation state (9) stacks the robot
positions, the centre of mass and the positions relative to it,

    x̄ = [x_1; ..; x_N; x_c; x_c - x_1; ..; x_c - x_N],   x̄' = (B̄ ⊗ I) ū = B̄_2 ū  (11-12)

discretised exactly (A_d = I, B_d = T_s B̄_2, eq. 14) and rewritten with the input change
Δū(k) = ū(k) - ū(k-1) as input and ū(t-1) in the state (16-18). The output (25) is
y = [x_c; x_c - x_1; ..; x_c - x_N]; its reference is y_d = [r_rc; -r_1^Δ; ..; -r_N^Δ].
The overall cost (21-23), summed over the N stage costs, is

    J = sum_{k=t}^{t+H-1} sum_b ||y_b(k) - y_d,b(k)||^2_Q + ||Δū(k)||^2_R          (23)

(the 1/N in (21) times N robots gives R once; the k = t output term is constant and is
dropped). Condensed, with Y = Y_0 + Ψ ū(t-1) + Θ U, this is 1/2 U'PU + c'U with a constant
P. U is ordered robot by robot, U = [U_1; ..; U_N], U_i = [Δū_i(t); ..; Δū_i(t+H-1)], so that
robot i's local problem (24) is the block (i, i) of P with the others' blocks fixed.

Velocity constraints of robot i (24): ū_i(t+k) = ū_i(t-1) + sum_{l<=k} Δū_i(t+l) with
|ū_i(t+k)|_inf <= v_max for k = 0..H-2 and ū_i(t+H-1) = 0.
"""

from __future__ import annotations

import numpy as np

from agent.reference import Reference
from contract.config.fleet import FleetConfig


def formation_input_matrix(n: int) -> np.ndarray:
    """B̄_2 of (12), shape (2(2N+1), 2N): maps robot velocities to x̄'."""
    b_t = n * np.eye(n)
    b_b = np.ones((n + 1, n))
    b_b[1:, :] -= n * np.eye(n)  # row 1+i: 1 - N at column i
    b_bar = np.vstack([b_t, b_b]) / n
    return np.kron(b_bar, np.eye(2))


def formation_state(positions: np.ndarray) -> np.ndarray:
    """x̄ of (9) from robot positions (N, 2), shape (2(2N+1),)."""
    com = positions.mean(axis=0)
    return np.concatenate([positions.ravel(), com, (com - positions).ravel()])


class FormationModel:
    """Condensed prediction and cost of the formation system, built once for a fleet.

    Attributes
    ----------
    p : (2NH, 2NH) array
        Hessian of J in U (robot-major ordering).
    """

    def __init__(self, fleet: FleetConfig) -> None:
        ctrl = fleet.controller
        n, h = fleet.n, ctrl.horizon
        self.n, self.horizon, self.ts_s = n, h, ctrl.ts_s
        self.v_max = fleet.robot.v_max_m_s
        self.ny = 2 * (n + 1)
        b2 = formation_input_matrix(n)
        c_out = np.zeros((self.ny, 2 * (2 * n + 1)))
        c_out[:, 2 * n :] = np.eye(self.ny)  # output (25)
        m = ctrl.ts_s * c_out @ b2  # (ny, 2N): one period's output change per velocity

        # y(k) = y(0) + M [k ū(-1) + sum_{l<k} (k - l) Δū(l)],  k = 1..H-1.
        ks = np.arange(1, h)
        self.psi = np.vstack([k * m for k in ks])  # (ny (H-1), 2N)
        theta_time = np.zeros((h - 1, h))  # weights (k - l) for l < k
        for row, k in enumerate(ks):
            theta_time[row, :k] = k - np.arange(k)
        # Time-major Θ: rows (k, output), cols (l, robot velocity component).
        theta_tm = np.kron(theta_time, m)  # (ny (H-1), 2N H) with columns ordered (l, i, axis)
        self.perm = robot_major_permutation(n, h)
        self.theta = theta_tm[:, self.perm]  # columns ordered (i, l, axis)
        q_blk = np.kron(np.eye(self.ny * (h - 1) // 2), ctrl.idmpc.q)
        r_blk = np.kron(np.eye(n * h), ctrl.idmpc.r)
        self.q_blk = q_blk
        self.p = 2.0 * (self.theta.T @ q_blk @ self.theta + r_blk)
        self._c_from_e = 2.0 * self.theta.T @ q_blk  # c = _c_from_e @ (Y0 + Ψ ū(-1) - Y_d)
        self.ks = ks

        # Per-robot velocity constraints: cumulative sums of the robot's own Δū.
        self.cumsum = np.kron(np.tril(np.ones((h, h))), np.eye(2))  # (2H, 2H)
        self.g_vel = self.cumsum[: 2 * (h - 1)]  # rows k = 0..H-2
        self.a_term = self.cumsum[2 * (h - 1) :]  # row k = H-1: terminal ū_i(t+H-1) = 0

    def block(self, i: int) -> slice:
        """Columns of robot i in U."""
        return slice(2 * self.horizon * i, 2 * self.horizon * (i + 1))

    def linear_term(
        self, positions: np.ndarray, v_prev: np.ndarray, reference: Reference,
        offset: np.ndarray | None = None,
    ) -> np.ndarray:
        """c (2NH,) of the condensed cost for positions (N, 2) and previous velocities ū(t-1).

        ``offset`` (N, 2) [m/s]: the estimated velocity offsets δ of the offset-free option; the
        robots then move at ū + δ, so the free response gains Ψ δ (y(k) += k M δ). None: δ = 0.
        """
        reference.check(self.horizon, self.n)
        y0 = formation_state(positions)[2 * self.n :]
        yd = np.concatenate([reference.com[self.ks], -reference.offsets[self.ks].reshape(len(self.ks), -1)],
                            axis=1)  # (H-1, ny)
        drift = v_prev if offset is None else v_prev + offset
        e = np.tile(y0, len(self.ks)) + self.psi @ drift.ravel() - yd.ravel()
        return self._c_from_e @ e

    def cost(
        self, u: np.ndarray, positions: np.ndarray, v_prev: np.ndarray, reference: Reference,
        offset: np.ndarray | None = None,
    ) -> float:
        """J (23) without its constant term, for U (2NH,) — for comparisons of candidates."""
        return float(0.5 * u @ self.p @ u + self.linear_term(positions, v_prev, reference, offset) @ u)

    def velocities(self, u_i: np.ndarray, v_prev_i: np.ndarray) -> np.ndarray:
        """Robot velocities ū_i(t..t+H-1) (H, 2) from its Δū sequence (H, 2)."""
        return v_prev_i + np.cumsum(u_i, axis=0)


def robot_major_permutation(n: int, h: int) -> np.ndarray:
    """Index array taking time-major (l, i, axis) columns to robot-major (i, l, axis)."""
    idx = np.arange(2 * n * h).reshape(h, n, 2)
    return idx.transpose(1, 0, 2).ravel()


def shift_sequence(du: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Algorithm 2, step 3 for one robot: (next Δū sequence (H, 2), the velocity applied).

    u^0(t+k|t+1) = u^{n_max}(t+k|t) for k = 1..H-1 and 0 for k = H; the velocity applied in
    this step, ū(t) = ū(t-1) + Δū(t), becomes the next step's ū(t-1) (returned as a delta).
    """
    nxt = np.zeros_like(du)
    nxt[:-1] = du[1:]
    return nxt, du[0].copy()
