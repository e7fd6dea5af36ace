"""``palanquin run SCENARIO``: one scenario in one process, lockstep, and its evidence."""

from __future__ import annotations

import argparse
import dataclasses
import logging
from pathlib import Path

from contract.config.fleet import SCHEMES
from contract.config.scenario import load_scenario
from palanquin.commands._common import (
    DURATION,
    ITERATIONS,
    add_formation_args,
    check_duration,
    output_dir,
    with_formation,
)

log = logging.getLogger("palanquin.run")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a scenario in one process (lockstep) and write its evidence")
    p.add_argument("scenario", help="built-in scenario name or path to a scenario YAML")
    p.add_argument("--scheme", choices=SCHEMES, help="override the fleet's controller scheme")
    p.add_argument("--iterations", type=ITERATIONS, help="IDMPC iterations per step (n_max)")
    p.add_argument("--duration", type=DURATION, help="simulated duration [s] (default: the scenario's)")
    p.add_argument("--offset-free", choices=("on", "off"),
                   help="override controller.offset_free for the scheme run (the disturbance estimate)")
    p.add_argument("--out", type=output_dir, help="run directory (default runs/<scenario>-<scheme>)")
    p.add_argument("--record", action="store_true",
                   help="also write every message of the run to DIR/run.mcap (docs/recording.md)")
    add_formation_args(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    scenario = with_formation(load_scenario(args.scenario), args)
    fleet = scenario.fleet.with_scheme(args.scheme, args.iterations)
    if args.offset_free is not None:
        fleet = fleet.with_offset_free(args.offset_free == "on")
    scenario = dataclasses.replace(scenario, fleet=fleet)
    check_duration(args.duration, scenario)

    from palanquin.evidence import write_run  # after the checks: a bad input is reported at once
    from palanquin.runner import run
    out = args.out or Path("runs") / f"{scenario.name}-{fleet.controller.scheme}"
    recording = out / "run.mcap" if args.record else None
    result = run(scenario, duration_s=args.duration, record=recording)
    summary = write_run(result, out)
    # distance to where the mission ends, not to the reference (which may never have moved)
    print(
        f"{scenario.name} [{fleet.controller.scheme}] {summary['steps']} steps: {summary['outcome']}, "
        f"goal error final {summary['goal_error_final_m']:.4f} m, COM tracking rms "
        f"{summary['com_error_rms_m']:.3f} m, formation rms {summary['formation_error_rms_m']:.3f} m, "
        f"solve median {summary['solve_time_us']['median']:.0f} us"
    )
    c = summary["collisions"]
    if c["total"]:
        first = summary["collision_events"][0]
        other = first.get("obstacle", first.get("other_robot"))
        print(f"{c['total']} collisions, the first at t = {first['t_s']:.1f} s: {first['robot']} and "
              f"{other}, {first['penetration_m'] * 100:.1f} cm deep")
    print(f"evidence in {out}/: summary.json, trace.csv, {', '.join(summary['pictures'])}"
          + (", run.mcap" if recording is not None else ""))
    if summary["outcome"] in ("unreachable", "stuck"):
        log.error("%s: %s", summary["outcome"], summary["outcome_reason"])
        return 1
    return 0
