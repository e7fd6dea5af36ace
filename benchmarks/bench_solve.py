"""One local update + solve of each scheme, and the time spent outside PIQP.

For every horizon H the same fleet (N robots, the five_plate fleet's model and weights) is
built once; each sample draws a new state, so PIQP's update sees new vectors every time, as
in a run. ``wall`` is the controller call measured with perf_counter; ``piqp`` is the same
update + solve call to PIQP (binding included) repeated at once with the very same vectors,
so it does the same solver work; ``overhead = wall - piqp`` is the Python work around the
solver (building the linear term and bounds, predicting the states, the convex combination).
``piqp_internal`` is PIQP's own timer (update_time + solve_time), which leaves out its binding.
``piqp_raw`` is PIQP's ``update`` + ``solve`` called directly on the solver object with the
same vectors (no project code at all): ``wall / piqp_raw`` is how close the project's call is
to a bare PIQP solve of the same QP, measured side by side.

:func:`bench_tolerances` measures what looser PIQP tolerances cost in accuracy (inputs against a
solve at 1e-10) and buy in time, on the same random problems.
"""

from __future__ import annotations

import dataclasses
import platform
import time

import numpy as np

from agent.formation_model import FormationModel
from agent.idmpc import IdmpcController
from agent.qp import AxisQP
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
    wall, piqp, internal, raw = [], [], [], []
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
            raw.append(_piqp_raw_us(ctrl.qp))
    return _summarise(wall, piqp, internal, raw)


def bench_idmpc(fleet: FleetConfig, samples: int, rng: np.random.Generator) -> dict:
    n = fleet.n
    model = FormationModel(fleet)
    ctrls = [IdmpcController(i, fleet, model) for i in range(n)]
    wall, piqp, internal, raw = [], [], [], []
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
            raw.append(_piqp_raw_us(ctrls[0].qp))
    return _summarise(wall, piqp, internal, raw)


def _solver_call_us(qp: AxisQP) -> float:
    """Wall time of PIQP's update + solve on the vectors of the last solve (same work again)."""
    t0 = time.perf_counter()
    qp.solve()  # the vectors are still those of the last solve (written in place by the controller)
    return (time.perf_counter() - t0) * 1e6


def _piqp_raw_us(qp: AxisQP) -> float:
    """Wall time of PIQP's own update + solve on the solver objects (one per axis, or one),
    the last solve's vectors."""
    calls = qp.parts
    t0 = time.perf_counter()
    for solver, vectors in calls:
        solver.update(**vectors)
        solver.solve()
    return (time.perf_counter() - t0) * 1e6


def _summarise(wall: list[float], piqp: list[float], internal: list[float], raw: list[float]) -> dict:
    w, p = np.asarray(wall), np.asarray(piqp)
    over = w - p
    return {
        "wall_us": _stats(wall),
        "piqp_us": _stats(piqp),
        "piqp_internal_us": _stats(internal),
        "piqp_raw_us": _stats(raw),
        "overhead_us": _stats(list(over)),
        "overhead_share": float(np.median(over) / np.median(p)),
        "wall_over_piqp_raw": float(np.median(w) / np.median(raw)),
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


def bench_separation(n_robots: int = 5, horizon: int = 20, samples: int = 300, seed: int = 0) -> dict:
    """The separation constraint's cost, side by side in one run (agent/separation.py).

    Per sample one random situation, solved in turn (the order rotating) three ways by the same
    controllers: *off* — the paper's problem (no neighbour positions given: the path of every
    run before the constraint); *inactive* — the constraint on, every neighbour beyond the
    activation distance (the per-axis path after the activation check); *active* — the
    constraint on and robot 1 within 0.1-0.6 m of robot 0's rim, closing in (the whole
    problem with its half-planes and one slack). Wall time of the controller call [µs]; for
    IDMPC one round of robot 0."""
    fleet = fleet_for(n_robots, horizon)
    h, n = horizon, n_robots
    rng = np.random.default_rng(seed)
    sd = SdmpcController(0, fleet)
    model = FormationModel(fleet)
    idm = [IdmpcController(i, fleet, model) for i in range(n)]
    modes = ("off", "inactive", "active")
    times = {(scheme, m): [] for scheme in ("sdmpc", "idmpc") for m in modes}
    counts = {(scheme, m): 0 for scheme in ("sdmpc", "idmpc") for m in modes}
    d = fleet.robot.diameter_m
    for s in range(samples + 20):
        own = rng.uniform(3.0, 5.0, 2)
        ring = own + 5.0 * np.array([[np.cos(a), np.sin(a)] for a in rng.uniform(0, 2 * np.pi, n)])
        away = rng.normal(size=2)
        away /= np.linalg.norm(away)
        near = own + away * (d + rng.uniform(0.1, 0.6))
        ref = Reference.constant(own + rng.uniform(-1.0, 1.0, 2), fleet.offsets_m, h)
        x0 = np.concatenate([own, rng.uniform(-0.3, 0.3, 2)])
        u_prev = rng.uniform(-2.0, 2.0, 2)
        for m in np.roll(modes, s % 3):
            positions = ring.copy()
            positions[0] = own
            if m == "active":
                positions[1] = near
            held = np.repeat(positions[:, None, :], h + 1, axis=1)
            if m == "active":
                held[1] -= np.arange(h + 1)[:, None] * fleet.controller.ts_s * 0.3 * away
            t0 = time.perf_counter()
            res = sd.step(x0, u_prev, held, ref, obstacles=None if m == "off" else held, guess=held[0])
            dt = (time.perf_counter() - t0) * 1e6
            if s >= 20:
                times["sdmpc", m].append(dt)
                counts["sdmpc", m] += bool(res.neighbours)
            for c in idm:
                c.reset(np.zeros((n, 2)))
                c._heard = dict.fromkeys(range(n), s)
                c.begin_step(s + 1, positions, ref, stale=None if m == "off" else ())
            if m == "active":
                idm[0].u[1, :, :] = 0.0
                idm[0].v_prev[1] = -0.3 * away
            t0 = time.perf_counter()
            r = idm[0].solve_round()
            dt = (time.perf_counter() - t0) * 1e6
            if s >= 20:
                times["idmpc", m].append(dt)
                counts["idmpc", m] += bool(r.neighbours)
    rows = []
    for (scheme, m), t in times.items():
        rows.append({"scheme": scheme, "mode": m, "samples": len(t), "constrained": counts[scheme, m],
                     **{f"wall_{k}_us": v for k, v in _stats(t).items()}})
    return {"robots": n, "horizon": h, "machine": machine(), "results": rows}


def format_separation(result: dict) -> str:
    lines = [f"N = {result['robots']}, H = {result['horizon']}; µs",
             "| scheme | mode | samples constrained | wall median | wall p99 |",
             "| --- | --- | --- | --- | --- |"]
    for r in result["results"]:
        lines.append(f"| {r['scheme']} | {r['mode']} | {r['constrained']} / {r['samples']} | "
                     f"{r['wall_median_us']:.0f} | {r['wall_p99_us']:.0f} |")
    return "\n".join(lines)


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
        "| scheme | H | wall median | wall p99 | PIQP median | outside PIQP median | share "
        "| bare PIQP median | wall / bare |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in result["results"]:
        lines.append(
            f"| {r['scheme']} | {r['horizon']} | {r['wall_us']['median']:.0f} | {r['wall_us']['p99']:.0f} | "
            f"{r['piqp_us']['median']:.0f} | {r['overhead_us']['median']:.0f} | "
            f"{100 * r['overhead_share']:.0f} % | {r['piqp_raw_us']['median']:.0f} | "
            f"{r['wall_over_piqp_raw']:.2f} |"
        )
    return "\n".join(lines)


def bench_tolerances(samples: int = 300, seed: int = 0) -> list[dict]:
    """Per tolerance level: the largest input error against a solve at 1e-10 (SDMPC [N], one
    IDMPC round from rest [m/s]) and the median wall time of the call, five_plate r1, H = 20."""
    from contract.config.fleet import SolverConfig

    fleet = fleet_for(5, 20)
    h, n = 20, 5
    rng = np.random.default_rng(seed)
    problems = []
    for _ in range(samples):
        positions = rng.uniform(0.0, 4.0, (n, 2))
        x0 = np.concatenate([positions[0], rng.uniform(-0.3, 0.3, 2)])
        problems.append((x0, rng.uniform(-2.0, 2.0, 2), np.repeat(positions[:, None, :], h + 1, axis=1),
                         Reference.constant(rng.uniform(1.0, 3.0, 2), fleet.offsets_m, h), positions))

    def with_solver(tol: float) -> FleetConfig:
        solver = SolverConfig(eps_abs=tol, eps_rel=tol / 10, eps_gap_abs=tol, eps_gap_rel=tol / 10,
                              max_iter=200)
        return dataclasses.replace(fleet, controller=dataclasses.replace(fleet.controller, solver=solver))

    def run(tol: float) -> tuple[list, list, list, list]:
        f = with_solver(tol)
        sd = SdmpcController(0, f)
        idm = IdmpcController(0, f, FormationModel(f))
        u_sd, t_sd, v_id, t_id = [], [], [], []
        for k, (x0, up, assumed, ref, positions) in enumerate(problems):
            t0 = time.perf_counter()
            u_sd.append(sd.step(x0, up, assumed, ref).inputs)
            t_sd.append(time.perf_counter() - t0)
            idm.reset(np.zeros((n, 2)))
            idm.begin_step(k, positions, ref)
            t0 = time.perf_counter()
            idm.solve_round()
            t_id.append(time.perf_counter() - t0)
            v_id.append(idm.planned_velocities())
        return u_sd, t_sd, v_id, t_id

    best_u, _, best_v, _ = run(1e-10)
    out = []
    for tol in (1e-9, 1e-8, 1e-7, 1e-6, 1e-5):
        u, t_u, v, t_v = run(tol)
        out.append({
            "eps_abs": tol, "eps_rel": tol / 10, "eps_gap_abs": tol, "eps_gap_rel": tol / 10,
            "sdmpc_max_input_error_n": float(max(np.abs(a - b).max()
                                                 for a, b in zip(u, best_u, strict=True))),
            "sdmpc_wall_median_us": float(np.median(t_u[20:]) * 1e6),
            "idmpc_max_velocity_error_m_s": float(max(np.abs(a - b).max()
                                                      for a, b in zip(v, best_v, strict=True))),
            "idmpc_wall_median_us": float(np.median(t_v[20:]) * 1e6),
        })
    return out
