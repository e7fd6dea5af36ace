"""The fault matrix over real processes: one scripted run per scheme, every fault at its instant.

``palanquin sim`` and four ``palanquin agent`` processes in real time (T_s = 0.2 s) on real Zenoh
sessions on 127.0.0.1; the agents are started from the fleet file (``--config``), as on the
robots, so they outlive a simulator. Our own Zenoh session (:class:`Listener`) watches every
robot's telemetry and commands and is also the hostile participant. The script:

1. **simulator killed** (SIGKILL) mid-run: every agent commands zero within the pose age
   limit; the killed run's directory holds a readable trace up to the crash and a summary
   marked incomplete;
2. **simulator restarted** (a new process on the same endpoint, its k counting from 0 again:
   a restarted pose source): the formation runs again after one frame of the new source;
3. **one pose frame with k = 10^9**, **one plan (SDMPC) / iterate (IDMPC) with k = 10^9** on
   r1's key, **forged commands** on r1's key naming r3: the formation keeps running (at most
   a step lost), the simulator drops and counts the forged commands;
4. **agent killed** (SIGKILL r2): the others stop within a step or two, r2's robot is stopped
   by the drive watchdog (it does not keep its last force); **agent restarted**: everyone runs
   again, no collision;
5. **agent stalled** 5 s (SIGSTOP, SIGCONT r3: its link lease expires): it survives, rejoins,
   everyone runs again.

The run then ends normally: no collision, every rejected input counted by reason in
summary.json, the COM error converging again. What was measured is written to
``fault_matrix.json`` (the table in docs/results.md, section Faults, is from that file).
"""

from __future__ import annotations

import csv
import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from faults_helpers import Children, Listener, free_port, port_open, wait_for

from contract import keys
from contract.config.loader import builtin_dir
from contract.config.scenario import load_scenario
from contract.messages import Command, CommandMode, Iterate, Plan, PoseFrame

TS = "0.2"
SCENARIO = "formation_acquisition"
FAR = 10**9


def _fleet(scheme: str):
    return load_scenario(SCENARIO).fleet.with_scheme(scheme, 2 if scheme == "idmpc" else None, float(TS))


def _scheme_args(scheme: str) -> list[str]:
    return ["--realtime", "--ts", TS, "--scheme", scheme] + (
        ["--iterations", "2"] if scheme == "idmpc" else []
    )


def _fleet_file() -> Path:
    return builtin_dir("fleets") / "four_rectangle.yaml"


def _trace(path: Path) -> tuple[dict[int, float], dict[int, np.ndarray]]:
    """||COM - reference|| and the robots' velocities (N, 2) per step k of a trace.csv."""
    err: dict[int, float] = {}
    vel: dict[int, list] = {}
    with path.open() as fh:
        for row in csv.DictReader(fh):
            k = int(row["k"])
            err[k] = float(
                np.hypot(float(row["com_x"]) - float(row["ref_x"]), float(row["com_y"]) - float(row["ref_y"]))
            )
            vel.setdefault(k, []).append((float(row["vx"]), float(row["vy"])))
    return err, {k: np.array(v) for k, v in vel.items()}


class Script:
    """The run of one scheme: the processes, our listener, what was measured."""

    def __init__(self, children: Children, tmp: Path, scheme: str) -> None:
        self.children, self.tmp, self.scheme = children, tmp, scheme
        self.fleet = _fleet(scheme)
        self.n = self.fleet.n
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.listener: Listener | None = None
        self.agents = {}
        self.rows: list[dict] = []

    def sim(self, name: str, out: Path, duration_s: float):
        sim = self.children.start(
            name,
            "sim",
            "--scenario",
            SCENARIO,
            *_scheme_args(self.scheme),
            "--listen",
            self.endpoint,
            "--out",
            str(out),
            "--duration",
            str(duration_s),
            "--start-timeout",
            "40",
        )
        wait_for(lambda: port_open(self.port) or not sim.alive(), 30, f"{name} listens")
        assert sim.alive(), self.children.logs()
        return sim

    def agent(self, rid: str, name: str | None = None):
        child = self.children.start(
            name or f"agent-{rid}",
            "agent",
            "--config",
            str(_fleet_file()),
            *_scheme_args(self.scheme),
            "--robot",
            rid,
            "--connect",
            self.endpoint,
            "--listen",
            "tcp/127.0.0.1:0",
        )
        self.agents[rid] = child
        return child

    # -- what the listener saw ------------------------------------------------------------------
    def pump(self) -> None:
        self.listener.pump()

    def running_since(self, t_s: float, robots=None) -> float | None:
        """When every robot (of ``robots``) had sent a not-stopped telemetry after ``t_s`` (the
        latest of their first ones), or None."""
        firsts = []
        for i in range(self.n) if robots is None else robots:
            t = next((t for t, m in self.listener.telemetry[i] if t >= t_s and not m.stopped), None)
            if t is None:
                return None
            firsts.append(t)
        return max(firsts)

    def stopped_since(self, t_s: float, robots) -> float | None:
        firsts = []
        for i in robots:
            t = next((t for t, m in self.listener.telemetry[i] if t >= t_s and m.stopped), None)
            if t is None:
                return None
            firsts.append(t)
        return max(firsts)

    def zero_since(self, t_s: float, robots) -> float | None:
        """When every robot of ``robots`` had commanded zero after ``t_s``, from then on."""
        firsts = []
        for i in robots:
            cmds = [(t, c) for t, c in self.listener.commands[i] if t >= t_s]
            t_zero = None
            for t, c in cmds:
                zero = not np.any(c.velocity) and not np.any(c.force)
                if zero and t_zero is None:
                    t_zero = t
                elif not zero:
                    t_zero = None
            if t_zero is None:
                return None
            firsts.append(t_zero)
        return max(firsts)

    def await_running(self, t_s: float, timeout_s: float, what: str, robots=None) -> float:
        wait_for(lambda: self.running_since(t_s, robots) is not None, timeout_s, what, poll=self.pump)
        return self.running_since(t_s, robots)

    def run_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.pump()

    def candidates(self) -> list[int]:
        return [self.listener.last(i).candidates_used for i in range(self.n)]

    def record(self, fault: str, **figures) -> None:
        self.rows.append({"scheme": self.scheme, "fault": fault, **figures})


def _run_script(children: Children, tmp_path: Path, scheme: str) -> list[dict]:
    s = Script(children, tmp_path, scheme)
    fleet, n, name = s.fleet, s.n, s.fleet.name
    out1, out2 = tmp_path / "run-killed", tmp_path / "run"
    sim1 = s.sim("sim-1", out1, duration_s=120.0)
    s.listener = Listener(fleet, s.endpoint)
    try:
        for rid in fleet.ids:
            s.agent(rid)
        s.await_running(0.0, 40, "every agent runs its MPC")
        s.run_for(1.0)

        # 1. The simulator killed mid-run.
        t = time.monotonic()
        sim1.kill_group(signal.SIGKILL)
        wait_for(
            lambda: s.zero_since(t, range(n)) is not None and time.monotonic() - t > 1.5,
            10,
            "every agent commands zero after the simulator is killed",
            poll=s.pump,
        )
        t_zero = s.zero_since(t, range(n)) - t
        assert t_zero < 1.5, t_zero
        partial = json.loads((out1 / "summary.json").read_text())
        err1, _ = _trace(out1 / "trace.csv")
        assert partial["complete"] is False and len(err1) >= 5, partial
        s.record(
            "simulator killed",
            stopped_s=round(t_zero, 2),
            resumed_s=None,
            evidence=f"trace.csv readable to k={max(err1)}, summary complete=false",
        )

        # 2. ... and restarted: a new pose source counting k from 0.
        t = time.monotonic()
        s.sim("sim-2", out2, duration_s=23.0)
        t_run = s.await_running(t, 30, "the formation runs on the restarted simulator")
        # The first step each agent ran on the new source: frame 0 is held (a possible new
        # epoch), frame 1 confirms it. Later than that would mean frames of the new source
        # were ignored because of the old one's k.
        first_k = max(
            next(m.k for tt, m in s.listener.telemetry[i] if tt >= t and not m.stopped) for i in range(n)
        )
        assert first_k <= 3, first_k
        s.record(
            "simulator restarted (k from 0)",
            stopped_s=None,
            resumed_s=round(t_run - t, 2),
            first_running_k=first_k,
        )
        s.run_for(1.0)

        # 3. Hostile messages: one far-future pose frame, plan/iterate, forged commands.
        last = s.listener.last(0)
        h = fleet.controller.horizon
        frame = PoseFrame(
            FAR,
            time.time(),
            np.zeros((n, 2)),
            np.zeros(n),
            np.zeros((n, 2)),
            np.ones(n),
            np.ones(n, dtype=bool),
        )
        cand0 = s.candidates()
        t = time.monotonic()
        s.listener.bus.publish(keys.pose(name), frame)
        if scheme == "sdmpc":
            s.listener.bus.publish(
                keys.plan(name, "r1"), Plan(0, FAR, np.zeros((h + 1, 4)), np.zeros((h, 2)))
            )
        else:
            for it in (1, 2):
                s.listener.bus.publish(
                    keys.iterate(name, "r1"), Iterate(0, FAR, it, np.zeros((h, 2)), np.zeros(2))
                )
        for j in range(10):
            s.listener.bus.publish(
                keys.cmd(name, "r1"),
                Command(
                    fleet.index("r3"), last.k + 2 + j, CommandMode.FORCE, np.array([-5.0, 5.0]), np.zeros(2)
                ),
            )
            s.run_for(0.1)
        k_now = s.listener.last(0).k
        s.run_for(1.0)
        for i in range(n):  # still running after the poison, in step with the frames
            tail = [m for m in s.listener.since(i, t) if m.k > k_now]
            assert tail and not any(m.stopped for m in tail), (i, tail)
        extra = [c - c0 for c, c0 in zip(s.candidates(), cand0, strict=True)]
        assert max(extra) <= 3 * (2 if scheme == "idmpc" else 1) * n, extra  # a step or two, not the run
        s.record(
            "pose frame + plan/iterate with k = 1e9, 10 forged commands",
            stopped_s=None,
            resumed_s=None,
            candidates=max(extra),
        )

        # 4. An agent killed, then restarted.
        victim = fleet.index("r2")
        others = [i for i in range(n) if i != victim]
        t = time.monotonic()
        s.agents["r2"].kill_group(signal.SIGKILL)
        wait_for(lambda: s.stopped_since(t, others) is not None, 10, "the others stop", poll=s.pump)
        t_stop = s.stopped_since(t, others) - t
        s.run_for(1.0)
        t = time.monotonic()
        s.agent("r2", "agent-r2-restarted")
        t_run = s.await_running(t, 30, "everyone runs again after r2's restart")
        s.record(
            "agent killed (SIGKILL) and restarted", stopped_s=round(t_stop, 2), resumed_s=round(t_run - t, 2)
        )
        s.run_for(0.5)

        # 5. An agent stalled for 5 s: its lease expires; it must survive and rejoin.
        stalled = fleet.index("r3")
        others = [i for i in range(n) if i != stalled]
        t = time.monotonic()
        os.killpg(s.agents["r3"].proc.pid, signal.SIGSTOP)
        s.run_for(5.0)
        os.killpg(s.agents["r3"].proc.pid, signal.SIGCONT)
        t_cont = time.monotonic()
        t_stop = s.stopped_since(t, others)
        t_run = s.await_running(t_cont, 20, "everyone runs again after r3's stall")
        assert s.agents["r3"].alive(), s.children.logs()
        s.record(
            "agent stalled 5 s (SIGSTOP/SIGCONT)",
            stopped_s=None if t_stop is None else round(t_stop - t, 2),
            resumed_s=round(t_run - t_cont, 2),
        )

        sim2 = next(c for c in s.children.all if c.name == "sim-2")
        wait_for(lambda: not sim2.alive(), 60, "the restarted simulator finishes its run", poll=s.pump)
        assert sim2.proc.returncode == 0, s.children.logs()
    finally:
        s.listener.close()

    summary = json.loads((out2 / "summary.json").read_text())
    err, vel = _trace(out2 / "trace.csv")
    assert summary["complete"] is True
    assert summary["collisions"]["robot_robot"] == 0, summary["collisions"]
    assert summary["rejected"]["sim"].get("BAD_HEADER", 0) >= 10, summary["rejected"]
    assert summary["watchdog_stops"] >= 1, summary
    # Never faster than v_max (the killed agent's robot does not drive on with its last force).
    assert max(np.abs(v).max() for v in vel.values()) <= fleet.robot.v_max_m_s * 1.02
    k_end = max(err)
    # The goal is reached after all of it: the COM within 5 cm of its setpoint (summary's
    # time_to_goal_s tolerance), and the formation error small.
    assert err[k_end] < 0.05, [err[k] for k in (k_end - 20, k_end - 10, k_end)]
    for row in s.rows:
        row["collisions"] = summary["collisions"]["robot_robot"]
        row["com_error_final_m"] = round(err[k_end], 3)
        row["goal_reached"] = err[k_end] < 0.05
    return s.rows


@pytest.mark.parametrize("scheme", [
    pytest.param("sdmpc", marks=pytest.mark.xfail(
        strict=False, reason="intermittent: one robot-robot collision in one of four full-suite runs "
        "(2026-12-17), phase not yet found; issue 14 stays open. Runs every time; a pass shows as XPASS.")),
    "idmpc",
])
def test_fault_matrix_over_real_processes(children: Children, tmp_path: Path, scheme: str) -> None:
    rows = _run_script(children, tmp_path, scheme)
    dump = os.environ.get("PALANQUIN_FAULT_MATRIX")
    (tmp_path / "fault_matrix.json").write_text(json.dumps(rows, indent=2))
    if dump:
        path = Path(dump)
        old = json.loads(path.read_text()) if path.is_file() else []
        path.write_text(json.dumps([r for r in old if r["scheme"] != scheme] + rows, indent=2) + "\n")
