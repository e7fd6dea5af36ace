"""``palanquin record``: every message of a live fleet (lab or swarm) into an MCAP file."""

from __future__ import annotations

import argparse
import json
import logging
import os
from pathlib import Path

from palanquin.commands._common import add_network_args, add_scheme_args, output_path

log = logging.getLogger("palanquin.record")


def add_fleet_args(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--config", type=Path, help="the fleet file of the fleet to record")
    src.add_argument("--scenario", help="take the fleet (and the plate's size) of a scenario (simulation)")
    add_scheme_args(p)
    add_network_args(p)


def load_fleet_and_plate(args: argparse.Namespace):
    """(fleet, plate size or None, plate thickness or None) from --config or --scenario."""
    from contract.config.fleet import load_fleet
    from palanquin.commands._common import load_scenario_with, scheme_overrides

    if args.scenario is not None:
        scenario = load_scenario_with(args, args.scenario)
        plate = scenario.plate
        if plate is None:
            return scenario.fleet, None, None
        return scenario.fleet, tuple(plate.size_m), plate.thickness_m
    return scheme_overrides(load_fleet(args.config), args), None, None


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="record every message of a running fleet into an MCAP file",
                       description="Subscribe to palanquin/<fleet>/** and write every message as it "
                       "travelled, plus Foxglove channels derived from them, into an MCAP file; SIGINT or "
                       "SIGTERM closes the file completely. See docs/recording.md.")
    add_fleet_args(p)
    p.add_argument("--out", type=output_path, required=True,
                   help="the MCAP file to write (replaced if it exists)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from palanquin.commands._common import install_stop_handlers, open_bus
    from palanquin.recording.recorder import record

    fleet, size, thickness = load_fleet_and_plate(args)
    if fleet.recording.nice:
        os.nice(fleet.recording.nice)  # the control loop comes first on a shared CPU
    stop = install_stop_handlers()
    with open_bus(fleet, args) as bus:
        summary = record(bus, fleet, args.out, stop, plate_size_m=size, plate_thickness_m=thickness)
    print(json.dumps({k: summary[k] for k in ("messages", "rejected", "overflow", "derived", "wall_time_s",
                                              "cpu_time_s", "slowest_add_ms")}))
    return 0
