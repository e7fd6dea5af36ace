"""One local update + solve of each scheme, and the time spent outside PIQP.

For every horizon H the same fleet (N robots, the five_plate fleet's model and weights) is
built once; each sample draws a new state, so PIQP's update sees new vectors every time, as
in a run. ``wall`` is the controller call measured with perf_counter; ``piqp`` is the same
update + solve call to PIQP (binding included) repeated at once with the very same vectors,
so it does the same solver work; ``overhead = wall - piqp`` is the Python work around the
solver (building the linear term and bounds, predicting the states, the convex combination).
``piqp_internal`` is PIQP's own timer (update_time + solve_time), which leaves out its binding.
"""

from __future__ import annotations

import dataclasses
import platform
import time

import numpy as np

from agent.formation_model import FormationModel
from agent.idmpc import IdmpcController
from agent.qp import DenseQP
from agent.reference import Reference
from agent.sdmpc import SdmpcController
from contract.config.fleet import FleetConfig, RobotSpec
from contract.config.scenario import load_scenario


def fleet_for(n_robots: int, horizon: int) -> FleetConfig:
    """The built-in fleet's model and weights with n_robots on a circle, and horizon H."""
    base = load_scenario("formation_acquisition").fleet
    angles = np.linspace(0.0, 2 * np.pi, n_robots, endpoint=False)
    robots = tuple(
        RobotSpec(f"r{i + 1}", i + 1, 0.8 * np.array([np.cos(a), np.sin(a)])) for i, a in enumerate(angles)
    )
    fleet = dataclasses.replace(base, robots=robots)
    return dataclasses.replace(fleet, controller=dataclasses.replace(fleet.controller, horizon=horizon))


def _stats(samples_us: list[float]) -> dict[str, float]:
    a = np.asarray(samples_us)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def bench_sdmpc(fleet: FleetConfig, samples: int, rng: np.random.Generator) -> dict:
    h, n = fleet.controller.horizon, fleet.n
    ctrl = SdmpcController(0, fleet)
    wall, piqp, internal = [], [], []
    for s in range(samples + 20):
        positions = rng.uniform(0.0, 4.0, (n, 2))
        x0 = np.concatenate([positions[0], rng.uniform(-0.3, 0.3, 2)])
        assumed = np.repeat(positions[:, None, :], h + 1, axis=1)
        ref = Reference.constant(rng.uniform(1.0, 3.0, 2), fleet.offsets_m, h)
        t0 = time.perf_counter()
        res = ctrl.step(x0, rng.uniform(-2.0, 2.0, 2), assumed, ref)
        dt = (time.perf_counter() - t0) * 1e6
        if s >= 20:  # the first solves include PIQP's setup
            wall.append(dt)
            piqp.append(_solver_call_us(ctrl.qp))
            internal.append(res.solve_time_us)
    return _summarise(wall, piqp, internal)


def bench_idmpc(fleet: FleetConfig, samples: int, rng: np.random.Generator) -> dict:
    n = fleet.n
    model = FormationModel(fleet)
    ctrls = [IdmpcController(i, fleet, model) for i in range(n)]
    wall, piqp, internal = [], [], []
    h = fleet.controller.horizon
    for s in range(samples + 20):
        positions = rng.uniform(0.0, 4.0, (n, 2))
        ref = Reference.constant(rng.uniform(1.0, 3.0, 2), fleet.offsets_m, h)
        for c in ctrls:
            c.begin_step(s, positions, ref)
        t0 = time.perf_counter()
        r = ctrls[0].solve_round()
        dt = (time.perf_counter() - t0) * 1e6
        if s >= 20:
            wall.append(dt)
            piqp.append(_solver_call_us(ctrls[0].qp))
            internal.append(r.solve_time_us)
    return _summarise(wall, piqp, internal)


def _solver_call_us(qp: DenseQP) -> float:
    """Wall time of PIQP's update + solve on the vectors of the last solve (same work again)."""
    t0 = time.perf_counter()
    qp.solve(**{k: v for k, v in qp.vectors.items() if k in ("c", "b", "h_l", "h_u")})
    return (time.perf_counter() - t0) * 1e6


def _summarise(wall: list[float], piqp: list[float], internal: list[float]) -> dict:
    w, p = np.asarray(wall), np.asarray(piqp)
    over = w - p
    return {
        "wall_us": _stats(wall),
        "piqp_us": _stats(piqp),
        "piqp_internal_us": _stats(internal),
        "overhead_us": _stats(list(over)),
        "overhead_share": float(np.median(over) / np.median(p)),
    }


def bench_solve(n_robots: int = 5, horizons: tuple[int, ...] = (10, 20, 30), samples: int = 300,
                seed: int = 0) -> dict:
    """Medians/p99/max per scheme and horizon; see the module docstring."""
    rng = np.random.default_rng(seed)
    out = {"robots": n_robots, "samples": samples, "machine": machine(), "results": []}
    for h in horizons:
        fleet = fleet_for(n_robots, h)
        for scheme, fn in (("sdmpc", bench_sdmpc), ("idmpc", bench_idmpc)):
            out["results"].append({"scheme": scheme, "horizon": h, **fn(fleet, samples, rng)})
    return out


def machine() -> dict:
    import os

    import piqp

    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
        "piqp": getattr(piqp, "__version__", "?"),
        "date": time.strftime("%Y-%m-%d"),
    }


def format_table(result: dict) -> str:
    lines = [
        f"N = {result['robots']}, {result['samples']} samples each; µs",
        "| scheme | H | wall median | wall p99 | PIQP median | outside PIQP median | share |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in result["results"]:
        lines.append(
            f"| {r['scheme']} | {r['horizon']} | {r['wall_us']['median']:.0f} | {r['wall_us']['p99']:.0f} | "
            f"{r['piqp_us']['median']:.0f} | {r['overhead_us']['median']:.0f} | "
            f"{100 * r['overhead_share']:.0f} % |"
        )
    return "\n".join(lines)
