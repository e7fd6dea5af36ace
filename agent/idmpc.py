"""Iterative distributed MPC (paper Section 3.2, problem (24), Algorithm 2), and the
centralized MPC over the same formation model that both schemes are measured against.

Algorithm 2 for robot i at step t:

    u^0_j   = shifted u^{n_max}_j of step t-1 (zero appended)              for all j
    for n = 0 .. n_max-1:
        u*_i      = argmin J(u_i, u^n_{-i})  s.t. robot i's constraints of (24)
        u^{n+1}_i = 1/N u*_i + (1 - 1/N) u^n_i                 (convex combination)
        send u^{n+1}_i, receive u^{n+1}_j
    apply ū_i(t) = ū_i(t-1) + Δū_i^{n_max}(t)

The local Hessian is the (i, i) block of the formation model's P; only the linear term
c_i = c[i] + P[i, -i] U_{-i} changes between rounds. With diagonal Q and R nothing in (24)
couples robot i's x and y inputs (the formation model is per axis, the velocity limits are
inf-norms), so the local QP is solved as one problem of H inputs per axis
(:class:`agent.qp.AxisQP`, which checks it). Data that does not arrive keeps the
previous iterate (at n = 0 the shifted candidate), which keeps every iterate feasible.

Offset-free option (``controller.offset_free.idmpc``, off by default): every agent estimates
every robot's velocity offset δ_j (the velocity loop's lag, an unmodelled push) from the pose
frames and the commanded ū_j(t-1) (:class:`agent.disturbance.VelocityOffsetObserver`), and
the prediction of (24) moves the robots at ū + δ: an affine term Ψ δ in the linear term. The
velocity bounds and the terminal ū(t+H-1) = 0 stay on the commanded ū (hard).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from agent.disturbance import VelocityOffsetObserver
from agent.formation_model import FormationModel, shift_sequence
from agent.qp import AxisQP, DenseQP
from agent.reference import Reference
from contract.config.fleet import FleetConfig
from contract.messages import Iterate


class RoundResult(NamedTuple):
    iterate: Iterate
    status: str
    fallback: bool  # the solve failed; the previous iterate is kept
    iterations: int
    solve_time_us: float


class IdmpcController:
    """Robot ``index``'s side of Algorithm 2.

    Parameters
    ----------
    index : int
        This robot's index in the fleet.
    fleet : FleetConfig
        Fleet, weights, T_s, H.
    model : FormationModel, optional
        A prebuilt model to share (the matrices depend on the fleet only).
    """

    def __init__(self, index: int, fleet: FleetConfig, model: FormationModel | None = None) -> None:
        self.index, self.n = index, fleet.n
        self.horizon = fleet.controller.horizon
        self.model = model if model is not None else FormationModel(fleet)
        blk = self.model.block(index)
        h = self.horizon
        # The local QP in axis-major order: robot i's Δū_i(t+l) component a (column 2l + a of
        # its block) is variable a H + l; the velocity rows (k, a) likewise a (H-1) + k.
        am = np.arange(2 * h).reshape(h, 2).T.ravel()
        self._axis_major = blk.start + am  # columns of U, in the QP's order
        rows = np.arange(2 * (h - 1)).reshape(h - 1, 2).T.ravel()
        self._p_ii = self.model.p[np.ix_(self._axis_major, self._axis_major)]
        # P[i, -i]: robot i's rows (axis-major) with its own block zeroed, so that
        # c_i = c[i] + P[i, -i] U is one product.
        self._p_others = self.model.p[self._axis_major, :].copy()
        self._p_others[:, blk] = 0.0
        self.qp = AxisQP(self._p_ii, self.model.a_term[:, am], self.model.g_vel[np.ix_(rows, am)],
                         fleet.controller.solver)
        self.v_max = self.model.v_max
        # [b; h_l; h_u] = M [ū_i(t-1); 1] (rows axis-major: (axis, k))
        per_axis = np.repeat(np.eye(2), h - 1, axis=0)  # (2(H-1), 2)
        ones = np.ones((2 * (h - 1), 1))
        self._bounds_map = np.block([[-np.eye(2), np.zeros((2, 1))],
                                     [-per_axis, -self.v_max * ones],
                                     [-per_axis, self.v_max * ones]])
        self._vp1 = np.array([0.0, 0.0, 1.0])
        self._c_own = np.zeros(2 * h)  # c[i] of the current step, axis-major
        self.u = np.zeros((self.n, self.horizon, 2))  # everyone's current iterate Δū
        self.v_prev = np.zeros((self.n, 2))  # everyone's ū(t-1)
        self.k: int | None = None
        self.round = 0
        self._positions = np.zeros((self.n, 2))
        self._reference: Reference | None = None
        of = fleet.controller.offset_free
        self.observer = VelocityOffsetObserver(self.n, fleet.controller.ts_s, of) if of.idmpc else None
        self.offset: np.ndarray | None = None  # δ (N, 2) [m/s] with the offset-free option

    def reset(self, v_prev: np.ndarray) -> None:
        """Initial feasible sequences of Algorithm 2 for robots moving at v_prev (N, 2):
        every robot stops in the first step (Δū(t) = -ū(t-1)), which meets (24)."""
        self.v_prev = np.array(v_prev, dtype=float).reshape(self.n, 2)
        self.u[:] = 0.0
        self.u[:, 0] = -self.v_prev
        self.k = None

    def begin_step(self, k: int, positions: np.ndarray, reference: Reference) -> None:
        """Start step k from measured positions (N, 2): shift everyone's sequences (step 3)."""
        positions = np.asarray(positions, dtype=float)
        if positions.shape != (self.n, 2):
            raise ValueError(f"positions: expected shape ({self.n}, 2), got {positions.shape}")
        if self.k is not None:
            for j in range(self.n):
                self.u[j], applied = shift_sequence(self.u[j])
                self.v_prev[j] += applied
        self.k, self.round = k, 0
        self._positions, self._reference = positions, reference
        if self.observer is not None:  # frame k's positions, the velocities commanded since k-1
            self.offset = self.observer.update(k, positions, self.v_prev)
        self._set_linear_term()

    def _set_linear_term(self) -> None:
        """c[i] (axis-major) of the condensed cost, for this step's positions and ū(t-1)."""
        c_full = self.model.linear_term(self._positions, self.v_prev, self._reference, self.offset)
        self._c_own = c_full[self._axis_major]

    def receive(self, it: Iterate) -> bool:
        """Take robot j's iterate of the current round; returns whether it was used."""
        j = it.robot
        if j == self.index or it.k != self.k or it.iteration != self.round or not 0 <= j < self.n:
            return False
        self.u[j] = it.du
        if not np.array_equal(self.v_prev[j], it.v_prev):  # our memory of j was stale
            self.v_prev[j] = it.v_prev
            self._set_linear_term()
        return True

    def solve_round(self) -> RoundResult:
        """One Jacobi round: solve (24) against the others' iterates, combine, return ours."""
        if self.k is None:
            raise RuntimeError("begin_step() first")
        i, qp = self.index, self.qp
        np.matmul(self._p_others, self.u.reshape(-1), out=qp.c)  # c_i = c[i] + P[i, -i] U_{-i}, axis-major
        qp.c += self._c_own
        # [b; h_l; h_u] from ū_i(t-1): the terminal ū_i(t+H-1) = ū_i(t-1) + sum Δū_i = 0 and
        # |ū_i(t+k)|_inf <= v_max, k = 0..H-2: -v_max - ū_i(t-1) <= cumsum Δū_i <= v_max - ū_i(t-1).
        self._vp1[0:2] = self.v_prev[i]
        np.matmul(self._bounds_map, self._vp1, out=qp.bounds)
        res = qp.solve()
        if res.ok:  # the convex combination (in place), the solution from axis-major to (H, 2)
            own = self.u[i]
            own *= 1.0 - 1.0 / self.n
            own += res.z.reshape(2, self.horizon).T * (1.0 / self.n)
        self.round += 1
        it = Iterate(i, self.k, self.round, self.u[i].copy(), self.v_prev[i].copy())
        return RoundResult(it, res.status, not res.ok, res.iterations, res.solve_time_us)

    def velocity_command(self) -> np.ndarray:
        """ū_i(t) = ū_i(t-1) + Δū_i(t): the velocity to apply this step (2,) [m/s]."""
        return self.v_prev[self.index] + self.u[self.index, 0]

    def planned_velocities(self) -> np.ndarray:
        """Own velocities over the horizon (H, 2) from the current iterate."""
        return self.model.velocities(self.u[self.index], self.v_prev[self.index])


@dataclass(frozen=True)
class CentralResult:
    velocities: np.ndarray  # (N, 2) to apply this step [m/s]
    u: np.ndarray  # (N, H, 2) the optimal Δū sequences
    status: str
    fallback: bool
    iterations: int
    solve_time_us: float


class CentralController:
    """The centralized MPC: minimise (23) over all robots' Δū with all constraints of (24)."""

    def __init__(self, fleet: FleetConfig, model: FormationModel | None = None) -> None:
        self.n, self.horizon = fleet.n, fleet.controller.horizon
        self.model = model if model is not None else FormationModel(fleet)
        eye = np.eye(self.n)
        self.qp = DenseQP(
            self.model.p,
            np.kron(eye, self.model.a_term),
            np.kron(eye, self.model.g_vel),
            fleet.controller.solver,
        )
        self.v_max = self.model.v_max
        self.u = np.zeros((self.n, self.horizon, 2))
        self.v_prev = np.zeros((self.n, 2))
        self._started = False

    def step(self, positions: np.ndarray, reference: Reference) -> CentralResult:
        positions = np.asarray(positions, dtype=float)
        if positions.shape != (self.n, 2):
            raise ValueError(f"positions: expected shape ({self.n}, 2), got {positions.shape}")
        if self._started:
            for j in range(self.n):
                self.u[j], applied = shift_sequence(self.u[j])
                self.v_prev[j] += applied
        self._started = True
        vp = self.v_prev
        res = self.qp.solve(
            c=self.model.linear_term(positions, vp, reference),
            b=-vp.ravel(),
            h_l=np.repeat(-self.v_max - vp, self.horizon - 1, axis=0).ravel(),
            h_u=np.repeat(self.v_max - vp, self.horizon - 1, axis=0).ravel(),
        )
        if res.ok:
            self.u = res.z.reshape(self.n, self.horizon, 2)
        velocities = self.v_prev + self.u[:, 0]
        return CentralResult(
            velocities, self.u.copy(), res.status, not res.ok, res.iterations, res.solve_time_us
        )
