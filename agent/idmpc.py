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
c_i = c[i] + P[i, -i] U_{-i} changes between rounds. Data that does not arrive keeps the
previous iterate (at n = 0 the shifted candidate), which keeps every iterate feasible.

Offset-free option (``controller.offset_free.idmpc``, off by default): every agent estimates
every robot's velocity offset δ_j (the velocity loop's lag, an unmodelled push) from the pose
frames and the commanded ū_j(t-1) (:class:`agent.disturbance.VelocityOffsetObserver`), and
the prediction of (24) moves the robots at ū + δ: an affine term Ψ δ in the linear term. The
velocity bounds and the terminal ū(t+H-1) = 0 stay on the commanded ū (hard).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.disturbance import VelocityOffsetObserver
from agent.formation_model import FormationModel, shift_sequence
from agent.qp import DenseQP
from agent.reference import Reference
from contract.config.fleet import FleetConfig
from contract.messages import Iterate


@dataclass(frozen=True)
class RoundResult:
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
        self._blk = blk
        self._p_ii = self.model.p[blk, blk]
        # P[i, -i]: robot i's rows with its own block zeroed, so c_i = c[i] + P[i, -i] U is one product.
        self._p_others = self.model.p[blk, :].copy()
        self._p_others[:, blk] = 0.0
        self.qp = DenseQP(self._p_ii, self.model.a_term, self.model.g_vel, fleet.controller.solver)
        self.v_max = self.model.v_max
        self._h_l = np.empty(2 * (self.horizon - 1))
        self._h_u = np.empty(2 * (self.horizon - 1))
        self.u = np.zeros((self.n, self.horizon, 2))  # everyone's current iterate Δū
        self.v_prev = np.zeros((self.n, 2))  # everyone's ū(t-1)
        self.k: int | None = None
        self.round = 0
        self._c_full = np.zeros(2 * self.n * self.horizon)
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
        self._c_full = self.model.linear_term(positions, self.v_prev, reference, self.offset)

    def receive(self, it: Iterate) -> bool:
        """Take robot j's iterate of the current round; returns whether it was used."""
        j = it.robot
        if j == self.index or it.k != self.k or it.iteration != self.round or not 0 <= j < self.n:
            return False
        self.u[j] = it.du
        if not np.array_equal(self.v_prev[j], it.v_prev):  # our memory of j was stale
            self.v_prev[j] = it.v_prev
            self._c_full = self.model.linear_term(self._positions, self.v_prev, self._reference, self.offset)
        return True

    def solve_round(self) -> RoundResult:
        """One Jacobi round: solve (24) against the others' iterates, combine, return ours."""
        if self.k is None:
            raise RuntimeError("begin_step() first")
        i, u_flat = self.index, self.u.reshape(-1)
        own = u_flat[self._blk]
        c = self._c_full[self._blk] + self._p_others @ u_flat  # c_i = c[i] + P[i, -i] U_{-i}
        vp = self.v_prev[i]
        self._h_l.reshape(-1, 2)[:] = -self.v_max - vp
        self._h_u.reshape(-1, 2)[:] = self.v_max - vp
        res = self.qp.solve(c=c, b=-vp, h_l=self._h_l, h_u=self._h_u)
        if res.ok:
            self.u[i] = (res.z / self.n + (1.0 - 1.0 / self.n) * own).reshape(self.horizon, 2)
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
