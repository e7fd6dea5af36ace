"""Benchmark of the navigation pipeline: mapping, planning, path checks, timing and scaling.

``bench_navigation()`` returns a dict of figures (milliseconds per call, medians and maxima);
run directly:

    .venv/bin/python benchmarks/bench_navigation.py [--repeats 20]

The per-step work (Map.update, path_blocked, free_arc_length, TrajectoryTimer.step,
FormationScaler.step) has to fit in T_s = 0.2 s next to the MPC solve; plan() runs only when the
map blocks the path.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path as FsPath

import numpy as np

# The scanner model of the agent tests lives under tests/: importable from the checkout's root
# also when this runs as `palanquin bench navigation` (whose sys.path starts at the venv's bin)
sys.path.insert(0, str(FsPath(__file__).resolve().parents[1]))

from agent.formation import FormationScaler, footprint_m  # noqa: E402
from agent.mapping import Map  # noqa: E402
from agent.planning import _EXPANDED, Path, free_arc_length, path_blocked, plan  # noqa: E402
from agent.timing import TrajectoryTimer  # noqa: E402
from contract.geometry import expand_polygon  # noqa: E402
from tests.agent.rangescan import scan  # noqa: E402

FIVE = np.array([[-0.8, 0.5], [-0.8, -0.5], [0.8, -0.5], [0.8, 0.5], [0.0, 0.0]])


def _box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def _walls(n: int, rng: np.random.Generator) -> list[np.ndarray]:
    out = []
    for _ in range(n):
        x, y = rng.uniform(0, 30, 2)
        length = rng.uniform(1, 4)
        b = _box(x, y, x + length, y + 0.2) if rng.random() < 0.5 else _box(x, y, x + 0.2, y + length)
        out.append(expand_polygon(b, 0.03))  # mapped walls carry 8-12 vertices
    return out


def _ms(f, repeats: int) -> dict:
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        t.append(1e3 * (time.perf_counter() - t0))
    return {"median_ms": float(np.median(t)), "max_ms": float(np.max(t))}


def bench_navigation(repeats: int = 20) -> dict:
    rng = np.random.default_rng(0)
    fp = footprint_m(FIVE, 0.6, 0.185, 0.05)
    out: dict = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.python_version()}",
        "date": time.strftime("%Y-%m-%d", time.gmtime()),
    }
    # Mapping: one 360-beam scan per call while driving through a world of 30 walls.
    world = _walls(30, rng)
    m = Map()
    poses = [np.array([x, 15.0]) for x in np.linspace(0, 30, 4 * repeats)]
    scans = [(scan(p, world, beams=360, range_m=4.0, noise_m=0.01, rng=rng), p) for p in poses]
    it = iter(scans)
    out["map_update_360_beams"] = _ms(lambda: m.update(*next(it)), len(scans))
    out["map_polygons_after"] = len(m.polygons)
    # Planning with n polygons: cold (expansions computed) and warm (memoised).
    for n in (10, 30, 60, 100):
        polys = _walls(n, rng)
        start, goal = np.array([-2.0, -2.0]), np.array([32.0, 32.0])
        _EXPANDED.clear()
        cold = _ms(lambda s=start, g=goal, polys=polys: plan(s, g, polys, fp), 1)
        warm = _ms(lambda s=start, g=goal, polys=polys: plan(s, g, polys, fp), repeats)
        path = plan(start, goal, polys, fp) or Path(np.array([start, goal]))
        out[f"plan_{n}_polygons"] = {"cold_ms": cold["median_ms"], "warm": warm}
        blocked = _ms(lambda p=path, polys=polys: path_blocked(p, polys, fp), repeats)
        out[f"path_blocked_{n}_polygons"] = blocked
        free = _ms(lambda p=path, polys=polys: free_arc_length(p, 0.0, polys, fp), repeats)
        out[f"free_arc_length_{n}_polygons"] = free
    timer = TrajectoryTimer(np.zeros(2), 0.2, 20, formation_radius_m=0.94, path=np.array([[0, 0], [50.0, 0]]))
    out["timer_step_h20"] = _ms(lambda: timer.step(0.01, 0.02, 0.0), repeats * 10)
    scaler = FormationScaler(FIVE, 0.2, 20)
    out["scaler_step_h20"] = _ms(lambda: scaler.step(0.3), repeats * 10)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    print(json.dumps(bench_navigation(args.repeats), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
