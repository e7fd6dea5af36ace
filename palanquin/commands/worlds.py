"""``palanquin worlds``: write seeded random worlds, fair for a fleet, as scenario files."""

from __future__ import annotations

import argparse
from pathlib import Path

from palanquin.commands._common import DURATION, SEED, Number, output_dir


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("worlds", help="write seeded random fair navigation worlds as scenario files")
    p.add_argument("--seed", type=SEED, default=0, help="first seed (default 0)")
    p.add_argument("--count", type=Number(ge=1, le=10_000, integer=True), default=1,
                   help="how many worlds, seeds seed .. seed+count-1")
    p.add_argument("--fleet", default="five_maze_lead_in",
                   help="built-in fleet name or fleet YAML with navigation (default: five_maze with "
                   "issue 15's opt-in replan lead-in and corner clusters)")
    p.add_argument("--duration", type=DURATION, default=90.0, help="duration_s of each scenario [s]")
    p.add_argument("--out", type=output_dir, default=Path("worlds"), help="directory for world_<seed>.yaml")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from palanquin.worlds import write_worlds

    files = write_worlds(list(range(args.seed, args.seed + args.count)), args.out, args.fleet,
                         duration_s=args.duration)
    for f in files:
        print(f)
    return 0
