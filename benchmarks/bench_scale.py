"""How the schemes scale with the number of robots: formation_acquisition for N = 3 ... 20.

Run: ``palanquin bench scale --robots 3,5,10,15,20 --json`` (or this file). Per N, the
scenario is ``formation_acquisition`` with a generated grid formation of N robots
(:func:`contract.config.scenario.with_robots`), and per scheme (SDMPC, IDMPC n_max = 2, the
central MPC), from one in-process lockstep run of ``steps`` steps
(:func:`benchmarks.bench_runtime.compute_floor`, the first steps left out):

- the local QP's size (variables, equality and inequality rows) and its PIQP time (PIQP's
  own timer) and ``qp.solve`` call time, median and p99 over every solve of the run;
- the work outside PIQP: each agent's step work (every resumption of its step generator) but
  its QP calls, per agent and step;
- the in-process critical path of one step with one core per agent (SDMPC: the chain of N
  solves; IDMPC: the slowest robot per round, n_max rounds; central: the slowest robot);
- the messages and bytes the agents publish per step;
- an agent's resident memory: one agent (its AgentNode and controller on an in-memory bus,
  a few solves) in a fresh process, with the memory after the imports alone;
- IDMPC's convergence to the central solution: along a central closed loop of the same
  formation (single integrators, as both schemes model the robots), at sampled steps, all N
  IDMPC controllers start from the central MPC's state (its shifted previous solution as the
  candidate: ``warm``; or every robot stopping in its first step, Algorithm 2's initial
  sequence: ``cold``) and iterate Jacobi rounds; the distance is the largest gap between the
  positions their iterate predicts and the central optimum's over the horizon, and the figure
  the rounds it takes to come within 1 cm and 1 mm, and the gap after n_max = 2 rounds.

Growth is fitted as a power law t = a N^b on the measured N (least squares in log-log).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.bench_runtime import TS_S, compute_floor, machine  # noqa: E402
from contract.config.scenario import ScenarioConfig, load_scenario, with_robots  # noqa: E402

SCHEMES = (("sdmpc", None), ("idmpc", 2), ("central", None))


def scenario_for(n: int, shape: str = "grid") -> ScenarioConfig:
    return with_robots(load_scenario("formation_acquisition"), n, shape)


def qp_size(scenario: ScenarioConfig, scheme: str) -> dict:
    """Robot r1's local QP (the central MPC: the whole problem)."""
    from agent.formation_model import FormationModel
    from agent.idmpc import CentralController, IdmpcController
    from agent.sdmpc import SdmpcController

    fleet = scenario.fleet
    if scheme == "sdmpc":
        qp = SdmpcController(0, fleet).qp
    elif scheme == "idmpc":
        qp = IdmpcController(0, fleet, FormationModel(fleet)).qp
    else:
        qp = CentralController(fleet).qp
    return {"variables": int(qp.n), "equalities": int(qp.m_eq), "inequalities": int(qp.m_in)}


_RSS_SCRIPT = """
import os, sys, numpy as np
def rss(): return int(open('/proc/self/statm').read().split()[1]) * os.sysconf('SC_PAGE_SIZE')
from agent.node import AgentNode
from contract.bus import MemoryHub
from contract.messages import PoseFrame
from contract.wire import Decoder
from agent.reference import Reference
from benchmarks.bench_scale import scenario_for
base = rss()
n, scheme = int(sys.argv[1]), sys.argv[2]
sc = scenario_for(n)
fleet = sc.fleet.with_scheme(scheme, 2 if scheme == "idmpc" else None)
node = AgentNode(fleet, fleet.ids[0], MemoryHub(ts_s=fleet.controller.ts_s).connect(Decoder.for_fleet(fleet)),
                 lockstep=True)
ref = Reference.constant(sc.reference.com_m, fleet.offsets_m, fleet.controller.horizon)
for k in range(3):
    f = PoseFrame(k, 0.0, sc.start_m, np.zeros(n), np.zeros((n, 2)), np.ones(n), np.ones(n, bool))
    core = node.core
    if scheme == "sdmpc":
        core.begin_step(f, ref); core.solve()
    elif scheme == "idmpc":
        core.begin_step(f, ref); core.solve_round(); core.solve_round()
    else:
        core.step(f, ref)
print(base, rss())
"""


def agent_rss_mb(n: int, scheme: str) -> dict:
    """One agent's resident memory in a fresh process [MB]: after the imports, and with its
    node and controller built and a few solves done."""
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", _RSS_SCRIPT, str(n), scheme], capture_output=True, text=True,
                         cwd=root, env=dict(os.environ, PYTHONPATH=str(root)), check=True, timeout=300)
    base, full = map(int, out.stdout.split()[-2:])
    return {"imports_mb": base / 2**20, "agent_mb": full / 2**20}


def idmpc_convergence(scenario: ScenarioConfig, samples: tuple[int, ...] = (2, 5, 10, 20),
                      rounds_max: int = 300) -> dict:
    """Rounds of IDMPC's Jacobi iteration to reach the central optimum (see the module doc)."""
    from agent.core import integrate_velocities
    from agent.formation_model import FormationModel, shift_sequence
    from agent.idmpc import CentralController, IdmpcController
    from agent.reference import Reference

    fleet = scenario.fleet
    n, h, ts = fleet.n, fleet.controller.horizon, fleet.controller.ts_s
    model = FormationModel(fleet)
    central = CentralController(fleet, model)
    ctrls = [IdmpcController(i, fleet, model) for i in range(n)]
    ref = Reference.constant(scenario.reference.com_m, fleet.offsets_m, h)
    positions = scenario.start_m.copy()
    out: dict[str, list] = {"warm": [], "cold": []}
    for k in range(max(samples) + 1):
        # the central MPC's state before step k: its previous solution shifted (the candidate)
        cand_u, cand_v = central.u.copy(), central.v_prev.copy()
        if k > 0:
            for j in range(n):
                cand_u[j], applied = shift_sequence(cand_u[j])
                cand_v[j] += applied
        res = central.step(positions, ref)
        if k in samples:
            best = integrate_velocities(positions, cand_v, res.u, ts)
            for kind in ("warm", "cold"):
                for c in ctrls:
                    c.k = None
                    c.v_prev = cand_v.copy()
                    if kind == "warm":
                        c.u = cand_u.copy()
                    else:
                        c.u[:] = 0.0
                        c.u[:, 0] = -cand_v
                    c.begin_step(k, positions, ref)
                gaps = []
                for _ in range(rounds_max):
                    its = [c.solve_round().iterate for c in ctrls]
                    for c in ctrls:
                        for it in its:
                            c.receive(it)
                    u = np.stack([c.u[c.index] for c in ctrls])
                    gaps.append(float(np.linalg.norm(integrate_velocities(positions, cand_v, u, ts) - best,
                                                     axis=2).max()))
                    if gaps[-1] < 1e-3:
                        break
                out[kind].append(gaps)
        positions = positions + ts * res.velocities  # the model both schemes plan with

    def first(gaps: list[float], tol: float) -> int | None:
        return next((r + 1 for r, g in enumerate(gaps) if g < tol), None)

    summary = {}
    for kind, runs in out.items():
        summary[kind] = {
            "rounds_to_1cm": [first(g, 1e-2) for g in runs],
            "rounds_to_1mm": [first(g, 1e-3) for g in runs],
            "gap_after_1_round_m": max(g[0] for g in runs),
            "gap_after_2_rounds_m": max(g[min(1, len(g) - 1)] for g in runs),
            "samples": list(samples),
        }
    return summary


def fit_power(ns: list[int], values: list[float]) -> dict:
    """t = a N^b by least squares on log t, log N; b ~ 1 linear, ~ 2 quadratic."""
    x, y = np.log(np.asarray(ns, float)), np.log(np.asarray(values, float))
    b, log_a = np.polyfit(x, y, 1)
    return {"exponent": float(b), "coefficient": float(np.exp(log_a))}


def bench_scale(robots: tuple[int, ...] = (3, 5, 10, 15, 20), steps: int = 25, shape: str = "grid",
                rss: bool = True, central_max: int = 10) -> dict:
    """See the module docstring. The central MPC's in-process run (every agent solves the whole
    dense problem of 2 N H variables, a Cholesky of cubic cost per iteration) only up to
    ``central_max`` robots; its solution is computed for the convergence study at every N."""
    out = {"machine": machine(), "date_utc": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
           "load_average_start": os.getloadavg(), "steps": steps, "shape": shape, "results": []}
    for n in robots:
        sc = scenario_for(n, shape)
        row = {"robots": n, "schemes": {}}
        for scheme, iterations in SCHEMES:
            if scheme == "central" and n > central_max:
                continue
            t0 = time.perf_counter()
            with tempfile.TemporaryDirectory() as d:
                fl = compute_floor(scheme, iterations, steps * TS_S, Path(d), sc)
            entry = {"qp": qp_size(sc, scheme), **fl, "bench_s": time.perf_counter() - t0}
            if rss:
                entry["rss"] = agent_rss_mb(n, scheme)
            row["schemes"][scheme] = entry
        row["idmpc_convergence"] = idmpc_convergence(sc)
        out["results"].append(row)
        print(f"N = {n} done", file=sys.stderr, flush=True)
    ns = [r["robots"] for r in out["results"]]
    fits = {}
    if len(ns) >= 2:
        for scheme, _ in SCHEMES:
            per = [r["schemes"][scheme] for r in out["results"] if scheme in r["schemes"]]
            ns = [r["robots"] for r in out["results"] if scheme in r["schemes"]]
            if len(ns) < 2:
                continue
            fits[scheme] = {
                name: fit_power(ns, [get(p) for p in per]) for name, get in (
                    ("piqp_median", lambda p: p["piqp_ms"]["median"]),
                    ("critical_path_median", lambda p: p["critical_path_compute_ms"]["median"]),
                    ("outside_qp_median", lambda p: p["outside_qp_per_agent_step_ms"]["median"]),
                    ("bytes_per_step", lambda p: p["bytes_per_step"]),
                )
            }
    out["fits"] = fits
    out["load_average_end"] = os.getloadavg()
    return out


def plot(result: dict, path: Path) -> None:
    """Six panels against N: PIQP time, critical path, work outside PIQP, bytes per step,
    resident memory, IDMPC gap after n_max = 2 rounds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ns = [r["robots"] for r in result["results"]]
    fig, axes = plt.subplots(2, 3, figsize=(14, 8))
    panels = [
        ("local QP: PIQP time, median [ms]", lambda e: e["piqp_ms"]["median"]),
        ("critical path of one step, in process, median [ms]",
         lambda e: e["critical_path_compute_ms"]["median"]),
        ("work outside PIQP per agent-step, median [ms]",
         lambda e: e["outside_qp_per_agent_step_ms"]["median"]),
        ("bytes published per step", lambda e: e["bytes_per_step"]),
        ("one agent's resident memory [MB]", lambda e: e.get("rss", {}).get("agent_mb", np.nan)),
    ]
    for ax, (title, get) in zip(axes.ravel(), panels, strict=False):
        for scheme, _ in SCHEMES:
            label = {"sdmpc": "SDMPC", "idmpc": "IDMPC n_max = 2", "central": "central"}[scheme]
            got = [(r["robots"], get(r["schemes"][scheme]))
                   for r in result["results"] if scheme in r["schemes"]]
            ax.plot([g[0] for g in got], [g[1] for g in got], "o-", label=label)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("robots N")
        ax.grid(True, alpha=0.3)
        if "memory" not in title:
            ax.set_yscale("log")
    axes[0, 0].legend()
    ax = axes[1, 2]
    for kind in ("warm", "cold"):
        ax.plot(ns, [r["idmpc_convergence"][kind]["gap_after_2_rounds_m"] * 100 for r in result["results"]],
                "o-", label=f"after 2 rounds ({kind} start)")
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="1 cm")
    ax.set_yscale("log")
    ax.set_title("IDMPC: largest gap to the central plan [cm]", fontsize=10)
    ax.set_xlabel("robots N")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(f"formation_acquisition, {result['shape']} formations, {result['date_utc']}, "
                 f"{result['machine']['cpu']}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def format_table(result: dict) -> str:
    """One row per N and scheme (medians; ms unless stated)."""
    lines = ["| N | scheme | QP vars / eq / ineq | PIQP median / p99 | qp.solve median | outside PIQP "
             "per agent-step | critical path median / p99 | messages / kB per step | agent RSS [MB] |",
             "| ---: | --- | --- | --- | ---: | ---: | --- | --- | ---: |"]
    for r in result["results"]:
        for scheme, e in r["schemes"].items():
            q, p, cp = e["qp"], e["piqp_ms"], e["critical_path_compute_ms"]
            rss = e.get("rss", {}).get("agent_mb", float("nan"))
            size = f"{q['variables']} / {q['equalities']} / {q['inequalities']}"
            lines.append(f"| {r['robots']} | {scheme} | {size} "
                         f"| {p['median']:.3f} / {p['p99']:.3f} | {e['qp_call_ms']['median']:.3f} "
                         f"| {e['outside_qp_per_agent_step_ms']['median']:.2f} "
                         f"| {cp['median']:.2f} / {cp['p99']:.2f} "
                         f"| {e['messages_per_step']:.0f} / {e['bytes_per_step'] / 1e3:.1f} | {rss:.0f} |")
    lines += ["", "| N | IDMPC start | rounds to 1 cm | rounds to 1 mm | gap after 1 round [cm] "
              "| after 2 [cm] |",
              "| ---: | --- | --- | --- | ---: | ---: |"]
    for r in result["results"]:
        for kind, c in r["idmpc_convergence"].items():
            lines.append(f"| {r['robots']} | {kind} | {c['rounds_to_1cm']} | {c['rounds_to_1mm']} "
                         f"| {100 * c['gap_after_1_round_m']:.2f} | {100 * c['gap_after_2_rounds_m']:.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="3,5,10,15,20", help="comma-separated N")
    ap.add_argument("--steps", type=int, default=25)
    ap.add_argument("--plot", type=Path, help="write the pictures to this PNG")
    args = ap.parse_args(argv)
    result = bench_scale(tuple(int(x) for x in args.robots.split(",")), args.steps)
    if args.plot:
        plot(result, args.plot)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
