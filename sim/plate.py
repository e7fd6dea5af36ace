"""The carried plate: a uniform rectangular cuboid, elastic in bending, on the robots' beam tips.

The normal forces come from the Reissner-Mindlin model (:mod:`sim.fem`) on unilateral point
supports (:mod:`sim.contact`); the in-plane motion (x, y, yaw) from the friction forces
(:mod:`sim.friction`), integrated by the simulator. The vertical motion is quasi-static (the
plate is always in vertical equilibrium on its supports) and the tipping moment of in-plane
accelerations is neglected (plate thickness << support spacing).

Contact points move over the plate as robots slip, so the compliance must be cheap at any
point: the FEM's free-plate compliance is condensed once onto the w dofs of the nodes
(``xw``, n_nodes x n_nodes), and the flexibility between two arbitrary points p_i, p_j is

    F_ij = sum_a sum_b N_a(p_i) N_b(p_j) xw[a, b]        (N the bilinear shape functions)

which is exact within the FEM (a point load is distributed to the nodes by the same N).
"""

from __future__ import annotations

import numpy as np

from sim.contact import ContactSolution, UnilateralContactSolver
from sim.fem import MindlinPlate, PlateMaterial, PlateMesh

GRAVITY_M_S2 = 9.81


class FlexiblePlate:
    """The plate's constant data (built once) and its per-step contact problem.

    Parameters
    ----------
    size_m : (a, b)
        Side lengths along the plate's x and y axes [m].
    mass_kg : float
        Total mass, uniformly distributed [kg].
    material : PlateMaterial
    mesh_elements : (nx, ny)
        Elements along x and y.
    shear : {"mitc4", "sri"}
        Transverse-shear treatment; the free plate needs "mitc4" (no hourglass mode).
    gravity_m_s2 : float
    """

    def __init__(
        self,
        size_m: tuple[float, float],
        mass_kg: float,
        material: PlateMaterial,
        mesh_elements: tuple[int, int] = (20, 12),
        shear: str = "mitc4",
        gravity_m_s2: float = GRAVITY_M_S2,
    ) -> None:
        if not mass_kg > 0.0:
            raise ValueError(f"mass_kg: must be > 0, got {mass_kg}")
        self.mesh = PlateMesh(size_m, mesh_elements)
        self.material = material
        self.mass_kg = float(mass_kg)
        self.a_m, self.b_m = self.mesh.a_m, self.mesh.b_m
        self.yaw_inertia_kg_m2 = self.mass_kg * (self.a_m**2 + self.b_m**2) / 12.0
        self.weight_n = self.mass_kg * gravity_m_s2
        fem = MindlinPlate(self.mesh, material, shear)
        self.xw = fem.free_w_compliance()  # (n_nodes, n_nodes) [m/N]
        gravity = fem.pressure_load(-self.weight_n / (self.a_m * self.b_m))[0::3]
        self.gravity_w_m = self.xw @ gravity  # (n_nodes,) deflection under self-weight [m]
        # Rigid equilibrium G lambda = b: sum lambda = W, sum lambda x = sum lambda y = 0.
        self.load = np.array([self.weight_n, 0.0, 0.0])
        self.solver = UnilateralContactSolver()
        self.corners_m = 0.5 * np.array([[-self.a_m, -self.b_m], [self.a_m, -self.b_m],
                                         [self.a_m, self.b_m], [-self.a_m, self.b_m]])

    def contains(self, points_m: np.ndarray) -> np.ndarray:
        """(m,) bool: points (m, 2) in the plate frame lie on the footprint (edges included)."""
        p = np.asarray(points_m, dtype=float)
        return (np.abs(p[:, 0]) <= 0.5 * self.a_m) & (np.abs(p[:, 1]) <= 0.5 * self.b_m)

    def flexibility(self, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flexibility F (m, m) [m/N] and self-weight deflection d (m,) [m] at points (m, 2)."""
        nodes, shape = self.mesh.locate(points_m)
        m = len(nodes)
        idx = nodes.ravel()
        # N (m, 4m): row i holds point i's four shape values; F = N xw[idx, idx] N'
        n_mat = np.zeros((m, 4 * m))
        n_mat[np.repeat(np.arange(m), 4), np.arange(4 * m)] = shape.ravel()
        f = n_mat @ self.xw[np.ix_(idx, idx)] @ n_mat.T
        d = n_mat @ self.gravity_w_m[idx]
        return 0.5 * (f + f.T), d

    def normal_forces(
        self,
        points_m: np.ndarray,
        heights_m: np.ndarray | None = None,
        guess_active: np.ndarray | None = None,
    ) -> ContactSolution:
        """Normal forces of supports at points (m, 2) of the plate frame.

        Parameters
        ----------
        points_m : (m, 2) contact points on the plate, plate frame [m]
        heights_m : (m,) optional heights of the support tips (default: all equal) [m]
        guess_active : (m,) bool, optional; active set to try first
        """
        p = np.asarray(points_m, dtype=float)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"points_m: expected shape (m, 2), got {p.shape}")
        f, d = self.flexibility(p)
        h = np.zeros(len(p)) if heights_m is None else np.asarray(heights_m, dtype=float)
        if h.shape != (len(p),):
            raise ValueError(f"heights_m: expected shape ({len(p)},), got {h.shape}")
        g = np.vstack([np.ones(len(p)), p[:, 0], p[:, 1]])
        return self.solver.solve(f, d - h, g, self.load, guess_active)
