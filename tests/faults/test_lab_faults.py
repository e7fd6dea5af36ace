"""The fault matrix's lab rows: a driver killed and restarted, the localizer stalled, with the
lab's services in the loop as real processes.

``palanquin sim --with-driver --with-localization`` (the simulated robots behind their REST
emulations with the Robotino's 200 ms drive watchdog, and the rendered overhead camera), one
``palanquin localize --source zenoh``, one ``palanquin drive`` per robot against its emulation
and four ``palanquin agent`` processes started the way ``palanquin swarm`` starts them
(``--scenario``), in real time (T_s = 0.2 s) on real Zenoh sessions on 127.0.0.1. IDMPC: its
command is a velocity, which is what the REST API takes (tests/inloop/test_driver_in_the_loop.py
says why SDMPC is not run over REST). Our own Zenoh session (:class:`Listener`) watches the
telemetry, the commands and the localizer's pose frames. The script:

1. **driver r2 killed** (SIGKILL): nothing sends r2's REST API a velocity any more, so the
   emulation's watchdog stops the robot 200 ms after the last POST; the agents see r2's driver
   token go and hold the formation (a robot without its driver cannot follow its plan);
   **driver restarted** once the camera shows every robot standing: everyone runs again.
2. **localizer stalled** 5 s (SIGSTOP, SIGCONT: longer than its 3 s link lease): no pose
   frames, so every agent commands zero once the newest frame is older than
   ``network.pose_max_age_s`` and the drivers drive zero; after SIGCONT the localizer reconnects
   and the formation runs again on its fresh frames.

Robot motion is judged on the simulator's trace, in steps (the simulated clock), so a loaded
host changes when things happen, not what the assertions mean; wall-clock deadlines are only
timeouts. The run goes on until the camera shows the formation at its goal (on a loaded host
the camera loop falls behind now and then and the agents hold on the stale frames: later, not
never), then the simulator is stopped (SIGINT: it writes its run): no collision, the goal
reached on the truth, never faster than v_max.
What was measured goes to ``fault_matrix.json`` (and ``PALANQUIN_FAULT_MATRIX``, as the matrix).
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
from faults_helpers import (
    Children,
    Listener,
    free_port,
    gaps_m,
    phase_gaps,
    port_open,
    read_trace,
    write_rows,
)

from contract.config.scenario import load_scenario
from palanquin.swarm import driver_zenoh_config
from tests.waiting import wait_for

TS = 0.2
SCENARIO = "formation_acquisition"
SCHEME_ARGS = ["--realtime", "--ts", str(TS), "--scheme", "idmpc", "--iterations", "2"]
DURATION_S = 90.0  # a cap: the run is ended (SIGINT) once the camera shows the goal reached
GOAL_M = 0.03  # the camera's COM this close to the setpoint ends the run (judged on the truth: 5 cm)
STALL_S = 5.0  # past the localizer's 3 s link lease
STILL_M_S = 0.02  # a robot slower than this stands [m/s]


def _k_still(vel: dict[int, np.ndarray], k0: int, robots) -> int | None:
    """The first step k >= k0 from which on every robot of ``robots`` stands, for at least 3 steps."""
    ks = sorted(k for k in vel if k >= k0)
    for a, k in enumerate(ks):
        window = ks[a:a + 3]
        if len(window) == 3 and all(np.linalg.norm(vel[j][i]) < STILL_M_S for j in window for i in robots):
            return k
    return None


def test_a_killed_driver_and_a_stalled_localizer_hold_the_formation_which_then_reaches_its_goal(
    children: Children, tmp_path: Path
) -> None:
    scenario = load_scenario(SCENARIO)
    fleet = scenario.fleet.with_scheme("idmpc", 2, TS)
    n, fleet_file = fleet.n, str(Path(scenario.fleet.source).resolve())
    port, out = free_port(), tmp_path / "run"
    endpoint = f"tcp/127.0.0.1:{port}"
    sim = children.start("sim", "sim", "--scenario", SCENARIO, *SCHEME_ARGS, "--with-driver",
                         "--with-localization", "--listen", endpoint, "--out", str(out),
                         "--duration", str(DURATION_S), "--start-timeout", "60")
    cal = out / "localization"
    wait_for(lambda: not sim.alive() or (port_open(port) and (out / "rest.json").is_file()
                                         and (cal / "floor.yaml").is_file()), 60, "the simulator is up")
    assert sim.alive(), children.logs()
    urls = json.loads((out / "rest.json").read_text())
    localize = children.start("localize", "localize", "--config", fleet_file, "--source", "zenoh",
                              "--intrinsics", str(cal / "intrinsics.yaml"),
                              "--floor", str(cal / "floor.yaml"),
                              "--connect", endpoint, "--listen", "tcp/127.0.0.1:0")

    def driver(rid: str, name: str):
        zconf = tmp_path / f"zenoh-{name}.json5"
        zconf.write_text(json.dumps(driver_zenoh_config(fleet.network, endpoint)))
        return children.start(name, "drive", "--config", fleet_file, "--robot", rid, "--robotino", urls[rid],
                              "--zenoh-config", str(zconf))

    drivers = {rid: driver(rid, f"driver-{rid}") for rid in fleet.ids}
    listener = Listener(fleet, endpoint)
    rows: list[dict] = []
    try:
        for rid in fleet.ids:
            children.start(f"agent-{rid}", "agent", "--scenario", SCENARIO, *SCHEME_ARGS, "--robot", rid,
                           "--connect", endpoint, "--listen", "tcp/127.0.0.1:0")
        listener.await_running(0.0, 90, "every agent runs its MPC")
        listener.run_for(1.5)

        # 1. Driver r2 killed, then restarted.
        victim = fleet.index("r2")
        t = t_kill = time.monotonic()
        k_kill = listener.sim_k_at(t)
        drivers["r2"].kill_group(signal.SIGKILL)
        wait_for(lambda: listener.stopped_since(t, range(n)) is not None, 10,
                 "every agent holds its robot after r2's driver is killed", poll=listener.pump)
        t_held = listener.stopped_since(t, range(n)) - t
        # Restarted once the camera shows the formation standing (a robot brakes for seconds).
        wait_for(lambda: listener.standing_since(t, 2 * STILL_M_S), 15,
                 "the camera shows the formation standing", poll=listener.pump)
        t = time.monotonic()
        driver("r2", "driver-r2-restarted")
        t_run = listener.await_running(t, 30, "everyone runs again after r2's driver is restarted")
        rows.append({"fault": "driver r2 killed (SIGKILL) and restarted", "k_from": k_kill,
                     "camera_lag_s": round((k_kill - listener.newest_frame_k(t_kill)) * TS, 2),
                     "agents_held_s": round(t_held, 2), "resumed_s": round(t_run - t, 2)})
        listener.run_for(1.5)

        # 2. The localizer stalled for 5 s.
        t = time.monotonic()
        k_stall = listener.sim_k_at(t)
        os.killpg(localize.proc.pid, signal.SIGSTOP)
        listener.run_for(STALL_S)
        os.killpg(localize.proc.pid, signal.SIGCONT)
        t_cont = time.monotonic()
        t_zero = listener.zero_since(t, range(n))
        assert t_zero is not None, "an agent kept commanding a velocity while no pose frame came"
        t_run = listener.await_running(t_cont, 30, "everyone runs again after the localizer's stall")
        k_resume = min(m.k for i in range(n) for tt, m in listener.telemetry[i]
                       if tt >= t_cont and not m.stopped)
        assert localize.alive(), children.logs()
        rows.append({"fault": "localizer stalled 5 s (SIGSTOP/SIGCONT)", "k_from": k_stall,
                     "agents_zero_s": round(t_zero - t, 2), "resumed_s": round(t_run - t_cont, 2),
                     "k_resume": k_resume})

        # The goal, on the camera's frames, as the operator would see it; then the run is ended.
        # On a loaded host the camera loop can fall behind (frames older than pose_max_age_s:
        # the agents hold, correctly) and the goal comes later, not never.
        goal = np.asarray(scenario.reference.com_m)

        def at_goal() -> bool:
            return listener.com_error_m(goal) < GOAL_M and listener.standing_since(t_cont, 2 * STILL_M_S)

        wait_for(at_goal, DURATION_S, "the camera shows the formation at its goal", poll=listener.pump)
        listener.run_for(1.0)
        sim.kill_group(signal.SIGINT)
        wait_for(lambda: not sim.alive(), 30, "the simulator writes its run", poll=listener.pump)
        assert sim.proc.returncode == 0, children.logs()
        # Whether the camera loop kept real time: the localizer's frames (none during the stall)
        # and the steps the agents held for a pose older than pose_max_age_s.
        camera = {"pose_frames": len({k for _, k in listener.frames}),
                  "stale_pose_steps": sum(listener.last(i).stale_poses for i in range(n))}
    finally:
        listener.close()

    summary = json.loads((out / "summary.json").read_text())
    err, vel, pos = read_trace(out / "trace.csv")
    camera["steps"] = summary["steps"]
    gaps = gaps_m(pos, fleet.robot.diameter_m)
    k_end = max(err)
    kill, stall = rows
    # How long a robot takes to stand once its velocity command is zero, from the robot model's
    # worst case: the force ramps from +u_max to -u_max at du_max per T_s (the jerk limit), then
    # brakes from the largest speed, sqrt(2) v_max, at u_max / m; plus one T_s for the sampling.
    rc = fleet.robot
    brake_s = (2 * rc.u_max_n / rc.du_max_n + 1) * TS + np.sqrt(2) * rc.v_max_m_s * rc.mass_kg / rc.u_max_n
    # A live driver ramps its velocity down to the zero it was sent at driver.a_max_m_s2 first.
    ramp_s = np.sqrt(2) * rc.v_max_m_s / fleet.driver.a_max_m_s2
    # Driver killed: r2's REST API gets no POST, its watchdog zeroes the drive 200 ms after the
    # last one; the agents hold the others. Judged in simulated steps from the kill.
    k_r2 = _k_still(vel, kill["k_from"], [victim])
    k_all = _k_still(vel, kill["k_from"], range(n))
    assert k_r2 is not None and k_all is not None, "the formation did not stand after r2's driver was killed"
    kill["robot_stood_s"] = round((k_r2 - kill["k_from"]) * TS, 2)
    kill["formation_stood_s"] = round((k_all - kill["k_from"]) * TS, 2)
    assert summary["rest"]["r2"]["watchdog_stops"] >= 1, summary["rest"]
    assert kill["robot_stood_s"] <= rc.drive_watchdog_s + brake_s, (kill, brake_s)
    assert kill["agents_held_s"] <= 1.0, kill  # the driver's token goes with its process
    assert kill["formation_stood_s"] <= 1.0 + ramp_s + brake_s, (kill, ramp_s, brake_s)
    # Localizer stalled: every agent commands zero once the newest frame is pose_max_age_s old
    # (its loop wakes at least every 0.25 s; the rest is slack for a loaded host); the formation
    # stands before the stall ends.
    k_still = _k_still(vel, stall["k_from"], range(n))
    assert k_still is not None and k_still < stall["k_resume"], (stall, k_still)
    stall["formation_stood_s"] = round((k_still - stall["k_from"]) * TS, 2)
    assert stall["agents_zero_s"] <= fleet.network.pose_max_age_s + 0.75, stall
    assert stall["formation_stood_s"] <= fleet.network.pose_max_age_s + 0.75 + ramp_s + brake_s, stall
    # The run: complete, no collision, never faster than v_max, the goal reached after it all.
    phase_gaps(rows, gaps)
    for row in rows:
        row["collisions"] = summary["collisions"]["robot_robot"]
        row["com_error_final_m"] = round(err[k_end], 3)
        row["goal_reached"] = err[k_end] < 0.05
        row["scheme"] = "idmpc"
        row["camera"] = camera
    write_rows(rows, tmp_path)
    assert summary["complete"] is True
    assert summary["collisions"]["robot_robot"] == 0, summary["collision_events"]
    assert max(np.abs(v).max() for v in vel.values()) <= fleet.robot.v_max_m_s * 1.02
    assert err[k_end] < 0.05, [err[k] for k in (k_end - 20, k_end - 10, k_end)]
