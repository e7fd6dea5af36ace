"""``palanquin drive``: the Robotino driver of one robot (Zenoh commands -> REST API, sensors -> Zenoh).

    palanquin drive --config FLEET.yaml --robot ID [--robotino http://HOST[:PORT]]

Runs until SIGINT or SIGTERM, then sends ``[0, 0, 0]`` to the robot and exits 0. The REST
address is ``--robotino``, else the fleet file's ``driver.robotino_urls[ID]``, else
``driver.robotino`` (``http://127.0.0.1``: the driver runs on the robot's own PC). Under
systemd it reports ``READY=1`` and pings the watchdog. A bumper latch is released by
publishing a Bumper message with ``pressed = False`` (robot index of ID) on
``palanquin/<fleet>/robot/<ID>/release`` once the bumper is clear.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from pathlib import Path

import zenoh

from contract.config.driver import check_driver_robots, url_problem
from contract.config.fleet import FleetConfig, load_fleet
from contract.config.loader import ConfigError
from contract.sdnotify import Notifier
from contract.wire import Decoder
from contract.zenoh_bus import ZenohBus
from robotino_driver.service import DriverService

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "drive",
        help="run the Robotino driver of one robot",
        description="Subscribe to the robot's command key, drive its REST API at a fixed rate with a "
        "deadman, publish its odometry, distance sensors, laser scan, bumper and battery.",
    )
    p.add_argument("--config", required=True, metavar="FLEET.yaml", help="fleet file")
    p.add_argument("--robot", required=True, metavar="ID", help="robot id in the fleet file")
    p.add_argument("--robotino", metavar="http://HOST[:PORT]", help="REST API address (overrides the file)")
    p.add_argument("--zenoh-config", metavar="ZENOH_JSON5", help="Zenoh configuration file to use instead "
                   "of the fleet's network section (e.g. /etc/palanquin/zenoh/r1-driver.json5)")
    p.set_defaults(func=_run)


def resolve_url(fleet: FleetConfig, robot_id: str, override: str | None) -> str:
    """The robot's REST base URL; ConfigError for an unknown robot or a bad URL."""
    fleet.index(robot_id)
    check_driver_robots(fleet.driver, fleet.ids, fleet.source)
    if override is not None:
        problem = url_problem(override)
        if problem:
            raise ConfigError("command line", "--robotino", problem)
        return override.rstrip("/")
    return fleet.driver.url_for(robot_id)


def open_bus(fleet: FleetConfig, zenoh_file: str | None) -> ZenohBus:
    """The driver's bus: the fleet's network section, or a Zenoh configuration file."""
    from palanquin.commands._common import zenoh_errors

    decoder = Decoder.for_fleet(fleet)
    if zenoh_file is None:
        with zenoh_errors(fleet.source, "network"):
            return ZenohBus.open(fleet.network, decoder)
    if not Path(zenoh_file).is_file():
        raise ConfigError(zenoh_file, "", "no such file")
    try:
        session = zenoh.open(zenoh.Config.from_file(zenoh_file))
    except zenoh.ZError as exc:
        raise ConfigError(zenoh_file, "", f"not a valid Zenoh configuration: {exc}") from None
    return ZenohBus(session, decoder, queue_depth=fleet.network.queue_depth, owns_session=True)


def main(
    fleet: FleetConfig, robot_id: str, url: str, stop: threading.Event, zenoh_file: str | None = None
) -> int:
    """Run the driver until ``stop`` is set; the robot is sent zero before returning.

    The systemd watchdog is pinged only while the drive loop advances, so a stuck loop is
    restarted (``WatchdogSec`` in deploy/palanquin-driver@.service).
    """
    notifier = Notifier()
    with open_bus(fleet, zenoh_file) as bus:
        service = DriverService(
            fleet.driver, bus, robot_id=robot_id, robot_index=fleet.index(robot_id), url=url
        )
        service.start()
        notifier.ready(f"driving {robot_id} at {url}")
        try:
            wake = min(notifier.ping_interval_s or 1.0, 1.0)
            ticks = service.drive_ticks()
            while not stop.wait(wake):
                now_ticks = service.drive_ticks()
                if now_ticks > ticks:
                    notifier.watchdog()
                ticks = now_ticks
                st = service.status()
                reach = "reachable" if st["reachable"] else "UNREACHABLE"
                notifier.status(f"robot {reach} at {url}, stop: {st['stop']}")
        finally:
            notifier.notify("STOPPING=1")
            service.stop()
    log.info("driver %s stopped; robot sent zero", robot_id)
    return 0


def _run(args: argparse.Namespace) -> int:
    fleet = load_fleet(args.config)
    url = resolve_url(fleet, args.robot, args.robotino)
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        log.info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return main(fleet, args.robot, url, stop, args.zenoh_config)
