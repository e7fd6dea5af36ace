"""``palanquin replay RUN.mcap``: a recording's raw channels back onto Zenoh (docs/recording.md)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from palanquin.commands._common import TIMEOUT, Number, output_path
from palanquin.commands.record import add_fleet_args

SPEED = Number(gt=0.0, le=1000.0)  # times the recorded timing


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay", help="republish a recording's messages onto Zenoh (recorded timing or lockstep)",
        description="Publish the raw channels of an MCAP file written by `palanquin record` byte for byte "
        "on their keys, at the recorded timing or stepwise in lockstep; with --for-agents only what the "
        "agents took in, so fresh agents compute their plans anew and --report compares them with the "
        "recorded ones.")
    p.add_argument("file", type=Path, help="the MCAP file")
    add_fleet_args(p)
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true",
                      help="before each pose frame, wait for the previous step's commands of every robot "
                      "whose commands are not replayed")
    mode.add_argument("--speed", type=SPEED, default=1.0, help="recorded timing, this many times faster")
    p.add_argument("--only", action="append", default=[], metavar="KEYEXPR",
                   help="replay only keys matching (repeatable), e.g. 'palanquin/lab/pose'")
    p.add_argument("--exclude", action="append", default=[], metavar="KEYEXPR", help="leave these keys out")
    p.add_argument("--for-agents", action="store_true",
                   help="leave out what agents sent (plans, iterates, commands, telemetry, the navigator's "
                   "reference, path and map): fresh agents connected to us send their own")
    p.add_argument("--report", type=output_path, help="write the figures and the plan comparison (JSON) here")
    p.add_argument("--wait-for", action="append", default=[], metavar="ROLE/ID",
                   help="wait for this liveliness token before the first message (repeatable), e.g. "
                   "tool/recorder; in --lockstep the agents under test are waited for anyway")
    p.add_argument("--start-timeout", type=TIMEOUT, default=60.0,
                   help="lockstep: wait this long for the agents [s]")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from contract import keys
    from contract.config.loader import ConfigError
    from palanquin.commands._common import install_stop_handlers, open_bus
    from palanquin.commands.record import load_fleet_and_plate
    from palanquin.recording.replay import Comparison, read_raw, replay, select

    fleet, _, _ = load_fleet_and_plate(args)
    if not args.speed > 0:
        raise ConfigError("command line", "--speed", f"must be > 0, got {args.speed}")
    if not args.file.is_file():
        raise ConfigError(str(args.file), "", "no such file")
    try:
        messages, tokens = read_raw(args.file, fleet)
    except Exception as exc:  # the mcap reader raises its own errors for files that are not MCAP
        raise ConfigError(str(args.file), "", f"not a readable MCAP recording ({exc})") from None
    chosen = select(messages, only=args.only, exclude=args.exclude, for_agents=args.for_agents)
    services = [t for t in sorted(tokens)
                if (info := keys.parse(t)) is not None and info.role not in ("agent", "tool")]
    wait_for = []
    for j, item in enumerate(args.wait_for):
        role, _, sid = item.partition("/")
        try:
            wait_for.append(keys.alive(fleet.name, role, sid))
        except ValueError as exc:
            raise ConfigError("command line", f"--wait-for[{j}]", f"must be ROLE/ID ({exc})") from None
    compare = Comparison.of(messages) if args.report is not None or args.for_agents else None
    stop = install_stop_handlers()
    with open_bus(fleet, args) as bus:
        try:
            figures = replay(bus, fleet, chosen, lockstep=args.lockstep, speed=args.speed, tokens=services,
                             compare=compare, stop=stop, start_timeout_s=args.start_timeout,
                             wait_for=wait_for)
        except TimeoutError as exc:
            print(f"palanquin replay: {exc}", file=sys.stderr)
            return 1
    figures["file"] = str(args.file)
    figures["recorded"] = len(messages)
    if args.report is not None:
        args.report.write_text(json.dumps(figures, indent=2) + "\n")
    c = figures.get("comparison")
    line = f"replayed {figures['published']} of {len(messages)} messages, {figures['steps']} pose frames"
    if c is not None:
        line += (f"; compared {c['compared']} plans/iterates/commands with the recording: max |difference| "
                 f"{c['max_abs_diff']:.3g}, {c['missing']} not sent anew")
    print(line)
    return 0
