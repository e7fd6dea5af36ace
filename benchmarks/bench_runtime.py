"""Runtime benchmark: the per-step critical path of five agent processes on loopback Zenoh.

Run: ``.venv/bin/python benchmarks/bench_runtime.py [--duration 30] [--schemes sdmpc idmpc]``.
Prints JSON (and a markdown table with ``--markdown``); figures go to docs/benchmarks-runtime.md.

What runs: ``palanquin sim`` (real time, T_s = 0.2 s) and five ``palanquin agent`` processes
(the five_plate fleet, H = 20) as separate OS processes, each in its own process group, on
real Zenoh peer sessions on 127.0.0.1 (multicast off, free ports), plus one listener session
of this script. The scenario (written to a temporary directory) moves the five-robot formation
3.2 m, so the MPCs work all the time; it has no plate, so the simulator's own physics does not
delay the pose frames.

Figures:

- **step time** (per step k): the slowest robot's ``step_latency_s`` from its telemetry, i.e.
  pose frame capture (the simulator's wall-clock stamp) -> that robot's command published.
  For SDMPC this is the last robot of the order: five solves in sequence with four plan hops.
  For IDMPC (n_max = 2): two rounds of parallel solves with two exchanges of iterates.
- **listener step time** (second method, one clock): at the listener, the last command of step
  k received minus pose frame k received (one hop more on the command side, none on the frame).
- **frame age at the listener**: pose frame k received minus its capture stamp (the simulator's
  lateness after its own step plus one hop): the part of the step time before any agent works.
- solve and wait time per step (the slowest robot's), deadline misses and candidates used.
- **memory**: each agent's resident set (``rss_bytes`` of its telemetry, the largest seen).
- **CPU share**: each agent's process CPU time over the measured steps divided by their wall
  time (``cpu_time_s`` of its telemetry), in % of one core.
- **in-process compute** (:func:`compute_floor`): the same agents in one process, lockstep on
  the in-memory hub, only the work that cannot overlap with one core per agent (SDMPC: each
  robot from having its predecessors' plans to publishing its own, the last to its command;
  IDMPC: the slowest robot per round).
- **floor**: that compute plus the critical path's hops (:func:`critical_hops`) at the idle
  two-process hop time measured in the same session: the step time with one core per agent.

The listener takes its samples in batches (its main thread waits on nothing), so that the
measurement adds as little load as it can to the two cores the swarm runs on.

The first ``WARMUP_STEPS`` running steps are left out (first solves, caches).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from contract import keys  # noqa: E402
from contract.config.network import NetworkConfig  # noqa: E402
from contract.config.scenario import load_scenario  # noqa: E402
from contract.messages import Command, PoseFrame, Telemetry  # noqa: E402
from contract.wire import Decoder  # noqa: E402
from contract.zenoh_bus import ZenohBus  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PALANQUIN = (sys.executable, "-m", "palanquin.cli")
TS_S = 0.2
WARMUP_STEPS = 5

SCENARIO_YAML = """\
scenario: five_transport
description: >
  Benchmark: the five_plate formation (no plate) moves its COM 3.2 m along x in free space.
fleet: five_plate
start:
  r1: [0.2, 1.5]
  r2: [0.2, 0.5]
  r3: [1.8, 0.5]
  r4: [1.8, 1.5]
  r5: [1.0, 1.0]
reference:
  com: [4.2, 1.0]
duration_s: {duration}
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _port_open(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def machine() -> dict:
    cpu = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {
        "cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
        "numpy": np.__version__, "platform": platform.platform(),
    }


def write_scenario(directory: Path, duration_s: float) -> Path:
    """The benchmark scenario (built-in fleet five_plate, no plate) in ``directory``."""
    path = directory / "five_transport.yaml"
    path.write_text(SCENARIO_YAML.format(duration=duration_s))
    return path


def _stats_ms(values_s: list[float]) -> dict:
    a = np.asarray(values_s) * 1e3
    if a.size == 0:
        return {"median": None, "p99": None, "max": None, "n": 0}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()),
            "n": int(a.size)}


def run_once(scheme: str, iterations: int | None, duration_s: float, workdir: Path) -> dict:
    """One real-time run of the sim and five agents; the figures of its running steps."""
    scenario_path = write_scenario(workdir, duration_s)
    fleet = load_scenario(str(scenario_path)).fleet.with_scheme(scheme, iterations, TS_S)
    n = fleet.n
    common = ["--scenario", str(scenario_path), "--realtime", "--ts", str(TS_S), "--scheme", scheme]
    if iterations is not None:
        common += ["--iterations", str(iterations)]
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    procs: list[subprocess.Popen] = []
    env = dict(os.environ, PYTHONUNBUFFERED="1")

    def start(name: str, *args: str) -> subprocess.Popen:
        log = (workdir / f"{scheme}-{name}.log").open("wb")
        p = subprocess.Popen([*PALANQUIN, *args], stdin=subprocess.DEVNULL, stdout=log,
                             stderr=subprocess.STDOUT, env=env, start_new_session=True, cwd=workdir)
        procs.append(p)
        return p

    tele: list[list[tuple[float, Telemetry]]] = [[] for _ in range(n)]
    pose_rx: dict[int, float] = {}
    pose_age: dict[int, float] = {}  # frame k received at the listener minus its capture stamp
    cmd_rx: dict[int, dict[int, float]] = {}
    load_before = os.getloadavg()
    try:
        sim = start("sim", "sim", *common, "--listen", endpoint, "--out", str(workdir / f"run-{scheme}"),
                    "--start-timeout", "60")
        deadline = time.monotonic() + 30
        while not _port_open(port):
            if time.monotonic() > deadline or sim.poll() is not None:
                raise RuntimeError(f"the simulator did not listen on {endpoint}")
            time.sleep(0.05)
        bus = ZenohBus.open(NetworkConfig(), Decoder.for_fleet(fleet), listen=["tcp/127.0.0.1:0"],
                            connect=[endpoint])
        try:
            subs = [bus.subscribe(keys.telemetry(fleet.name, "*"), depth=8192),
                    bus.subscribe(keys.cmd(fleet.name, "*"), depth=8192),
                    bus.subscribe(keys.pose(fleet.name), depth=8192)]
            for rid in fleet.ids:
                start(f"agent-{rid}", "agent", *common, "--robot", rid, "--connect", endpoint,
                      "--listen", "tcp/127.0.0.1:0")
            end = time.monotonic() + duration_s + 120
            while sim.poll() is None and time.monotonic() < end:
                # Samples are stamped on arrival and queued; this loop takes them in batches
                # (it waits on nothing), so the listener's main thread does not compete with
                # the agents for the two cores at every message.
                bus.wait([], bus.now_s() + 0.5)
                for r in subs[0].take():
                    if isinstance(r.msg, Telemetry) and 0 <= r.msg.robot < n:
                        tele[r.msg.robot].append((r.recv_time_s, r.msg))
                for r in subs[1].take():
                    if isinstance(r.msg, Command):
                        # the first command of (k, robot): a held agent repeats its last k
                        cmd_rx.setdefault(r.msg.k, {}).setdefault(r.msg.robot, r.recv_time_s)
                for r in subs[2].take():
                    if isinstance(r.msg, PoseFrame):
                        pose_rx.setdefault(r.msg.k, r.recv_time_s)
                        pose_age.setdefault(r.msg.k, r.recv_time_s - r.msg.capture_time_s)
            sim_rc = sim.poll()
        finally:
            bus.close()
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            p.wait()
    load_after = os.getloadavg()

    # Steps where every robot ran its MPC (not stopped), warm-up left out.
    by_k: dict[int, dict[int, Telemetry]] = {}
    for i in range(n):
        for _, m in tele[i]:
            by_k.setdefault(m.k, {})[i] = m
    running = sorted(k for k, ms in by_k.items() if len(ms) == n and not any(m.stopped for m in ms.values()))
    measured = running[WARMUP_STEPS:]
    step_s = [max(m.step_latency_s for m in by_k[k].values()) for k in measured]
    solve_s = [max(m.solve_time_s for m in by_k[k].values()) for k in measured]
    solve_sum_s = [sum(m.solve_time_s for m in by_k[k].values()) for k in measured]
    wait_s = [max(m.wait_time_s for m in by_k[k].values()) for k in measured]
    slowest = [int(max(by_k[k], key=lambda i: by_k[k][i].step_latency_s)) for k in measured]
    listener_s = [max(cmd_rx[k].values()) - pose_rx[k] for k in measured
                  if k in pose_rx and len(cmd_rx.get(k, {})) == n]
    agents = []
    for i, rid in enumerate(fleet.ids):
        ms = [by_k[k][i] for k in measured]
        if len(ms) >= 2:
            cpu = (ms[-1].cpu_time_s - ms[0].cpu_time_s) / ((ms[-1].k - ms[0].k) * TS_S)
        else:
            cpu = float("nan")
        last = tele[i][-1][1] if tele[i] else Telemetry(i, -1)
        agents.append({
            "robot": rid,
            "rss_mb_max": max((m.rss_bytes for _, m in tele[i]), default=0) / 2**20,
            "cpu_share_pct": 100.0 * cpu,
            "deadline_misses": last.deadline_misses,
            "candidates_used": last.candidates_used,
            "dropped_messages": last.dropped_messages,
            "slowest_in_steps": slowest.count(i),
            "step_latency_median_ms": float(np.median([m.step_latency_s for m in ms]) * 1e3) if ms else None,
            "solve_median_ms": float(np.median([m.solve_time_s for m in ms]) * 1e3) if ms else None,
            "wait_median_ms": float(np.median([m.wait_time_s for m in ms]) * 1e3) if ms else None,
        })
    return {
        "scheme": scheme,
        "iterations": iterations,
        "robots": n,
        "horizon": fleet.controller.horizon,
        "ts_s": TS_S,
        "duration_s": duration_s,
        "sim_exit_code": sim_rc,
        "steps_running": len(running),
        "steps_measured": len(measured),
        "step_time_ms": _stats_ms(step_s),
        "listener_step_time_ms": _stats_ms(listener_s),
        "frame_age_at_listener_ms": _stats_ms([pose_age[k] for k in measured if k in pose_age]),
        "slowest_solve_ms": _stats_ms(solve_s),
        "sum_of_solves_ms": _stats_ms(solve_sum_s),
        "slowest_wait_ms": _stats_ms(wait_s),
        "sdmpc_order": [fleet.ids[i] for i in fleet.sdmpc_order()],
        "agents": agents,
        "load_average_before": load_before,
        "load_average_after": load_after,
    }


def compute_floor(scheme: str, iterations: int | None, duration_s: float, workdir: Path) -> dict:
    """Each agent's own step work without transport: the same nodes in one process, lockstep on
    the in-memory hub (:mod:`palanquin.runner`'s loop), every resumption of every agent's step
    generator timed, and when in it each plan, iterate and command is published.

    ``agent_step_ms``: a whole robot-step (every resumption). ``critical_path_compute_ms``: the
    compute on the critical path with one core per agent, i.e. only what cannot overlap:
    SDMPC, for each robot in the order, from the resumption that had its predecessors' plans to
    its plan being published (the last robot: to its command); IDMPC, per round, the slowest
    robot from its resumption to its iterate (the last round: to its command).
    """
    from agent.node import AgentNode
    from contract.bus import MemoryHub
    from palanquin.runner import drive_lockstep
    from sim.peer import SimNode

    scenario = load_scenario(str(write_scenario(workdir, duration_s)))
    fleet = scenario.fleet.with_scheme(scheme, iterations, TS_S)
    scenario = dataclasses.replace(scenario, fleet=fleet)
    hub = MemoryHub(ts_s=TS_S, seed=0)
    decoder = Decoder.for_fleet(fleet)
    world = SimNode(scenario, hub.connect(decoder))
    agents = [AgentNode(fleet, rid, hub.connect(decoder), lockstep=True) for rid in fleet.ids]
    steps = int(round(duration_s / TS_S))
    per_step = np.zeros((steps, fleet.n))
    # marks[k][i]: (what, t) in order: ("resume", t) at every resumption, (key kind, t) at publishes
    marks: list[list[list[tuple[str, float]]]] = [[[] for _ in agents] for _ in range(steps)]
    now = {"k": 0}
    for i, a in enumerate(agents):
        def publish(key, msg, _pub=a.bus.publish, _i=i):
            _pub(key, msg)
            marks[now["k"]][_i].append((key.rsplit("/", 1)[-1], time.perf_counter()))
        a.bus.publish = publish

    def timed(gen, k: int, i: int):
        while True:
            t0 = time.perf_counter()
            marks[k][i].append(("resume", t0))
            try:
                wait = next(gen)
            except StopIteration as done:
                per_step[k, i] += time.perf_counter() - t0
                return done.value
            per_step[k, i] += time.perf_counter() - t0
            yield wait

    def since_resume(events: list[tuple[str, float]], kind: str, nth: int = 0) -> float:
        """Time from the latest resumption to the nth publish of ``kind``."""
        seen, t_resume = 0, events[0][1]
        for what, t in events:
            if what == "resume":
                t_resume = t
            elif what == kind:
                if seen == nth:
                    return t - t_resume
                seen += 1
        raise RuntimeError(f"no {kind} #{nth} published")

    for k in range(steps):
        now["k"] = k
        hub.set_step(k)
        world.publish_frame()
        frames = [a.latest_pose() for a in agents]
        drive_lockstep([timed(a.step(f), k, i) for i, (a, f) in enumerate(zip(agents, frames, strict=True))])
        world.advance()
    for a in agents:
        a.close()
    world.close()
    path = []
    for k in range(WARMUP_STEPS, steps):
        m = marks[k]
        if scheme == "sdmpc":
            order = fleet.sdmpc_order()
            chain = sum(since_resume(m[i], "plan") for i in order[:-1])
            path.append(chain + since_resume(m[order[-1]], "cmd"))
        elif scheme == "idmpc":
            robots = range(fleet.n)
            rounds = sum(max(since_resume(m[i], "iterate", r) for i in robots) for r in range(iterations - 1))
            path.append(rounds + max(since_resume(m[i], "cmd") for i in robots))
        else:
            path.append(max(since_resume(m[i], "cmd") for i in range(fleet.n)))
    work = per_step[WARMUP_STEPS:]
    return {"agent_step_ms": _stats_ms(list(work.ravel())), "critical_path_compute_ms": _stats_ms(path)}


def critical_hops(scheme: str, iterations: int | None, n_robots: int) -> int:
    """Hops on the critical path, pose frame capture -> the last command published: the frame,
    then SDMPC the N - 1 plans in sequence; IDMPC one exchange of iterates per round but the
    last (the command follows the own final iterate at once)."""
    if scheme == "sdmpc":
        return n_robots
    if scheme == "idmpc":
        return iterations
    return 1


def bench_runtime(schemes: tuple[str, ...] = ("sdmpc", "idmpc"), duration_s: float = 30.0) -> dict:
    """Both schemes (IDMPC with n_max = 2), one run each; machine and date attached.

    Each run also gets its *floor* on this host: the in-process critical-path compute plus
    :func:`critical_hops` idle Zenoh hops (a Plan-sized probe between two otherwise idle
    processes, measured in the same session): what the step would take if the processes did
    not share two cores, i.e. with one core per agent as on the robots.
    """
    from benchmarks.bench_wire import bench_zenoh_hop

    hop_ms = float(np.median(bench_zenoh_hop(500, 122)) * 1e3)
    out = {"machine": machine(), "date_utc": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
           "idle_hop_ms": hop_ms, "runs": []}
    for scheme in schemes:
        with tempfile.TemporaryDirectory(prefix=f"bench-runtime-{scheme}-") as d:
            iterations = 2 if scheme == "idmpc" else None
            run = run_once(scheme, iterations, duration_s, Path(d))
            run["in_process"] = compute_floor(scheme, iterations, duration_s, Path(d))
            compute_ms = run["in_process"]["critical_path_compute_ms"]["median"]
            run["floor_ms"] = compute_ms + critical_hops(scheme, iterations, run["robots"]) * hop_ms
            out["runs"].append(run)
    return out


def markdown(result: dict) -> str:
    rows = ["| scheme | steps | step time median / p99 / max [ms] | listener view median / p99 / max [ms] "
            "| slowest solve median [ms] | sum of solves median [ms] | RSS max [MB] "
            "| CPU share [% of a core] | deadline misses | load avg | frame age median [ms] "
            "| in-process compute median / p99 [ms] | floor [ms] |",
            "| --- | ---: | --- | --- | ---: | ---: | ---: | --- | ---: | --- | ---: | --- | ---: |"]
    for r in result["runs"]:
        st, ls = r["step_time_ms"], r["listener_step_time_ms"]
        name = r["scheme"].upper() + (f" n_max = {r['iterations']}" if r["iterations"] else "")
        rss = max(a["rss_mb_max"] for a in r["agents"])
        cpu = [a["cpu_share_pct"] for a in r["agents"]]
        misses = sum(a["deadline_misses"] for a in r["agents"])
        rows.append(
            f"| {name} | {r['steps_measured']} | {st['median']:.1f} / {st['p99']:.1f} / {st['max']:.1f} "
            f"| {ls['median']:.1f} / {ls['p99']:.1f} / {ls['max']:.1f} "
            f"| {r['slowest_solve_ms']['median']:.2f} | {r['sum_of_solves_ms']['median']:.2f} | {rss:.0f} "
            f"| {min(cpu):.1f}-{max(cpu):.1f} | {misses} "
            f"| {r['load_average_before'][0]:.1f} -> {r['load_average_after'][0]:.1f} "
            f"| {r['frame_age_at_listener_ms']['median']:.1f} "
            f"| {r['in_process']['critical_path_compute_ms']['median']:.2f} / "
            f"{r['in_process']['critical_path_compute_ms']['p99']:.2f} | {r['floor_ms']:.1f} |")
    rows.append(f"\nIdle Zenoh hop (Plan-sized probe, two processes): {result['idle_hop_ms']:.3f} ms median.")
    return "\n".join(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="simulated (= wall) seconds per run")
    ap.add_argument("--schemes", nargs="+", default=["sdmpc", "idmpc"], choices=["sdmpc", "idmpc", "central"])
    ap.add_argument("--markdown", action="store_true", help="also print a markdown table")
    args = ap.parse_args()
    result = bench_runtime(tuple(args.schemes), args.duration)
    print(json.dumps(result, indent=2))
    if args.markdown:
        print(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
