"""Sequential distributed MPC (paper Section 3.1, equations 4-8, Algorithm 1).

Robot i decides its own forces u_i(t..t+H-1|t) for model (4) and is coupled to the others
only through the cost (7), which uses the neighbours' *assumed* position trajectories:

    c^(k)   = (r_i(k) + sum_j r^_j(k)) / N                                   (6)
    J_i     = sum_{k=t}^{t+H-1} ||c^ - r_rc||^2_Qc + ||r_i - c^ - Δ_i||^2_Qf
              + sum_j ||r^_j - c^ - Δ_j||^2_Qf + ||u_i||^2_R                  (7)
    s.t.      x_i(k+1) = A x_i(k) + B u_i(k),   |u_i|_inf <= u_max,
              |u_i(k) - u_i(k-1)|_inf <= Δu_max  (k = t: from the input applied last),
              |v_i(k)|_inf <= v_max for k >= h,  v_i(t+H) = 0                  (8)

Condensed form per axis: the decision vector is the inputs alone, in axis-major order
U = [u_x(t..t+H-1); u_y(t..t+H-1)], the states predicted as x(k) = Φ_k x(t) + Γ_k U. The cost is
1/2 U'PU + c'U with P constant (the coefficient of r_i in every term of (7) is a constant: 1/N,
1-1/N, -1/N), the velocity bounds and v(t+H) = 0 are rows on U, the rate bounds two-term
differences, |u| <= u_max simple bounds. The robot model (1) is the same on both axes and
decoupled, and every limit of (8) is per axis (inf-norms), so with diagonal Q_c, Q_f, R no
matrix links u_x and u_y and the problem is two independent problems of H inputs each
(:class:`agent.qp.AxisQP` checks this and otherwise solves the whole; nothing else in (8)
couples the axes: no friction constraint is part of the local QP). P, the
constraint matrices and the maps from the step's data to c and the bounds are built once in
:meth:`SdmpcController.__init__`; a step is five small matrix products and the solves.
Measured against the sparse form (the states as variables, PIQP's sparse solver, both axes in
one problem), side by side at H = 20: the call 1.35x faster on random problems, 1.2-1.4x on the
solves of closed-loop runs (docs/benchmarks.md, issue 20). The k = t term of (7) does
not depend on U and is dropped.

Offset-free option (``controller.offset_free.sdmpc``, off by default): with an estimate d of
the robot's unmodelled force (:class:`agent.disturbance.ForceObserver`) the prediction is
x(k+1) = A x(k) + B (u(k) + d) and the effort term of (7) becomes ||u - u_s||_R with the
target u_s = -d, the force that cancels d at rest. Both are affine in d: the prediction gains
Γ_k (1 ⊗ d), c gains the matching terms and 2 R d per input, the velocity bounds and v(t+H) = 0
move by the predicted drift; P, the constraint matrices and |u| <= u_max, |v| <= v_max are
unchanged (hard). With d = 0 this is (7)-(8) exactly.

Separation (``controller.separation``, not in the paper): while a neighbour's assumed positions
come within the activation distance of the robot's own previous plan, (8) gains the keep-out
half-planes (S1)-(S2) of :mod:`agent.separation` against it, n_ij(t)' (r_i(t) - r^_j(t)) + s_j
>= d_min for t = 1..H, with r_i(t) = Ex[t] e + Gam[t] U affine in U as above and an exact L1
penalty on s_j. They couple u_x and u_y, so such a step is solved whole
(:meth:`agent.qp.AxisQP.solve_separated`); a step without a neighbour that close takes the
per-axis path unchanged. The neighbours' positions for it are passed separately from the
cost's (:func:`obstacle_positions`: a stale plan's robot is kept apart from where it stands).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from agent.qp import AxisQP
from agent.reference import Reference
from agent.separation import Separation, held
from contract.config.fleet import FleetConfig
from contract.messages import Plan
from contract.model import RobotModel


class SdmpcResult(NamedTuple):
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
    neighbours: tuple[int, ...] = ()  # kept apart by (S2) in this solve (agent/separation.py)
    slack_m: float = 0.0  # the largest slack of (S2) [m]: 0 when d_min could be kept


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


def obstacle_positions(
    index: int, k: int, plans: dict[int, Plan], positions_now: np.ndarray, horizon: int,
    stale: frozenset[int] | set[int] = frozenset(),
) -> np.ndarray:
    """Positions (N, H+1, 2) robot ``index`` keeps apart from (agent/separation.py).

    As :func:`assumed_positions` for a plan of this step or of the step before (Algorithm 1's
    predecessors and successors); a robot whose newest plan is older, or that is in ``stale``
    (e.g. silent), or that has none, is held at its measured position: a stale plan says
    where a robot would have gone, not where a stalled one stands.
    """
    out = held(positions_now, horizon)
    for j, plan in plans.items():
        if j == index or plan is None or j in stale or not 0 <= k - plan.k <= 1:
            continue
        out[j] = shift_states(plan.states, k - plan.k)[:, 0:2]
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
        h, n = self.horizon, self.n
        self.a, self.b = RobotModel(rc.mass_kg, rc.damping_ns_per_m).discrete(ctrl.ts_s)

        # Prediction x(k) = Phi[k] x0 + Gam[k] U, k = 0..H, U = [u(0); ...; u(H-1)] (time-major).
        phi = np.zeros((h + 1, 4, 4))
        gam = np.zeros((h + 1, 4, 2 * h))
        phi[0] = np.eye(4)
        for k in range(h):
            phi[k + 1] = self.a @ phi[k]
            gam[k + 1] = self.a @ gam[k]
            gam[k + 1][:, 2 * k : 2 * k + 2] += self.b
        self._phi_flat = phi.reshape(-1, 4)  # (4(H+1), 4)
        self._gam_flat = gam.reshape(-1, 2 * h)  # (4(H+1), 2H)
        # The QP's variables and rows in axis-major order: time-major index 2k + axis -> axis H + k.
        self._axis_major = np.arange(2 * h).reshape(h, 2).T.ravel()
        am = self._axis_major
        gam = gam[:, :, am]
        # The drift of a constant force d: Gam[k] (1 ⊗ d), as a map from d (2,).
        drift = gam @ np.tile(np.eye(2), (h, 1))[am]  # (H+1, 4, 2)
        # e = [x0; d] (6,): the step's exogenous data; the free response of x(k) is Ex[k] e.
        ex = np.concatenate([phi, drift], axis=2)  # (H+1, 4, 6)

        # Cost (7) on positions k = 1..H-1: r_i enters every term with a constant factor,
        # ||r_i||^2_W with W = Qc/N^2 + ((1-1/N)^2 + (N-1)/N^2) Qf, plus g_k' r_i (below).
        w = self.q_com / n**2 + ((1 - 1 / n) ** 2 + (n - 1) / n**2) * self.q_form
        w_pos = np.kron(np.eye(h - 1), w)
        gam_pos = gam[1:h, 0:2].reshape(2 * (h - 1), 2 * h)  # rows (k, axis), k = 1..H-1
        r_big = np.kron(np.eye(h), self.r)[np.ix_(am, am)]
        p = 2.0 * (gam_pos.T @ w_pos @ gam_pos + r_big)
        # c = Gam_pos' (2 W (Ex_pos e) + g) + 2 R (1 ⊗ d)
        c_from_g = gam_pos.T  # (2H, 2(H-1)) on g, rows (k, axis)
        c_from_e = 2.0 * gam_pos.T @ w_pos @ ex[1:h, 0:2].reshape(2 * (h - 1), 6)
        c_from_e[:, 4:6] += (np.tile(np.eye(2), (h, 1)) @ (2.0 * self.r))[am]
        # Rate rows: u(k) - u(k-1) in [-Δu_max, Δu_max]; k = 0 against the input applied last.
        diff = np.kron(np.eye(h) - np.eye(h, k=-1), np.eye(2))[np.ix_(am, am)]
        # Velocity rows: |v(k)|_inf <= v_max for k = h..H-1; equalities v(H) = 0.
        self.v_steps = np.arange(max(cfg.v_bound_from, 1), h)
        nv = len(self.v_steps)
        g_vel = gam[self.v_steps, 2:4].transpose(1, 0, 2).reshape(2 * nv, 2 * h)  # rows (axis, k)
        g = np.vstack([diff[:h], g_vel[:nv], diff[h:], g_vel[nv:]])  # x rows, then y rows
        a_eq = gam[h, 2:4]  # (2, 2H)
        self.qp = AxisQP(p, a_eq, g, ctrl.solver, x_l=np.full(2 * h, -self.u_max),
                         x_u=np.full(2 * h, self.u_max))
        # The step's data in one vector: every vector of the QP is affine in it,
        #   data = [S (2(H+1)); r_rc (2(H+1)); O (2(H+1)); x0 (4); d (2); u_prev (2)]
        # with S(k) = sum_{j != i} r^_j(k) the neighbours' assumed positions summed and
        # O(k) = Δ_i(k) - (1/N) sum_j Δ_j(k) (what (7) depends on; both one product per step).
        self._others = np.ones(n)
        self._others[index] = 0.0
        weights = -np.full(n, 1.0 / n)
        weights[index] += 1.0
        self._offset_weights = np.kron(weights[:, None], np.eye(2))  # (2N, 2): O(k) = offsets(k) @ this
        n_k = 2 * (h + 1)
        self._data = np.zeros(3 * n_k + 9)
        self._s, self._com, self._o = (self._data[j * n_k : (j + 1) * n_k] for j in range(3))
        self._o_k = self._o.reshape(h + 1, 2)  # a view
        self._data[-1] = 1.0
        self._tail = self._data[-9:]  # [x0; d; u_prev; 1] = [e; u_prev; 1]
        self._c_map = np.hstack([*self._linear_term_matrices(h, c_from_g), c_from_e,
                                 np.zeros((2 * h, 3))])  # (2H, len(data))
        # [b; h_l; h_u] = M [e; u_prev; 1] (rows of h in the QP's order: x rate, x velocity,
        # y rate, y velocity). b = -Ex[H] e: v(H) = 0 with the free response on the right-hand
        # side. Rate rows k = 0: u(0) - u_prev in [-Δu_max, Δu_max]; velocity rows: the free
        # response v_free(k) = Ex[k] e turns |v(k)| <= v_max into -v_max - v_free <= Gam_v U <=
        # v_max - v_free.
        n_rows = 2 * (h + nv)
        vel_rows = np.r_[h : h + nv, 2 * h + nv : n_rows]
        h_map = np.zeros((n_rows, 9))
        h_map[vel_rows, 0:6] = -ex[self.v_steps, 2:4].transpose(1, 0, 2).reshape(2 * nv, 6)
        h_map[[0, h + nv], [6, 7]] = 1.0
        h_l, h_u = h_map.copy(), h_map
        h_l[:, 8], h_u[:, 8] = -self.du_max, self.du_max
        h_l[vel_rows, 8], h_u[vel_rows, 8] = -self.v_max, self.v_max
        b_map = np.zeros((2, 9))
        b_map[:, 0:6] = -ex[h, 2:4]
        self._bounds_map = np.vstack([b_map, h_l, h_u])  # (2 + 2 n_rows, 9)
        self._no_force = np.zeros(2)
        # The plan's states (H+1, 4) from [e; U]: x(k) = Ex[k] e + Gam[k] U (the prediction of (4)).
        self._state_map = np.concatenate([ex, gam], axis=2).reshape(4 * (h + 1), 6 + 2 * h)
        self._eu = np.zeros(6 + 2 * h)
        self._prev: SdmpcResult | None = None
        # Separation (S1)-(S2): positions r_i(t) = Ex[t] e + Gam[t] U, t = 1..H.
        self.separation = Separation(index, fleet, gam[1:, 0:2]) if ctrl.separation.enabled else None
        self._free_map = np.ascontiguousarray(ex[1:, 0:2])  # (H, 2, 6) on e = [x0; d]

    def _linear_term_matrices(self, h: int, c_from_g: np.ndarray) -> tuple[np.ndarray, ...]:
        """c's maps (2H, 2(H+1)) from S, r_rc and O (flattened (H+1, 2)), through g.

        Gradient g of (7) w.r.t. r_i(k), k = 1..H-1, halved, with S the neighbours' assumed
        positions summed and D the offsets summed (row vectors times 2x2 weights):
            Qc/N (S/N - r_rc) - (1-1/N) Qf (S/N + Δ_i) - (1/N) Qf (S/N - (D - Δ_i))
            = S (Qc/N - Qf)/N - r_rc Qc/N - (Δ_i - D/N) Qf;   g = 2 x that,
        and c = Gam_pos' g + (the x0 and d terms): each map is composed with Gam_pos' here.
        """
        n = self.n
        rows = np.eye(h + 1)[1:h]  # (H-1, H+1): step k of the cost from step k of the horizon
        # row (k, b), column (k', a): [k' = k] m[a, b]
        from_s = np.kron(rows, (2.0 * (self._q_com_n - self.q_form) / n).T)
        from_com = -np.kron(rows, (2.0 * self._q_com_n).T)
        from_o = -np.kron(rows, (2.0 * self.q_form).T)
        return c_from_g @ from_s, c_from_g @ from_com, c_from_g @ from_o

    # -- the step ---------------------------------------------------------------------------
    def step(
        self, x0: np.ndarray, u_prev: np.ndarray, assumed: np.ndarray, reference: Reference,
        disturbance: np.ndarray | None = None, obstacles: np.ndarray | None = None,
        guess: np.ndarray | None = None,
    ) -> SdmpcResult:
        """Solve (8) from state x0 = [q; q'] (4,) with last applied force u_prev (2,).

        ``assumed`` (N, H+1, 2) are the neighbours' assumed positions (row ``index`` unused),
        e.g. from :func:`assumed_positions`. ``disturbance`` (2,) [N] is the estimated
        unmodelled force d of the offset-free option (None: the paper's problem, d = 0).
        ``obstacles`` (N, H+1, 2): the positions to keep apart from with the separation
        constraint (:func:`obstacle_positions`; None: none, the paper's (8)), linearised at
        ``guess`` (H+1, 2), the robot's own previous plan's positions shifted to this step
        (None: the last plan this controller made, shifted by one step, or x0 held). Never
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
        # Every vector of the QP from the step's data: two products with the maps of __init__
        # (and two that sum the neighbours' positions and the offsets).
        qp = self.qp
        np.matmul(self._others, assumed.reshape(self.n, -1), out=self._s)
        self._com[:] = reference.com.reshape(-1)
        np.matmul(reference.offsets.reshape(self.horizon + 1, -1), self._offset_weights, out=self._o_k)
        tail = self._tail
        np.concatenate((x0, self._no_force if d is None else d, u_prev), out=tail[:8])
        np.matmul(self._c_map, self._data, out=qp.c)
        np.matmul(self._bounds_map, tail, out=qp.bounds)
        sep = self.separation if obstacles is not None else None
        rows = None
        if sep is not None:
            guess = self._guess(x0, guess)
            free = self._free_map @ tail[:6]
            rows = sep.rows(guess, obstacles, free)
        eu = self._eu
        eu[:6] = tail[:6]
        states = None  # the plan's states, once made from res.z
        if rows is None:  # the per-axis path: no neighbour within the activation distance
            res = qp.solve()
            if res.ok and sep is not None:  # does the plan it found come close to a neighbour?
                eu[6:] = res.z
                states = (self._state_map @ eu).reshape(self.horizon + 1, 4)
                rows = sep.rows(guess, obstacles, free, states[:, 0:2])
                if rows is not None:
                    states = None  # solved again below, with the half-planes
        near, slack = (), 0.0
        if rows is not None:
            res = qp.solve_separated(rows.g, rows.h, rows.neighbours.size, sep.slack_weight,
                                     max_iter=sep.max_iter)
            near = tuple(int(j) for j in rows.neighbours)
            slack = float(qp.slack.max()) if res.ok else 0.0
        if res.ok:
            u = res.z.reshape(2, self.horizon).T.copy()  # axis-major U -> (H, 2)
            if states is None:
                eu[6:] = res.z
                states = (self._state_map @ eu).reshape(self.horizon + 1, 4)
        else:
            u = shift_inputs(self._prev.inputs) if self._prev is not None else np.zeros((self.horizon, 2))
            states = self.simulate(x0, u, d)
        out = SdmpcResult(u, states, res.status, not res.ok, res.iterations, res.solve_time_us, near, slack)
        self._prev = out
        return out

    def _guess(self, x0: np.ndarray, guess: np.ndarray | None) -> np.ndarray:
        """The linearisation point of (S1), (H+1, 2): ``guess``, else the last plan shifted by one
        step, else x0's position held; row 0 is the measured position."""
        if guess is None:
            guess = shift_states(self._prev.states)[:, 0:2] if self._prev is not None else \
                np.repeat(x0[None, 0:2], self.horizon + 1, axis=0)
        elif guess.shape != (self.horizon + 1, 2):
            raise ValueError(f"guess: expected shape ({self.horizon + 1}, 2), got {guess.shape}")
        guess = np.array(guess, dtype=float)
        guess[0] = x0[0:2]
        return guess

    def simulate(
        self, x0: np.ndarray, inputs: np.ndarray, disturbance: np.ndarray | None = None
    ) -> np.ndarray:
        """States (H+1, 4) of model (4) from x0 under inputs (H, 2) (plus a constant force d (2,))."""
        u = inputs if disturbance is None else inputs + disturbance
        return (self._phi_flat @ x0 + self._gam_flat @ u.ravel()).reshape(self.horizon + 1, 4)
