"""``palanquin operator``: the operator's seat — give the formation its mission, pause, stop, watch.

    palanquin operator --config FLEET.yaml mission --goal X Y
    palanquin operator --config FLEET.yaml mission --via X Y --via X Y ...   (waypoints in order)
    palanquin operator --config FLEET.yaml mission --file waypoints.yaml    (waypoints: [[x, y], ...])
    palanquin operator --config FLEET.yaml pause | resume
    palanquin operator --config FLEET.yaml stop | release
    palanquin operator --config FLEET.yaml status [--watch]

The mission and the run state are **latched** (docs/keyspace.md, "The operator's commands"):
one :class:`~contract.messages.Mission` on ``palanquin/<fleet>/operator/mission`` and one
:class:`~contract.messages.Mode` on ``.../operator/mode``, each with a revision (this machine's
clock in ns, above any revision already held). Every agent and driver, and the lab router, holds
the newest and answers queries for it, so a service that starts or restarts mid-mission asks and
learns both at once. A command is therefore published until a holder confirms it (a query
answered with this revision) and the command reports how many holders hold it; nobody holding
it is an error (exit 1): nothing is running that would act on it.

``stop`` is latched: every agent commands zero and every driver sends zero at once, whatever
comes in, until ``release`` (which resumes the mission). ``resume`` does not lift a stop.

Exit codes: 0 done, 1 not confirmed (or refused: ``resume`` while stopped), 2 bad arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
import zenoh

from contract import keys
from contract.config.fleet import FleetConfig, load_fleet
from contract.config.loader import ConfigError
from contract.messages import Command, Mission, Mode, PoseFrame, RunState, Telemetry
from contract.wire import MAX_PATH_POINTS, Envelope, encode
from palanquin.commands._common import TIMEOUT, Number, add_network_args, existing_file, open_bus

COORD = Number(ge=-1e6, le=1e6)  # a waypoint coordinate [m], world frame

EXIT_OK, EXIT_FAILED, EXIT_CONFIG = 0, 1, 2
CONFIRM_TIMEOUT_S = 5.0  # publish until a holder confirms, at most this long
CONFIRM_PERIOD_S = 0.2  # re-publish (same revision: idempotent) and ask again this often
STATUS_LISTEN_S = 1.5  # a status table listens this long (> one T_s and one driver telemetry period)
OPS_ROOT = "palanquin-ops"  # the drivers' JSON side channel (robotino_driver/service.py)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "operator", help="the operator's seat: mission, pause/resume, latched stop/release, status",
        description="Send the formation its mission, pause or resume it, stop it (latched until "
        "release), or print a live status table. Exit code 0: done, 1: not confirmed or refused, "
        "2: bad arguments.",
    )
    p.add_argument("--config", required=True, metavar="FLEET.yaml", help="fleet file (or built-in name)")
    add_network_args(p)
    p.add_argument("--timeout-s", type=TIMEOUT, default=CONFIRM_TIMEOUT_S,
                   help=f"how long to wait for a holder to confirm [s] (default {CONFIRM_TIMEOUT_S:g})")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    m = verbs.add_parser("mission", help="send the mission: a goal point or waypoints (world frame, m)")
    g = m.add_mutually_exclusive_group(required=True)
    g.add_argument("--goal", nargs=2, type=COORD, metavar=("X", "Y"), help="the COM's goal [m]")
    g.add_argument("--via", nargs=2, type=COORD, action="append", metavar=("X", "Y"),
                   help="a waypoint [m], repeatable, in order; the last is the goal")
    g.add_argument("--file", type=existing_file, metavar="WAYPOINTS.yaml",
                   help="YAML with 'waypoints: [[x, y], ...]'")
    for verb, text in (("pause", "hold every robot at zero velocity (resume continues)"),
                       ("resume", "continue after a pause (does not lift a stop)"),
                       ("stop", "latched stop: agents command zero and drivers send zero until release"),
                       ("release", "lift the latched stop: the formation resumes its mission")):
        verbs.add_parser(verb, help=text)
    s = verbs.add_parser("status", help="a table of the formation: per robot alive, step, ages, driver")
    s.add_argument("--watch", action="store_true", help="refresh until Ctrl-C")
    s.add_argument("--json", action="store_true", help="print the table as JSON")
    s.add_argument("--listen-s", type=TIMEOUT, default=STATUS_LISTEN_S, help="listen this long per table [s]")
    p.set_defaults(func=_run)


# -- arguments ---------------------------------------------------------------------------------------
def waypoints_from(args: argparse.Namespace) -> np.ndarray:
    """The mission's waypoints (M, 2) [m] from --goal, --via or --file; ConfigError if bad."""
    if args.goal is not None:
        where, pts = "--goal", [args.goal]
    elif args.via is not None:
        where, pts = "--via", args.via
    else:
        where = str(args.file)
        try:
            doc = yaml.safe_load(Path(args.file).read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError(where, "", f"cannot read: {exc.strerror or exc}") from None
        except yaml.YAMLError as exc:
            raise ConfigError(where, "", f"not valid YAML: {exc}") from None
        if not isinstance(doc, dict) or "waypoints" not in doc:
            raise ConfigError(where, "waypoints", "missing: give 'waypoints: [[x, y], ...]' in metres")
        pts = doc["waypoints"]
        where = f"{where}: waypoints"
    try:
        arr = np.asarray(pts, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError("command line" if where.startswith("--") else where.split(":")[0],
                          where, "must be a list of [x, y] pairs of numbers") from None
    if arr.ndim != 2 or arr.shape[1] != 2 or not 1 <= arr.shape[0] <= MAX_PATH_POINTS:
        raise ConfigError("command line", where, f"must be 1..{MAX_PATH_POINTS} [x, y] pairs, got shape "
                          f"{arr.shape}")
    if not np.isfinite(arr).all():
        raise ConfigError("command line", where, "waypoints must be finite numbers [m]")
    return arr


# -- the latched publication -------------------------------------------------------------------------
def held(session: zenoh.Session, decoder, key: str, timeout_s: float = 1.0) -> list[Mission | Mode]:
    """What the holders answer for ``key`` now (one entry per holder that answered)."""
    out: list[Mission | Mode] = []
    replies = session.get(key, target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE,
                          timeout=timeout_s)
    for reply in replies:
        if reply.ok is None:
            continue
        got = decoder.decode(reply.ok.payload.to_bytes())
        if isinstance(got, Envelope) and isinstance(got.msg, (Mission, Mode)):
            out.append(got.msg)
    return out


def next_revision(current: list[Mission | Mode]) -> int:
    """This machine's clock [ns], above every revision held (a newer command always wins)."""
    return max([time.time_ns()] + [m.revision + 1 for m in current])


def publish_confirmed(bus, key: str, msg: Mission | Mode, timeout_s: float) -> int:
    """Publish ``msg`` on ``key`` until a holder answers a query with its revision (or newer).

    Returns the number of holders that confirmed (0: nobody, after ``timeout_s``). Re-publishing
    the same revision is harmless: holders keep the highest revision, and so do the services.
    """
    deadline = time.monotonic() + timeout_s
    data = encode(msg, fleet=bus.fleet, seq=0, send_time_s=time.time())
    while True:
        # session.put, not a declared publisher: a fresh session's publisher may hold its first
        # puts back until it has learnt of a matching subscriber (seen through the secure router)
        bus.session.put(key, data, congestion_control=zenoh.CongestionControl.DROP,
                        priority=zenoh.Priority.REAL_TIME, express=True)
        answers = held(bus.session, bus.decoder, key, timeout_s=CONFIRM_PERIOD_S)
        confirmed = [m for m in answers if m.revision >= msg.revision]
        if confirmed or time.monotonic() >= deadline:
            return len(confirmed)


def current_mode(bus) -> Mode | None:
    modes = [m for m in held(bus.session, bus.decoder, keys.mode(bus.fleet)) if isinstance(m, Mode)]
    return max(modes, key=lambda m: m.revision) if modes else None


def send_mode(bus, state: RunState, timeout_s: float) -> tuple[Mode, int]:
    """Publish the run state (revision above any held one); (message, holders confirming)."""
    held_now = held(bus.session, bus.decoder, keys.mode(bus.fleet), timeout_s=0.3) \
        if state is not RunState.STOPPED else []  # a stop goes out first and asks afterwards
    msg = Mode(next_revision(held_now), state)
    return msg, publish_confirmed(bus, keys.mode(bus.fleet), msg, timeout_s)


def send_mission(bus, waypoints_m: np.ndarray, timeout_s: float) -> tuple[Mission, int]:
    msg = Mission(next_revision(held(bus.session, bus.decoder, keys.mission(bus.fleet), 0.3)), waypoints_m)
    return msg, publish_confirmed(bus, keys.mission(bus.fleet), msg, timeout_s)


# -- the status table --------------------------------------------------------------------------------
@dataclass
class RobotRow:
    robot: str
    agent_alive: bool = False
    driver_alive: bool = False
    step: int | None = None
    stopped: bool | None = None
    deadline_misses: int | None = None
    last_cmd_age_s: float | None = None
    last_cmd_speed_m_s: float | None = None
    pose_age_s: float | None = None
    seen: bool | None = None
    driver_state: str | None = None
    battery_v: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class Status:
    fleet: str
    scheme: str
    run_state: str | None
    mission: list[list[float]] | None
    mission_revision: int | None
    robots: list[RobotRow] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {"fleet": self.fleet, "scheme": self.scheme, "run_state": self.run_state,
                "mission": self.mission, "mission_revision": self.mission_revision,
                "robots": [r.as_dict() for r in self.robots]}


def collect_status(bus, fleet: FleetConfig, listen_s: float = STATUS_LISTEN_S) -> Status:
    """Listen for ``listen_s`` to the formation and the latched operator state; one table."""
    name = fleet.name
    rows = {rid: RobotRow(rid) for rid in fleet.ids}
    subs = {
        "telemetry": bus.subscribe(keys.robot(name, "*", "telemetry"), depth=256),
        "cmd": bus.subscribe(keys.cmd(name, "*"), depth=256),
        "pose": bus.subscribe(keys.pose(name), latest_only=True),
    }
    alive = bus.watch_alive(keys.alive_all(name))
    side: dict[tuple[str, str], dict] = {}
    lock = threading.Lock()

    def on_side(sample: zenoh.Sample) -> None:  # the drivers' JSON status and battery
        parts = str(sample.key_expr).split("/")  # palanquin-ops/<fleet>/driver/<id>/<what>
        try:
            value = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with lock:
            side[(parts[3], parts[4])] = value

    side_sub = bus.session.declare_subscriber(f"{OPS_ROOT}/{name}/driver/*/*", on_side)
    try:
        operator = held(bus.session, bus.decoder, keys.operator_all(name), timeout_s=min(1.0, listen_s))
        end = time.monotonic() + listen_s
        last_cmd: dict[int, tuple[float, Command]] = {}
        last_tel: dict[int, Telemetry] = {}
        frame: tuple[float, PoseFrame] | None = None
        while time.monotonic() < end:
            bus.wait(list(subs.values()), min(end, time.monotonic() + 0.1))
            for r in subs["cmd"].take():
                if isinstance(r.msg, Command):
                    last_cmd[r.msg.robot] = (r.recv_time_s, r.msg)
            for r in subs["telemetry"].take():
                if isinstance(r.msg, Telemetry):
                    last_tel[r.msg.robot] = r.msg
            got = subs["pose"].latest()
            if got is not None and isinstance(got.msg, PoseFrame):
                frame = (got.recv_time_s, got.msg)
        tokens = alive.alive()
        now = time.time()
        for i, rid in enumerate(fleet.ids):
            row = rows[rid]
            row.agent_alive = keys.alive(name, "agent", rid) in tokens
            row.driver_alive = keys.alive(name, "driver", rid) in tokens
            if i in last_tel:
                t = last_tel[i]
                row.step, row.stopped, row.deadline_misses = t.k, t.stopped, t.deadline_misses
            if i in last_cmd:
                t_s, cmd = last_cmd[i]
                row.last_cmd_age_s = max(0.0, now - t_s)
                row.last_cmd_speed_m_s = float(np.hypot(*cmd.velocity))
            if frame is not None:
                row.pose_age_s = max(0.0, now - frame[1].capture_time_s)
                row.seen = bool(frame[1].seen[i])
            with lock:
                st, bat = side.get((rid, "status")), side.get((rid, "battery"))
            if st is not None:
                row.driver_state = str(st.get("stop"))
            if bat is not None and isinstance(bat.get("voltage"), (int, float)):
                row.battery_v = float(bat["voltage"])
    finally:
        side_sub.undeclare()
        alive.close()
        for s in subs.values():
            s.close()
    modes = [m for m in operator if isinstance(m, Mode)]
    missions = [m for m in operator if isinstance(m, Mission)]
    mode = max(modes, key=lambda m: m.revision) if modes else None
    mission = max(missions, key=lambda m: m.revision) if missions else None
    return Status(
        fleet=name, scheme=fleet.controller.scheme,
        run_state=None if mode is None else mode.state.name.lower(),
        mission=None if mission is None else np.asarray(mission.waypoints_m).tolist(),
        mission_revision=None if mission is None else mission.revision,
        robots=[rows[rid] for rid in fleet.ids],
    )


def _fmt(value: Any, spec: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float) and not math.isfinite(value):
        return "-"
    return format(value, spec)


def format_status(st: Status) -> str:
    """The status as a plain-text table."""
    mission = "none" if st.mission is None else (
        f"{len(st.mission)} waypoint{'s' if len(st.mission) != 1 else ''}, goal "
        f"({st.mission[-1][0]:.2f}, {st.mission[-1][1]:.2f}) m")
    state = st.run_state or "run (none sent)"
    lines = [f"fleet {st.fleet} ({st.scheme}): run state {state}; mission {mission}",
             f"{'robot':<8}{'agent':>6}{'step':>7}{'held':>6}{'cmd age':>9}{'speed':>7}{'pose age':>10}"
             f"{'misses':>8}{'driver':>8}{'state':>15}{'battery':>9}"]
    for r in st.robots:
        lines.append(
            f"{r.robot:<8}{_fmt(r.agent_alive):>6}{_fmt(r.step):>7}{_fmt(r.stopped):>6}"
            f"{_fmt(r.last_cmd_age_s, '.2f'):>9}{_fmt(r.last_cmd_speed_m_s, '.2f'):>7}"
            f"{_fmt(r.pose_age_s, '.2f'):>10}{_fmt(r.deadline_misses):>8}{_fmt(r.driver_alive):>8}"
            f"{_fmt(r.driver_state):>15}{_fmt(r.battery_v, '.1f'):>8}V")
    return "\n".join(lines)


# -- the command -------------------------------------------------------------------------------------
def _run(args: argparse.Namespace) -> int:
    fleet = load_fleet(args.config)
    if not args.timeout_s > 0:
        raise ConfigError("command line", "--timeout-s", f"must be > 0, got {args.timeout_s}")
    waypoints = waypoints_from(args) if args.verb == "mission" else None
    with open_bus(fleet, args) as bus:
        if args.verb == "status":
            while True:
                st = collect_status(bus, fleet, args.listen_s)
                print(json.dumps(st.as_dict()) if args.json else format_status(st), flush=True)
                if not args.watch:
                    return EXIT_OK
                print("", flush=True)
        if args.verb == "mission":
            msg, n = send_mission(bus, waypoints, args.timeout_s)
            goal = waypoints[-1]
            what = f"mission of {len(waypoints)} waypoint(s), goal ({goal[0]:g}, {goal[1]:g}) m"
        else:
            if args.verb == "resume":
                mode = current_mode(bus)
                if mode is not None and mode.state is RunState.STOPPED:
                    print("palanquin operator: the formation is STOPPED; a stop is lifted only by "
                          "'palanquin operator release'", file=sys.stderr)
                    return EXIT_FAILED
            state = {"pause": RunState.PAUSED, "resume": RunState.RUN, "stop": RunState.STOPPED,
                     "release": RunState.RUN}[args.verb]
            msg, n = send_mode(bus, state, args.timeout_s)
            what = f"{args.verb} (run state {state.name.lower()})"
        if n == 0:
            print(f"palanquin operator: {what}: published, but no holder confirmed it within "
                  f"{args.timeout_s:g} s (is the router or any agent running?)", file=sys.stderr)
            return EXIT_FAILED
        print(f"{what}: revision {msg.revision}, held by {n} service{'s' if n != 1 else ''}")
        return EXIT_OK
