"""Obstacles on the floor and collision counting.

Obstacles are simple polygons (convex or not). Robots are discs of diameter d. Collisions are
detected and counted, never resolved: a robot may drive through an obstacle in the simulation,
and the run's evidence says that it did.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class Obstacles:
    """Polygon obstacles with their edges stacked for vectorised geometry.

    Parameters
    ----------
    polygons : sequence of (k_j, 2) arrays
        Vertices in order [m].
    names : sequence of str, optional
    """

    def __init__(self, polygons: list[np.ndarray] | tuple = (), names: list[str] | tuple = ()) -> None:
        self.polygons = [np.asarray(p, dtype=float) for p in polygons]
        for j, p in enumerate(self.polygons):
            if p.ndim != 2 or p.shape[1] != 2 or len(p) < 3:
                raise ValueError(f"polygons[{j}]: expected shape (k >= 3, 2), got {p.shape}")
        self.names = list(names) if names else [f"obstacle{j}" for j in range(len(self.polygons))]
        if self.polygons:
            self.starts = np.vstack(self.polygons)  # (E, 2) edge starts
            self.ends = np.vstack([np.roll(p, -1, axis=0) for p in self.polygons])  # (E, 2)
            # Each polygon's edges are contiguous: reduce per polygon with one reduceat call.
            self._first = np.concatenate([[0], np.cumsum([len(p) for p in self.polygons])[:-1]])
        else:
            self.starts = self.ends = np.zeros((0, 2))
        self.edges = self.ends - self.starts
        self._len2 = np.maximum(np.einsum("ij,ij->i", self.edges, self.edges), 1e-300)

    def __len__(self) -> int:
        return len(self.polygons)

    def distance_to_edges(self, points_m: np.ndarray) -> np.ndarray:
        """(n, E) distances from points (n, 2) to every edge segment [m]."""
        rel = points_m[:, None, :] - self.starts[None, :, :]
        t = np.clip(np.einsum("nej,ej->ne", rel, self.edges) / self._len2, 0.0, 1.0)
        closest = self.starts[None] + t[:, :, None] * self.edges[None]
        return np.linalg.norm(points_m[:, None, :] - closest, axis=2)

    def inside(self, points_m: np.ndarray) -> np.ndarray:
        """(n, n_obstacles) bool: point strictly inside each polygon (crossing number)."""
        p = np.asarray(points_m, dtype=float)
        if len(self.polygons) == 0:
            return np.zeros((len(p), 0), bool)
        y0, y1 = self.starts[:, 1], self.ends[:, 1]
        py = p[:, 1:2]
        straddle = (y0 <= py) != (y1 <= py)  # half-open rule: a vertex is counted once
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = self.starts[:, 0] + (py - y0) * self.edges[:, 0] / (y1 - y0)
        crossing = straddle & (p[:, 0:1] < x_cross)
        counts = np.add.reduceat(crossing.astype(int), self._first, axis=1)
        return counts % 2 == 1

    def disc_overlaps(self, centres_m: np.ndarray, radius_m: float) -> np.ndarray:
        """(n, n_obstacles) bool: a disc of ``radius_m`` at each centre (n, 2) overlaps a polygon."""
        c = np.asarray(centres_m, dtype=float)
        if len(self.polygons) == 0:
            return np.zeros((len(c), 0), bool)
        near = np.minimum.reduceat(self.distance_to_edges(c), self._first, axis=1) < radius_m
        return near | self.inside(c)


@dataclass(frozen=True)
class CollisionEvent:
    t_s: float
    kind: str  # "robot_robot" or "robot_obstacle"
    robot: int  # fleet index
    other: int  # the other robot's index, or the obstacle's index
    name: str  # obstacle name, or the other robot's index as text


class CollisionMonitor:
    """Counts the onsets of robot-robot and robot-obstacle overlaps.

    An overlap that persists over several checks counts once; it counts again after it ended.

    Parameters
    ----------
    obstacles : Obstacles
    diameter_m : float
        Robot footprint d; two robots overlap when their centres are closer than d, a robot
        and an obstacle when the polygon comes closer than d/2 to its centre.
    """

    def __init__(self, obstacles: Obstacles, diameter_m: float, n_robots: int) -> None:
        self.obstacles = obstacles
        self.diameter_m = diameter_m
        self.n = n_robots
        self.robot_robot = 0
        self.robot_obstacle = 0
        self._pairs = np.zeros((n_robots, n_robots), bool)
        self._hits = np.zeros((n_robots, len(obstacles)), bool)
        self._upper = np.triu(np.ones((n_robots, n_robots), bool), 1)

    @property
    def total(self) -> int:
        return self.robot_robot + self.robot_obstacle

    def check(self, positions_m: np.ndarray, t_s: float) -> list[CollisionEvent]:
        """Update with robot positions (N, 2); returns the collisions that began now."""
        p = np.asarray(positions_m, dtype=float)
        events: list[CollisionEvent] = []
        diff = p[:, None, :] - p[None, :, :]
        pairs = (np.einsum("ijk,ijk->ij", diff, diff) < self.diameter_m**2) & self._upper
        new = pairs & ~self._pairs
        for i, j in zip(*np.nonzero(new), strict=True):
            events.append(CollisionEvent(t_s, "robot_robot", int(i), int(j), str(j)))
        self.robot_robot += int(new.sum())
        self._pairs = pairs
        if len(self.obstacles):
            hits = self.obstacles.disc_overlaps(p, 0.5 * self.diameter_m)
            new = hits & ~self._hits
            for i, j in zip(*np.nonzero(new), strict=True):
                events.append(CollisionEvent(t_s, "robot_obstacle", int(i), int(j), self.obstacles.names[j]))
            self.robot_obstacle += int(new.sum())
            self._hits = hits
        return events
