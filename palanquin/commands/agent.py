"""``palanquin agent``: one robot's agent (the service systemd runs on each robot).

SIGUSR1 is a watchdog drill, as for ``palanquin router``: the loop stops stepping and pinging
while the process stays up, so ``systemctl kill -s SIGUSR1 palanquin-agent@r1`` must end in a
watchdog restart (the lab rehearsal does it, docs/deploy.md).
"""

from __future__ import annotations

import argparse

from palanquin.commands._common import (
    add_formation_args,
    add_mode_args,
    add_network_args,
    add_scheme_args,
    existing_file,
    load_scenario_with,
    open_bus,
    scheme_overrides,
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("agent", help="run one robot's agent on Zenoh")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--config", type=existing_file,
                     help="the fleet file (on a robot: /etc/palanquin/fleet.yaml)")
    src.add_argument("--scenario", help="take the fleet of a scenario (simulation, palanquin swarm)")
    p.add_argument("--robot", required=True, help="this robot's id in the fleet")
    add_scheme_args(p)
    add_mode_args(p, default_lockstep=False)
    add_network_args(p)
    add_formation_args(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from contract.config.fleet import load_fleet
    from palanquin.commands._common import install_stop_handlers

    if args.scenario is not None:
        fleet = load_scenario_with(args, args.scenario).fleet
    else:
        fleet = scheme_overrides(load_fleet(args.config), args)
    fleet.index(args.robot)  # a ConfigError naming the fleet file if the id is unknown

    import signal
    import threading

    from agent import service  # after the checks: a bad input is reported at once

    stop = install_stop_handlers()
    stall = threading.Event()
    signal.signal(signal.SIGUSR1, lambda *_: stall.set())
    with open_bus(fleet, args) as bus:
        return service.main(fleet, args.robot, bus, lockstep=args.lockstep, stop=stop,
                            exit_with_sim=args.scenario is not None, stall=stall)
