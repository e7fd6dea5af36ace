"""Benchmark of the Robotino driver against the REST emulation on 127.0.0.1.

Measures (1) the round trip of ``POST /data/omnidrive`` and ``GET /data/odometry`` on one
persistent connection, and (2) the drive loop's period as seen by the emulated robot while the
driver service runs at its configured rate with fresh commands (the margin to the 200 ms
watchdog). Run: ``.venv/bin/python -m benchmarks.bench_driver [--seconds 10]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import threading
import time

import numpy as np

from contract import keys
from contract.config.driver import DriverConfig
from contract.config.network import NetworkConfig
from contract.messages import Command, CommandMode
from contract.wire import Decoder
from contract.zenoh_bus import ZenohBus
from robotino_driver.rest import RobotinoRest
from robotino_driver.service import DriverService
from sim.rest import FirstOrderRobot, RestEmulation


def round_trips(n: int = 2000) -> dict[str, float]:
    with RestEmulation(FirstOrderRobot()) as emu:
        c = RobotinoRest(emu.url, timeout_s=2.0)
        out = {}
        for name, call in (("post_omnidrive", lambda: c.drive(0.0, 0.0, 0.0)), ("get_odometry", c.odometry)):
            t = np.empty(n)
            for i in range(n):
                t0 = time.perf_counter()
                call()
                t[i] = time.perf_counter() - t0
            out[f"{name}_median_ms"] = 1e3 * float(np.median(t))
            out[f"{name}_p99_ms"] = 1e3 * float(np.percentile(t, 99))
        c.close()
    return out


def drive_periods(seconds: float) -> dict[str, float]:
    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    dec = Decoder("bench", 2, 5)
    cfg = DriverConfig()
    a = ZenohBus.open(NetworkConfig(listen=(ep,)), dec)
    b = ZenohBus.open(NetworkConfig(connect=(ep,)), dec)
    with a, b, RestEmulation(FirstOrderRobot()) as emu:
        service = DriverService(cfg, a, robot_id="r1", robot_index=0, url=emu.url)
        service.start()
        stop = threading.Event()

        def publish() -> None:
            k = 0
            while not stop.is_set():
                b.publish(keys.cmd("bench", "r1"), Command(0, k, CommandMode.VELOCITY, np.zeros(2),
                                                           np.array([0.1, 0.0])))
                k += 1
                stop.wait(0.2)

        t = threading.Thread(target=publish, daemon=True)
        t.start()
        t0 = time.monotonic()
        stop.wait(seconds)
        stop.set()
        t.join()
        rows = emu.commands_since(t0 + 1.0)  # after start-up
        service.stop()
        trips = emu.stats.watchdog_stops
    gaps = np.diff(rows[:, 0])
    return {
        "rate_hz_configured": cfg.rate_hz,
        "rate_hz_measured": len(gaps) / float(rows[-1, 0] - rows[0, 0]),
        "period_median_ms": 1e3 * float(np.median(gaps)),
        "period_p99_ms": 1e3 * float(np.percentile(gaps, 99)),
        "period_max_ms": 1e3 * float(gaps.max()),
        "watchdog_stops": trips,
        "seconds": seconds,
    }


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        return f"{len(names)} x {names[0]}" if names else "unknown CPU"
    except OSError:
        return "unknown CPU"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    result = {
        "machine": f"{platform.machine()} ({_cpu()}), Python {platform.python_version()}",
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        **round_trips(),
        **drive_periods(args.seconds),
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
