"""``palanquin doctor``: check a machine of the formation and say in plain words what is wrong.

    palanquin doctor --config /etc/palanquin/fleet.yaml [--robot ID]

Checks, in order:

1. the fleet file loads and validates (and ``--robot`` is one of its robots);
2. a Zenoh session opens with the fleet's network settings (or ``--zenoh-config``) and connects
   to at least one other peer or router;
3. which liveliness tokens ``palanquin/<fleet>/alive/<role>/<id>`` are visible: every robot's
   agent, and this robot's driver when ``--robot`` is given;
4. with ``--robot`` (or ``--robotino``): the Robotino REST API answers ``GET /data/odometry``
   with seven numbers;
5. clock offsets to the robots: round-trip probes to every agent's ProbeResponder
   (``palanquin/<fleet>/probe/<id>/ping|pong``, :mod:`palanquin.latency.probe`), NTP-style and
   min-RTT filtered; a clock further off than half ``network.pose_max_age_s`` makes every pose
   look stale and is a problem. When no agent answers, the report says so.

Exit codes: 0 all good, 1 problems found, 2 the configuration itself is wrong. The doctor only
connects (it listens on no port), so it runs next to the services of the same machine.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TextIO

import zenoh

from contract import keys
from contract.config.fleet import FleetConfig, load_fleet
from contract.config.loader import ConfigError
from contract.zenoh_bus import zenoh_config
from palanquin.commands._common import Endpoints, Number

OK, INFO, WARN, FAIL = "ok", "info", "warn", "FAIL"
EXIT_OK, EXIT_PROBLEMS, EXIT_CONFIG = 0, 1, 2
DEFAULT_ROBOTINO_URL = "http://192.168.0.1"  # the Robotino's own address in Festo's examples


@dataclass(frozen=True)
class Finding:
    """One line of the doctor's report: a level (ok, info, warn, FAIL), a topic, plain words."""

    level: str
    topic: str
    text: str


@dataclass
class Report:
    findings: list[Finding] = field(default_factory=list)

    def add(self, level: str, topic: str, text: str) -> None:
        self.findings.append(Finding(level, topic, text))

    @property
    def problems(self) -> list[Finding]:
        return [f for f in self.findings if f.level == FAIL]

    def print(self, out: TextIO) -> None:
        for f in self.findings:
            print(f"{f.level:>4}  {f.topic}: {f.text}", file=out)
        n = len(self.problems)
        print("", file=out)
        print("All checks passed." if n == 0 else f"{n} problem{'s' if n > 1 else ''} found.", file=out)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "doctor",
        help="check configuration, Zenoh, liveliness of the formation and the Robotino REST API",
        description="Check this machine of the formation and print what is wrong in plain words. "
        "Exit code 0: all good, 1: problems found, 2: the configuration is wrong.",
    )
    p.add_argument("--config", required=True, metavar="FLEET.yaml", help="fleet file")
    p.add_argument("--robot", metavar="ID", help="this machine is robot ID (adds the driver and REST checks)")
    p.add_argument("--zenoh-config", metavar="ZENOH_JSON5", help="Zenoh configuration file to use instead "
                   "of the fleet's network section (e.g. /etc/palanquin/zenoh/robot-client.json5)")
    p.add_argument("--connect", action=Endpoints, metavar="ENDPOINT",
                   help="connect here instead (repeatable)")
    p.add_argument("--robotino", metavar="URL", help="Robotino REST address (default: the fleet's driver "
                   "section for --robot)")
    p.add_argument("--timeout-s", type=Number(gt=0.0, le=600.0), default=2.0,
                   help="how long to wait for each answer [s]")
    p.set_defaults(func=_run)


# -- the checks ------------------------------------------------------------------------------------
def check_config(report: Report, path: str, robot_id: str | None) -> FleetConfig | None:
    try:
        fleet = load_fleet(path)
        if robot_id is not None:
            fleet.index(robot_id)
    except ConfigError as exc:
        report.add(FAIL, "configuration", f"{exc} -- nothing else can be checked until this is fixed")
        return None
    report.add(OK, "configuration", f"{path}: fleet {fleet.name!r}, robots {', '.join(fleet.ids)}, "
               f"scheme {fleet.controller.scheme}, Zenoh {fleet.network.mode}")
    return fleet


def session_config(
    fleet: FleetConfig, zenoh_file: str | None, connect: Sequence[str] | None, timeout_s: float
) -> zenoh.Config:
    """The doctor's Zenoh configuration: listens nowhere, connects where the services connect."""
    if zenoh_file is not None:
        try:
            cfg = zenoh.Config.from_file(zenoh_file)
        except zenoh.ZError as exc:
            raise ConfigError(zenoh_file, "", f"not a valid Zenoh configuration: {exc}") from None
    else:
        cfg = zenoh_config(fleet.network)
    cfg.insert_json5("listen/endpoints", "[]")
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    # A client fails fast rather than retrying for ever as a service does.
    cfg.insert_json5("connect/timeout_ms", json.dumps(int(timeout_s * 1000)))
    cfg.insert_json5("connect/exit_on_failure", "true")
    return cfg


def check_zenoh(report: Report, cfg: zenoh.Config, timeout_s: float) -> zenoh.Session | None:
    endpoints = cfg.get_json("connect/endpoints")
    try:
        session = zenoh.open(cfg)
    except zenoh.ZError as exc:
        report.add(FAIL, "zenoh", f"cannot open a session connected to {endpoints}: {_plain(exc)}. Is the "
                   "router or rendezvous running and reachable (ping it; is port 7447 open)?")
        return None
    deadline = time.monotonic() + timeout_s
    while True:
        peers, routers = list(session.info.peers_zid()), list(session.info.routers_zid())
        if peers or routers or time.monotonic() >= deadline:
            break
        time.sleep(0.02)  # polling the session's own state, not synchronising with anything
    if not peers and not routers:
        report.add(FAIL, "zenoh", f"the session opened but reached nobody at {endpoints} within "
                   f"{timeout_s:g} s: check network.connect in the fleet file and the services there")
    else:
        report.add(OK, "zenoh", f"connected to {len(routers)} router(s) and {len(peers)} peer(s) "
                   f"via {endpoints}")
    return session


def check_liveliness(
    report: Report, session: zenoh.Session, fleet: FleetConfig, robot_id: str | None, timeout_s: float
) -> None:
    seen: dict[str, set[str]] = {}
    for reply in session.liveliness().get(keys.alive_all(fleet.name), timeout=timeout_s):
        if reply.ok is None:
            continue
        info = keys.parse(str(reply.ok.key_expr))
        if info is not None and info.kind == "alive":
            seen.setdefault(info.role, set()).add(info.owner)
    listing = "; ".join(f"{role}: {', '.join(sorted(ids))}" for role, ids in sorted(seen.items()))
    report.add(INFO, "liveliness", f"visible under {keys.alive_all(fleet.name)}: {listing or 'nothing'}")
    agents = seen.get("agent", set())
    for rid in fleet.ids:
        if rid in agents:
            continue
        report.add(FAIL, "liveliness", f"robot {rid}'s agent is not visible (no token "
                   f"{keys.alive(fleet.name, 'agent', rid)}): is palanquin-agent@{rid} running on {rid} "
                   f"(systemctl status palanquin-agent@{rid}) and on the same network?")
    if len(agents & set(fleet.ids)) == fleet.n:
        report.add(OK, "liveliness", f"the agents of all {fleet.n} robots are visible")
    if robot_id is not None:
        if robot_id in seen.get("driver", set()):
            report.add(OK, "liveliness", f"the driver of {robot_id} is visible")
        else:
            report.add(FAIL, "liveliness", f"this robot's driver is not visible (no token "
                       f"{keys.alive(fleet.name, 'driver', robot_id)}): "
                       f"systemctl status palanquin-driver@{robot_id}")
    if "localization" not in seen:
        report.add(WARN, "liveliness", "no localization service is visible: agents will get no pose frames "
                   "(systemctl status palanquin-localization on the camera PC)")


def robotino_url(fleet: FleetConfig, robot_id: str | None, override: str | None) -> str | None:
    if override:
        return override.rstrip("/")
    if robot_id is None:
        return None
    url_for = getattr(fleet.driver, "url_for", None)
    return url_for(robot_id) if url_for is not None else DEFAULT_ROBOTINO_URL


def check_robotino(report: Report, url: str, timeout_s: float) -> None:
    target = f"{url}/data/odometry"
    try:
        with urllib.request.urlopen(target, timeout=timeout_s) as response:
            body = response.read(65536)
    except urllib.error.HTTPError as exc:
        report.add(FAIL, "robotino", f"{target} answered HTTP {exc.code} {exc.reason}: the REST daemon "
                   "(restapid) runs but refuses odometry; is this robot OS image V4 or later?")
        return
    except (urllib.error.URLError, OSError) as exc:
        reason = getattr(exc, "reason", exc)
        if isinstance(reason, (socket.timeout, TimeoutError)):
            why = f"no answer within {timeout_s:g} s"
        elif isinstance(reason, ConnectionRefusedError):
            why = "connection refused (nothing listens there: is restapid running?)"
        else:
            why = str(reason)
        report.add(FAIL, "robotino", f"the REST API at {url} does not answer: {why}. Check the address "
                   "(driver.robotino in the fleet file, or --robotino) and that the robot is switched on")
        return
    try:
        values = json.loads(body)
        ok = (isinstance(values, list) and len(values) == 7
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                      for v in values))
    except ValueError:
        ok = False
    if not ok:
        report.add(FAIL, "robotino", f"{target} answered, but not with odometry "
                   f"[x, y, rot, vx, vy, omega, seq]: {body[:80]!r}")
        return
    x, y, rot = values[:3]
    report.add(OK, "robotino", f"{target} answers: x {x:.3f} m, y {y:.3f} m, rot {rot:.3f} rad, "
               f"seq {values[6]:g}")


CLOCK_WARN_S = 0.010  # chrony keeps a LAN within ~1 ms; 10 ms means it is not running or not synced
CLOCK_PROBE_PERIOD_S = 0.05
CLOCK_PROBE_ROUNDS = 20


def check_clocks(report: Report, session: zenoh.Session | None, fleet: FleetConfig, timeout_s: float) -> None:
    """Clock offsets of the agents' machines to this one, from round trips to their ProbeResponders."""
    from contract.wire import Decoder
    from contract.zenoh_bus import ZenohBus
    from palanquin.latency.probe import Prober

    ping = f"palanquin/{fleet.name}/probe/<id>/ping"
    chrony = "check `chronyc tracking` on each machine (System time within a few ms)"
    if session is None:
        report.add(INFO, "clocks", f"offsets to the robots: not available without a Zenoh session; {chrony}")
        return
    bus = ZenohBus(session, Decoder(fleet.name, fleet.n, fleet.controller.horizon))
    try:
        prober = Prober(bus, fleet.ids, period_s=CLOCK_PROBE_PERIOD_S, timeout_s=max(timeout_s, 0.5))
        answered = prober.warm_up(timeout_s)
        if not answered:
            report.add(INFO, "clocks", f"offsets to the robots: not available until agents answer round-trip "
                       f"probes; none of {', '.join(fleet.ids)} answered on {ping} within {timeout_s:g} s "
                       f"(no agent running, or none polls a ProbeResponder); meanwhile {chrony}")
            return
        silent = [r for r in fleet.ids if r not in answered]
        prober.keep_only([r for r in fleet.ids if r in answered])
        links = prober.run(CLOCK_PROBE_ROUNDS * CLOCK_PROBE_PERIOD_S)
    finally:
        bus.close()
    limit_s = 0.5 * fleet.network.pose_max_age_s
    for rid, link in links.items():
        if link.offset is None:
            report.add(WARN, "clocks", f"robot {rid} answered once but not while measuring: no offset")
            continue
        off, unc = link.offset.offset_s, link.offset.uncertainty_s
        words = (f"robot {rid}'s clock is {1000 * abs(off):.1f} ms {'ahead of' if off > 0 else 'behind'} "
                 f"this machine's (± {1000 * unc:.1f} ms; {link.received} round trips, RTT median "
                 f"{1000 * link.rtt_s['median']:.1f} ms, loss {100 * link.loss:.0f} %)")
        if abs(off) - unc > limit_s:
            report.add(FAIL, "clocks", f"{words}: more than half network.pose_max_age_s ({limit_s:g} s), so "
                       f"poses would look stale; {chrony}")
        elif abs(off) - unc > CLOCK_WARN_S:
            report.add(WARN, "clocks", f"{words}: more than {1000 * CLOCK_WARN_S:g} ms; {chrony}")
        else:
            report.add(OK, "clocks", words)
    if silent:
        report.add(INFO, "clocks", f"no probe answers from {', '.join(silent)} on {ping}: their offsets are "
                   "not known")


def main(
    config: str,
    robot_id: str | None = None,
    *,
    zenoh_file: str | None = None,
    connect: Sequence[str] | None = None,
    robotino: str | None = None,
    timeout_s: float = 2.0,
    out: TextIO | None = None,
) -> int:
    """Run every check, print the report to ``out`` (stdout) and return the exit code."""
    out = out or sys.stdout
    report = Report()
    fleet = check_config(report, config, robot_id)
    if fleet is None:
        report.print(out)
        return EXIT_CONFIG
    try:
        cfg = session_config(fleet, zenoh_file, connect, timeout_s)
    except (ConfigError, zenoh.ZError) as exc:
        report.add(FAIL, "zenoh", f"the Zenoh configuration is not usable: {_plain(exc)}")
        report.print(out)
        return EXIT_CONFIG
    session = check_zenoh(report, cfg, timeout_s)
    try:
        if session is not None:
            check_liveliness(report, session, fleet, robot_id, timeout_s)
        url = robotino_url(fleet, robot_id, robotino)
        if url is None:
            report.add(INFO, "robotino", "not checked (give --robot ID on a robot, or --robotino URL)")
        else:
            check_robotino(report, url, timeout_s)
        check_clocks(report, session, fleet, timeout_s)
    finally:
        if session is not None:
            session.close()
    report.print(out)
    return EXIT_PROBLEMS if report.problems else EXIT_OK


def _plain(exc: Exception) -> str:
    """Zenoh's error text without the Rust source location it ends with."""
    return str(exc).split(" at /")[0].rstrip(".! ")


def _run(args: argparse.Namespace) -> int:
    if args.timeout_s <= 0:
        raise ConfigError("command line", "--timeout-s", f"must be > 0, got {args.timeout_s}")
    return main(args.config, args.robot, zenoh_file=args.zenoh_config, connect=args.connect,
                robotino=args.robotino, timeout_s=args.timeout_s)
