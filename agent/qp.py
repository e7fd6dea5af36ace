"""A QP built once and re-solved with new vectors: the one place PIQP is called.

    minimise   1/2 z' P z + c' z
    subject to A z = b,   h_l <= G z <= h_u,   z_l <= z <= z_u

P, A and G are fixed at construction (PIQP's ``setup``); each :meth:`DenseQP.solve` passes
only the vectors that changed (``update``). PIQP prints dimension errors instead of raising,
so every vector is shape-checked here first; it is always called with keywords; its status
is returned as data; after a failed solve the next call runs ``setup`` again.

:class:`DenseQP` uses PIQP's dense solver (small problems with full matrices: the central MPC).
:class:`AxisQP` is a robot's local problem whose variables and constraints come per axis
(SDMPC, IDMPC): when no matrix couples the x and the y half — diagonal weights, box limits —
it is two independent problems of half the size, each on its own dense solver; otherwise one.
:class:`SlackRowsQP` is a QP plus rows that change at every solve, each group softened by one
slack with an exact L1 penalty: the separation constraints (agent/separation.py), which couple
the axes, so that while they are active the problem is solved whole.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import piqp

from contract.config.fleet import SolverConfig


class QPResult(NamedTuple):
    """Outcome of one solve. ``z`` is None unless ``ok``. (A named tuple: it is made at every
    solve, and a frozen dataclass costs several times as much to construct.)"""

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
        solver.settings.preconditioner_iter = self.settings.preconditioner_iter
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


class AxisQP:
    """A QP with its variables and rows in axis-major order, split per axis where it can be.

    The variables are z = [z_x; z_y] (n/2 of each), and so are the rows of A and G and the
    vectors b, h_l, h_u. If P, A and G have no entry linking the x half to the y half (checked
    here, exactly), the problem is two independent QPs,

        min 1/2 z_x' P_xx z_x + c_x' z_x  s.t. A_xx z_x = b_x, h_l,x <= G_xx z_x <= h_u,x, ...

    and the same in y, each on its own PIQP dense solver (half the size; the robot's limits
    are per axis, |u|_inf <= u_max). Otherwise it is one dense problem of the whole.

    The vectors c, b, h_l, h_u are this object's own arrays, written in place by the caller
    before :meth:`solve` (their shapes are therefore fixed; b, h_l, h_u are consecutive views
    of ``bounds``); each solver is handed views of their halves, so a step copies nothing on
    the way in. Everything else is as in :class:`DenseQP`: set up on the first solve and again
    after a failure, keywords always, status as data.

    Parameters
    ----------
    p : (n, n) array
        Hessian, n even.
    a : (m_eq, n) array
        Equality constraint matrix, m_eq even.
    g : (m_in, n) array
        Inequality constraint matrix, m_in even.
    settings : SolverConfig
        Tolerances and iteration limit.
    x_l, x_u : (n,) arrays, optional
        Box bounds (default: none), fixed.
    """

    def __init__(
        self,
        p: np.ndarray,
        a: np.ndarray,
        g: np.ndarray,
        settings: SolverConfig,
        *,
        x_l: np.ndarray | None = None,
        x_u: np.ndarray | None = None,
    ) -> None:
        self.p, self.a, self.g = (np.ascontiguousarray(m, dtype=float) for m in (p, a, g))
        n, m_eq, m_in = self.n, self.m_eq, self.m_in = self.p.shape[0], self.a.shape[0], self.g.shape[0]
        for name, mat, rows in (("P", self.p, n), ("A", self.a, m_eq), ("G", self.g, m_in)):
            if mat.ndim != 2 or mat.shape[0] != rows or mat.shape[1] != n or rows % 2 or n % 2 or not rows:
                raise ValueError(f"{name}: expected an even, nonzero number of rows and {n} columns "
                                 f"(n even), got shape {mat.shape}")
        self.settings = settings
        self.c = np.zeros(n)
        # b, h_l, h_u: views of one array, so that a caller can write all three in one product
        self.bounds = np.concatenate([np.zeros(m_eq), np.full(m_in, -np.inf), np.full(m_in, np.inf)])
        self.b, self.h_l, self.h_u = np.split(self.bounds, [m_eq, m_eq + m_in])
        self.x_l = np.full(n, -np.inf) if x_l is None else np.array(x_l, dtype=float)
        self.x_u = np.full(n, np.inf) if x_u is None else np.array(x_u, dtype=float)
        for name, vec in (("x_l", self.x_l), ("x_u", self.x_u)):
            if vec.shape != (n,):
                raise ValueError(f"{name}: expected shape ({n},), got {vec.shape}")
        self.split = not any(_couples(m, rows // 2, n // 2)
                             for m, rows in ((self.p, n), (self.a, m_eq), (self.g, m_in)))
        halves = (0, 1) if self.split else (None,)
        # Per part: (variables, equality rows, inequality rows) as slices of the whole.
        self._parts = tuple(
            tuple(slice(None) if j is None else slice(j * size // 2, (j + 1) * size // 2)
                  for size in (n, m_eq, m_in))
            for j in halves)
        self._vectors = tuple({"c": self.c[v], "b": self.b[e], "h_l": self.h_l[i], "h_u": self.h_u[i]}
                              for v, e, i in self._parts)
        self._solvers: list[piqp.DenseSolver | None] = [None] * len(self._parts)
        self._separated: dict[int, SlackRowsQP] = {}  # by number of slack groups
        self.slack: np.ndarray | None = None  # the slacks of the last separated solve

    def _setup(self, part: int) -> piqp.DenseSolver:
        v, e, i = self._parts[part]
        solver = piqp.DenseSolver()
        st, cfg = solver.settings, self.settings
        st.eps_abs, st.eps_rel = cfg.eps_abs, cfg.eps_rel
        st.eps_duality_gap_abs, st.eps_duality_gap_rel = cfg.eps_gap_abs, cfg.eps_gap_rel
        st.max_iter, st.compute_timings, st.verbose = cfg.max_iter, True, False
        st.preconditioner_iter = cfg.preconditioner_iter
        solver.setup(P=np.ascontiguousarray(self.p[v, v]), A=np.ascontiguousarray(self.a[e, v]),
                     G=np.ascontiguousarray(self.g[i, v]), x_l=self.x_l[v], x_u=self.x_u[v],
                     **self._vectors[part])
        return solver

    def solve(self) -> QPResult:
        """Solve with the current c, b, h_l, h_u. ``z`` of the result is a new (n,) array;
        iterations and PIQP's time are summed over the parts; the status is the first failed
        part's (or PIQP_SOLVED)."""
        iterations, time_us, failed, xs = 0, 0.0, None, []
        for part, solver in enumerate(self._solvers):
            if solver is None:
                solver = self._solvers[part] = self._setup(part)
            else:
                solver.update(**self._vectors[part])
            status = solver.solve()
            result = solver.result
            info = result.info
            iterations += info.iter
            time_us += 1e6 * (info.update_time + info.solve_time)
            if status != piqp.PIQP_SOLVED:
                failed = failed or status.name
                self._solvers[part] = None  # PIQP's state after a failure is not trusted: set up again
            xs.append(result.x)  # a read-only view of the solver's memory
        if failed is None:
            z = np.concatenate(xs)  # the copy
            if math.isfinite(z @ z):  # a NaN or inf anywhere makes the sum so
                return QPResult(True, "PIQP_SOLVED", z, iterations, time_us)
            failed = "NOT_FINITE"
            self._solvers = [None] * len(self._parts)
        return QPResult(False, failed, None, iterations, time_us)

    def solve_separated(self, g_rows: np.ndarray, h_rows: np.ndarray, groups: int, weight: float,
                        box: float | None = None, max_iter: int | None = None) -> QPResult:
        """Solve with the current c, b, h_l, h_u plus the rows ``g_rows`` z + s_j >= ``h_rows``
        ((groups rows_per_group, n), group-major), one slack s_j >= 0 per group at cost
        ``weight`` s_j: the whole problem on one dense solver (the rows couple the axes). The
        per-axis solvers are not touched. ``box``: |z|_inf <= box in this problem as well as
        x_l <= z <= x_u (None: only those); ``max_iter``: PIQP's limit for it (None: the
        settings'). A solver per number of groups, built on first use
        (its fixed matrices once). ``z`` of the result is the (n,) decision vector; the slacks
        of the last solve are :attr:`slack`."""
        qp = self._separated.get(groups)
        if qp is None or qp.weight != weight or qp.box != box:
            x_l, x_u = (self.x_l, self.x_u) if box is None else \
                (np.maximum(self.x_l, -box), np.minimum(self.x_u, box))
            qp = self._separated[groups] = SlackRowsQP(
                self.p, self.a, self.g, self.settings, x_l, x_u, rows=g_rows.shape[0],
                groups=groups, weight=weight, max_iter=max_iter)
            qp.box = box
        res = qp.solve(self.c, self.bounds, g_rows, h_rows)
        self.slack = qp.slack
        return res

    @property
    def parts(self) -> tuple[tuple[piqp.DenseSolver | None, dict[str, np.ndarray]], ...]:
        """Per part, its PIQP solver (None before the first solve) and the views it is updated
        with (for benchmarks that call PIQP directly on the same vectors)."""
        return tuple(zip(self._solvers, self._vectors, strict=True))

    def duals(self) -> dict[str, np.ndarray]:
        """Multipliers of the last successful solve, whole (for KKT checks): y, z_l, z_u, z_bl, z_bu."""
        if any(s is None for s in self._solvers):
            raise RuntimeError("no successful solve to read multipliers from")
        return {k: np.concatenate([np.array(getattr(s.result, k)) for s in self._solvers])
                for k in ("y", "z_l", "z_u", "z_bl", "z_bu")}

    @property
    def vectors(self) -> dict[str, np.ndarray]:
        """The whole vectors of the last solve (read-only use)."""
        return {"c": self.c, "b": self.b, "h_l": self.h_l, "h_u": self.h_u, "x_l": self.x_l, "x_u": self.x_u}

    @property
    def solution(self) -> np.ndarray:
        """z of the last successful solve, whole (for KKT checks)."""
        if any(s is None for s in self._solvers):
            raise RuntimeError("no successful solve to read the solution from")
        return np.concatenate([np.array(s.result.x) for s in self._solvers])


class SlackRowsQP:
    """A QP with fixed P, A, G plus r rows that change at every solve, softened group by group.

        minimise   1/2 z' P z + c' z + ρ 1' s
        subject to A z = b,  h_l <= G z <= h_u,  x_l <= z <= x_u,
                   G_r z + E s >= h_r,  s >= 0

    with s (m,) one slack per group of r/m consecutive rows (E = I_m ⊗ 1): an exact L1 penalty
    on the groups' violations (agent/separation.py, (S2)). The variables [z; s], P, A, E, the
    fixed rows of G and the bounds are laid out once here; a solve writes c, b, h_l, h_u, G_r
    and h_r into them and updates PIQP's dense solver (G included: same dimensions). Set up on
    the first solve and again after a failure, keywords always, status as data (as DenseQP).

    Parameters
    ----------
    p, a, g : (n, n), (m_eq, n), (m_in, n) arrays
        The fixed problem.
    settings : SolverConfig
        Tolerances and iteration limit.
    x_l, x_u : (n,) arrays
        Box bounds of z.
    rows, groups : int
        r and m: rows r = m x rows per group.
    weight : float
        ρ [cost per unit of slack].
    max_iter : int, optional
        PIQP's iteration limit for this problem (default: the settings').
    """

    def __init__(self, p: np.ndarray, a: np.ndarray, g: np.ndarray, settings: SolverConfig,
                 x_l: np.ndarray, x_u: np.ndarray, *, rows: int, groups: int, weight: float,
                 max_iter: int | None = None) -> None:
        n, m_eq, m_in = p.shape[0], a.shape[0], g.shape[0]
        if groups < 1 or rows < groups or rows % groups:
            raise ValueError(f"rows ({rows}) must be a positive multiple of groups ({groups})")
        self.n, self.rows, self.groups, self.weight, self.settings = n, rows, groups, weight, settings
        nz = n + groups
        self.p = np.zeros((nz, nz))
        self.p[:n, :n] = p
        self.a = np.zeros((m_eq, nz))
        self.a[:, :n] = a
        self.g = np.zeros((m_in + rows, nz))
        self.g[:m_in, :n] = g
        self.g[m_in:, n:] = np.kron(np.eye(groups), np.ones((rows // groups, 1)))
        self._g_rows = self.g[m_in:, :n]  # written at every solve
        self.c = np.concatenate([np.zeros(n), np.full(groups, float(weight))])
        self.b = np.zeros(m_eq)
        self.h_l = np.full(m_in + rows, -np.inf)
        self.h_u = np.full(m_in + rows, np.inf)
        self.x_l = np.concatenate([x_l, np.zeros(groups)])
        self.x_u = np.concatenate([x_u, np.full(groups, np.inf)])
        self._m_eq, self._m_in = m_eq, m_in
        self._solver: piqp.DenseSolver | None = None
        self.slack: np.ndarray | None = None
        self.box: float | None = None  # the caller's note of the box it built this with
        # The slacks' bounds carry multipliers near the weight (1e4) while inactive: the
        # interior point needs more iterations to close the gap (measured: 100-200 in a
        # four-robot swap, against 12-20 for the problem without the rows).
        self.max_iter = max_iter if max_iter is not None else settings.max_iter

    def solve(self, c: np.ndarray, bounds: np.ndarray, g_rows: np.ndarray, h_rows: np.ndarray) -> QPResult:
        """c (n,); bounds = [b; h_l; h_u] of the fixed problem (m_eq + 2 m_in,); g_rows (r, n);
        h_rows (r,). ``z`` of the result is (n,); the slacks go to :attr:`slack`."""
        n, m_eq, m_in = self.n, self._m_eq, self._m_in
        if g_rows.shape != (self.rows, n) or h_rows.shape != (self.rows,) or c.shape != (n,) \
                or bounds.shape != (m_eq + 2 * m_in,):
            raise ValueError(f"separated QP: expected c ({n},), bounds ({m_eq + 2 * m_in},), g_rows "
                             f"({self.rows}, {n}), h_rows ({self.rows},); got {c.shape}, {bounds.shape}, "
                             f"{g_rows.shape}, {h_rows.shape}")
        self.c[:n] = c
        self.b[:] = bounds[:m_eq]
        self.h_l[:m_in] = bounds[m_eq:m_eq + m_in]
        self.h_u[:m_in] = bounds[m_eq + m_in:]
        self.h_l[m_in:] = h_rows
        self._g_rows[:] = g_rows
        solver = self._solver
        if solver is None:
            solver = self._solver = piqp.DenseSolver()
            st, cfg = solver.settings, self.settings
            st.eps_abs, st.eps_rel = cfg.eps_abs, cfg.eps_rel
            st.eps_duality_gap_abs, st.eps_duality_gap_rel = cfg.eps_gap_abs, cfg.eps_gap_rel
            st.max_iter, st.compute_timings, st.verbose = self.max_iter, True, False
            st.preconditioner_iter = cfg.preconditioner_iter
            solver.setup(P=self.p, c=self.c, A=self.a, b=self.b, G=self.g, h_l=self.h_l, h_u=self.h_u,
                         x_l=self.x_l, x_u=self.x_u)
        else:
            solver.update(c=self.c, b=self.b, G=self.g, h_l=self.h_l, h_u=self.h_u)
        status = solver.solve()
        result = solver.result
        info = result.info
        time_us = 1e6 * (info.update_time + info.solve_time)
        if status == piqp.PIQP_SOLVED:
            x = np.array(result.x)
            if math.isfinite(x @ x):
                self.slack = x[n:]
                return QPResult(True, "PIQP_SOLVED", x[:n], int(info.iter), time_us)
            failed = "NOT_FINITE"
        else:
            failed = status.name
        self._solver, self.slack = None, None  # PIQP's state after a failure is not trusted: set up again
        return QPResult(False, failed, None, int(info.iter), time_us)


def _couples(m: np.ndarray, rows: int, cols: int) -> bool:
    """Whether the (2 rows, 2 cols) blocked matrix m has a nonzero entry off its diagonal blocks."""
    return bool(np.any(m[:rows, cols:]) or np.any(m[rows:, :cols]))
