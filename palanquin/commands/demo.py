"""``palanquin demo``: the main job a newcomer runs first (``make demo``).

1. The laptop swarm: ``palanquin swarm plate_transport`` — the simulator peer and one agent
   process per robot on real Zenoh sessions (peer mode on 127.0.0.1, no router), carrying the
   plate through the unknown world; its pictures and video.
2. Both schemes on formation_acquisition in one process, side by side (paper Figure 2).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from palanquin.commands._common import output_dir


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the swarm carrying the plate, and both schemes side by side")
    p.add_argument("--out", type=output_dir, default=Path("runs/demo"), help="where the runs go")
    p.add_argument("--scheme", default="sdmpc", choices=("sdmpc", "idmpc"), help="the swarm's scheme")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    import logging

    from contract.config.scenario import load_scenario
    from palanquin.evidence import write_comparison, write_run
    from palanquin.runner import run
    from palanquin.swarm import run_swarm

    logging.getLogger("palanquin.swarm").setLevel(logging.WARNING)  # the demo prints its own lines
    swarm_out = args.out / f"plate_transport-{args.scheme}-swarm"
    print(f"1/2 the swarm: simulator peer + 5 agent processes on Zenoh, plate_transport ({args.scheme}) ...")
    s = run_swarm("plate_transport", scheme=args.scheme, iterations=2 if args.scheme == "idmpc" else None,
                  lockstep=True, out=swarm_out)
    plate = s["plate"]
    print(f"    plate delivered: {plate['delivered']} (goal error {plate['goal_error_m'] * 100:.1f} cm, "
          f"slip {plate['max_slip_m'] * 1000:.1f} mm), {s['replans']} replans, smallest formation scale "
          f"{s['min_formation_scale']:.2f}, collisions {s['collisions']['total']}; step time median "
          f"{s['step_time_ms']['median']:.1f} ms")
    print(f"    video: {swarm_out / 'run.mp4'}   snapshots: {swarm_out / 'topdown.png'}")
    print(f"    y-velocities (Figure 6): {swarm_out / 'y_velocities.png'}")
    print(f"    summary: {swarm_out / 'summary.json'}   process logs: {swarm_out / 'logs'}")

    print("2/2 formation_acquisition, SDMPC and IDMPC (n_max = 1), in one process ...")
    base = load_scenario("formation_acquisition")
    results = {}
    for scheme in ("sdmpc", "idmpc"):
        scenario = dataclasses.replace(base, fleet=base.fleet.with_scheme(scheme))
        results[scheme] = run(scenario)
        fa = write_run(results[scheme], args.out / f"formation_acquisition-{scheme}")
        print(f"    {scheme}: COM error after {fa['sim_time_s']:.0f} s: "
              f"{fa['com_error_final_m'] * 1000:.2f} mm, "
              f"largest constraint excess {max(fa['constraint_violation'].values()):.1e}")
    compare = args.out / "formation_acquisition-compare.png"
    if write_comparison(results, compare):
        print(f"    both schemes side by side (Figure 2): {compare}")
    return 0
