"""The swarm's process orchestration, with stand-in children (tests/swarm/standin.py) that keep
the command-line contract of ``palanquin sim`` / ``palanquin agent`` over real Zenoh."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from contract.messages import Telemetry
from palanquin.swarm import StepObserver, SwarmError, TelemetryLog, run_swarm
from tests.waiting import wait_for

STANDIN = (sys.executable, str(Path(__file__).with_name("standin.py")))
SCENARIO = "formation_acquisition"  # four robots r1..r4
IDS = ("r1", "r2", "r3", "r4")
CHILDREN = ("sim", *(f"agent-{r}" for r in IDS))

def is_running(pid: int) -> bool:
    """The process exists and is not a zombie (a zombie is dead, only not yet collected)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def child_pids(pid_dir: Path) -> dict[str, int]:
    return {p.stem: int(p.read_text()) for p in pid_dir.glob("*.pid") if p.read_text()}


@pytest.fixture
def standins(tmp_path, monkeypatch):
    pid_dir = tmp_path / "pids"
    pid_dir.mkdir()
    monkeypatch.setenv("STANDIN_PID_DIR", str(pid_dir))
    return pid_dir


def test_swarm_of_standins_completes_and_adds_the_agents_step_figures_to_the_summary(
    tmp_path, standins, monkeypatch
):
    steps = 12
    monkeypatch.setenv("STANDIN_STEPS", str(steps))
    out = tmp_path / "run"
    summary = run_swarm(SCENARIO, out=out, palanquin=STANDIN, timeout_s=120.0)
    # Independent answer: robot i's latency is 0.001 (i + 1) + 0.0001 k [s], so the slowest is
    # the last robot; its counters are cumulative (deadline misses = k of robot 0, ...).
    n, ks = len(IDS), np.arange(steps)
    critical_ms = 1000.0 * (0.001 * n + 0.0001 * ks)
    assert summary["steps"] == steps  # the sim's own summary is kept
    assert summary["step_time_ms"]["median"] == pytest.approx(np.median(critical_ms))
    assert summary["step_time_ms"]["p99"] == pytest.approx(np.percentile(critical_ms, 99))
    assert summary["step_time_ms"]["max"] == pytest.approx(critical_ms.max())
    assert summary["deadline_misses"] == steps - 1
    assert summary["dropped_messages"] == sum(range(n))
    assert summary["candidates_used"] == sum(i * (steps - 1) for i in range(n))
    assert summary["telemetry"]["messages"] == n * steps
    # The swarm's own view: every step's frame and all four commands were heard.
    assert summary["swarm"]["observed"]["steps"] == steps
    assert summary["swarm"]["observed"]["step_time_ms"]["median"] > 0.0
    assert json.loads((out / "summary.json").read_text()) == summary
    # Every child ended by itself (agents when the sim's token went), all reaped, logs kept.
    procs = {p["name"]: p for p in summary["swarm"]["processes"]}
    assert set(procs) == set(CHILDREN)
    assert all(p["exit_code"] == 0 and p["stopped_by"] == "" for p in procs.values())
    assert not any(is_running(pid) for pid in child_pids(standins).values())
    assert "sim done after 12 steps" in (out / "logs" / "sim.stderr").read_text()
    assert json.loads((out / "logs" / "swarm.json").read_text())["error"] is None


def test_a_dying_agent_stops_the_others_and_is_named_with_its_exit_code_and_stderr(
    tmp_path, standins, monkeypatch
):
    monkeypatch.setenv("STANDIN_STEPS", "100000")
    monkeypatch.setenv("STANDIN_DIE", "r2")
    out = tmp_path / "run"
    with pytest.raises(SwarmError, match="agent-r2") as err:
        run_swarm(SCENARIO, out=out, palanquin=STANDIN, timeout_s=120.0)
    assert (err.value.reason, err.value.child, err.value.returncode) == ("child_died", "agent-r2", 3)
    assert any("boom" in line for line in err.value.stderr_tail)
    pids = child_pids(standins)
    assert set(pids) == set(CHILDREN)
    assert not any(is_running(pid) for pid in pids.values())
    record = json.loads((out / "logs" / "swarm.json").read_text())
    assert record["error"]["child"] == "agent-r2"
    assert {p["name"]: p["stopped_by"] for p in record["processes"]}["agent-r1"] == "SIGINT"


def test_the_timeout_stops_every_child(tmp_path, standins, monkeypatch):
    monkeypatch.setenv("STANDIN_STEPS", "100000")
    with pytest.raises(SwarmError) as err:
        run_swarm(SCENARIO, out=tmp_path / "run", palanquin=STANDIN, timeout_s=4.0)
    assert err.value.reason in ("timeout", "start")  # "start" only on a very slow machine
    assert not any(is_running(pid) for pid in child_pids(standins).values())


SWARM_PROCESS = """
import sys
from palanquin.swarm import SwarmInterrupted, run_swarm
try:
    run_swarm(sys.argv[1], out=sys.argv[2], palanquin=sys.argv[3:], timeout_s=300.0, stop_grace_s=1.0)
except SwarmInterrupted as exc:
    sys.exit(128 + exc.signum)
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name)
def test_a_signal_to_the_swarm_process_leaves_no_child_running(tmp_path, standins, monkeypatch, sig):
    monkeypatch.setenv("STANDIN_STEPS", "100000")
    monkeypatch.setenv("STANDIN_STUBBORN", "r1")  # ignores SIGINT and the sim's end: needs SIGKILL
    out = tmp_path / "run"
    swarm = subprocess.Popen([sys.executable, "-c", SWARM_PROCESS, SCENARIO, str(out), *STANDIN])
    try:
        pids = wait_for(lambda: len(child_pids(standins)) == len(CHILDREN) and child_pids(standins),
                        60.0, "every child to be up")
        swarm.send_signal(sig)
        code = swarm.wait(timeout=60)
    finally:
        if swarm.poll() is None:
            swarm.kill()
            swarm.wait()
    assert code == (128 + sig if sig != signal.SIGKILL else -signal.SIGKILL)
    # SIGKILL gives the swarm no chance: its children go by PR_SET_PDEATHSIG.
    wait_for(lambda: not any(is_running(pid) for pid in pids.values()), 10.0, "every child to end")
    if sig != signal.SIGKILL:
        stopped = {p["name"]: p["stopped_by"] for p in json.loads((out / "logs" / "swarm.json").read_text())
                   ["processes"]}
        assert stopped["agent-r1"] == "SIGKILL" and stopped["agent-r2"] == "SIGINT"


def test_restarted_agents_counters_add_up_and_the_critical_path_is_the_slowest_robot():
    tl = TelemetryLog(("a", "b"))
    # Robot 0 counts 0, 1, 2 misses, restarts (sequence numbers begin again) and counts 0, 1.
    for seq, (k, misses) in enumerate([(0, 0), (1, 1), (2, 2)]):
        tl.add(Telemetry(0, k, step_latency_s=0.010, deadline_misses=misses), seq)
    for seq, (k, misses) in enumerate([(3, 0), (4, 1)]):
        tl.add(Telemetry(0, k, step_latency_s=0.010, deadline_misses=misses), seq)
    for k in range(5):
        tl.add(Telemetry(1, k, step_latency_s=0.002 * k, dropped_messages=k), k)
    tl.add(Telemetry(-1, 0, step_latency_s=9.0), 0)  # service telemetry: not a robot's step
    f = tl.figures()
    assert f["deadline_misses"] == 2 + 1 and f["dropped_messages"] == 4
    np.testing.assert_allclose(tl.critical_path_s(), [0.010, 0.010, 0.010, 0.010, 0.010])
    assert f["telemetry"]["per_robot"]["a"]["restarts"] == 1 and f["telemetry"]["ignored"] == 1
    tl.add(Telemetry(1, 5, step_latency_s=0.030), 5)  # step 5 has only robot b so far
    assert f["step_time_ms"]["max"] == pytest.approx(10.0)
    assert tl.figures()["step_time_ms"]["max"] == pytest.approx(30.0)
    assert tl.figures()["telemetry"]["steps_incomplete"] == 1


def test_observed_step_time_runs_from_the_frame_to_the_last_command_of_complete_steps():
    obs = StepObserver(3)
    for k in range(4):
        obs.pose(k, 10.0 * k)
        obs.pose(k, 10.0 * k + 5.0)  # a repeated frame does not move the start
        for i in range(3 if k != 2 else 2):  # step 2 misses robot 2's command
            obs.command(i, k, 10.0 * k + 0.1 * (i + 1) + 0.01 * k)
    obs.command(0, 0, 99.0)  # a late duplicate does not move the end
    np.testing.assert_allclose(obs.step_times_s(), [0.3, 0.31, 0.33])
    assert obs.figures()["steps"] == 3 and obs.figures()["frames"] == 4
