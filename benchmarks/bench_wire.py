"""Wire-format and bus benchmark: encode/decode time per message, and one bus hop.

Run: ``.venv/bin/python benchmarks/bench_wire.py [--hops 2000]``. Prints a markdown table.

- encode / decode: :func:`contract.wire.encode` and :meth:`contract.wire.Decoder.decode`
  for the hot messages of a five-robot fleet at H = 20 (median of repeated timings).
- MemoryBus hop: publish + take through the in-memory lockstep bus (codec included).
- Zenoh hop: half the round trip of a probe through two ZenohBus instances in two OS
  processes on 127.0.0.1 (publish, Zenoh, callback, queue, wait, take/decode, echo back).
"""

from __future__ import annotations

import argparse
import itertools
import os
import platform
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path as FsPath

import numpy as np

sys.path.insert(0, str(FsPath(__file__).resolve().parents[1]))

from contract import keys  # noqa: E402
from contract.bus import MemoryHub  # noqa: E402
from contract.config.network import NetworkConfig  # noqa: E402
from contract.messages import Command, CommandMode, Iterate, Plan, PoseFrame, Probe  # noqa: E402
from contract.wire import Decoder, encode  # noqa: E402
from contract.zenoh_bus import ZenohBus  # noqa: E402

FLEET, N, H = "five", 5, 20


def sample_messages() -> dict[str, object]:
    rng = np.random.default_rng(0)
    return {
        "PoseFrame (N=5)": PoseFrame(
            7, 1.4, rng.normal(size=(N, 2)), rng.normal(size=N), rng.normal(size=(N, 2)), np.ones(N),
            np.ones(N, bool),
        ),
        "Plan (H=20)": Plan(1, 7, rng.normal(size=(H + 1, 4)), rng.normal(size=(H, 2))),
        "Iterate (H=20)": Iterate(1, 7, 2, rng.normal(size=(H, 2)), rng.normal(size=2)),
        "Command": Command(1, 7, CommandMode.FORCE, rng.normal(size=2), rng.normal(size=2)),
    }


def _per_call_us(fn, repeat: int = 7, number: int = 2000) -> float:
    best = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best.append((time.perf_counter() - t0) / number * 1e6)
    return float(np.median(best))


def bench_codec() -> list[tuple[str, int, float, float]]:
    dec = Decoder(FLEET, N, H)
    rows = []
    for name, msg in sample_messages().items():
        data = encode(msg, fleet=FLEET, seq=1, send_time_s=0.0)
        enc_us = _per_call_us(lambda m=msg: encode(m, fleet=FLEET, seq=1, send_time_s=0.0))
        # Distinct messages (their sequence numbers differ): the decoder keeps the last 64 it
        # decoded, and the same bytes again would be a look-up, not a decode.
        distinct = itertools.cycle([encode(msg, fleet=FLEET, seq=s, send_time_s=0.0) for s in range(4096)])
        dec_us = _per_call_us(lambda it=distinct: dec.decode(next(it)))
        rows.append((name, len(data), enc_us, dec_us))
    return rows


def bench_memory_hop() -> float:
    hub = MemoryHub()
    a, b = hub.connect(Decoder(FLEET, N, H)), hub.connect(Decoder(FLEET, N, H))
    sub = b.subscribe(keys.plan(FLEET, "r2"))
    plan = sample_messages()["Plan (H=20)"]
    key = keys.plan(FLEET, "r2")

    def hop() -> None:
        a.publish(key, plan)
        sub.take()

    return _per_call_us(hop, number=1000)


ECHOER = """
import sys, time
from contract import keys
from contract.config.network import NetworkConfig
from contract.wire import Decoder
from contract.zenoh_bus import ZenohBus
with ZenohBus.open(NetworkConfig(), Decoder("five", 5, 20), connect=[sys.argv[1]]) as bus:
    pings = bus.subscribe(keys.probe_ping("five", "bench"), depth=1024)
    bus.declare_token(keys.alive("five", "tool", "echo"))
    pong = keys.probe_pong("five", "bench")
    while True:
        if not bus.wait([pings], time.monotonic() + 5.0):
            break
        for r in pings.take():
            bus.publish(pong, type(r.msg)(r.msg.origin, r.msg.k, r.msg.origin_time_s, bus.wall_s(), True,
                                          r.msg.data))
"""


def bench_zenoh_hop(hops: int, filler: int) -> np.ndarray:
    """One-way latency estimates (RTT / 2) [s] of ``hops`` probes with ``filler`` f64 each."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    env = dict(os.environ, PYTHONPATH=str(FsPath(__file__).resolve().parents[1]))
    with ZenohBus.open(NetworkConfig(), Decoder(FLEET, N, H), listen=[endpoint]) as bus:
        alive = bus.watch_alive(keys.alive(FLEET, "tool", "echo"))
        pongs = bus.subscribe(keys.probe_pong(FLEET, "bench"), depth=1024)
        proc = subprocess.Popen([sys.executable, "-c", ECHOER, endpoint], env=env)
        try:
            deadline = time.monotonic() + 20.0
            while not alive.alive() and bus.wait([alive], deadline):
                pass
            ping_key = keys.probe_ping(FLEET, "bench")
            data = np.zeros(filler)
            rtts = []
            for k in range(hops + 50):  # the first 50 warm up routes and caches
                t0 = time.perf_counter()
                bus.publish(ping_key, Probe(0, k, bus.wall_s(), 0.0, False, data))
                got = None
                while got is None and bus.wait([pongs], time.monotonic() + 2.0):
                    got = next((r for r in pongs.take() if r.msg.k == k), None)
                if got is not None and k >= 50:
                    rtts.append(time.perf_counter() - t0)
            return np.asarray(rtts) / 2.0
        finally:
            proc.terminate()
            proc.wait(10)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hops", type=int, default=2000)
    args = parser.parse_args(argv)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC")
    print("\n| message | bytes | encode [us] | decode [us] |\n| --- | ---: | ---: | ---: |")
    for name, size, enc, dec in bench_codec():
        print(f"| {name} | {size} | {enc:.1f} | {dec:.1f} |")
    print(f"\nMemoryBus hop (publish + take of a Plan, codec included): {bench_memory_hop():.1f} us")
    print("\n| Zenoh hop, two processes, 127.0.0.1 | bytes | median [us] | p99 [us] | max [us] | n |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for label, filler in (("Command-sized probe", 2), ("Plan-sized probe", 122)):
        lat = bench_zenoh_hop(args.hops, filler) * 1e6
        probe = Probe(0, 0, 0.0, 0.0, False, np.zeros(filler))
        size = len(encode(probe, fleet=FLEET, seq=0, send_time_s=0.0))
        print(f"| {label} | {size} | {np.median(lat):.0f} | {np.percentile(lat, 99):.0f} | {lat.max():.0f} | "
              f"{lat.size} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
