"""``palanquin swarm SCENARIO``: the simulator peer and one agent process per robot on this machine.

Real Zenoh sessions on 127.0.0.1 with multicast off; ``--listen tcp/127.0.0.1:PORT`` opens an
extra endpoint on the simulator peer through which any Zenoh client can join and listen. The
run directory is that of ``palanquin run`` plus the step-latency figures of the agents'
telemetry and the processes' logs in ``DIR/logs/``. See docs/swarm.md.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from contract.config.fleet import SCHEMES
from palanquin.commands._common import (
    DURATION,
    ITERATIONS,
    TIMEOUT,
    TS,
    Endpoints,
    add_formation_args,
    load_scenario_with,
    output_dir,
)

log = logging.getLogger("palanquin.swarm")

EXIT_FAILED = 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "swarm",
        help="run a scenario as separate processes (simulator peer + one agent per robot) over Zenoh",
        description="Start the simulator peer and one agent process per robot on 127.0.0.1, run the "
        "scenario, stop everything cleanly, and write the run directory with step-latency figures.",
    )
    p.add_argument("scenario", help="built-in scenario name or path to a scenario YAML")
    p.add_argument("--scheme", choices=SCHEMES, help="override the fleet's controller scheme")
    p.add_argument("--iterations", type=ITERATIONS, help="IDMPC iterations per step (n_max)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                      help="the simulator advances when every command of the step has arrived (default)")
    mode.add_argument("--realtime", dest="lockstep", action="store_false", help="wall-clock steps of T_s")
    p.add_argument("--duration", type=DURATION, help="simulated duration [s] (default: the scenario's)")
    p.add_argument("--ts", type=TS, help="override the sampling time T_s [s]")
    p.add_argument("--listen", action=Endpoints, default=[], metavar="ENDPOINT",
                   help="extra endpoint of the simulator peer for outside Zenoh clients (repeatable), "
                   "e.g. tcp/127.0.0.1:7447")
    p.add_argument("--timeout", type=TIMEOUT, help="give up after this long [s] (default: from the duration)")
    p.add_argument("--out", type=output_dir, help="run directory (default runs/<scenario>-<scheme>-swarm)")
    p.add_argument("--with-localization", action="store_true",
                   help="camera -> localization -> agents: the sim publishes rendered overhead frames "
                   "instead of poses and a `palanquin localize --source zenoh` process makes the "
                   "agents' pose frames")
    p.add_argument("--with-driver", action="store_true",
                   help="agents -> drivers -> emulated REST -> simulator: one `palanquin drive` per robot "
                   "against the sim's REST emulation of it; implies --realtime")
    p.add_argument("--record", action="store_true",
                   help="write every message of the run (and Foxglove channels derived from them) to "
                   "DIR/run.mcap; see docs/recording.md")
    add_formation_args(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from palanquin.swarm import SwarmError, SwarmInterrupted, run_swarm

    if args.with_driver:
        args.lockstep = False  # no step index on the REST path: real time only
    # Bad input (--duration against T_s, ...) fails here, before any process starts.
    load_scenario_with(args, args.scenario)
    try:
        s = run_swarm(
            args.scenario, scheme=args.scheme, iterations=args.iterations, lockstep=args.lockstep,
            duration_s=args.duration, ts_s=args.ts, listen=tuple(args.listen), out=args.out,
            timeout_s=args.timeout, with_localization=args.with_localization, with_driver=args.with_driver,
            record=args.record,
            robots=args.robots, formation=args.formation,
        )
    except SwarmInterrupted as exc:
        print(f"palanquin swarm: {exc}", file=sys.stderr)
        return 128 + exc.signum
    except SwarmError as exc:
        print(f"palanquin swarm: {exc}", file=sys.stderr)
        return EXIT_FAILED
    st = s["step_time_ms"]
    steps = f"{s.get('steps', '?')} steps"
    line = f"{s.get('scenario', args.scenario)} [{s.get('scheme', '?')}, {s['swarm']['mode']}] {steps}"
    if "com_error_final_m" in s:
        line += f": COM error final {s['com_error_final_m']:.4f} m"
    if st["median"] is not None:
        line += (f"; step time median {st['median']:.2f} ms, p99 {st['p99']:.2f} ms, max {st['max']:.2f} ms"
                 f"; deadline misses {s['deadline_misses']}, dropped {s['dropped_messages']}, "
                 f"candidates used {s['candidates_used']}")
    else:
        line += "; no agent telemetry was received"
    print(line)
    out = Path(s["swarm"]["out"])
    pictures = ", ".join(s.get("pictures", [])) or "no pictures"
    recording = f", {s['swarm']['recording']}" if s["swarm"].get("recording") else ""
    print(f"evidence in {out}/: summary.json, trace.csv, {pictures}{recording}; "
          f"process logs in {out / 'logs'}/")
    return 0
