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
from collections.abc import Hashable, Mapping
from concurrent.futures import Future, ProcessPoolExecutor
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


def run_scenario(name: str, scheme: str, tmp_path: Path, iterations: int | None = None, *,
                 settle_s: float | None = None, **overrides: object) -> tuple[dict, RunResult]:
    """Run the modified copy with ``scheme``; return summary.json's dict and the run.

    ``settle_s``: end the run once the formation has rested at its goal this long (the duration
    is then a cap); None: run the whole duration."""
    scenario = load_scenario(str(scenario_copy(name, tmp_path, **overrides)))
    fleet = scenario.fleet.with_scheme(scheme, iterations if scheme == "idmpc" else None)
    result = run(dataclasses.replace(scenario, fleet=fleet), settle_s=settle_s)
    return summarize(result), result


def lowest_priority() -> None:
    """Make this process run only on a core nothing else wants: SCHED_IDLE (Linux), else nice 19."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        os.nice(19)


class Background:
    """The directory's long in-process runs, started once the session is collected and run on a
    pool of spawned worker processes, one per core, while the rest of the suite runs.

    An in-process run is deterministic and single-threaded, so where and when it runs changes
    nothing but the wall time: most of the suite keeps one core busy and leaves the other idle.
    The workers run under SCHED_IDLE (:func:`lowest_priority`): they get a core only when no
    process of the suite wants it, and a waking test process preempts them at once, so the
    real-time tests keep their latencies (nice 19 alone did not: a relay's 20 ms round trip
    came out 1.9 ms long). Processes are spawned
    (not forked): the pytest process may hold Zenoh's threads. A module hands in its jobs through
    ``background_jobs(items, tmp)`` (see conftest.py); its tests ask :meth:`result` for theirs
    and wait for it there.
    """

    def __init__(self) -> None:
        self._pool: ProcessPoolExecutor | None = None
        self._futures: dict[Hashable, Future] = {}

    def submit(self, jobs: Mapping[Hashable, tuple]) -> None:
        """Start ``jobs``: key -> (function, args, kwargs), in the order given."""
        if self._pool is None:
            spawn = multiprocessing.get_context("spawn")
            self._pool = ProcessPoolExecutor(os.cpu_count() or 1, mp_context=spawn,
                                             initializer=lowest_priority)
        for key, (fn, args, kwargs) in jobs.items():
            self._futures[key] = self._pool.submit(fn, *args, **kwargs)

    def result(self, key: Hashable, job: tuple | None = None):
        """The result of job ``key``; ``job`` is run here and now when it was never started (a
        module imported outside this directory's conftest)."""
        if key not in self._futures:
            if job is None:
                raise KeyError(f"no background job {key!r}")
            fn, args, kwargs = job
            return fn(*args, **kwargs)
        return self._futures[key].result()

    def shutdown(self) -> None:
        """End the pool at once: a run nobody waited for (a deselected or failed module, -x) is
        not finished first."""
        if self._pool is not None:
            for future in self._futures.values():
                future.cancel()
            for process in list(getattr(self._pool, "_processes", {}).values()):  # no public way in 3.11
                process.terminate()
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


BACKGROUND = Background()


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
