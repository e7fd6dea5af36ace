"""Arguments and loading shared by several commands."""

from __future__ import annotations

import argparse
import dataclasses
import signal
import threading
from pathlib import Path

from contract.config.fleet import SCHEMES, FleetConfig, load_fleet
from contract.config.loader import ConfigError
from contract.config.scenario import ScenarioConfig, load_scenario


def add_scheme_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scheme", choices=SCHEMES, help="override the fleet's controller scheme")
    p.add_argument("--iterations", type=int, help="IDMPC iterations per step (n_max)")
    p.add_argument("--ts", type=float, help="override the sampling time T_s [s]")


def add_network_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=("peer", "client", "router"),
                   help="Zenoh mode, overriding the fleet's network.mode (a client reaches others only "
                        "through the router or peer it connects to)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="a Zenoh configuration file (json5) instead of the fleet's network section")


def add_mode_args(p: argparse.ArgumentParser, default_lockstep: bool) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--lockstep", dest="lockstep", action="store_true", default=default_lockstep,
                   help="advance only when every message of a step has arrived (simulation)")
    g.add_argument("--realtime", dest="lockstep", action="store_false",
                   help="wall-clock steps with deadlines")


def scheme_overrides(fleet: FleetConfig, args: argparse.Namespace) -> FleetConfig:
    return fleet.with_scheme(getattr(args, "scheme", None), getattr(args, "iterations", None),
                             getattr(args, "ts", None))


def load_scenario_with(args: argparse.Namespace, name: str) -> ScenarioConfig:
    """The scenario, with --config replacing its fleet (same robot ids) and the overrides."""
    scenario = load_scenario(name)
    fleet = scenario.fleet
    config = getattr(args, "config", None)
    if config is not None:
        fleet = load_fleet(config)
        if fleet.ids != scenario.fleet.ids:
            raise ConfigError(str(config), "robots", f"scenario {scenario.name} needs robots "
                              f"{', '.join(scenario.fleet.ids)}, this fleet has {', '.join(fleet.ids)}")
    fleet = scheme_overrides(fleet, args)
    if scenario.plate is not None:  # the plate's physics step must divide the velocity loop's period
        period = 1.0 / fleet.controller.pi.rate_hz
        steps = period / scenario.physics.dt_s
        if abs(steps - round(steps)) > 1e-6:
            raise ConfigError("command line", "--ts", f"gives a velocity-loop period of {period:g} s, which "
                              f"the scenario's physics step {scenario.physics.dt_s:g} s does not divide")
    return dataclasses.replace(scenario, fleet=fleet)


def open_bus(fleet: FleetConfig, args: argparse.Namespace):
    """A ZenohBus from --zenoh-config, or from the fleet's network section with --connect/--listen."""
    import zenoh

    from contract.wire import Decoder
    from contract.zenoh_bus import ZenohBus

    decoder = Decoder.for_fleet(fleet)
    if getattr(args, "zenoh_config", None) is not None:
        try:
            conf = zenoh.Config.from_file(str(args.zenoh_config))
        except Exception as exc:  # zenoh raises its own error type for unreadable files
            raise ConfigError(str(args.zenoh_config), "", f"not a usable Zenoh configuration ({exc})") \
                from None
        return ZenohBus(zenoh.open(conf), decoder, queue_depth=fleet.network.queue_depth, owns_session=True,
                        hot_reliability=fleet.network.hot_reliability)
    return ZenohBus.open(fleet.network, decoder, mode=getattr(args, "mode", None), connect=args.connect,
                         listen=args.listen)


def install_stop_handlers() -> threading.Event:
    """SIGINT/SIGTERM set the returned event (the loop then finishes cleanly)."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop
