"""Sequential distributed MPC (paper Section 3.1, equations 4-8, Algorithm 1).

Robot i decides its own forces u_i(t..t+H-1|t) for model (4) and is coupled to the others
only through the cost (7), which uses the neighbours' *assumed* position trajectories:

    c^(k)   = (r_i(k) + sum_j r^_j(k)) / N                                   (6)
    J_i     = sum_{k=t}^{t+H-1} ||c^ - r_rc||^2_Qc + ||r_i - c^ - Δ_i||^2_Qf
              + sum_j ||r^_j - c^ - Δ_j||^2_Qf + ||u_i||^2_R                  (7)
    s.t.      x_i(k+1) = A x_i(k) + B u_i(k),   |u_i|_inf <= u_max,
              |u_i(k) - u_i(k-1)|_inf <= Δu_max  (k = t: from the input applied last),
              |v_i(k)|_inf <= v_max for k >= h,  v_i(t+H) = 0                  (8)

Sparse form: the decision vector keeps the states, z = [x(t+1); ...; x(t+H); u(t); ...;
u(t+H-1)], with the dynamics as banded equalities. Then the velocity bounds of (8) are simple
bounds on z, the rate bounds are H two-row differences, and the cost is block diagonal:
1/2 z'Pz + c'z where P is constant (the coefficient of r_i in every term of (7) is a constant:
1/N, 1-1/N, -1/N). P, the constraint matrices and PIQP's sparse factorisation pattern are built
once in :meth:`SdmpcController.__init__`; a step only computes c, A x(t) and the first rate
bounds. (The condensed form, U alone with dense matrices, solves the same problem; on 40 inputs
with 78 dense constraint rows PIQP's dense solver took 1.4x as long, 561 vs 396 us at H = 20.)
The k = t term of (7) does not depend on z and is dropped.

Offset-free option (``controller.offset_free.sdmpc``, off by default): with an estimate d of
the robot's unmodelled force (:class:`agent.disturbance.ForceObserver`) the prediction is
x(k+1) = A x(k) + B (u(k) + d) and the effort term of (7) becomes ||u - u_s||_R with the
target u_s = -d, the force that cancels d at rest. Both are affine: B d on the right-hand side
of every dynamics row, 2 R d in the input part of c; P, the constraints and the bounds
|u| <= u_max, |v| <= v_max are unchanged (hard). With d = 0 this is (7)-(8) exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

from agent.qp import SparseQP
from agent.reference import Reference
from contract.config.fleet import FleetConfig
from contract.messages import Plan
from contract.model import RobotModel


@dataclass(frozen=True)
class SdmpcResult:
    """One robot's step: its plan and how it was obtained.

    inputs (H, 2) [N]; states (H+1, 4) [m, m/s]; ``fallback`` is True when the solve failed
    and the shifted previous plan (Algorithm 1's candidate) is used instead.
    """

    inputs: np.ndarray
    states: np.ndarray
    status: str
    fallback: bool
    iterations: int
    solve_time_us: float


def shift_states(states: np.ndarray, steps: int = 1) -> np.ndarray:
    """Algorithm 1's assumed trajectory from a plan ``steps`` periods old, (H+1, 4).

    x^(t+k|t) = x*(t+k|t-1) for k < H, and the last predicted position held at rest for
    k = H; applied repeatedly for older plans.
    """
    out = np.array(states, dtype=float)
    for _ in range(min(steps, out.shape[0])):
        out[:-1] = out[1:]
        out[-1, 2:4] = 0.0
    return out


def shift_inputs(inputs: np.ndarray, steps: int = 1) -> np.ndarray:
    """Algorithm 1's candidate inputs: u^(t+k|t) = u*(t+k|t-1), zero at the end, (H, 2)."""
    out = np.array(inputs, dtype=float)
    for _ in range(min(steps, out.shape[0])):
        out[:-1] = out[1:]
        out[-1] = 0.0
    return out


def assumed_positions(
    index: int, k: int, plans: dict[int, Plan], positions_now: np.ndarray, horizon: int
) -> np.ndarray:
    """Positions r^_j(t..t+H|t) every robot j != index is assumed to follow, (N, H+1, 2).

    A plan of this step (sent earlier in the solve order) is used as it is; an older plan
    is shifted by its age; a robot without any plan is assumed to stand at its measured
    position (the initial sequences of Algorithm 1 for robots at rest). Row ``index`` is
    left at the robot's own measured position and is not used by the controller.
    """
    n = positions_now.shape[0]
    out = np.repeat(positions_now[:, None, :], horizon + 1, axis=1)
    for j, plan in plans.items():
        if j == index or plan is None or plan.k > k:
            continue
        out[j] = shift_states(plan.states, k - plan.k)[:, 0:2]
    if out.shape != (n, horizon + 1, 2):
        raise ValueError(f"assumed positions: expected ({n}, {horizon + 1}, 2), got {out.shape}")
    return out


class SdmpcController:
    """Robot ``index``'s local problem (8), built once.

    Parameters
    ----------
    index : int
        This robot's index in the fleet.
    fleet : FleetConfig
        Model, limits, weights, T_s and H.
    """

    def __init__(self, index: int, fleet: FleetConfig) -> None:
        ctrl, rc = fleet.controller, fleet.robot
        cfg = ctrl.sdmpc
        self.index, self.n, self.horizon = index, fleet.n, ctrl.horizon
        self.ts_s = ctrl.ts_s
        self.u_max, self.du_max, self.v_max = rc.u_max_n, rc.du_max_n, rc.v_max_m_s
        self.q_com, self.q_form, self.r = cfg.q_com, cfg.q_formation, cfg.r_input
        self._q_com_n = self.q_com / fleet.n
        self._linear_term_matrices(fleet.n, index, ctrl.horizon)
        h, n = self.horizon, self.n
        self.a, self.b = RobotModel(rc.mass_kg, rc.damping_ns_per_m).discrete(ctrl.ts_s)

        # Prediction x(k) = Phi[k] x0 + Gam[k] U, k = 0..H, U = [u(0); ...; u(H-1)] (simulate).
        phi = np.zeros((h + 1, 4, 4))
        gam = np.zeros((h + 1, 4, 2 * h))
        phi[0] = np.eye(4)
        for k in range(h):
            phi[k + 1] = self.a @ phi[k]
            gam[k + 1] = self.a @ gam[k]
            gam[k + 1][:, 2 * k : 2 * k + 2] += self.b
        self._phi_flat = phi.reshape(-1, 4)  # (4(H+1), 4)
        self._gam_flat = gam.reshape(-1, 2 * h)  # (4(H+1), 2H)

        # z = [x(1..H) (4H), u(0..H-1) (2H)]; x(k) at 4(k-1), u(k) at 4H + 2k.
        nx = 4 * h
        self._nx = nx
        # Cost (7) on positions k = 1..H-1: r_i enters every term with a constant factor.
        w = self.q_com / n**2 + ((1 - 1 / n) ** 2 + (n - 1) / n**2) * self.q_form
        pos_block = np.zeros((4, 4))
        pos_block[0:2, 0:2] = 2.0 * w  # x(k) = [r; v]: only r is weighted
        eye_h, none = sparse.identity(h), sparse.csc_matrix
        p = sparse.block_diag([sparse.kron(sparse.identity(h - 1), pos_block), none((4, 4)),
                               sparse.kron(eye_h, 2.0 * self.r)], format="csc")
        # Equalities: x(k+1) - A x(k) - B u(k) = 0 (k = 0: x(1) - B u(0) = A x0); v(H) = 0.
        below = sparse.eye(h, k=-1)  # step k's row refers to step k-1's state / input
        dynamics = sparse.hstack([sparse.identity(nx) - sparse.kron(below, self.a),
                                  -sparse.kron(eye_h, self.b)])
        v_h = sparse.hstack([none((2, nx - 2)), sparse.identity(2), none((2, 2 * h))])
        a_eq = sparse.vstack([dynamics, v_h], format="csc")
        self._b = np.zeros(nx + 2)
        # Rate rows: u(k) - u(k-1) in [-Δu_max, Δu_max]; k = 0 against the input applied last.
        g = sparse.hstack([none((2 * h, nx)), sparse.kron(eye_h - below, np.eye(2))], format="csc")
        # Simple bounds: |u|_inf <= u_max; |v(k)|_inf <= v_max for k = h..H-1.
        self.v_steps = np.arange(max(cfg.v_bound_from, 1), h)
        x_l, x_u = np.full(nx + 2 * h, -np.inf), np.full(nx + 2 * h, np.inf)
        x_l[nx:], x_u[nx:] = -self.u_max, self.u_max
        vel = (4 * (self.v_steps - 1)[:, None] + np.arange(2, 4)).ravel()
        x_l[vel], x_u[vel] = -self.v_max, self.v_max
        self.qp = SparseQP(p, a_eq, g, ctrl.solver, x_l=x_l, x_u=x_u)
        # Bound vectors updated in place: only the first rate row changes from step to step.
        self._h_l = np.full(2 * h, -self.du_max)
        self._h_u = np.full(2 * h, self.du_max)
        self._c = np.zeros(nx + 2 * h)
        self._c_pos = self._c[: 4 * (h - 1)].reshape(h - 1, 4)[:, 0:2]  # a view: r_i(1..H-1)
        self._c_u = self._c[nx:].reshape(h, 2)  # a view: u(0..H-1), nonzero only with a disturbance
        self._b_dyn = self._b[:nx].reshape(h, 4)  # a view: the dynamics rows' right-hand sides
        self._two_r = 2.0 * self.r
        self._prev: SdmpcResult | None = None

    def _linear_term_matrices(self, n: int, i: int, h: int) -> None:
        """c on r_i(k), k = 1..H-1, as matrices on the flattened inputs of :meth:`linear_term`.

        Gradient of (7) w.r.t. r_i(k), halved, with S the neighbours' assumed positions summed
        and D the offsets summed (row vectors times 2x2 weights):
            Qc/N (S/N - r_rc) - (1-1/N) Qf (S/N + Δ_i) - (1/N) Qf (S/N - (D - Δ_i))
            = S (Qc/N - Qf)/N - r_rc Qc/N - (Δ_i - D/N) Qf;   c = 2 x that.
        """
        m_s = 2.0 * (self._q_com_n - self.q_form) / n
        m_com, m_off = 2.0 * self._q_com_n, 2.0 * self.q_form
        rows = np.eye(h + 1)[1:h]  # (H-1, H+1): step k of the cost from step k of the horizon
        others = np.ones(n)
        others[i] = 0.0
        # row (k, b), column (j, k', a) of assumed (N, H+1, 2): [j != i][k' = k] m_s[a, b]
        self._l_assumed = np.kron(others[None, :], np.kron(rows, m_s.T))  # (2(H-1), 2N(H+1))
        self._l_com = np.kron(rows, m_com.T)  # on r_rc (H+1, 2)
        weights = -np.full(n, 1.0 / n)
        weights[i] += 1.0  # Δ_i - D/N
        self._l_off = np.kron(rows, np.kron(weights[None, :], m_off.T))  # on offsets (H+1, N, 2)

    # -- the step ---------------------------------------------------------------------------
    def linear_term(self, x0: np.ndarray, assumed: np.ndarray, reference: Reference) -> np.ndarray:
        """c of the cost for assumed positions (N, H+1, 2) (x0 (4,) enters through b, not c)."""
        # Three products with the matrices of __init__ (the gradient of (7) is linear in the
        # assumed positions, the COM reference and the offsets).
        g = self._l_assumed @ assumed.reshape(-1)
        g -= self._l_com @ reference.com.reshape(-1)
        g -= self._l_off @ reference.offsets.reshape(-1)
        # c: on r_i(1..H-1) only (the x0 terms of (7) are constants here: x0 enters via b).
        self._c_pos[:] = g.reshape(-1, 2)
        return self._c

    def step(
        self, x0: np.ndarray, u_prev: np.ndarray, assumed: np.ndarray, reference: Reference,
        disturbance: np.ndarray | None = None,
    ) -> SdmpcResult:
        """Solve (8) from state x0 = [q; q'] (4,) with last applied force u_prev (2,).

        ``assumed`` (N, H+1, 2) are the neighbours' assumed positions (row ``index`` unused),
        e.g. from :func:`assumed_positions`. ``disturbance`` (2,) [N] is the estimated
        unmodelled force d of the offset-free option (None: the paper's problem, d = 0). Never
        raises on a failed solve: it returns the shifted previous plan with ``fallback=True``.
        """
        x0 = np.asarray(x0, dtype=float)
        u_prev = np.asarray(u_prev, dtype=float)
        if x0.shape != (4,):
            raise ValueError(f"x0: expected shape (4,), got {x0.shape}")
        if u_prev.shape != (2,):
            raise ValueError(f"u_prev: expected shape (2,), got {u_prev.shape}")
        if assumed.shape != (self.n, self.horizon + 1, 2):
            raise ValueError(
                f"assumed: expected shape ({self.n}, {self.horizon + 1}, 2), got {assumed.shape}"
            )
        reference.check(self.horizon, self.n)
        d = None
        if disturbance is not None:
            d = np.asarray(disturbance, dtype=float)
            if d.shape != (2,):
                raise ValueError(f"disturbance: expected shape (2,), got {d.shape}")
        self._h_l[0:2] = u_prev - self.du_max
        self._h_u[0:2] = u_prev + self.du_max
        c = self.linear_term(x0, assumed, reference)
        self._disturbance_terms(d)
        self._b_dyn[0] += self.a @ x0
        res = self.qp.solve(c=c, b=self._b, h_l=self._h_l, h_u=self._h_u)
        if res.ok:
            u = res.z[self._nx:].reshape(self.horizon, 2)
        else:
            u = shift_inputs(self._prev.inputs) if self._prev is not None else np.zeros((self.horizon, 2))
        states = self.simulate(x0, u, d)
        out = SdmpcResult(u, states, res.status, not res.ok, res.iterations, res.solve_time_us)
        self._prev = out
        return out

    def _disturbance_terms(self, d: np.ndarray | None) -> None:
        """The affine terms of the offset-free option, written in place: the dynamics rows'
        right-hand sides B d (x0's A x0 is added to the first by the caller) and the input
        part of c, 2 R d (from ||u + d||_R^2 = ||u - u_s||_R^2 with u_s = -d); zeros for d = None."""
        if d is None:
            self._b_dyn[:] = 0.0
            self._c_u[:] = 0.0
        else:
            self._b_dyn[:] = self.b @ d
            self._c_u[:] = self._two_r @ d

    def simulate(
        self, x0: np.ndarray, inputs: np.ndarray, disturbance: np.ndarray | None = None
    ) -> np.ndarray:
        """States (H+1, 4) of model (4) from x0 under inputs (H, 2) (plus a constant force d (2,))."""
        u = inputs if disturbance is None else inputs + disturbance
        return (self._phi_flat @ x0 + self._gam_flat @ u.ravel()).reshape(self.horizon + 1, 4)
