"""A slow agent in real time at T_s = 0.2 s, with real processes on real Zenoh (127.0.0.1,
multicast off): every byte to and from one agent delayed past the deadline by a TCP relay
(:class:`palanquin.latency.relay.TcpRelay`): the others keep running on candidates, and count
them in their telemetry. (A killed, restarted or stalled agent is in the fault matrix,
test_fault_matrix.py.) A slow agent is not a silent one: its commands come back within a round
trip (0.6 s here), inside ``network.neighbour_silence_s``, so nobody holds for it.

Each test starts ``palanquin sim`` and ``palanquin agent`` processes itself (conftest.py) and
watches them with its own Zenoh session. The agents' code is not altered for any of it.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from faults_helpers import Children, Listener, free_port, port_open, write_zenoh_peer_file

from contract.config.scenario import load_scenario
from palanquin.latency.relay import Impairment, TcpRelay
from tests.waiting import wait_for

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


def _all_running(listener: Listener, robots, since_s: float = 0.0) -> bool:
    return all(any(not m.stopped for m in listener.since(i, since_s)) for i in robots)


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
