"""The ``palanquin`` command.

Each subcommand lives in its own module under :mod:`palanquin.commands` and exposes
``register(subparsers)``, which adds its parser and sets ``func(args) -> int``. Modules are
discovered, so adding a command never touches this file.

Configuration and scenario errors print ``file: key: what is wrong`` and exit with code 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys

import palanquin.commands
from contract.config.loader import ConfigError

EXIT_CONFIG = 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="palanquin", description="Distributed MPC for robots carrying a plate, over Zenoh."
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for info in sorted(pkgutil.iter_modules(palanquin.commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):  # shared helpers, not commands
            continue
        module = importlib.import_module(f"palanquin.commands.{info.name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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
