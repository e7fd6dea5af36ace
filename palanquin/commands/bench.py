"""``palanquin bench WHAT``: benchmarks (not tests). Figures go to docs/benchmarks.md."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from contract.config.fleet import DENSE_QP_MAX, HORIZON_MAX, ROBOTS_MAX
from palanquin.commands._common import DURATION, CommandLineError, Number, NumberList

ROBOTS = Number(ge=2, le=ROBOTS_MAX, integer=True)
REPEATS = Number(ge=1, le=100_000, integer=True)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="measure speed (solver, simulator, ...)")
    what = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    s = what.add_parser("solve", help="one local update+solve of SDMPC and IDMPC")
    s.add_argument("--robots", type=ROBOTS, default=5)
    s.add_argument("--horizon", type=Number(ge=2, le=HORIZON_MAX, integer=True), action="append",
                   help="H (repeatable; default 10, 20, 30)")
    s.add_argument("--samples", type=REPEATS, default=300)
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    s.add_argument("--tolerances", action="store_true",
                   help="instead: accuracy and time of the local solves at PIQP tolerances 1e-9 ... 1e-5")
    s.add_argument("--separation", action="store_true",
                   help="instead: the robot-robot separation constraint off / inactive / active side by side")
    s.set_defaults(func=solve)
    m = what.add_parser("sim", help="the plate simulator alone: real-time factor")
    m.add_argument("--robots", type=ROBOTS, default=5)
    m.add_argument("--dt", type=Number(gt=0.0, ge=1.0e-4, le=0.05), default=0.002,
                   help="physics step [s] (as physics.dt_s)")
    m.add_argument("--duration", type=DURATION, default=20.0, help="simulated time per repeat [s]")
    m.add_argument("--repeats", type=REPEATS, default=3)
    m.set_defaults(func=sim)
    c = what.add_parser("scale", help="both schemes and the central MPC for N robots (formation_acquisition)")
    c.add_argument("--robots", type=NumberList(ge=2, le=ROBOTS_MAX, integer=True), default="3,5,10,15,20",
                   help="comma-separated N (3-20 measured)")
    c.add_argument("--steps", type=Number(ge=6, le=10_000, integer=True), default=25,
                   help="lockstep steps per scheme and N (the first 5 are left out)")
    c.add_argument("--shape", default="grid", choices=("grid", "ring", "two_rows"))
    c.add_argument("--plot", type=Path, help="also write the pictures against N to this PNG")
    c.add_argument("--json", action="store_true", help="print JSON instead of a table")
    c.set_defaults(func=scale)
    n = what.add_parser("navigation", help="mapping, planning and timing per call")
    n.add_argument("--repeats", type=REPEATS, default=20)
    n.set_defaults(func=navigation)
    r = what.add_parser("recording", help="the swarm's step time with and without `palanquin record`")
    r.add_argument("--duration", type=Number(gt=0.0, le=3600.0), default=20.0,
                   help="seconds per run (real time)")
    r.add_argument("--pairs", type=Number(ge=1, le=100, integer=True), default=2,
                   help="runs without and with recording, alternating")
    r.set_defaults(func=recording)


def solve(args: argparse.Namespace) -> int:
    from benchmarks.bench_solve import bench_solve, bench_tolerances, format_table

    if args.tolerances:
        print(json.dumps(bench_tolerances(args.samples), indent=2))
        return 0
    if args.separation:
        from benchmarks.bench_solve import bench_separation, format_separation

        res = bench_separation(args.robots, (args.horizon or [20])[0], args.samples)
        print(json.dumps(res, indent=2) if args.json else format_separation(res))
        return 0
    horizons = tuple(args.horizon or (10, 20, 30))
    if 2 * args.robots * max(horizons) > DENSE_QP_MAX:  # as controller.horizon in a fleet file
        raise CommandLineError("--horizon", f"2 N H must be <= {DENSE_QP_MAX} (the dense IDMPC QP), got "
                               f"2 x {args.robots} x {max(horizons)}")
    result = bench_solve(args.robots, horizons, args.samples)
    print(json.dumps(result, indent=2) if args.json else format_table(result))
    return 0


def sim(args: argparse.Namespace) -> int:
    from benchmarks.bench_sim import bench_sim

    print(json.dumps(bench_sim(args.robots, args.dt, args.duration, args.repeats), indent=2))
    return 0


def navigation(args: argparse.Namespace) -> int:
    from benchmarks.bench_navigation import bench_navigation

    print(json.dumps(bench_navigation(args.repeats), indent=2, default=float))
    return 0


def recording(args: argparse.Namespace) -> int:
    from benchmarks.bench_recording import bench_recording, markdown

    result = bench_recording(args.duration, args.pairs)
    print(json.dumps(result, indent=2))
    print(markdown(result))
    return 0


def scale(args: argparse.Namespace) -> int:
    from benchmarks.bench_scale import bench_scale, format_table, plot

    robots = tuple(int(n) for n in args.robots)
    result = bench_scale(robots, args.steps, args.shape)
    if args.plot:
        plot(result, args.plot)
    print(json.dumps(result, indent=2) if args.json else format_table(result))
    return 0
