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

Separation (``controller.separation``, not in the paper): in every round, each other robot j
whose predicted positions under its iterate u^n_j come within the activation distance of robot
i's under u^n_i adds the keep-out half-planes (S1)-(S2) of :mod:`agent.separation`, linearised
at the two iterates, n_ij(t)' (p_i(t) - p_j(t)) + s_j >= d_min, with
p_i(t) = p_i(t0) + T_s (t ū_i(t-1) + sum_{l<t} (t - l) Δū_i(l)) affine in robot i's Δū; a
robot whose iterates are stale (none since step t-1) is kept apart from its measured position.
Such a round is solved whole (the rows couple the axes), and the 1/N convex combination keeps
the pair apart (agent/separation.py). The central MPC takes the same half-planes for every
close pair, both robots decided, linearised at its shifted previous solution.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from agent.disturbance import VelocityOffsetObserver
from agent.formation_model import FormationModel, shift_sequence
from agent.qp import AxisQP, DenseQP, SlackRowsQP
from agent.reference import Reference
from agent.separation import Separation, SeparationRows, half_plane_normals, turn_matrix
from contract.config.fleet import FleetConfig
from contract.messages import Iterate


class RoundResult(NamedTuple):
    iterate: Iterate
    status: str
    fallback: bool  # the solve failed; the previous iterate is kept
    iterations: int
    solve_time_us: float
    neighbours: tuple[int, ...] = ()  # kept apart by (S2) in this round (agent/separation.py)
    slack_m: float = 0.0  # the largest slack of (S2) [m]: 0 when d_min could be kept


def velocity_lag_s(fleet: FleetConfig) -> float:
    """τ [s]: the time constant of the robots' velocity loop, M / (k_p + D) of the PI loop that
    follows IDMPC's commanded velocities (controller.pi) on model (1) (0.29 s: 20 kg, 60 + 10 N s/m)."""
    rc = fleet.robot
    return rc.mass_kg / (fleet.controller.pi.kp_ns_per_m + rc.damping_ns_per_m)


def lagged_position_maps(horizon: int, ts_s: float,
                         lag_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions p(t), t = 0..H, of a robot whose velocity follows the commanded ū with a
    first-order lag τ (its velocity loop): per period l, v(l+1) = ū(l) + a (v(l) - ū(l)) with
    a = exp(-T_s/τ), and the period's mean velocity ū(l) + κ (v(l) - ū(l)), κ = τ/T_s (1 - a):

        p(t) = p(t0) + W_v(t) v(t0) + W_c(t) ū(t-1) + W_d(t) Δū,     ū(l) = ū(t-1) + sum_{m<=l} Δū(m)

    Returns W_v (H+1,), W_c (H+1,) and W_d (H+1, H) (per axis; the axes alike). τ -> 0 gives the
    single integrator of (12). Used by the separation rows: a plan kept apart only in the
    single-integrator prediction is overrun by the robot's lag when it brakes (measured: 2-3 cm
    per period behind the prediction while braking from 0.45 m/s)."""
    a = np.exp(-ts_s / lag_s) if lag_s > 0 else 0.0
    kappa = lag_s / ts_s * (1.0 - a) if lag_s > 0 else 0.0
    h = horizon
    # coefficients of [v(t0), ū(0..H-1)] in the velocity at the start of period l, and in the positions
    v_start = np.zeros(h + 1)
    v_start[0] = 1.0
    pos = np.zeros((h + 1, h + 1))
    for l in range(h):
        u_l = np.zeros(h + 1)
        u_l[1 + l] = 1.0
        mean = u_l + kappa * (v_start - u_l)
        pos[l + 1] = pos[l] + ts_s * mean
        v_start = u_l + a * (v_start - u_l)
    w_v = pos[:, 0]
    w_u = pos[:, 1:]  # (H+1, H) on ū(0..H-1)
    return w_v, w_u.sum(axis=1), w_u @ np.tril(np.ones((h, h)))


def position_map(horizon: int, ts_s: float, lag_s: float = 0.0) -> np.ndarray:
    """(H, 2, 2H): the part of p(t), t = 1..H, linear in Δū(t0..t0+H-1), time-major columns
    (l, axis) (:func:`lagged_position_maps`; lag 0: T_s (t - l) for l < t, the single integrator)."""
    w_d = lagged_position_maps(horizon, ts_s, lag_s)[2][1:]  # (H, H)
    return np.kron(w_d, np.eye(2)).reshape(horizon, 2, 2 * horizon)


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
        # Separation (S1)-(S2): robot i's positions from its Δū (axis-major, as the QP's variables).
        self.ts_s = fleet.controller.ts_s
        lag = velocity_lag_s(fleet)
        self._w_v, self._w_c, self._w_d = lagged_position_maps(h, self.ts_s, lag)
        self.separation = Separation(index, fleet, position_map(h, self.ts_s, lag)[:, :, am]) \
            if fleet.controller.separation.enabled else None
        self._velocities: np.ndarray | None = None  # the measured ones of this step (N, 2) [m/s]
        self._round_prediction: tuple[np.ndarray, np.ndarray] | None = None
        # While kept apart, the plan must be one the robot can follow: its velocity changes at
        # most by what u_max accelerates it in a period (0.1 m/s at 10 N, 20 kg, 0.2 s). Without
        # it a binding half-plane stops a plan at once, and the velocity loop overshoots by the
        # braking distance (measured: 0.3-0.4 m at 0.45 m/s in a four-robot swap).
        self.du_max = 0.5 * fleet.robot.u_max_n / fleet.robot.mass_kg * self.ts_s
        self._brake_a = 0.5 * fleet.robot.u_max_n / fleet.robot.mass_kg  # [m/s^2] (S3)
        self._heard: dict[int, int] = {}  # the newest step of an iterate received, by robot
        self._held: set[int] | None = None  # this step's neighbours held at their measured position

    def reset(self, v_prev: np.ndarray) -> None:
        """Initial feasible sequences of Algorithm 2 for robots moving at v_prev (N, 2):
        every robot stops in the first step (Δū(t) = -ū(t-1)), which meets (24)."""
        self.v_prev = np.array(v_prev, dtype=float).reshape(self.n, 2)
        self.u[:] = 0.0
        self.u[:, 0] = -self.v_prev
        self.k = None

    def begin_step(self, k: int, positions: np.ndarray, reference: Reference,
                   stale: Collection[int] | None = None, velocities: np.ndarray | None = None) -> None:
        """Start step k from measured positions (N, 2): shift everyone's sequences (step 3).

        ``stale``: with the separation constraint (``controller.separation.enabled``), the
        neighbours to keep apart from at their measured positions (silent ones), besides those
        with no iterate since step k-1; None: no separation constraint this step (the paper's
        (24), as the tests that compare with the central MPC solve it). ``velocities`` (N, 2)
        [m/s]: the measured ones, from which the separation rows predict the robots' lag behind
        the commanded ū (None: no lag, the robots at ū(t-1))."""
        positions = np.asarray(positions, dtype=float)
        if positions.shape != (self.n, 2):
            raise ValueError(f"positions: expected shape ({self.n}, 2), got {positions.shape}")
        if self.k is not None:
            for j in range(self.n):
                self.u[j], applied = shift_sequence(self.u[j])
                self.v_prev[j] += applied
        self.k, self.round = k, 0
        self._positions, self._reference = positions, reference
        self._held = None
        self._velocities = None if velocities is None else \
            np.asarray(velocities, dtype=float).reshape(self.n, 2)
        if stale is not None and self.separation is not None:
            self._held = {j for j in range(self.n) if j != self.index and self._heard.get(j, -2) < k - 1}
            self._held.update(stale)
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
        self._heard[j] = it.k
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
        self._round_prediction = None
        rows = None if self._held is None else self._separation_rows()
        if rows is None:  # the per-axis path: no neighbour within the activation distance
            res = qp.solve()
            if res.ok and self._held is not None:  # does the plan it found come close to a neighbour?
                rows = self._separation_rows(res.z)
        near, slack = (), 0.0
        if rows is not None:
            res = qp.solve_separated(rows.g, rows.h, rows.neighbours.size, self.separation.slack_weight,
                                     self.du_max, self.separation.max_iter)
            near = tuple(int(j) for j in rows.neighbours)
            slack = float(qp.slack.max()) if res.ok else 0.0
        if res.ok:  # the convex combination (in place), the solution from axis-major to (H, 2)
            own = self.u[i]
            own *= 1.0 - 1.0 / self.n
            own += res.z.reshape(2, self.horizon).T * (1.0 / self.n)
        self.round += 1
        it = Iterate(i, self.k, self.round, self.u[i].copy(), self.v_prev[i].copy())
        return RoundResult(it, res.status, not res.ok, res.iterations, res.solve_time_us, near, slack)

    def predicted_positions(self) -> np.ndarray:
        """Everyone's positions (N, H+1, 2) under the current iterates (the prediction of (24):
        ū = ū(t-1) + cumsum Δū, plus δ with the offset-free option), from the measured ones."""
        drift = self.v_prev if self.offset is None else self.v_prev + self.offset
        v = drift[:, None, :] + np.cumsum(self.u, axis=1)  # (N, H, 2)
        steps = np.concatenate([np.zeros((self.n, 1, 2)), np.cumsum(v, axis=1) * self.ts_s], axis=1)
        return self._positions[:, None, :] + steps

    def lagged_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Everyone's positions (N, H+1, 2) under the current iterates with the velocity loop's
        lag (:func:`lagged_position_maps`, from the measured velocities; the commanded ones
        where none are given), and the part of them that does not depend on the Δū (N, H+1, 2)."""
        drift = self.v_prev if self.offset is None else self.v_prev + self.offset
        v0 = drift if self._velocities is None else self._velocities
        free = (self._positions[:, None, :] + self._w_v[None, :, None] * v0[:, None, :]
                + self._w_c[None, :, None] * drift[:, None, :])
        return free + self._w_d @ self.u, free  # (H+1, H) @ (N, H, 2)

    def _separation_rows(self, z: np.ndarray | None = None):
        """(S1)'s rows of this round, linearised at everyone's current iterate; neighbours in
        ``_held`` are held at their measured positions. ``z``: a solution found without the
        constraint (axis-major Δū_i), whose plan activates the neighbours it comes close to."""
        i = self.index
        if z is None or self._round_prediction is None:  # once per round: the iterates change after it
            pred, free_all = self.lagged_positions()
            for j in self._held:
                pred[j] = self._positions[j]
            self._round_prediction = pred, free_all[i, 1:]
        pred, free = self._round_prediction  # free (H, 2): the part of p_i(t) not depending on Δū_i
        plan = None
        if z is not None:
            plan = np.vstack([self._positions[i][None], free + self.separation.position_map @ z])
        rows = self.separation.rows(pred[i], pred, free, plan)
        return None if rows is None else self._brake_safe(rows)

    def _brake_safe(self, rows):
        """Add to each active neighbour's rows one on the velocity commanded now (S3): its
        component towards the neighbour at most what braking at a = u_max / (2M) stops within
        half the room left, -n0' ū_i(t) <= sqrt(a (d0 - d_min)), n0 and d0 from the measured
        positions. A hold (a stalled neighbour, the operator) stops the MPC and brakes every
        robot straight along its path: the half-planes' later swerve never comes, and two
        robots on crossing courses met while braking (fault matrix, the stall); with (S3) each
        robot alone can brake before d_min whatever the other does along the line."""
        i, h = self.index, self.horizon
        m = rows.neighbours.size
        diff = self._positions[i][None] - self._positions[rows.neighbours]  # (m, 2)
        d0 = np.linalg.norm(diff, axis=1)
        n0 = diff / np.maximum(d0, 1e-9)[:, None]
        allowed = np.sqrt(self._brake_a * np.maximum(d0 - self.separation.d_min_m, 0.0))
        extra = np.zeros((m, 1, rows.g.shape[1]))
        extra[:, 0, 0], extra[:, 0, h] = n0[:, 0], n0[:, 1]  # Δū_i(t) in axis-major order: x at 0, y at H
        rhs = -allowed - n0 @ self.v_prev[i]  # n0' Δū(t) >= -allowed - n0' ū(t-1)
        g = np.concatenate([rows.g.reshape(m, h, -1), extra], axis=1).reshape(m * (h + 1), -1)
        hh = np.concatenate([rows.h.reshape(m, h), rhs[:, None]], axis=1).reshape(-1)
        return SeparationRows(g, hh, rows.neighbours)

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
    """The centralized MPC: minimise (23) over all robots' Δū with all constraints of (24).

    With ``separate`` (the agents' default when ``controller.separation.enabled``), every pair
    whose predicted positions under the shifted previous solution come within the activation
    distance gets the half-planes (S1)-(S2) of :mod:`agent.separation`, both robots decided,
    n_ij(t)' (p_i(t) - p_j(t)) + s_ij >= d_min: the same constraint the distributed schemes
    impose, so that the comparisons stay like for like."""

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
        self.ts_s = fleet.controller.ts_s
        self._solver_cfg = fleet.controller.solver
        sep = fleet.controller.separation
        self.d_min_m, self.activation_m = fleet.separation_m, sep.activation_m
        self.slack_weight, self.separation_max_iter = sep.slack_weight, sep.max_iter
        self._turn_t = turn_matrix(sep.turn_rad)
        lag = velocity_lag_s(fleet)  # the robots' velocity loop, as in IdmpcController
        self._pos_map = position_map(self.horizon, self.ts_s, lag)  # (H, 2, 2H) per robot, time-major
        self._w_v, self._w_c, self._w_d = lagged_position_maps(self.horizon, self.ts_s, lag)
        self._d_t = fleet.separation_m + sep.tighten_m_s * self.ts_s * np.arange(1, self.horizon + 1)
        self.du_max = 0.5 * fleet.robot.u_max_n / fleet.robot.mass_kg * self.ts_s
        self._brake_a = 0.5 * fleet.robot.u_max_n / fleet.robot.mass_kg  # [m/s^2] (S3)  # as IdmpcController
        self._separated: dict[int, SlackRowsQP] = {}  # by number of close pairs
        self.pairs: tuple[tuple[int, int], ...] = ()  # kept apart in the last step
        self.slack_m = 0.0

    def step(self, positions: np.ndarray, reference: Reference, separate: bool = False,
             velocities: np.ndarray | None = None) -> CentralResult:
        """One step from measured positions (N, 2); ``separate``: with the separation
        constraint for close pairs (none of them close: the same problem as without), predicted
        with the velocity loop's lag from the measured ``velocities`` (N, 2) (None: none)."""
        positions = np.asarray(positions, dtype=float)
        if positions.shape != (self.n, 2):
            raise ValueError(f"positions: expected shape ({self.n}, 2), got {positions.shape}")
        if self._started:
            for j in range(self.n):
                self.u[j], applied = shift_sequence(self.u[j])
                self.v_prev[j] += applied
        self._started = True
        vp = self.v_prev
        c = self.model.linear_term(positions, vp, reference)
        b = -vp.ravel()
        h_l = np.repeat(-self.v_max - vp, self.horizon - 1, axis=0).ravel()
        h_u = np.repeat(self.v_max - vp, self.horizon - 1, axis=0).ravel()
        v0 = self.v_prev if velocities is None else np.asarray(velocities, dtype=float).reshape(self.n, 2)
        rows = self._separation_rows(positions, v0) if separate else None
        self.pairs, self.slack_m = (), 0.0
        if rows is None:
            res = self.qp.solve(c=c, b=b, h_l=h_l, h_u=h_u)
            if res.ok and separate:  # does the solution it found bring a pair close?
                rows = self._separation_rows(positions, v0, res.z.reshape(self.n, self.horizon, 2))
        if rows is not None:
            g_rows, h_rows, pairs = rows
            qp = self._separated.get(len(pairs))
            if qp is None:
                q = self.qp
                qp = self._separated[len(pairs)] = SlackRowsQP(
                    q.p, q.a, q.g, self._solver_cfg, np.full(q.n, -self.du_max), np.full(q.n, self.du_max),
                    rows=g_rows.shape[0], groups=len(pairs), weight=self.slack_weight,
                    max_iter=self.separation_max_iter)
            res = qp.solve(c, np.concatenate([b, h_l, h_u]), g_rows, h_rows)
            self.pairs = pairs
            self.slack_m = float(qp.slack.max()) if res.ok else 0.0
        if res.ok:
            self.u = res.z.reshape(self.n, self.horizon, 2)
        velocities = self.v_prev + self.u[:, 0]
        return CentralResult(
            velocities, self.u.copy(), res.status, not res.ok, res.iterations, res.solve_time_us
        )

    def _separation_rows(self, positions: np.ndarray, v0: np.ndarray, plan: np.ndarray | None = None):
        """(S1)'s rows for every close pair i < j, linearised at the shifted previous solution:
        (g (pH, 2NH), h (pH,), pairs), or None if no pair is close. ``plan`` (N, H, 2): a
        solution found without the constraint; pairs it brings close are close too."""
        h, n = self.horizon, self.n
        free = (positions[:, None, :] + self._w_v[None, :, None] * v0[:, None, :]
                + self._w_c[None, :, None] * self.v_prev[:, None, :])  # (N, H+1, 2)
        pred = free + np.einsum("tl,jlc->jtc", self._w_d, self.u)  # (N, H+1, 2), with the lag
        i_idx, j_idx = np.triu_indices(n, 1)
        d = pred[i_idx] - pred[j_idx]
        close = np.einsum("ptc,ptc->pt", d, d).min(axis=1) < self.activation_m**2
        if plan is not None:
            d_plan = (free + np.einsum("tl,jlc->jtc", self._w_d, plan))
            d_plan = d_plan[i_idx] - d_plan[j_idx]
            close |= np.einsum("ptc,ptc->pt", d_plan, d_plan).min(axis=1) < self.activation_m**2
        if not close.any():
            return None
        i_idx, j_idx = i_idx[close], j_idx[close]
        tie = np.tile([1.0, 0.0], (i_idx.size, 1))  # one row per pair: any fixed direction
        normals = half_plane_normals(d[close][:, 1:], d[close][:, 0], tie, self._turn_t)  # (p, H, 2)
        free = free[:, 1:]  # (N, H, 2)
        rows = np.einsum("ptc,tcz->ptz", normals, self._pos_map)  # (p, H, 2H)
        g = np.zeros((i_idx.size, h, n * 2 * h))
        for p, (i, j) in enumerate(zip(i_idx, j_idx, strict=True)):
            g[p, :, 2 * h * i : 2 * h * (i + 1)] = rows[p]
            g[p, :, 2 * h * j : 2 * h * (j + 1)] = -rows[p]
        rhs = self._d_t[None] - np.einsum("ptc,ptc->pt", normals, free[i_idx] - free[j_idx])
        pairs = tuple((int(i), int(j)) for i, j in zip(i_idx, j_idx, strict=True))
        return g.reshape(i_idx.size * h, -1), rhs.reshape(-1), pairs
