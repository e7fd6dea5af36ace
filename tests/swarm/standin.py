"""Stand-ins for ``palanquin sim`` and ``palanquin agent`` with the same command-line contract.

Run as ``python standin.py sim|agent ...``. They talk real Zenoh (ZenohBus) like the real
services, but do no physics and no MPC, and their telemetry is a known function of robot i
and step k, so the swarm's figures can be checked exactly:

    step_latency_s = 0.001 (i + 1) + 0.0001 k      deadline_misses = k   (robot 0 only)
    dropped_messages = i                            candidates_used = i k

Environment: ``STANDIN_STEPS`` (steps the sim runs, default 10), ``STANDIN_PID_DIR`` (each
process writes ``<name>.pid`` there once its token is declared), ``STANDIN_DIE=<id>`` (that
agent prints "boom" on stderr and exits 3 at step 2), ``STANDIN_STUBBORN=<id>`` (that agent
ignores SIGINT and
the sim's end).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

from contract import keys
from contract.config.scenario import load_scenario
from contract.messages import Command, CommandMode, PoseFrame, Telemetry
from contract.wire import Decoder
from contract.zenoh_bus import ZenohBus

STOP: list[int] = []


def _stop(signum: int, frame: object) -> None:
    STOP.append(signum)


def telemetry_of(i: int, k: int) -> Telemetry:
    return Telemetry(
        robot=i, k=k, step_latency_s=0.001 * (i + 1) + 0.0001 * k, deadline_misses=k if i == 0 else 0,
        dropped_messages=i, candidates_used=i * k,
    )


def _pid_file(name: str) -> None:
    d = os.environ.get("STANDIN_PID_DIR")
    if d:
        (Path(d) / f"{name}.pid").write_text(str(os.getpid()))


def sim(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    fleet = scenario.fleet
    n = fleet.n
    steps = int(os.environ.get("STANDIN_STEPS", "10"))
    with ZenohBus.open(fleet.network, Decoder.for_fleet(fleet), mode=args.mode, listen=args.listen) as bus:
        cmds = bus.subscribe(keys.cmd(fleet.name, "*"), depth=4096)
        agents = bus.watch_alive(keys.alive(fleet.name, "agent", "*"))
        bus.declare_token(keys.alive(fleet.name, "sim", "sim"))
        _pid_file("sim")
        deadline = time.monotonic() + 30.0
        while len(agents.alive()) < n:
            if time.monotonic() > deadline or STOP:
                print("agents did not all appear", file=sys.stderr)
                return 4
            bus.wait([agents], time.monotonic() + 0.05)
        for k in range(steps):
            frame = PoseFrame(k, float(k), np.zeros((n, 2)), np.zeros(n), np.zeros((n, 2)), np.ones(n),
                              np.ones(n, dtype=bool))
            got: set[int] = set()
            deadline = time.monotonic() + 10.0
            resend = 0.0
            while len(got) < n:
                if STOP:
                    return 130
                if time.monotonic() > deadline:
                    print(f"step {k}: commands of {sorted(set(range(n)) - got)} missing", file=sys.stderr)
                    return 5
                if time.monotonic() >= resend:  # pose frames are latest-wins: repeat until answered
                    bus.publish(keys.pose(fleet.name), frame)
                    resend = time.monotonic() + 0.5
                bus.wait([cmds], min(resend, deadline))
                got |= {r.msg.robot for r in cmds.take() if r.msg.k == k}
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps({"scenario": scenario.name, "steps": steps}))
    print(f"sim done after {steps} steps", file=sys.stderr)
    return 0


def agent(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    fleet = scenario.fleet
    i = fleet.index(args.robot)
    stubborn = os.environ.get("STANDIN_STUBBORN") == args.robot
    if stubborn:  # ignores SIGINT and outlives the sim: only SIGKILL ends it
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    with ZenohBus.open(fleet.network, Decoder.for_fleet(fleet), mode=args.mode, connect=args.connect,
                       listen=args.listen or None) as bus:
        poses = bus.subscribe(keys.pose(fleet.name), latest_only=True)
        sim_watch = bus.watch_alive(keys.alive(fleet.name, "sim", "sim"))
        bus.declare_token(keys.alive(fleet.name, "agent", args.robot))
        _pid_file(f"agent-{args.robot}")
        seen_sim, last_k = False, -1
        while not STOP:
            bus.wait([poses, sim_watch], time.monotonic() + 0.1)
            if sim_watch.pending():
                alive = bool(sim_watch.alive())
                if seen_sim and not alive and not stubborn:
                    return 0
                seen_sim |= alive
            frame = poses.latest()
            if frame is None or frame.msg.k == last_k:
                continue
            last_k = k = frame.msg.k
            if os.environ.get("STANDIN_DIE") == args.robot and k >= 2:
                print("boom: this stand-in agent dies on purpose", file=sys.stderr, flush=True)
                os._exit(3)
            bus.publish(keys.telemetry(fleet.name, args.robot), telemetry_of(i, k))
            bus.publish(keys.cmd(fleet.name, args.robot),
                        Command(i, k, CommandMode.VELOCITY, np.zeros(2), np.zeros(2)))
    return 0


def main() -> int:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _stop)
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="what", required=True)
    for name in ("sim", "agent"):
        q = sub.add_parser(name)
        q.add_argument("--scenario", required=True)
        q.add_argument("--scheme")
        q.add_argument("--iterations", type=int)
        q.add_argument("--ts", type=float)
        q.add_argument("--lockstep", action="store_true")
        q.add_argument("--realtime", action="store_true")
        q.add_argument("--listen", action="append", default=[])
        q.add_argument("--connect", action="append", default=[])
        q.add_argument("--mode", choices=("peer", "client", "router"))
        q.add_argument("--duration", type=float)
        q.add_argument("--robot")
        q.add_argument("--out")
    args = p.parse_args()
    return sim(args) if args.what == "sim" else agent(args)


if __name__ == "__main__":
    sys.exit(main())
