"""A QP built once and re-solved with new vectors: the one place PIQP is called.

    minimise   1/2 z' P z + c' z
    subject to A z = b,   h_l <= G z <= h_u,   z_l <= z <= z_u

P, A and G are fixed at construction (PIQP's ``setup``); each :meth:`DenseQP.solve` passes
only the vectors that changed (``update``). PIQP prints dimension errors instead of raising,
so every vector is shape-checked here first; it is always called with keywords; its status
is returned as data; after a failed solve the next call runs ``setup`` again.

:class:`DenseQP` uses PIQP's dense solver (small problems with full matrices: IDMPC, central
MPC); :class:`SparseQP` its sparse solver on scipy CSC matrices (SDMPC with the states as
variables: banded dynamics, two-row rate constraints).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import piqp
from scipy import sparse

from contract.config.fleet import SolverConfig


@dataclass(frozen=True)
class QPResult:
    """Outcome of one solve. ``z`` is None unless ``ok``."""

    ok: bool
    status: str
    z: np.ndarray | None
    iterations: int
    solve_time_us: float  # PIQP's own run time (update + solve), not wall clock


class DenseQP:
    """PIQP dense solver with fixed matrices.

    Parameters
    ----------
    p : (n, n) array
        Hessian (only its upper triangle is read by PIQP).
    a : (m_eq, n) array or None
        Equality constraint matrix.
    g : (m_in, n) array or None
        Inequality constraint matrix.
    settings : SolverConfig
        Tolerances and iteration limit.
    x_l, x_u : (n,) arrays, optional
        Box bounds (default: none); they can also be changed per solve.
    """

    def __init__(
        self,
        p: np.ndarray,
        a: np.ndarray | None,
        g: np.ndarray | None,
        settings: SolverConfig,
        *,
        x_l: np.ndarray | None = None,
        x_u: np.ndarray | None = None,
    ) -> None:
        self.n = p.shape[0]
        if p.shape != (self.n, self.n):
            raise ValueError(f"P: expected a square matrix, got shape {p.shape}")
        self.p = self._matrix(p)
        self.a = None if a is None else self._matrix(a)
        self.g = None if g is None else self._matrix(g)
        for name, mat in (("A", self.a), ("G", self.g)):
            if mat is not None and (mat.ndim != 2 or mat.shape[1] != self.n):
                raise ValueError(f"{name}: expected shape (m, {self.n}), got {mat.shape}")
        self.m_eq = 0 if self.a is None else self.a.shape[0]
        self.m_in = 0 if self.g is None else self.g.shape[0]
        self.settings = settings
        self._solver: piqp.DenseSolver | None = None
        self._vectors: dict[str, np.ndarray] = {
            "c": np.zeros(self.n),
            "x_l": np.full(self.n, -np.inf) if x_l is None else np.asarray(x_l, dtype=float),
            "x_u": np.full(self.n, np.inf) if x_u is None else np.asarray(x_u, dtype=float),
        }
        for name in ("x_l", "x_u"):
            if self._vectors[name].shape != (self.n,):
                raise ValueError(f"{name}: expected shape ({self.n},), got {self._vectors[name].shape}")
        if self.m_eq:
            self._vectors["b"] = np.zeros(self.m_eq)
        if self.m_in:
            self._vectors["h_l"] = np.full(self.m_in, -np.inf)
            self._vectors["h_u"] = np.full(self.m_in, np.inf)
        self._sizes = {"c": self.n, "x_l": self.n, "x_u": self.n, "b": self.m_eq,
                       "h_l": self.m_in, "h_u": self.m_in}
        self._shapes = {name: (size,) for name, size in self._sizes.items() if size}  # this QP's vectors

    @staticmethod
    def _matrix(m) -> np.ndarray:
        return np.ascontiguousarray(m, dtype=float)

    @staticmethod
    def _new_solver() -> piqp.DenseSolver:
        return piqp.DenseSolver()

    def _p_upper(self) -> np.ndarray:
        return self.p  # the dense solver reads the upper triangle itself

    def _setup(self) -> piqp.DenseSolver:
        solver = self._new_solver()
        solver.settings.eps_abs = self.settings.eps_abs
        solver.settings.eps_rel = self.settings.eps_rel
        solver.settings.eps_duality_gap_abs = self.settings.eps_gap_abs
        solver.settings.eps_duality_gap_rel = self.settings.eps_gap_rel
        solver.settings.max_iter = self.settings.max_iter
        solver.settings.compute_timings = True
        solver.settings.verbose = False
        v = self._vectors
        solver.setup(
            P=self._p_upper(),
            c=v["c"],
            A=self.a,
            b=v.get("b"),
            G=self.g,
            h_l=v.get("h_l"),
            h_u=v.get("h_u"),
            x_l=v["x_l"],
            x_u=v["x_u"],
        )
        return solver

    def solve(self, **vectors: np.ndarray) -> QPResult:
        """Solve with the given vectors replaced (names: c, b, h_l, h_u, x_l, x_u)."""
        shapes = self._shapes
        for name, value in vectors.items():
            if shapes.get(name) != value.shape:
                raise ValueError(f"{name}: expected shape {shapes.get(name, '(not a vector here)')}, "
                                 f"got {value.shape}")
        self._vectors.update(vectors)
        solver = self._solver
        if solver is None:
            solver = self._solver = self._setup()
        else:
            solver.update(**vectors)
        status = solver.solve()
        result = solver.result
        info = result.info
        ok = status == piqp.PIQP_SOLVED
        z = result.x.copy() if ok else None
        if ok and not math.isfinite(z.sum()):  # a NaN or inf anywhere makes the sum so
            ok, z = False, None
        out = QPResult(ok, status.name, z, int(info.iter), 1e6 * (info.update_time + info.solve_time))
        if not ok:
            self._solver = None  # PIQP's state after a failure is not trusted: set up again
        return out

    def duals(self) -> dict[str, np.ndarray]:
        """Multipliers of the last successful solve (for KKT checks): y, z_l, z_u, z_bl, z_bu."""
        if self._solver is None:
            raise RuntimeError("no successful solve to read multipliers from")
        r = self._solver.result
        return {k: np.array(getattr(r, k)) for k in ("y", "z_l", "z_u", "z_bl", "z_bu")}

    @property
    def vectors(self) -> dict[str, np.ndarray]:
        """The vectors of the last solve (read-only use)."""
        return self._vectors

    @property
    def solution(self) -> np.ndarray:
        """z of the last successful solve (for KKT checks)."""
        if self._solver is None:
            raise RuntimeError("no successful solve to read the solution from")
        return np.array(self._solver.result.x)


class SparseQP(DenseQP):
    """The same on PIQP's sparse solver: P, A and G as scipy sparse matrices (CSC; P's upper
    triangle is read), for problems whose matrices are mostly zeros."""

    @staticmethod
    def _matrix(m) -> sparse.csc_matrix:
        return sparse.csc_matrix(m, dtype=float)

    @staticmethod
    def _new_solver() -> piqp.SparseSolver:
        solver = piqp.SparseSolver()
        # Condensing both constraint kinds into the KKT system: the fastest of PIQP's sparse
        # KKT solvers on SDMPC's problem (315 vs 347-362 us at H = 20; its multistage solver 4x slower).
        solver.settings.kkt_solver = piqp.KKTSolver.sparse_ldlt_cond
        return solver

    def _p_upper(self) -> sparse.csc_matrix:
        return sparse.triu(self.p, format="csc")
