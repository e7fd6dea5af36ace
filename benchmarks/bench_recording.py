"""Recording benchmark: the swarm's step time with and without `palanquin record`, side by side.

Run: ``.venv/bin/python benchmarks/bench_recording.py [--duration 20] [--pairs 2]`` or
``palanquin bench recording``. Prints JSON (and a markdown table with ``--markdown``); figures
go to docs/benchmarks.md ("Recording").

What runs: ``palanquin swarm formation_acquisition --realtime`` (sim + four agents on loopback
Zenoh, T_s = 0.2 s), alternately without and with ``--record`` (a fifth process subscribed to
``palanquin/<fleet>/**`` that writes every message and the derived Foxglove channels to
``run.mcap``, Lz4), ``pairs`` times, so that the load of the shared host hits both alike.

Figures per run: the agents' step time (the slowest robot's pose-capture -> command, from
their telemetry) median / p99 / max; the same seen by the swarm's own listener (`observed`);
the recorder's CPU time over its wall time (% of one core), its slowest single write (decode,
derive, log; includes a chunk's compression when one fills) and the file size; the load average
before the run. The summary compares the medians of the two modes (difference and ratio).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from palanquin.swarm import run_swarm  # noqa: E402

SCENARIO = "formation_acquisition"


def run_once(record: bool, duration_s: float, out: Path) -> dict:
    load = os.getloadavg()[0]
    s = run_swarm(SCENARIO, lockstep=False, duration_s=duration_s, out=out, record=record,
                  handle_signals=False)
    row = {"record": record, "load_before": load, "step_time_ms": s["step_time_ms"],
           "observed_step_time_ms": s["swarm"]["observed"]["step_time_ms"], "steps": s["telemetry"]["steps"],
           "deadline_misses": s["deadline_misses"], "candidates_used": s["candidates_used"]}
    if record:
        printed = json.loads((out / "logs" / "record.stdout").read_text().strip().splitlines()[-1])
        row["recorder"] = {
            "cpu_share_pct": 100.0 * printed["cpu_time_s"] / printed["wall_time_s"],
            "cpu_time_s": printed["cpu_time_s"], "wall_time_s": printed["wall_time_s"],
            "messages": printed["messages"], "slowest_write_ms": printed["slowest_add_ms"],
            "file_bytes": (out / "run.mcap").stat().st_size,
        }
    return row


def bench_recording(duration_s: float = 20.0, pairs: int = 2) -> dict:
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for p in range(pairs):
            for record in ((False, True) if p % 2 == 0 else (True, False)):
                runs.append(run_once(record, duration_s, Path(tmp) / f"run{len(runs)}"))
    def medians(flag: bool, field: str) -> list[float]:
        return [r[field]["median"] for r in runs if r["record"] is flag and r[field]["median"] is not None]

    off, on = medians(False, "step_time_ms"), medians(True, "step_time_ms")
    cpu = [r["recorder"]["cpu_share_pct"] for r in runs if r["record"]]
    return {
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version()},
        "scenario": SCENARIO, "duration_s": duration_s, "pairs": pairs, "runs": runs,
        "summary": {
            "step_median_ms_without": float(np.median(off)), "step_median_ms_with": float(np.median(on)),
            "difference_ms": float(np.median(on) - np.median(off)),
            "ratio": float(np.median(on) / np.median(off)),
            "observed_median_ms_without": float(np.median(medians(False, "observed_step_time_ms"))),
            "observed_median_ms_with": float(np.median(medians(True, "observed_step_time_ms"))),
            "recorder_cpu_share_pct": float(np.median(cpu)),
        },
    }


def markdown(result: dict) -> str:
    lines = ["| run | --record | load before | step median / p99 / max [ms] | observed median [ms] | "
             "recorder CPU [% of a core] | slowest write [ms] | file |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for i, r in enumerate(result["runs"]):
        st, ob = r["step_time_ms"], r["observed_step_time_ms"]
        rec = r.get("recorder")
        lines.append(f"| {i + 1} | {'yes' if r['record'] else 'no'} | {r['load_before']:.1f} | "
                     f"{st['median']:.2f} / {st['p99']:.2f} / {st['max']:.2f} | {ob['median']:.2f} | "
                     + (f"{rec['cpu_share_pct']:.1f} | {rec['slowest_write_ms']:.2f} | "
                        f"{rec['file_bytes'] / 1e3:.0f} kB |" if rec else "— | — | — |"))
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated (= wall) seconds per run")
    ap.add_argument("--pairs", type=int, default=2, help="runs without and with recording, alternating")
    ap.add_argument("--markdown", action="store_true", help="also print a markdown table")
    args = ap.parse_args()
    result = bench_recording(args.duration, args.pairs)
    print(json.dumps(result, indent=2))
    if args.markdown:
        print(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
