"""``palanquin view``: a live Foxglove WebSocket server for a running fleet or a recording."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from palanquin.commands._common import Number
from palanquin.commands.record import add_fleet_args
from palanquin.commands.replay import SPEED


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "view", help="serve a running fleet (or a recording) to the Foxglove app over WebSocket",
        description="Start a Foxglove WebSocket server with the robots, their plans, the COM reference, "
        "path, map, plate, formation scale, deadline misses and the camera image, fed live from the "
        "fleet's Zenoh keyspace or from a recording. Open it in the Foxglove app (Open connection -> "
        "Foxglove WebSocket -> ws://HOST:PORT) with deploy/foxglove/palanquin-layout.json.")
    p.add_argument("file", nargs="?", type=Path, help="an MCAP recording to play instead of the live fleet")
    add_fleet_args(p)
    p.add_argument("--host", default="127.0.0.1",
                   help="address to serve on (default loopback; 0.0.0.0 serves the lab network)")
    p.add_argument("--port", type=Number(ge=0, le=65535, integer=True),
                   help="WebSocket port (default: the fleet's recording.view_port; 0: any)")
    p.add_argument("--speed", type=SPEED, default=1.0, help="with FILE: play this many times faster")
    p.add_argument("--loop", action="store_true", help="with FILE: play it again and again")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    import logging

    from contract.config.loader import ConfigError
    from palanquin.commands._common import install_stop_handlers, open_bus
    from palanquin.commands.record import load_fleet_and_plate
    from palanquin.recording.view import View, view_file, view_live

    log = logging.getLogger("palanquin.view")
    fleet, size, thickness = load_fleet_and_plate(args)
    port = fleet.recording.view_port if args.port is None else args.port
    if not 0 <= port <= 65535:
        raise ConfigError("command line", "--port", f"must be in 0..65535, got {port}")
    if not args.speed > 0:
        raise ConfigError("command line", "--speed", f"must be > 0, got {args.speed}")
    if args.file is not None and not args.file.is_file():
        raise ConfigError(str(args.file), "", "no such file")
    if fleet.recording.nice and args.file is None:
        os.nice(fleet.recording.nice)  # like the recorder: the control loop comes first
    stop = install_stop_handlers()
    view = View(fleet, host=args.host, port=port, plate_size_m=size, plate_thickness_m=thickness)
    print(f"serving ws://{args.host}:{view.port}", flush=True)
    log.info("Foxglove WebSocket server on ws://%s:%d (fleet %s)", args.host, view.port, fleet.name)
    try:
        if args.file is not None:
            n = view_file(args.file, view, stop, speed=args.speed, loop=args.loop)
            log.info("played %d messages of %s; serving until stopped", n, args.file)
            while not stop.is_set():
                stop.wait(0.2)
                view.tick()
        else:
            with open_bus(fleet, args) as bus:
                view_live(bus, view, stop)
    finally:
        view.close()
    return 0
