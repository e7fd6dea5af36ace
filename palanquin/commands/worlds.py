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
    p.add_argument("--fleet", default=None,
                   help="built-in fleet name or fleet YAML with navigation (default: five_maze; "
                   "with --batch four_worlds)")
    p.add_argument("--batch", action="store_true",
                   help="the worlds of the test batch (tests/scenarios/test_generated_worlds.py): 6 m x 6 m, "
                   "one feature each, seed s gets the kind s mod 5")
    p.add_argument("--duration", type=DURATION, default=90.0, help="duration_s of each scenario [s]")
    p.add_argument("--out", type=output_dir, default=Path("worlds"), help="directory for world_<seed>.yaml")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from palanquin.worlds import write_worlds

    fleet = args.fleet or ("four_worlds" if args.batch else "five_maze")
    shape = {"length_m": 6.0, "half_width_m": 3.0, "cycle": True} if args.batch else {}
    files = write_worlds(list(range(args.seed, args.seed + args.count)), args.out, fleet,
                         duration_s=args.duration, **shape)
    for f in files:
        print(f)
    return 0
