"""A simulated range scanner for the agent tests: ray casting against convex polygons, written
independently of contract.geometry."""

from __future__ import annotations

import numpy as np


def scan(
    sensor: np.ndarray,
    obstacles: list[np.ndarray],
    *,
    beams: int = 360,
    range_m: float = 4.0,
    noise_m: float = 0.0,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Points where beams from the sensor first hit a polygon edge (ray-segment intersection)."""
    ang = np.linspace(0.0, 2.0 * np.pi, beams, endpoint=False)
    d = np.column_stack([np.cos(ang), np.sin(ang)])
    best = np.full(beams, np.inf)
    for poly in obstacles:
        for p0, p1 in zip(poly, np.roll(poly, -1, axis=0), strict=True):
            e = p1 - p0
            w = p0 - sensor
            den = d[:, 0] * e[1] - d[:, 1] * e[0]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (w[0] * e[1] - w[1] * e[0]) / den
                u = (w[0] * d[:, 1] - w[1] * d[:, 0]) / den
            hit = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1) & (t < best)
            best = np.where(hit, t, best)
    seen = best < range_m
    r = best[seen]
    if noise_m > 0.0:
        r = r + (rng or np.random.default_rng(0)).normal(0.0, noise_m, r.shape)
    return sensor + d[seen] * r[:, None]
