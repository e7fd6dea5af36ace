"""The ``palanquin`` command.

Each subcommand lives in its own module under :mod:`palanquin.commands` and exposes
``register(subparsers)``, which adds its parser and sets ``func(args) -> int``. Modules are
discovered, so adding a command never touches this file.

Configuration, scenario and command-line errors print ``file: key: what is wrong`` (for the
command line ``command line: --option: what is wrong``) and exit with code 2, without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys

import palanquin.commands
from contract.config.loader import ConfigError
from palanquin.commands._common import CommandLineError, Parser

EXIT_CONFIG = 2


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="palanquin", description="Distributed MPC for robots carrying a plate, over Zenoh.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for info in sorted(pkgutil.iter_modules(palanquin.commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):  # shared helpers, not commands
            continue
        module = importlib.import_module(f"palanquin.commands.{info.name}")
        module.register(sub)
    return parser


def parse(argv: list[str] | None = None, parser: argparse.ArgumentParser | None = None) -> argparse.Namespace:
    """The parsed command line; :class:`CommandLineError` for a bad one (``--help`` still exits 0).
    ``parser``: one from :func:`build_parser` to reuse (it is not changed by parsing)."""
    return (parser or build_parser()).parse_args(argv)


def main(argv: list[str] | None = None, parser: argparse.ArgumentParser | None = None) -> int:
    try:
        args = parse(argv, parser)
    except CommandLineError as exc:
        print(f"{exc.usage}palanquin: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"palanquin: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
