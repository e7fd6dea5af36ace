"""``palanquin rehearse``: the lab of docs/deploy.md on one machine, as deployed (see
:mod:`palanquin.rehearsal`): network namespaces per machine, the installed units under a live
systemd, the world's physics behind the Robotino REST APIs, the operator's mission, a watchdog
drill and a latched stop. Needs root; exits 2 (with the reason) where the machine cannot, 1 when
a check failed (each one named), 0 when the lab passed.

    sudo palanquin rehearse --out runs/rehearsal            # router.json5: the plain set-up
    sudo palanquin rehearse --secure --out runs/rehearsal   # TLS, a user per service, access control
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from contract.config.loader import ConfigError
from palanquin.commands._common import TIMEOUT
from palanquin.rehearsal import DEFAULT_SCENARIO


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("rehearse", help="the whole lab on one machine: namespaces, systemd, units")
    p.add_argument("--out", type=Path, default=Path("runs/rehearsal"),
                   help="run directory (replaced)")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help=f"the world's scenario (default "
                   f"{DEFAULT_SCENARIO}: five robots carry a plate)")
    p.add_argument("--scheme", default="idmpc", help="the controller scheme (velocity commands: idmpc)")
    p.add_argument("--duration", type=TIMEOUT, help="the world's longest run [s] (default 150; it ends "
                   "once the formation has arrived)")
    p.add_argument("--secure", action="store_true",
                   help="the secure set-up (docs/deploy.md section 9): TLS certificates made here, one user "
                        "per service, router-secure.json5's access control; adds the impostor drills")
    p.add_argument("--pip-args", default="", metavar="ARGS",
                   help="extra pip arguments of install.sh, e.g. '--no-index --find-links WHEELS' (the "
                        "build backend, where the package index is out of reach)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from palanquin.rehearsal import preflight, rehearse, verdict

    reason = preflight()
    if reason is not None:
        print(f"palanquin rehearse: cannot run here: {reason}", file=sys.stderr)
        return 2
    try:
        summary = rehearse(args.out, scenario_name=args.scenario, scheme=args.scheme,
                           duration_s=args.duration, secure=args.secure, pip_args=args.pip_args)
    except ValueError as exc:
        raise ConfigError("command line", "--out", str(exc)) from None
    keys = ("start_to_first_step_s", "watchdog_recovery_s", "formation_recovery_s", "stop_latency_s")
    print(json.dumps({k: summary.get(k) for k in keys}, indent=2))
    print(f"run directory: {args.out} (summary.json, rehearsal.png, journal/, world/)")
    failed = verdict(summary)
    for what in failed:
        print(f"palanquin rehearse: NOT shown: {what}", file=sys.stderr)
    if not failed:
        print("palanquin rehearse: the lab passed every check")
    return 1 if failed else 0
