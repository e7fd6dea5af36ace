"""Faults in real time at T_s = 0.2 s, with real processes on real Zenoh (127.0.0.1, multicast off):

- an agent killed with SIGKILL mid-run: the others see its liveliness token go and hold their
  robots (telemetry ``stopped``, zero commands); started again, it lets the run continue and the
  COM error in the simulator's trace converges again;
- every byte to and from one agent delayed past the deadline by a TCP relay
  (:class:`palanquin.latency.relay.TcpRelay`): the others keep running on candidates, and count
  them in their telemetry.

Each test starts ``palanquin sim`` and ``palanquin agent`` processes itself (conftest.py) and
watches them with its own Zenoh session. The agents' code is not altered for any of it.
"""

from __future__ import annotations

import csv
import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from faults_helpers import Children, Listener, free_port, port_open, wait_for, write_zenoh_peer_file

from contract.config.scenario import load_scenario
from palanquin.latency.relay import Impairment, TcpRelay

TS = "0.2"


@pytest.fixture
def scenario() -> str:
    """Four robots, no plate: the simulator keeps real time easily on a shared 2-core host."""
    return "formation_acquisition"


def _fleet(scenario: str, scheme: str):
    return load_scenario(scenario).fleet.with_scheme(scheme, 2 if scheme == "idmpc" else None, float(TS))


def _scheme_args(scenario: str, scheme: str) -> list[str]:
    args = ["--scenario", scenario, "--realtime", "--ts", TS, "--scheme", scheme]
    return args + (["--iterations", "2"] if scheme == "idmpc" else [])


def _start_sim(children: Children, scenario: str, scheme: str, port: int, out: Path, duration_s: float):
    sim = children.start("sim", "sim", *_scheme_args(scenario, scheme), "--listen", f"tcp/127.0.0.1:{port}",
                         "--out", str(out), "--duration", str(duration_s), "--start-timeout", "40")
    wait_for(lambda: port_open(port) or not sim.alive(), 30, "the simulator listens")
    assert sim.alive(), children.logs()
    return sim


def _start_agent(children: Children, scenario: str, name: str, scheme: str, rid: str, *net: str):
    return children.start(name, "agent", *_scheme_args(scenario, scheme), "--robot", rid, *net)


def _com_error(trace: Path) -> dict[int, float]:
    """||COM - reference|| per step k, from the simulator's trace.csv."""
    out: dict[int, float] = {}
    with trace.open() as fh:
        for row in csv.DictReader(fh):
            com = np.array([float(row["com_x"]), float(row["com_y"])])
            ref = np.array([float(row["ref_x"]), float(row["ref_y"])])
            out[int(row["k"])] = float(np.linalg.norm(com - ref))
    return out


def _all_running(listener: Listener, robots, since_s: float = 0.0) -> bool:
    return all(any(not m.stopped for m in listener.since(i, since_s)) for i in robots)


# One scheme per fault keeps the suite short; both schemes share the liveliness and
# candidate code paths exercised here (agent/node.py), and each scheme is covered once.
@pytest.mark.parametrize("scheme", ["idmpc"])
def test_killed_agent_stops_the_formation_and_its_restart_lets_the_run_continue(
    children: Children, tmp_path: Path, scheme: str, scenario: str
) -> None:
    fleet = _fleet(scenario, scheme)
    n = fleet.n
    port, out = free_port(), tmp_path / "run"
    endpoint = f"tcp/127.0.0.1:{port}"
    sim = _start_sim(children, scenario, scheme, port, out, duration_s=14.0)
    listener = Listener(fleet, endpoint)
    try:
        net = ("--connect", endpoint, "--listen", "tcp/127.0.0.1:0")
        agents = {rid: _start_agent(children, scenario, f"agent-{rid}", scheme, rid, *net)
                  for rid in fleet.ids}
        wait_for(lambda: _all_running(listener, range(n)), 40, "every agent runs its MPC",
                 poll=listener.pump)

        victim = fleet.index("r2")
        others = [i for i in range(n) if i != victim]
        t_kill = time.monotonic()
        agents["r2"].kill_group(signal.SIGKILL)

        # Liveliness: the others see r2's token go and hold their robots.
        def stopped_k(i: int) -> int | None:
            return next((m.k for m in listener.since(i, t_kill) if m.stopped and m.neighbours_missing >= 1),
                        None)

        wait_for(lambda: all(stopped_k(i) is not None for i in others), 5,
                 "the others stop after r2 is killed", poll=listener.pump)
        k_stop = {i: stopped_k(i) for i in others}

        # Safely: zero velocity (and zero force) commands, stopped telemetry, while r2 is away.
        def held_steps(i: int) -> list:
            return [c for c in listener.commands_since(i, t_kill) if k_stop[i] <= c.k < k_stop[i] + 4]

        wait_for(lambda: all(len({c.k for c in held_steps(i)}) >= 4 for i in others), 5,
                 "four held steps of every other robot", poll=listener.pump)
        for i in others:
            for c in held_steps(i):
                assert np.all(c.velocity == 0.0) and np.all(c.force == 0.0), (i, c)
            held_tele = [m for m in listener.since(i, t_kill) if k_stop[i] <= m.k < k_stop[i] + 4]
            assert held_tele and all(m.stopped for m in held_tele), (i, held_tele)
        assert sim.alive(), children.logs()

        # Restart r2: everyone (r2 included) runs its MPC again.
        t_restart = time.monotonic()
        _start_agent(children, scenario, "agent-r2-restarted", scheme, "r2", *net)
        wait_for(lambda: _all_running(listener, range(n), t_restart), 30,
                 "every agent runs again after r2's restart", poll=listener.pump)
        k_resume = max(next(m.k for m in listener.since(i, t_restart) if not m.stopped) for i in range(n))
        for i in others:
            assert not listener.last(i).stopped

        wait_for(lambda: not sim.alive(), 40, "the simulator finishes its run", poll=listener.pump)
        assert sim.proc.returncode == 0, children.logs()
    finally:
        listener.close()

    # The run continued: the COM error converges again after the restart.
    e = _com_error(out / "trace.csv")
    k_end = max(e)
    assert k_end - k_resume >= 20, f"too little of the run left after the restart: {k_resume}..{k_end}"
    assert e[k_end] < 0.7 * e[k_resume], (e[k_resume], e[k_end])
    assert e[k_end] < e[k_end - 10] < e[k_end - 20]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == k_end


@pytest.mark.parametrize("scheme", ["sdmpc"])
def test_one_agent_delayed_past_the_deadline_leaves_the_others_running_on_candidates(
    children: Children, tmp_path: Path, scheme: str, scenario: str
) -> None:
    fleet = _fleet(scenario, scheme)
    n = fleet.n
    slow = fleet.sdmpc_order()[0]  # SDMPC: the first in the order, whom all the others wait for
    slow_id = fleet.ids[slow]
    others = [i for i in range(n) if i != slow]
    delay = Impairment(delay_ms=250.0)  # > slot_fraction * T_s = 160 ms: every deadline passes
    port, out = free_port(), tmp_path / "run"
    endpoint = f"tcp/127.0.0.1:{port}"
    sim = _start_sim(children, scenario, scheme, port, out, duration_s=10.0)
    listener = Listener(fleet, endpoint)
    relays: list[TcpRelay] = []
    try:
        ports = {i: free_port() for i in others}
        for i in others:
            _start_agent(children, scenario, f"agent-{fleet.ids[i]}", scheme, fleet.ids[i],
                         "--connect", endpoint, "--listen", f"tcp/127.0.0.1:{ports[i]}")
        wait_for(lambda: all(port_open(p) for p in ports.values()), 30, "the other agents listen")
        # The slow agent reaches the simulator and every other agent only through delaying relays.
        relays = [TcpRelay(("127.0.0.1", p), delay, seed=j).start()
                  for j, p in enumerate([port, *ports.values()])]
        zconf = write_zenoh_peer_file(tmp_path / "slow.json5", [r.endpoint for r in relays])
        _start_agent(children, scenario, f"agent-{slow_id}", scheme, slow_id, "--zenoh-config", str(zconf))

        wait_for(lambda: _all_running(listener, others), 40, "the other agents run their MPC",
                 poll=listener.pump)
        start = {i: listener.last(i) for i in others}
        wait_for(lambda: all(listener.last(i).k >= start[i].k + 20 for i in others), 15,
                 "twenty more steps of every other agent", poll=listener.pump)
        rounds = 2 if scheme == "idmpc" else 1  # IDMPC waits for the slow one's iterate every round
        for i in others:
            window = [m for _, m in listener.telemetry[i] if m.k > start[i].k]
            assert window and not any(m.stopped for m in window), (i, [m.k for m in window if m.stopped])
            end = listener.last(i)
            steps = end.k - start[i].k
            assert end.candidates_used - start[i].candidates_used >= 0.8 * rounds * steps, (i, start[i], end)
            assert end.deadline_misses - start[i].deadline_misses >= 0.8 * rounds * steps, (i, start[i], end)
            assert end.neighbours_missing == 0
        assert sum(r.stats.connections for r in relays) >= len(relays)

        wait_for(lambda: not sim.alive(), 30, "the simulator finishes its run", poll=listener.pump)
        assert sim.proc.returncode == 0, children.logs()
    finally:
        listener.close()
        for r in relays:
            r.stop()
    # The simulator, too, got the slow robot's commands too late for their step (it held the last).
    summary = json.loads((out / "summary.json").read_text())
    assert summary["late_commands"] >= 0.8 * summary["steps"], summary
