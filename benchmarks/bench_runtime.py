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
from contract.config.scenario import ScenarioConfig, load_scenario  # noqa: E402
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


def run_once(scheme: str, iterations: int | None, duration_s: float, workdir: Path,
             scenario_name: str | None = None) -> dict:
    """One real-time run of the sim and the agents of ``scenario_name`` (a built-in name or a
    path; None: the benchmark's own five_transport); the figures of its running steps."""
    scenario_path = write_scenario(workdir, duration_s) if scenario_name is None else scenario_name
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
    sim_extra = [] if scenario_name is None else ["--duration", str(duration_s)]
    try:
        sim = start("sim", "sim", *common, *sim_extra, "--listen", endpoint, "--out",
                    str(workdir / f"run-{scheme}"), "--start-timeout", "60")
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


def compute_floor(scheme: str, iterations: int | None, duration_s: float, workdir: Path,
                  scenario: ScenarioConfig | None = None) -> dict:
    """Each agent's own step work without transport: the same nodes in one process, lockstep on
    the in-memory hub (:mod:`palanquin.runner`'s loop), every resumption of every agent's step
    generator timed, and when in it each plan, iterate, reference and command is published.

    ``agent_step_ms``: a whole robot-step (every resumption). ``critical_path_compute_ms``: the
    compute on the critical path with one core per agent, i.e. only what cannot overlap:
    the mapping robot's navigation when the others wait for its reference of this step
    (``navigation_on_path_ms``; none when it was made ahead, in the step before); then SDMPC,
    for each robot in the order, from the resumption that had its predecessors' plans to its
    plan being published (the last robot: to its command); IDMPC, per round, the slowest robot
    from its resumption to its iterate (the last round: to its command). Also per step: the
    messages and bytes the agents publish, and every local QP's PIQP time and wall time.
    """
    from agent import qp as qp_module
    from agent.node import AgentNode
    from contract.bus import MemoryHub
    from palanquin.runner import drive_lockstep
    from sim.peer import SimNode

    if scenario is None:
        scenario = load_scenario(str(write_scenario(workdir, duration_s)))
    fleet = scenario.fleet.with_scheme(scheme, iterations, TS_S)
    scenario = dataclasses.replace(scenario, fleet=fleet)
    hub = MemoryHub(ts_s=TS_S, seed=0)
    decoder = Decoder.for_fleet(fleet)
    world = SimNode(scenario, hub.connect(decoder))
    agents = [AgentNode(fleet, rid, hub.connect(decoder), lockstep=True) for rid in fleet.ids]
    steps = int(round(duration_s / TS_S))
    per_step = np.zeros((steps, fleet.n))
    traffic = np.zeros((steps, 2))  # messages, bytes published by the agents
    qp_calls: list[tuple[int, float, float]] = []  # (step, PIQP's own time, the qp.solve call) [s]
    # marks[k][i]: (what, t) in order: ("resume", t) at every resumption, (key kind, t) at publishes
    marks: list[list[list[tuple[str, float]]]] = [[[] for _ in agents] for _ in range(steps)]
    now = {"k": 0}
    for i, a in enumerate(agents):
        def publish(key, msg, _pub=a.bus.publish, _i=i):
            _pub(key, msg)
            marks[now["k"]][_i].append((key.rsplit("/", 1)[-1], time.perf_counter()))
        a.bus.publish = publish

        def send(key, data, mtype, _send=a.bus._send):
            traffic[now["k"]] += (1, len(data))
            _send(key, data, mtype)
        a.bus._send = send
    solves = {cls: cls.solve for cls in (qp_module.DenseQP, qp_module.AxisQP)}  # central; SDMPC, IDMPC

    def timed_qp(solve):
        def timed_solve(self, **vectors):
            t0 = time.perf_counter()
            res = solve(self, **vectors)
            qp_calls.append((now["k"], res.solve_time_us * 1e-6, time.perf_counter() - t0))
            return res
        return timed_solve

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

    def since_resume(events: list[tuple[str, float]], kind: str, nth: int = 0,
                     after: float = -np.inf) -> float:
        """Time from the latest resumption (or ``after``, if later) to the nth publish of ``kind``."""
        seen, t_resume = 0, events[0][1]
        for what, t in events:
            if what == "resume":
                t_resume = t
            elif what == kind:
                if seen == nth:
                    return t - max(t_resume, after)
                seen += 1
        raise RuntimeError(f"no {kind} #{nth} published")

    for cls, solve in solves.items():
        cls.solve = timed_qp(solve)
    try:
        for k in range(steps):
            now["k"] = k
            hub.set_step(k)
            world.publish_frame()
            frames = [a.latest_pose() for a in agents]
            drive_lockstep([timed(a.step(f), k, i)
                            for i, (a, f) in enumerate(zip(agents, frames, strict=True))])
            world.advance()
    finally:
        for cls, solve in solves.items():
            cls.solve = solve
    for a in agents:
        a.close()
    world.close()
    path, nav_path = [], []
    mapper = fleet.index(fleet.navigation.mapper) if fleet.navigation is not None else None
    work_kinds = ("plan", "iterate", "cmd")
    for k in range(WARMUP_STEPS, steps):
        m = marks[k]
        nav_s, after = 0.0, [-np.inf] * fleet.n
        if mapper is not None:
            ev = m[mapper]
            first_work = next(j for j, (what, _) in enumerate(ev) if what in work_kinds)
            refs = [t for what, t in ev[:first_work] if what == "reference"]
            if refs:  # made in this step, before anyone could solve: on the critical path
                nav_s = since_resume(ev, "reference")
                after[mapper] = refs[0]
        nav_path.append(nav_s)
        if scheme == "sdmpc":
            order = fleet.sdmpc_order()
            chain = sum(since_resume(m[i], "plan", after=after[i]) for i in order[:-1])
            path.append(nav_s + chain + since_resume(m[order[-1]], "cmd", after=after[order[-1]]))
        elif scheme == "idmpc":
            robots = range(fleet.n)
            rounds = sum(max(since_resume(m[i], "iterate", r, after=after[i] if r == 0 else -np.inf)
                             for i in robots) for r in range(iterations - 1))
            last = [since_resume(m[i], "cmd", after=after[i] if iterations == 1 else -np.inf) for i in robots]
            path.append(nav_s + rounds + max(last))
        else:
            path.append(nav_s + max(since_resume(m[i], "cmd", after=after[i]) for i in range(fleet.n)))
    work = per_step[WARMUP_STEPS:]
    calls = np.array([(piqp_s, call_s) for k, piqp_s, call_s in qp_calls if k >= WARMUP_STEPS]).reshape(-1, 2)
    qp_by_step = np.zeros(steps)
    for k, _, call_s in qp_calls:
        qp_by_step[k] += call_s
    outside = work.sum(axis=1) - qp_by_step[WARMUP_STEPS:]  # every agent's step work but its QP calls
    return {"agent_step_ms": _stats_ms(list(work.ravel())), "critical_path_compute_ms": _stats_ms(path),
            "navigation_on_path_ms": _stats_ms(nav_path),
            "piqp_ms": _stats_ms(list(calls[:, 0])), "qp_call_ms": _stats_ms(list(calls[:, 1])),
            "outside_qp_per_agent_step_ms": _stats_ms(list(outside / fleet.n)),
            "messages_per_step": float(np.median(traffic[WARMUP_STEPS:, 0])),
            "bytes_per_step": float(np.median(traffic[WARMUP_STEPS:, 1]))}


def critical_hops(scheme: str, iterations: int | None, n_robots: int) -> int:
    """Hops on the critical path, pose frame capture -> the last command published: the frame,
    then SDMPC the N - 1 plans in sequence; IDMPC one exchange of iterates per round but the
    last (the command follows the own final iterate at once)."""
    if scheme == "sdmpc":
        return n_robots
    if scheme == "idmpc":
        return iterations
    return 1


def scenario_variant(name: str, workdir: Path, reference_ahead: bool | None) -> str:
    """The built-in scenario ``name`` as a copy in ``workdir`` without its plate (the plate's
    physics would delay the simulator's frames, as in five_transport), and with
    ``reference_ahead`` given, a fleet variant with navigation.reference_ahead set so."""
    import yaml

    from contract.config.loader import resolve

    path = resolve(name, "scenarios")
    data = yaml.safe_load(path.read_text())
    data.pop("plate", None)
    data.pop("physics", None)
    fleet_path = resolve(data["fleet"], "fleets", relative_to=path).resolve()
    data["fleet"] = str(fleet_path)
    if reference_ahead is not None:
        variant = workdir / f"{name}-ahead-{str(reference_ahead).lower()}-fleet.yaml"
        variant.write_text(yaml.safe_dump({"extends": str(fleet_path),
                                           "navigation": {"reference_ahead": reference_ahead}}))
        data["fleet"] = str(variant)
    out = workdir / f"{name}-ahead-{str(reference_ahead).lower()}.yaml"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return str(out)


def bench_runtime(schemes: tuple[str, ...] = ("sdmpc", "idmpc"), duration_s: float = 30.0,
                  scenarios: tuple[str, ...] = ("five_transport",),
                  reference_ahead: tuple[bool | None, ...] = (None,), realtime: bool = True) -> dict:
    """Both schemes (IDMPC with n_max = 2) on each scenario, one run each; machine and date
    attached. ``five_transport`` is this benchmark's own scenario (five_plate, no plate, no
    navigation); other names are built-in scenarios, run for ``duration_s``. With navigation,
    ``reference_ahead`` True/False runs the fleet as a variant with the reference made ahead
    (after the command) or in the step (everyone waits for it); None: as the fleet says.
    Built-in scenarios run without their plate (its physics would make the simulator late).

    Each run also gets its *floor* on this host: the in-process critical-path compute plus
    :func:`critical_hops` idle Zenoh hops (a Plan-sized probe between two otherwise idle
    processes, measured in the same session): what the step would take if the processes did
    not share two cores, i.e. with one core per agent as on the robots. ``realtime`` False:
    only the in-process figures (no processes).
    """
    from benchmarks.bench_wire import bench_zenoh_hop

    hop_ms = float(np.median(bench_zenoh_hop(500, 122)) * 1e3)
    out = {"machine": machine(), "date_utc": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
           "idle_hop_ms": hop_ms, "load_average_start": os.getloadavg(), "runs": []}
    for name in scenarios:
        navigates = name != "five_transport" and load_scenario(name).fleet.navigation is not None
        for ahead in reference_ahead if navigates else (None,):
            for scheme in schemes:
                with tempfile.TemporaryDirectory(prefix=f"bench-runtime-{scheme}-") as d:
                    iterations = 2 if scheme == "idmpc" else None
                    label = None if name == "five_transport" else scenario_variant(name, Path(d), ahead)
                    if realtime:
                        run = run_once(scheme, iterations, duration_s, Path(d), label)
                    else:
                        fleet = load_scenario(label or str(write_scenario(Path(d), duration_s))).fleet
                        run = {"scheme": scheme, "iterations": iterations, "robots": fleet.n}
                    run["scenario"], run["reference_ahead"] = name, ahead
                    scenario = None if label is None else load_scenario(label)
                    run["in_process"] = compute_floor(scheme, iterations, duration_s, Path(d), scenario)
                    compute_ms = run["in_process"]["critical_path_compute_ms"]["median"]
                    run["floor_ms"] = compute_ms + critical_hops(scheme, iterations, run["robots"]) * hop_ms
                    out["runs"].append(run)
    out["load_average_end"] = os.getloadavg()
    return out


def markdown(result: dict) -> str:
    rows = ["| scenario | scheme | steps | step time median / p99 / max [ms] "
            "| listener view median / p99 / max [ms] "
            "| slowest solve median [ms] | sum of solves median [ms] | RSS max [MB] "
            "| CPU share [% of a core] | deadline misses | load avg | frame age median [ms] "
            "| in-process compute median / p99 [ms] | floor [ms] |",
            "| --- | --- | ---: | --- | --- | ---: | ---: | ---: | --- | ---: | --- | ---: | --- | ---: |"]
    for r in result["runs"]:
        where = r.get("scenario", "five_transport") + ("" if r.get("reference_ahead") is None
                                                       else f" (ahead: {r['reference_ahead']})")
        name = r["scheme"].upper() + (f" n_max = {r['iterations']}" if r["iterations"] else "")
        cp = r["in_process"]["critical_path_compute_ms"]
        if "step_time_ms" not in r:  # in-process only
            rows.append(f"| {where} | {name} | | | | | | | | | | | {cp['median']:.2f} / {cp['p99']:.2f} "
                        f"| {r['floor_ms']:.1f} |")
            continue
        st, ls = r["step_time_ms"], r["listener_step_time_ms"]
        name = r["scheme"].upper() + (f" n_max = {r['iterations']}" if r["iterations"] else "")
        rss = max(a["rss_mb_max"] for a in r["agents"])
        cpu = [a["cpu_share_pct"] for a in r["agents"]]
        misses = sum(a["deadline_misses"] for a in r["agents"])
        rows.append(
            f"| {where} | {name} | {r['steps_measured']} "
            f"| {st['median']:.1f} / {st['p99']:.1f} / {st['max']:.1f} "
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
    ap.add_argument("--scenarios", nargs="+", default=["five_transport"],
                    help="five_transport (this benchmark's own) and/or built-in scenario names")
    ap.add_argument("--reference-ahead", nargs="+", default=["fleet"], choices=["fleet", "true", "false"],
                    help="navigation scenarios: the fleet's setting, or run as variants with it true/false")
    ap.add_argument("--in-process-only", action="store_true", help="no processes: in-process figures only")
    ap.add_argument("--markdown", action="store_true", help="also print a markdown table")
    args = ap.parse_args()
    ahead = tuple({"fleet": None, "true": True, "false": False}[a] for a in args.reference_ahead)
    result = bench_runtime(tuple(args.schemes), args.duration, tuple(args.scenarios), ahead,
                           realtime=not args.in_process_only)
    print(json.dumps(result, indent=2))
    if args.markdown:
        print(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
