"""Arguments and loading shared by several commands.

Every number, endpoint and path on the command line is parsed by one of the ``type=``
factories below, so a bad value is reported like a bad configuration value, before anything
runs: ``command line: --duration: must be > 0, got -5`` and exit code 2 (see
:class:`CommandLineError` and :func:`palanquin.cli.main`).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path

from contract.config.fleet import (
    ITERATIONS_MAX,
    ROBOTS_MAX,
    SCHEMES,
    TS_MAX_S,
    TS_MIN_S,
    FleetConfig,
    load_fleet,
)
from contract.config.formation import SHAPES
from contract.config.loader import ConfigError
from contract.config.network import endpoint_problem
from contract.config.scenario import (
    DURATION_MAX_S,
    ScenarioConfig,
    duration_problem,
    load_scenario,
    with_robots,
)

# Ranges of command-line values that the configuration does not already bound.
WAIT_MAX_S = 86_400.0  # timeouts and measurement durations [s]: a day
SEED_MAX = 2**32 - 1  # numpy's seeds


class CommandLineError(ConfigError):
    """A bad command-line value: ``command line: OPTION: what is wrong`` (exit code 2)."""

    def __init__(self, option: str, message: str, usage: str = "") -> None:
        super().__init__("command line", option, message)
        self.usage = usage


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are :class:`CommandLineError` (exit 2 in ``cli.main``),
    not ``SystemExit`` from deep inside argparse; subcommands' parsers are of this class too."""

    def error(self, message: str):  # type: ignore[override]
        option, sep, rest = message.partition(": ")
        if option.startswith("argument ") and sep:
            raise CommandLineError(option.removeprefix("argument "), rest, self.format_usage())
        raise CommandLineError("", message, self.format_usage())


class Number:
    """``type=`` for a finite number (or integer) within bounds; e.g. ``Number(gt=0, le=60)``.

    The message names what is wrong as the configuration does (``must be > 0, got -5``);
    argparse prefixes the option. The bounds stay readable, so tests can walk every option.
    """

    def __init__(self, *, gt: float | None = None, ge: float | None = None, lt: float | None = None,
                 le: float | None = None, integer: bool = False) -> None:
        if le is None and lt is None:
            raise ValueError("a command-line number needs an upper bound")
        self.gt, self.ge, self.lt, self.le, self.integer = gt, ge, lt, le, integer
        self.__name__ = "integer" if integer else "number"  # argparse names the type in some messages

    def __call__(self, text: str) -> float | int:
        return self.check(self.parse(text))

    def parse(self, text: str) -> float | int:
        text = str(text).strip()
        if self.integer:
            try:
                return int(text, 10)
            except ValueError:
                raise argparse.ArgumentTypeError(f"must be an integer, got {text[:40]!r}") from None
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text[:40]!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be finite, got {text[:40]!r}")
        return value

    def check(self, value: float | int) -> float | int:
        """The value, or ArgumentTypeError: ``must be > 0``, ``must be >= 1``, ``must be in 0..65535``."""
        for bound, ok, word in ((self.gt, lambda b: value > b, ">"), (self.ge, lambda b: value >= b, ">="),
                                (self.lt, lambda b: value < b, "<"), (self.le, lambda b: value <= b, "<=")):
            if bound is not None and not ok(bound):
                if word in ("<", "<=") and self.ge is not None:  # a closed range: say both ends
                    raise argparse.ArgumentTypeError(f"must be in {_fmt(self.ge)}..{_fmt(bound)}"
                                                     + (" (excluded)" if word == "<" else "")
                                                     + f", got {_fmt(value)}")
                raise argparse.ArgumentTypeError(f"must be {word} {_fmt(bound)}, got {_fmt(value)}")
        return value


def _fmt(x: float) -> str:
    """4294967295 as such, 0.01 as 0.01, 1e+12 as 1e+12."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


class NumberList(Number):
    """``type=`` for comma-separated numbers, each within the bounds (``--ts 0.2,0.1``)."""

    def __init__(self, **bounds) -> None:
        super().__init__(**bounds)
        self.__name__ = "list of numbers"

    def __call__(self, text: str) -> list:  # type: ignore[override]
        parts = [p for p in str(text).split(",") if p.strip()]
        if not parts:
            raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {str(text)[:40]!r}")
        if len(parts) > 1000:
            raise argparse.ArgumentTypeError(f"at most 1000 values, got {len(parts)}")
        return [self.check(self.parse(p)) for p in parts]


class Endpoints(argparse.Action):
    """``action=`` for a repeatable Zenoh endpoint option (``--listen tcp/HOST:PORT``): each one is
    checked before any session opens and a bad one is named with its index, ``--listen[1]``."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: object,
                 option_string: str | None = None) -> None:
        items = list(getattr(namespace, self.dest, None) or [])
        problem = endpoint_problem(values)
        if problem:
            raise argparse.ArgumentError(None, f"argument {option_string}[{len(items)}]: {problem}")
        setattr(namespace, self.dest, [*items, values])


def _path(text: str) -> Path:
    if not str(text).strip() or "\0" in text:
        raise argparse.ArgumentTypeError(f"must be a path, got {text[:60]!r}")
    try:
        return Path(text).expanduser()
    except RuntimeError as exc:  # ~user that does not exist
        raise argparse.ArgumentTypeError(f"cannot expand {text[:60]!r}: {exc}") from None


def existing_file(text: str) -> Path:
    """``type=`` for a file that must exist (it is read)."""
    path = _path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{'is a directory' if path.is_dir() else 'no such file'}: {text!r}")
    return path


def existing_dir(text: str) -> Path:
    """``type=`` for a folder that must exist (it is read)."""
    path = _path(text)
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"no such folder: {text!r}")
    return path


def output_path(text: str) -> Path:
    """``type=`` for a file or folder to write: its nearest existing ancestor must be a writable
    folder, and the path itself must not be an existing file where a folder is made (or back)."""
    path = _path(text)
    parent = path.absolute()
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if parent != path.absolute() and not parent.is_dir():
        raise argparse.ArgumentTypeError(f"{str(parent)!r} is a file, not a folder")
    if not os.access(parent if parent.is_dir() else parent.parent, os.W_OK):
        raise argparse.ArgumentTypeError(f"cannot write in {str(parent)!r}")
    return path


def output_dir(text: str) -> Path:
    """``type=`` for a folder to write (a run directory): as :func:`output_path`, and not a file."""
    path = output_path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a file, not a folder")
    return path


def check_duration(duration_s: float | None, scenario: ScenarioConfig) -> None:
    """``--duration`` against the scenario's (possibly overridden) T_s: >= one step, <= the step bound."""
    duration = scenario.duration_s if duration_s is None else duration_s
    problem = duration_problem(duration, scenario.fleet)
    if problem:
        raise CommandLineError("--duration" if duration_s is not None else "--ts", problem)


@contextlib.contextmanager
def zenoh_errors(file: str, key: str) -> Iterator[None]:
    """Turn a Zenoh error while opening a session into a ConfigError naming where the settings came from."""
    import zenoh

    try:
        yield
    except zenoh.ZError as exc:
        raise ConfigError(file, key, f"cannot open a Zenoh session: {str(exc)[:300]}") from None


def session_source(fleet: FleetConfig, args: argparse.Namespace) -> tuple[str, str]:
    """(file, key) to blame for a session that does not open: the command line or the fleet file."""
    given = [f"--{n}" for n in ("listen", "connect", "mode") if getattr(args, n, None)]
    return ("command line", "/".join(given)) if given else (fleet.source, "network")


# Shared ranges as types (the configuration's own bounds for the values it also holds).
DURATION = Number(gt=0.0, le=DURATION_MAX_S)  # [s] simulated; at least one T_s (check_duration)
TIMEOUT = Number(gt=0.0, le=WAIT_MAX_S)  # [s] wall clock
ITERATIONS = Number(ge=1, le=ITERATIONS_MAX, integer=True)
TS = Number(ge=TS_MIN_S, le=TS_MAX_S)
SEED = Number(ge=0, le=SEED_MAX, integer=True)


def add_scheme_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scheme", choices=SCHEMES, help="override the fleet's controller scheme")
    p.add_argument("--iterations", type=ITERATIONS, help="IDMPC iterations per step (n_max)")
    p.add_argument("--ts", type=TS, help="override the sampling time T_s [s]")


def add_formation_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", type=Number(ge=2, le=ROBOTS_MAX, integer=True), metavar="N",
                   help="run the scenario with a generated formation of N robots (3-20 measured)")
    p.add_argument("--formation", choices=SHAPES,
                   help="the generated formation's shape (default: the fleet's, else grid)")


def with_formation(scenario: ScenarioConfig, args: argparse.Namespace) -> ScenarioConfig:
    """The scenario with --robots/--formation applied (unchanged without them)."""
    robots, shape = getattr(args, "robots", None), getattr(args, "formation", None)
    if robots is None and shape is None:
        return scenario
    return with_robots(scenario, robots or scenario.fleet.n, shape)


def add_network_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=("peer", "client", "router"),
                   help="Zenoh mode, overriding the fleet's network.mode (a client reaches others only "
                        "through the router or peer it connects to)")
    p.add_argument("--connect", action=Endpoints, default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447")
    p.add_argument("--listen", action=Endpoints, default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--zenoh-config", type=existing_file, metavar="FILE",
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
    scenario = with_formation(load_scenario(name), args)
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
    scenario = dataclasses.replace(scenario, fleet=fleet)
    check_duration(getattr(args, "duration", None), scenario)
    return scenario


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
        with zenoh_errors(str(args.zenoh_config), ""):
            session = zenoh.open(conf)
        return ZenohBus(session, decoder, queue_depth=fleet.network.queue_depth, owns_session=True,
                        hot_reliability=fleet.network.hot_reliability)
    if getattr(args, "mode", None) == "client" and not (args.connect or fleet.network.connect):
        raise CommandLineError("--mode", "a client must connect to at least one endpoint (--connect)")
    with zenoh_errors(*session_source(fleet, args)):
        return ZenohBus.open(fleet.network, decoder, mode=getattr(args, "mode", None), connect=args.connect,
                             listen=args.listen)


def install_stop_handlers() -> threading.Event:
    """SIGINT/SIGTERM set the returned event (the loop then finishes cleanly)."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop
