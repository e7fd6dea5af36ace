"""The real swarm: ``palanquin sim`` and four ``palanquin agent`` processes over Zenoh on 127.0.0.1,
formation_acquisition in lockstep, with a plain Zenoh subscriber listening from outside.

One swarm run (module fixture) serves the tests; its trajectories are compared with the
in-process runner, which runs the same nodes on the deterministic in-memory bus. (It is also
tests/runtime/test_equivalence.py's case of formation_acquisition with the fleet's SDMPC.)
"""

from __future__ import annotations

import csv
import json
import threading
from collections import defaultdict

import numpy as np
import pytest
import zenoh

from contract.config.scenario import load_scenario
from contract.messages import Command, Plan
from contract.wire import Decoder, Envelope
from palanquin.runner import run
from palanquin.swarm import free_port, run_swarm, tcp_accepts
from tests.waiting import wait_for

SCENARIO = "formation_acquisition"
DURATION_S = 6.0  # 30 steps at T_s = 0.2 s: enough to see every message type every step


@pytest.fixture(scope="module")
def swarm_run(tmp_path_factory):
    """(out dir, summary, heard): heard is every (key, payload) the outside subscriber got."""
    out = tmp_path_factory.mktemp("swarm") / "run"
    port = free_port()
    listen = f"tcp/127.0.0.1:{port}"
    done: dict = {}

    def go() -> None:
        try:
            done["summary"] = run_swarm(SCENARIO, duration_s=DURATION_S, listen=[listen], out=out,
                                        timeout_s=240.0)
        except BaseException as exc:  # handed to the test thread
            done["error"] = exc

    thread = threading.Thread(target=go, name="swarm")
    thread.start()
    heard: list[tuple[str, bytes]] = []
    try:
        wait_for(lambda: tcp_accepts("127.0.0.1", port) or not thread.is_alive(), 60.0,
                 "the sim's --listen endpoint")
        conf = zenoh.Config()
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([listen]))
        with zenoh.open(conf) as session:
            # A plain Zenoh peer: the callback only copies the bytes out.
            sub = session.declare_subscriber(
                "palanquin/**", lambda s: heard.append((str(s.key_expr), s.payload.to_bytes()))
            )
            thread.join(240.0)
            sub.undeclare()
    finally:
        thread.join()
    if "error" in done:
        raise done["error"]
    return out, done["summary"], list(heard)


def test_lockstep_swarm_completes_formation_acquisition_and_writes_the_run_directory(swarm_run):
    out, summary, _ = swarm_run
    steps = int(round(DURATION_S / 0.2))
    assert summary["steps"] == steps and summary["robots"] == ["r1", "r2", "r3", "r4"]
    assert {"summary.json", "trace.csv"} <= {p.name for p in out.iterdir()}
    assert all((out / p).is_file() for p in summary["pictures"])
    assert json.loads((out / "summary.json").read_text()) == summary
    # Step figures from every robot's telemetry of every step.
    assert summary["telemetry"]["steps"] == steps and summary["telemetry"]["steps_incomplete"] == 0
    # A lockstep step cannot take longer than the sim's wait for commands (its timeout).
    limit_ms = 1000.0 * load_scenario(SCENARIO).fleet.network.lockstep_timeout_s
    st = summary["step_time_ms"]
    assert 0.0 < st["median"] <= st["p99"] <= st["max"] < limit_ms
    seen = summary["swarm"]["observed"]
    assert seen["steps"] == steps and 0.0 < seen["step_time_ms"]["max"] < limit_ms
    assert summary["deadline_misses"] >= 0 and summary["candidates_used"] >= 0
    procs = summary["swarm"]["processes"]
    assert [p["name"] for p in procs] == ["sim", "agent-r1", "agent-r2", "agent-r3", "agent-r4"]
    assert all(p["exit_code"] == 0 for p in procs)


def test_lockstep_swarm_follows_the_in_process_runners_trajectories(swarm_run):
    out, summary, _ = swarm_run
    with (out / "trace.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    ids = summary["robots"]
    xy = np.array([[float(r["x"]), float(r["y"])] for r in rows]).reshape(-1, len(ids), 2)
    v = np.array([[float(r["vx"]), float(r["vy"])] for r in rows]).reshape(-1, len(ids), 2)
    scenario = load_scenario(SCENARIO)
    assert scenario.fleet.controller.scheme == "sdmpc"  # the fleet's own scheme: the swarm's default
    ref = run(scenario, duration_s=DURATION_S)
    assert xy.shape == ref.positions.shape
    assert np.abs(ref.positions[-1] - ref.positions[0]).max() > 0.1  # the robots did move
    # trace.csv holds every float in its shortest exact form: the comparison is to 1e-9.
    np.testing.assert_allclose(xy, ref.positions, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(v, ref.velocities, rtol=0.0, atol=1e-9)
    assert summary["candidates_used"] == 0 and summary["late_commands"] == 0


def test_an_outside_subscriber_hears_and_decodes_every_robots_plan_and_command_every_step(swarm_run):
    _, summary, heard = swarm_run
    fleet = load_scenario(SCENARIO).fleet
    decoder = Decoder.for_fleet(fleet)
    steps = summary["steps"]
    plans, cmds = defaultdict(set), defaultdict(set)
    for key, data in heard:
        if key.endswith("/plan") or key.endswith("/cmd"):
            got = decoder.decode(data)
            assert isinstance(got, Envelope), f"{key}: {got}"
            rid = key.split("/")[-2]
            assert got.msg.robot == fleet.index(rid)
            if isinstance(got.msg, Plan):
                assert got.msg.states.shape == (fleet.controller.horizon + 1, 4)
                plans[rid].add(got.msg.k)
            elif isinstance(got.msg, Command):
                cmds[rid].add(got.msg.k)
    for rid in fleet.ids:
        assert plans[rid] == set(range(steps)), f"{rid}'s plans"
        assert cmds[rid] == set(range(steps)), f"{rid}'s commands"


def test_realtime_swarm_completes_formation_acquisition_with_every_robots_telemetry(tmp_path):
    steps = 20
    summary = run_swarm(SCENARIO, lockstep=False, ts_s=0.2, duration_s=0.2 * steps, out=tmp_path / "rt",
                        timeout_s=120.0)
    assert summary["steps"] == steps and summary["swarm"]["mode"] == "realtime"
    assert all(p["exit_code"] == 0 for p in summary["swarm"]["processes"])
    assert summary["telemetry"]["steps"] == steps and summary["swarm"]["observed"]["steps"] == steps
    st = summary["step_time_ms"]
    assert 0.0 < st["median"] <= st["p99"] <= st["max"]
