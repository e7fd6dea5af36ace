"""Robot-robot separation in the local problems: linearised keep-out half-planes.

The paper's local problems, SDMPC (8) and IDMPC (24), have no constraint between robots: the
formation offsets keep them apart only in formation, and robots that start scattered cross
each other's paths (formation_acquisition). Here robot i keeps every neighbour j whose
predicted positions come within ``activation_m`` of its own over the horizon outside a disc of
radius d_min = diameter + margin, through one half-plane per horizon step,

    n_ij(t)' (p_i(t) - p_j(t)) >= d_min + γ t T_s,      t = 1..H,               (S1)
    n_ij(t) = R(θ) (p̄_i(t) - p_j(t)) / ||p̄_i(t) - p_j(t)||,

with p̄_i the robot's own previous plan (shifted) or iterate — the linearisation point — and
p_j(t) the neighbour's positions as the scheme has them (SDMPC: the predecessors' new plans, the
successors' shifted previous plans; IDMPC: the other robots' iterates; the central MPC: the
shifted previous solution, both p_i and p_j decided), or its measured position held over the
horizon when its plan is stale or silent. For a unit n, n'(p_i - p_j) <= ||p_i - p_j||, so (S1)
implies ||p_i(t) - p_j(t)|| >= d_min: the half-plane lies inside the complement of the disc, and
for fixed p_j it is linear in robot i's inputs — the local problem stays a QP.

γ (``tighten_m_s``) asks for more room the further ahead a step lies: the others' plans that
the half-planes are built from change from step to step (each robot replans), and a plan that
meets d_min exactly at its closest approach ten steps ahead has no room left for that; with
γ the requirement relaxes to d_min as the approach comes near (the usual tightening of robust
MPC). In a four-robot swap through the centre this took SDMPC's smallest true gap from 0.401 m
to 0.435 m (d_min 0.42 m), γ = 0.05 m/s.

R(θ) turns every normal counter-clockwise by ``turn_rad``. Turned normals are still unit
vectors (so (S1) still implies the separation), and n_ji = -n_ij still holds when both robots
linearise at the same pair of trajectories (R(θ)(-v) = -R(θ)v). What it changes: two robots
on a head-on course feel a half-plane tilted to the same side, and both give way to their
right; with θ = 0 a symmetric swap is a saddle at which both stop face to face.

Hard or soft. A hard (S1) can make the QP infeasible: robots already closer than d_min (after
a restart, a push, or a neighbour held at its measured position), or too fast to stop in time
under |Δu| <= Δu_max before the terminal v(t+H) = 0. The solver's fallback (the shifted
previous plan) then drives on with no regard to the neighbour. So (S1) is softened by one
slack s_j >= 0 per neighbour with an exact L1 penalty (Kerrigan and Maciejowski 2000),

    min  J(z) + ρ sum_j s_j   s.t. (the scheme's constraints),
         n_ij(t)' (p_i(t) - p_j(t)) + s_j >= d_min,   s_j >= 0,                 (S2)

which is always feasible (s_j large), and has the hard problem's solution whenever that is
feasible and ρ exceeds the hard problem's multipliers ρ > sum_t λ_jt (the penalty is exact):
KKT of the hard problem with s = 0 and the slacks' multipliers ρ - sum_t λ_jt >= 0 are KKT of
(S2). When the hard problem is infeasible, s_j is the smallest violation that can be had,
max_t (d_min - n'(p_i - p_j)): the plan gets as far from j as the limits allow.

What a Jacobi round of IDMPC keeps: with both robots linearised at the iterates (p_i^n, p_j^n),
n_ji = -n_ij, and u^{n+1} = u*/N + (1 - 1/N) u^n, the difference of the combined positions is
(1/N)(p_i* - p_j^n) + (1/N)(p_i^n - p_j*) + (1 - 2/N)(p_i^n - p_j^n), each term >= d_min along
n_ij when the hard rows hold and the iterates were apart: the combination is apart too
(N >= 2). SDMPC's sequence keeps each pair apart by construction: the later robot in the order
solves against the earlier one's new plan.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from contract.config.fleet import FleetConfig


class SeparationRows(NamedTuple):
    """The rows of (S2) for the active neighbours: ``g`` z + s_j >= ``h`` (one row per step).

    g (mH, n); h (mH,), rows neighbour-major (neighbour, t = 1..H); ``neighbours`` (m,) their
    robot indices, in the order of the rows.
    """

    g: np.ndarray
    h: np.ndarray
    neighbours: np.ndarray


class Separation:
    """Robot ``index``'s half-planes (S1) for a problem whose positions are affine in its
    decision vector z: p_i(t) = f(t) + L[t] z, t = 1..H.

    Parameters
    ----------
    index : int
        This robot's index in the fleet.
    fleet : FleetConfig
        d_min (robot.diameter_m + controller.separation.margin_m), the activation distance and
        the turn of the normals.
    position_map : (H, 2, n) array
        L: the positions' linear map from z (built once by the controller).
    """

    def __init__(self, index: int, fleet: FleetConfig, position_map: np.ndarray) -> None:
        cfg = fleet.controller.separation
        self.index, self.n_robots = index, fleet.n
        self.d_min_m, self.activation_m = fleet.separation_m, cfg.activation_m
        self.slack_weight, self.max_iter = cfg.slack_weight, cfg.max_iter
        self._turn_t = turn_matrix(cfg.turn_rad)
        self.position_map = np.ascontiguousarray(position_map, dtype=float)
        self.horizon = self.position_map.shape[0]
        if self.position_map.ndim != 3 or self.position_map.shape[1] != 2:
            raise ValueError(f"position_map: expected shape (H, 2, n), got {self.position_map.shape}")
        self._activation_sq = self.activation_m**2
        # d_min(t) = d_min + γ t T_s: more room the further ahead (see the module docstring)
        self._d_t = self.d_min_m + cfg.tighten_m_s * fleet.controller.ts_s * np.arange(1, self.horizon + 1)

    def active(self, guess: np.ndarray, others: np.ndarray) -> np.ndarray:
        """The neighbours (indices) whose positions ``others`` (N, H+1, 2) come within the
        activation distance of ``guess`` (H+1, 2) at some step t = 0..H."""
        return np.flatnonzero(self._close(guess, others))

    def _close(self, traj: np.ndarray, others: np.ndarray) -> np.ndarray:
        """(N,) bool: robot j's positions come within the activation distance of ``traj``
        (this robot's own row False). Plain ufuncs: this runs at every step of every robot."""
        d = others - traj
        d *= d
        close = (d[..., 0] + d[..., 1]).min(axis=1) < self._activation_sq
        close[self.index] = False
        return close

    def rows(self, guess: np.ndarray, others: np.ndarray, free: np.ndarray,
             plan: np.ndarray | None = None) -> SeparationRows | None:
        """(S1)'s rows for the active neighbours, or None if there is none.

        guess (H+1, 2): the linearisation point p̄_i(t), t = 0..H (row 0: the measured position);
        others (N, H+1, 2): p_j(t) (row ``index`` unused); free (H, 2): f(t), t = 1..H. ``plan``
        (H+1, 2), optional: a plan found without the constraint; a neighbour it comes close to
        is active too (a robot that starts to move towards another: the previous plan, standing
        still, is far from everyone), still linearised at ``guess``.
        """
        h = self.horizon
        if guess.shape != (h + 1, 2) or others.shape != (self.n_robots, h + 1, 2) or free.shape != (h, 2):
            raise ValueError(f"separation: expected guess ({h + 1}, 2), others ({self.n_robots}, {h + 1}, "
                             f"2), free ({h}, 2); got {guess.shape}, {others.shape}, {free.shape}")
        close = self._close(guess, others)
        if plan is not None:
            close |= self._close(plan, others)
        if not close.any():
            return None
        near = np.flatnonzero(close)
        p_j = others[near, 1:]  # (m, H, 2)
        normals = self.normals(guess, others, near)  # (m, H, 2)
        # n' (f + L z - p_j) >= d_min  <=>  (n' L) z >= d_min - n' (f - p_j)
        g = np.einsum("mtc,tcz->mtz", normals, self.position_map).reshape(near.size * h, -1)
        rhs = (self._d_t[None] - np.einsum("mtc,mtc->mt", normals, free[None] - p_j)).reshape(-1)
        return SeparationRows(g, rhs, near)

    def normals(self, guess: np.ndarray, others: np.ndarray, near: np.ndarray) -> np.ndarray:
        """n_ij(t), t = 1..H, for the neighbours ``near``, (m, H, 2) (:func:`half_plane_normals`)."""
        tie = np.where((self.index > near)[:, None], 1.0, -1.0) * np.array([1.0, 0.0])
        return half_plane_normals(guess[None, 1:] - others[near, 1:], guess[0][None] - others[near, 0], tie,
                                  self._turn_t)


def turn_matrix(turn_rad: float) -> np.ndarray:
    """R(θ)' (2, 2): row vectors times it are turned counter-clockwise by θ."""
    c, s = np.cos(turn_rad), np.sin(turn_rad)
    return np.array([[c, s], [-s, c]])


def half_plane_normals(diff: np.ndarray, now: np.ndarray, tie: np.ndarray, turn_t: np.ndarray) -> np.ndarray:
    """Unit normals (m, H, 2) of (S1): ``diff`` (m, H, 2) = p̄_i(t) - p_j(t) normalised and
    turned by ``turn_t`` (:func:`turn_matrix`). Where p̄_i(t) and p_j(t) coincide (closer than
    1 µm) the direction of ``now`` (m, 2), the measured p_i - p_j, is taken; where that is zero
    too, ``tie`` (m, 2), a fixed unit vector that the two robots of a pair take with opposite
    signs, so that n_ji = -n_ij still holds."""
    now_len = np.linalg.norm(now, axis=1, keepdims=True)
    now = np.where(now_len > 1e-6, now / np.maximum(now_len, 1e-300), tie)
    length = np.linalg.norm(diff, axis=2, keepdims=True)
    unit = np.where(length > 1e-6, diff / np.maximum(length, 1e-300), now[:, None, :])
    return unit @ turn_t


def held(positions: np.ndarray, horizon: int) -> np.ndarray:
    """Positions (N, 2) held over the horizon, (N, H+1, 2)."""
    return np.repeat(np.asarray(positions, dtype=float)[:, None, :], horizon + 1, axis=1)
