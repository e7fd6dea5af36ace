"""Per-step figures of a sweep run from the agents' Telemetry, with the start-up left out.

The first step or two of every run are slow (PIQP's set-up, the first messages of every
session: ~300 ms here), and with a few hundred steps per run they would dominate the p99 and
the deadline judgement. :class:`StepLog` keeps every robot's Telemetry by step k and reduces
only the steps after a warm-up: k >= :func:`warmup_steps` (the first ``warmup_s`` of steps,
1 s by default, and at least the two steps in which every agent has solved for the first and
second time). Pure bookkeeping: no clocks, no I/O.

Step k's critical path is the slowest robot's ``step_latency_s`` at k (pose capture -> command
published), over the steps every robot reported. Counters in Telemetry are cumulative per
agent process (the sweep restarts none); those after the warm-up are the largest value minus
the largest value reported during the warm-up (per robot).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from contract.messages import Telemetry

WARMUP_S = 1.0  # documented in docs/latency.md ("Warm-up")
WARMUP_MIN_STEPS = 2


def warmup_steps(ts_s: float, warmup_s: float = WARMUP_S, min_steps: int = WARMUP_MIN_STEPS) -> int:
    """Steps k < this are warm-up: ceil(warmup_s / T_s), and at least ``min_steps`` (0 if warmup_s = 0)."""
    if not (ts_s > 0 and warmup_s >= 0):
        raise ValueError(f"ts_s > 0 and warmup_s >= 0 expected, got {ts_s}, {warmup_s}")
    if warmup_s == 0:
        return 0
    return max(min_steps, math.ceil(warmup_s / ts_s - 1e-9))


@dataclass
class _Report:
    latency_s: float
    wait_s: float
    solve_s: float
    deadline_misses: int
    candidates_used: int
    cpu_s: float  # the agent process's CPU time, cumulative


class StepLog:
    """The agents' Telemetry of one run by step, reduced after a warm-up.

    Parameters
    ----------
    n_robots : int
        N: a step is complete when all N robots reported it.
    """

    def __init__(self, n_robots: int) -> None:
        if n_robots < 1:
            raise ValueError(f"n_robots: must be >= 1, got {n_robots}")
        self.n = n_robots
        self.ignored = 0
        self._by_k: dict[int, dict[int, _Report]] = {}
        self._frame_age_s: dict[int, float] = {}  # k -> pose frame k's arrival - its capture stamp

    def frame(self, k: int, age_s: float) -> None:
        """Pose frame k reached the tap ``age_s`` after its capture stamp (the first arrival counts)."""
        self._frame_age_s.setdefault(int(k), float(age_s))

    def add(self, msg: Telemetry) -> None:
        """One Telemetry message (robot indices outside 0..N-1 are counted and ignored)."""
        if not 0 <= msg.robot < self.n:
            self.ignored += 1
            return
        self._by_k.setdefault(int(msg.k), {})[int(msg.robot)] = _Report(
            float(msg.step_latency_s), float(msg.wait_time_s), float(msg.solve_time_s),
            int(msg.deadline_misses), int(msg.candidates_used), float(msg.cpu_time_s))

    def steps(self) -> list[int]:
        """Every k with at least one report, sorted."""
        return sorted(self._by_k)

    def rows(self, k_warmup: int) -> list[dict]:
        """One dict per reported step: k, warmup flag, critical path and each robot's step latency,
        wait, solve time and cumulative process CPU time [ms] (robot i's as ``r<i>_latency_ms``,
        ``r<i>_wait_ms``, ``r<i>_solve_ms``, ``r<i>_cpu_ms``)."""
        out = []
        for k in self.steps():
            rep = self._by_k[k]
            lat = {}
            for i in sorted(rep):
                lat[f"r{i}_latency_ms"] = 1000.0 * rep[i].latency_s
                lat[f"r{i}_wait_ms"] = 1000.0 * rep[i].wait_s
                lat[f"r{i}_solve_ms"] = 1000.0 * rep[i].solve_s
                lat[f"r{i}_cpu_ms"] = 1000.0 * rep[i].cpu_s
            crit = 1000.0 * max(r.latency_s for r in rep.values()) if len(rep) == self.n else math.nan
            age = self._frame_age_s.get(k, math.nan)
            out.append({"k": k, "warmup": k < k_warmup, "complete": len(rep) == self.n,
                        "critical_path_ms": crit, "frame_age_ms": 1000.0 * age, **lat})
        return out

    def figures(self, k_warmup: int) -> dict:
        """Figures over the complete steps with k >= k_warmup.

        Returns
        -------
        dict with ``steps`` (complete steps counted), ``warmup_steps`` (reported steps left out),
        ``steps_incomplete`` (after the warm-up), ``step_time_ms`` {median, p99, max} of the
        critical path, ``deadline_misses`` and ``candidates_used`` after the warm-up (summed over
        robots), per robot medians ``own_ms`` (step latency - wait), ``solve_ms`` (PIQP) and
        ``cpu_ms`` (process CPU time per step) [ms], and ``frame_age_ms``, the median age of the
        pose frames when they reached the tap [ms].
        """
        after = [k for k in self.steps() if k >= k_warmup]
        complete = [k for k in after if len(self._by_k[k]) == self.n]
        crit_ms = np.array([1000.0 * max(r.latency_s for r in self._by_k[k].values()) for k in complete])
        counters = {}
        for name in ("deadline_misses", "candidates_used"):
            total = 0
            for i in range(self.n):
                before = [getattr(v[i], name) for k, v in self._by_k.items() if k < k_warmup and i in v]
                later = [getattr(v[i], name) for k, v in self._by_k.items() if k >= k_warmup and i in v]
                if later:  # cumulative counter: what it grew by after the warm-up
                    total += max(0, max(later) - max(before, default=0))
            counters[name] = total
        own = [[1000.0 * (self._by_k[k][i].latency_s - self._by_k[k][i].wait_s) for k in after
                if i in self._by_k[k]] for i in range(self.n)]
        solve = [[1000.0 * self._by_k[k][i].solve_s for k in after if i in self._by_k[k]]
                 for i in range(self.n)]
        # CPU per step: the growth of the cumulative cpu_time_s between consecutive reports / steps
        cpu = []
        for i in range(self.n):
            ks = [k for k in after if i in self._by_k[k]]
            cum = [self._by_k[k][i].cpu_s for k in ks]
            per = [(c1 - c0) / (k1 - k0)
                   for k0, k1, c0, c1 in zip(ks[:-1], ks[1:], cum[:-1], cum[1:], strict=True) if c1 >= c0]
            cpu.append(1000.0 * float(np.median(per)) if per else math.nan)
        ages = [v for k, v in self._frame_age_s.items() if k >= k_warmup]
        return {
            "steps": int(crit_ms.size),
            "warmup_steps": sum(1 for k in self.steps() if k < k_warmup),
            "steps_incomplete": len(after) - len(complete),
            "step_time_ms": _percentiles(crit_ms),
            **counters,
            "own_ms": [float(np.median(v)) if v else math.nan for v in own],
            "solve_ms": [float(np.median(v)) if v else math.nan for v in solve],
            "cpu_ms": cpu,
            "frame_age_ms": 1000.0 * float(np.median(ages)) if ages else math.nan,
        }


def _percentiles(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {"median": math.nan, "p99": math.nan, "max": math.nan}
    return {"median": float(np.median(values)), "p99": float(np.percentile(values, 99)),
            "max": float(values.max())}
