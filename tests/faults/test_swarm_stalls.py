"""``palanquin swarm --realtime`` survives a stalled agent (issue 14, part 5).

One real-time swarm (SDMPC, formation_acquisition), run by :func:`palanquin.swarm.run_swarm`
in a thread while this test stalls one agent for 5 s by SIGSTOP/SIGCONT (found among our own
child processes): longer than the 3 s link lease, so the others see its token go and hold
their robots, and on resuming it sees every other token gone, the simulator's included. It
must survive that (before, it concluded "simulator gone", exited 0 and the swarm aborted),
rejoin, and the swarm must report the outage instead of aborting.

The run then completes: summary.json complete, the outages listed, no collision, goal reached.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

from faults_helpers import wait_for

from palanquin.swarm import run_swarm

SCENARIO = "formation_acquisition"


def _our_child(*words: str) -> int | None:
    """The pid of a child process of ours whose command line has every one of ``words``."""
    me = os.getpid()
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{pid}/cmdline", "rb") as fh:
                argv = fh.read().decode(errors="replace").split("\0")
        except (OSError, ValueError, IndexError):
            continue
        if ppid == me and all(w in argv for w in words):
            return int(pid)
    return None


def _stall(pid: int, seconds: float) -> None:
    os.kill(pid, signal.SIGSTOP)
    try:
        threading.Event().wait(seconds)  # the stall itself: its length is the fault
    finally:
        os.kill(pid, signal.SIGCONT)


def test_a_stalled_agent_does_not_abort_the_swarm_which_reports_the_outage(tmp_path: Path) -> None:
    out = tmp_path / "run"
    box: dict = {}

    def swarm() -> None:
        try:
            box["summary"] = run_swarm(SCENARIO, scheme="sdmpc", lockstep=False, duration_s=24.0, out=out,
                                       timeout_s=150.0, handle_signals=False)
        except BaseException as exc:  # noqa: BLE001 - reported by the test below
            box["error"] = exc

    thread = threading.Thread(target=swarm, daemon=True)
    thread.start()
    try:
        # The agents run once the trace has grown past the start (the sim writes it as it goes).
        trace = out / "trace.csv"
        wait_for(lambda: "error" in box or (trace.is_file() and trace.stat().st_size > 8_000), 90,
                 "the swarm runs", poll_s=0.2)
        assert "error" not in box, box.get("error")
        agent = _our_child("agent", "r3")
        assert agent, "agent r3 not found among our children"
        t0 = time.monotonic()
        _stall(agent, 5.0)
        assert time.monotonic() - t0 >= 5.0
    finally:
        thread.join(180)
    assert "error" not in box, box.get("error")
    summary = box["summary"]
    assert summary["complete"] is True
    assert summary["collisions"]["robot_robot"] == 0
    assert summary["com_error_final_m"] < 0.05, summary["com_error_final_m"]
    outages = summary["outages"]
    # The stall silenced r3 for 5 s; the others were held from its lease expiry on.
    assert {o["robot"] for o in outages} == {"r1", "r2", "r3", "r4"}, outages
    assert any(o["robot"] == "r3" and o["silent_steps"] >= 10 for o in outages), outages
    procs = {p["name"]: p for p in summary["swarm"]["processes"]}
    assert procs["agent-r3"]["stopped_by"] in ("", "SIGINT"), procs["agent-r3"]
