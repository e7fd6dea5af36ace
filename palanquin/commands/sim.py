"""``palanquin sim``: the simulator peer, speaking the robots' keyspace on Zenoh."""

from __future__ import annotations

import argparse
from pathlib import Path

from palanquin.commands._common import (
    DURATION,
    TIMEOUT,
    Number,
    add_formation_args,
    add_mode_args,
    add_network_args,
    add_scheme_args,
    existing_file,
    install_stop_handlers,
    load_scenario_with,
    open_bus,
    output_dir,
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="run a scenario's simulated world as a Zenoh peer")
    p.add_argument("--scenario", required=True, help="built-in scenario name or path")
    p.add_argument("--config", type=existing_file,
                   help="a fleet file replacing the scenario's (same robot ids)")
    add_scheme_args(p)
    add_mode_args(p, default_lockstep=True)
    add_network_args(p)
    add_formation_args(p)
    p.add_argument("--duration", type=DURATION, help="simulated duration [s] (default: the scenario's)")
    p.add_argument("--start-timeout", type=TIMEOUT, default=60.0, help="wait this long for all agents [s]")
    p.add_argument("--out", type=output_dir, help="run directory (default runs/<scenario>-<scheme>-swarm)")
    p.add_argument("--with-localization", action="store_true",
                   help="publish rendered camera images (camera/cam0/image) instead of pose frames, for "
                   "`palanquin localize --source zenoh`; its calibration goes to OUT/localization/")
    p.add_argument("--with-driver", action="store_true",
                   help="serve each robot's Robotino REST API on 127.0.0.1 (URLs in OUT/rest.json) and "
                   "drive the robots by what arrives there; implies --realtime")
    p.add_argument("--wait-for", action="append", default=[], metavar="ROLE/ID",
                   help="also wait for this liveliness token before the first step (repeatable), e.g. "
                   "tool/recorder: nothing of the run is sent before that service is listening")
    p.add_argument("--world", action="store_true",
                   help="the rehearsal's world host: --with-localization --with-driver --realtime, no "
                   "mission (the operator gives it); REST APIs on --rest-hosts")
    p.add_argument("--rest-hosts", metavar="IP,IP,...", help="with --world: robot i's REST API on the i-th "
                   "address (one per robot, fleet order)")
    p.add_argument("--rest-port", type=Number(ge=1, le=65535, integer=True), default=80,
                   help="with --world: the REST APIs' port (default 80)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from contract import keys
    from contract.config.loader import ConfigError
    from palanquin import sim_service

    wait_for = []
    for j, item in enumerate(args.wait_for):
        role, _, sid = item.partition("/")
        try:
            wait_for.append((role, sid, keys.alive("x", role, sid)))
        except ValueError as exc:
            raise ConfigError("command line", f"--wait-for[{j}]", f"must be ROLE/ID ({exc})") from None
    scenario = load_scenario_with(args, args.scenario)
    hosts = None
    if args.world:
        hosts = [h for h in (args.rest_hosts or "").split(",") if h]
        if len(hosts) != scenario.fleet.n:
            raise ConfigError("command line", "--rest-hosts", f"needs {scenario.fleet.n} addresses (one per "
                              f"robot), got {len(hosts)}")
    if args.with_driver:
        args.lockstep = False  # the REST path has no step index: real time only
    out = args.out or Path("runs") / f"{scenario.name}-{scenario.fleet.controller.scheme}-swarm"
    stop = install_stop_handlers()
    with open_bus(scenario.fleet, args) as bus:
        return sim_service.main(scenario, bus, lockstep=args.lockstep,
                         duration_s=args.duration or scenario.duration_s,
                         out=out, start_timeout_s=args.start_timeout, stop=stop,
                         with_localization=args.with_localization, with_driver=args.with_driver,
                         wait_for=tuple((role, sid) for role, sid, _ in wait_for),
                         world=args.world, rest_hosts=hosts, rest_port=args.rest_port)
