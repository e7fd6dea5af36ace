"""Run a built-in scenario in-process with test settings and measure it from the ground truth.

The built-in scenario file is copied into the test's tmp_path with a few top-level keys
replaced (a coarser physics step, a shorter duration) and its ``fleet:`` pointing at the
built-in fleet file by absolute path; the copy is loaded and validated like any scenario.
What the tests assert is measured here from the simulator's positions, not taken from the
navigator's own bookkeeping.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
from collections.abc import Hashable, Iterator, Mapping
from concurrent.futures import Future, ProcessPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import yaml

from contract.config.loader import resolve
from contract.config.scenario import load_scenario
from palanquin.evidence import summarize
from palanquin.runner import RunResult, run

SCHEMES = {"sdmpc": None, "idmpc": 2}  # scheme -> IDMPC iterations (None: the fleet's own)


def scenario_copy(name: str, tmp_path: Path, **overrides: object) -> Path:
    """The built-in scenario ``name`` with top-level keys replaced, written into tmp_path."""
    path = resolve(name, "scenarios")
    data = yaml.safe_load(path.read_text())
    data["fleet"] = str(resolve(data["fleet"], "fleets", relative_to=path).resolve())
    data.update(overrides)
    out = tmp_path / f"{name}.yaml"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def run_scenario(name: str, scheme: str, tmp_path: Path, iterations: int | None = None,
                 **overrides: object) -> tuple[dict, RunResult]:
    """Run the modified copy with ``scheme``; return summary.json's dict and the run."""
    scenario = load_scenario(str(scenario_copy(name, tmp_path, **overrides)))
    fleet = scenario.fleet.with_scheme(scheme, iterations if scheme == "idmpc" else None)
    result = run(dataclasses.replace(scenario, fleet=fleet))
    return summarize(result), result


@contextmanager
def runs_in_parallel(cases: Mapping[Hashable, tuple], tmp_path: Path) -> Iterator[dict[Hashable, Future]]:
    """Start every case's :func:`run_scenario` at once, on a pool of one process per core.

    ``cases`` maps a key to ``(name, scheme, iterations, overrides)``; the returned dict maps it
    to a future of ``(summary, result)``. An in-process run is deterministic and single-threaded,
    so the pool changes nothing but the wall time: pytest itself uses one core, and these runs
    are the suite's longest. Processes are spawned (not forked): the pytest process may hold
    Zenoh's threads from earlier tests.
    """
    workers = max(1, min(len(cases), os.cpu_count() or 1))
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {}
        for key, (name, scheme, iterations, overrides) in cases.items():
            where = tmp_path / "-".join(str(part) for part in (key if isinstance(key, tuple) else (key,)))
            where.mkdir(parents=True)
            futures[key] = pool.submit(run_scenario, name, scheme, where, iterations, **overrides)
        try:
            yield futures
        finally:
            for future in futures.values():
                future.cancel()


def com_m(result: RunResult) -> np.ndarray:
    """(K+1, 2) the formation's centre of mass (ground truth)."""
    return result.positions.mean(axis=1)


def measured_scale(result: RunResult) -> np.ndarray:
    """(K+1,) the formation's size from the robots' positions: the largest ratio of a robot's
    distance from the centroid to the length of its nominal offset."""
    rel = np.linalg.norm(result.positions - result.positions.mean(axis=1, keepdims=True), axis=2)
    nominal = np.linalg.norm(result.fleet.offsets_m, axis=1)
    used = nominal > 1e-9
    return np.max(rel[:, used] / nominal[used], axis=1)


def nominal_shape_error_m(result: RunResult) -> np.ndarray:
    """(K+1,) the largest distance of a robot from its place in the nominal (unscaled) formation."""
    rel = result.positions - result.positions.mean(axis=1, keepdims=True)
    return np.linalg.norm(rel - result.fleet.offsets_m[None], axis=2).max(axis=1)


def entries(inside: np.ndarray) -> int:
    """How many times a boolean sequence switches on (an initial True counts as one)."""
    inside = np.asarray(inside, dtype=int)
    return int(inside[0] + np.sum(np.diff(inside) == 1))


def in_box(points_m: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """(K,) whether each point (K, 2) lies strictly inside the box [x0, x1] x [y0, y1]."""
    p = np.asarray(points_m)
    return (p[:, 0] > x0) & (p[:, 0] < x1) & (p[:, 1] > y0) & (p[:, 1] < y1)


def run_world(path: str, scheme: str, settle_s: float = 2.0) -> dict:
    """Run a scenario file with ``scheme`` (IDMPC with n_max = 2) until the formation has settled
    at its goal; return what a batch asserts on: summary.json's outcome, collisions and clearance,
    and the true positions (K+1, N, 2). A plain function of plain arguments, so a worker process
    of a batch can run it."""
    scenario = load_scenario(path)
    fleet = scenario.fleet.with_scheme(scheme, SCHEMES[scheme] if scheme == "idmpc" else None)
    result = run(dataclasses.replace(scenario, fleet=fleet), settle_s=settle_s)
    s = summarize(result)
    keep = ("outcome", "outcome_reason", "collisions", "collision_events", "clearance_m")
    return {**{k: s[k] for k in keep}, "positions": result.positions, "steps": result.steps}
