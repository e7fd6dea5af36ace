"""Benchmark of the simulator alone: robots + plate (FEM, unilateral contact, friction).

``bench_sim()`` returns a dict of figures; ``palanquin bench sim`` prints it. Run directly:

    .venv/bin/python benchmarks/bench_sim.py [--robots 5] [--dt 0.002] [--duration 20]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import replace

import numpy as np

from contract.config.fleet import RobotSpec
from contract.config.scenario import load_scenario
from contract.messages import Command, CommandMode
from sim.simulator import Simulator


def _setup(n_robots: int, physics_dt_s: float):
    sc = load_scenario("plate_hold")
    fleet = sc.fleet
    if n_robots != fleet.n:
        if n_robots < 3:
            raise ValueError(f"n_robots: the plate needs at least 3, got {n_robots}")
        ang = 2 * np.pi * np.arange(n_robots) / n_robots
        offsets = np.column_stack([0.8 * np.cos(ang), 0.5 * np.sin(ang)])
        offsets -= offsets.mean(axis=0)
        robots = tuple(RobotSpec(f"r{i + 1}", i + 1, offsets[i]) for i in range(n_robots))
        fleet = replace(fleet, robots=robots)
    centre = sc.plate.pose[0:2]
    start = centre + fleet.offsets_m
    physics = replace(sc.physics, dt_s=physics_dt_s)
    return sc, fleet, start, physics


def bench_sim(
    n_robots: int = 5, physics_dt_s: float = 0.002, duration_s: float = 20.0, repeats: int = 3
) -> dict:
    """Time the simulator stepping robots and plate along a gently curving path.

    Velocity commands (the velocity loop runs as on the robots) trace a circle of 1.2 m radius at
    0.3 m/s, so the plate is always accelerating: contacts creep, the contact problem is re-solved
    whenever a contact moved more than ``physics.contact_update_m`` on the plate.

    Returns
    -------
    dict with the set-up time (FEM and condensation), the stepping wall time, the real-time
    factor (median and best of ``repeats`` runs: the best is the least disturbed by other load),
    microseconds per physics step, how many contact problems were solved (and by PIQP), the
    worst case of a contact solve at every step, and the same run without a plate.
    """
    sc, fleet, start, physics = _setup(n_robots, physics_dt_s)
    walls = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        sim = Simulator(fleet, start, plate=sc.plate, physics=physics)
        setup_s = time.perf_counter() - t0
        steps = round(duration_s / sim.ts_s)
        t0 = time.perf_counter()
        for k in range(steps):
            sim.advance(_circle_commands(k, sim.ts_s, fleet.n))
        walls.append(time.perf_counter() - t0)
    wall_s = float(np.median(walls))
    state = sim.plate_state

    def commands(k: int) -> list[Command]:
        return _circle_commands(k, sim.ts_s, fleet.n)

    bare = Simulator(fleet, start)
    t0 = time.perf_counter()
    for k in range(steps):
        bare.advance(commands(k))
    bare_wall_s = time.perf_counter() - t0

    # Worst case: the contact problem solved at every physics step.
    every = Simulator(fleet, start, plate=sc.plate, physics=replace(physics, contact_update_m=0.0))
    every_steps = max(1, steps // 4)
    t0 = time.perf_counter()
    for k in range(every_steps):
        every.advance(commands(k))
    every_wall_s = time.perf_counter() - t0
    every_s_sim = every_steps * sim.ts_s

    physics_steps = steps * sim.n_phys_ts
    return {
        "n_robots": fleet.n,
        "physics_dt_s": sim.dt_s,
        "plate_mesh": list(sc.plate.mesh),
        "simulated_s": steps * sim.ts_s,
        "setup_s": round(setup_s, 4),
        "wall_s": round(wall_s, 4),
        "real_time_factor": round(steps * sim.ts_s / wall_s, 2),
        "best_real_time_factor": round(steps * sim.ts_s / min(walls), 2),
        "us_per_physics_step": round(1e6 * wall_s / physics_steps, 2),
        "physics_steps": physics_steps,
        "contact_solves": sim.contact_solves,
        "piqp_solves": sim.plate.solver.piqp_solves,
        "plate_dropped": bool(state.dropped),
        "max_slip_m": float(state.slip_distance_m.max()),
        "robots_only_real_time_factor": round(steps * sim.ts_s / bare_wall_s, 1),
        "resolve_every_step_real_time_factor": round(every_s_sim / every_wall_s, 2),
        "machine": f"{platform.machine()} {_cpu_model()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}",
    }


def _circle_commands(k: int, ts_s: float, n: int) -> list[Command]:
    t = k * ts_s
    v = 0.3 * np.array([-np.sin(t / 4.0), np.cos(t / 4.0)])  # 0.3 m/s around a 1.2 m circle
    return [Command(i, k, CommandMode.VELOCITY, np.zeros(2), v) for i in range(n)]


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=5)
    p.add_argument("--dt", type=float, default=0.002)
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    print(json.dumps(bench_sim(args.robots, args.dt, args.duration, args.repeats), indent=2))


if __name__ == "__main__":
    main()
