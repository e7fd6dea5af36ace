"""``palanquin worlds``: write seeded random worlds, fair for a fleet, as scenario files."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("worlds", help="write seeded random fair navigation worlds as scenario files")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--count", type=int, default=1, help="how many worlds, seeds seed .. seed+count-1")
    p.add_argument("--fleet", default="five_maze_lead_in",
                   help="built-in fleet name or fleet YAML with navigation (default: five_maze with "
                   "issue 15's opt-in replan lead-in and corner clusters)")
    p.add_argument("--duration", type=float, default=90.0, help="duration_s of each scenario [s]")
    p.add_argument("--out", type=Path, default=Path("worlds"), help="directory for world_<seed>.yaml")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from contract.config.loader import ConfigError
    from palanquin.worlds import write_worlds

    if args.count < 1:
        raise ConfigError("command line", "--count", f"must be >= 1, got {args.count}")
    if args.duration <= 0:
        raise ConfigError("command line", "--duration", f"must be > 0, got {args.duration}")
    files = write_worlds(list(range(args.seed, args.seed + args.count)), args.out, args.fleet,
                         duration_s=args.duration)
    for f in files:
        print(f)
    return 0
