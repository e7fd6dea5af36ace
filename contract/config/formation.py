"""Formations for any number of robots: the fleet file's optional ``formation:`` section.

Instead of listing ``robots:`` one by one, a fleet file may generate them::

    formation:
      shape: grid            # grid | ring | two_rows
      robots: 10             # N, 2 ... 32 (one agent process each in the swarm)
      spacing_m: 1.0         # distance between neighbours in a row or around the ring [m]

The robots are r1 ... rN with markers 1 ... N and offsets centred on the COM, listed in a
solve order for SDMPC that walks the shape (rows back and forth, around the ring), so each
robot's predecessor in Algorithm 1 is a neighbour. :func:`plate_size_m` sizes a plate to a
formation (its support rectangle plus an overhang). Pure geometry, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SHAPES = ("grid", "ring", "two_rows")


@dataclass(frozen=True)
class FormationSpec:
    """A generated formation (the fleet file's ``formation:`` section)."""

    shape: str = "grid"  # grid: near-square rows x columns; ring: a circle; two_rows: a ladder
    robots: int = 5  # N
    spacing_m: float = 1.0  # neighbour distance in a row / around the ring [m] (checked against the diameter)

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ValueError(f"shape: must be one of {', '.join(SHAPES)}, got {self.shape!r}")
        if not 2 <= self.robots <= 32:
            raise ValueError(f"robots: must be in [2, 32], got {self.robots}")
        if not self.spacing_m > 0:
            raise ValueError(f"spacing_m: must be > 0, got {self.spacing_m}")


def formation_offsets_m(spec: FormationSpec) -> np.ndarray:
    """(N, 2) offsets r_i^Δ of the shape, centred (mean 0), in solve order.

    grid: the squarest full rectangle of rows x columns (columns >= rows, wider than deep)
    whose cells can take the remaining robots at their centres, nearest the middle first (5:
    a square and its centre, 10: 3 x 3 and one), so every corner of the plate has a robot;
    walked row by row back and forth, the centred ones last (3: a triangle); ring: N robots on a circle whose
    chord between neighbours is ``spacing_m``, counter-clockwise from the front; two_rows: a
    ladder of ceil(N/2) rungs (an odd N puts the last robot at the back, mid-way), walked up
    one row and down the other.
    """
    n, d = spec.robots, spec.spacing_m
    if spec.shape == "ring":
        radius = d / (2.0 * np.sin(np.pi / n))  # chord 2 R sin(pi / N) = spacing
        a = 2.0 * np.pi * np.arange(n) / n
        pts = radius * np.column_stack([np.cos(a), np.sin(a)])
    elif spec.shape == "two_rows":
        rungs = (n + 1) // 2
        top = [(j * d, 0.5 * d) for j in range(rungs)]
        bottom = [(j * d, -0.5 * d) for j in reversed(range(n // 2))]
        pts = np.array(top + bottom, dtype=float)
        if n % 2:  # the odd one out sits between the rows at the last rung
            pts[rungs - 1] = ((rungs - 1) * d, 0.0)
    else:
        pts = _grid(n, d)
    return pts - pts.mean(axis=0)


def plate_size_m(offsets_m: np.ndarray, overhang_m: float) -> tuple[float, float]:
    """A plate centred on the formation's COM over all its robots: twice the farthest offset
    per axis plus ``overhang_m`` on every side [m] (plate_transport's five robots: 0.2 m and
    0.15 m; a formation that is not symmetric about its COM gets a wider plate)."""
    r = np.asarray(offsets_m, dtype=float)
    ext = 2.0 * (np.abs(r).max(axis=0) + overhang_m)
    return float(ext[0]), float(ext[1])


def front_left(offsets_m: np.ndarray) -> int:
    """The robot farthest to the front (+x), then to the left (+y): the paper's mapping robot."""
    r = np.round(np.asarray(offsets_m, dtype=float), 9)
    return int(np.lexsort((r[:, 1], r[:, 0]))[-1])


def _grid(n: int, d: float) -> np.ndarray:
    for rows in range(int(np.floor(np.sqrt(n))), 1, -1):
        cols = n // rows
        extra = n - rows * cols
        if extra <= (rows - 1) * (cols - 1):
            break
    else:  # n = 3: two in front, one behind
        return np.array([(0.0, 0.0), (d, 0.0), (0.5 * d, -d)])
    pts = [((c if r % 2 == 0 else cols - 1 - c) * d, -r * d) for r in range(rows) for c in range(cols)]
    cells = [((c + 0.5) * d, -(r + 0.5) * d) for r in range(rows - 1) for c in range(cols - 1)]
    mid = np.array([0.5 * (cols - 1) * d, -0.5 * (rows - 1) * d])
    cells.sort(key=lambda p: (round(float(np.hypot(p[0] - mid[0], p[1] - mid[1])), 9), -p[1], p[0]))
    return np.array(pts + cells[:extra], dtype=float)
