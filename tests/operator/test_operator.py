"""The operator's commands over real Zenoh: a real ``palanquin router`` process on 127.0.0.1, four
agents (the real service loop, one Zenoh session each) and four drivers in front of emulated
Robotino REST APIs; pose frames from a stand-in camera that reports the robots standing in
their formation. The operator is the real command (``palanquin operator ...``, in process).

What is checked, each against an independent answer:

- no mission: every agent holds its robot (zero commands);
- ``mission --goal``: every robot's command points from the formation's centre to the goal;
- an agent restarted mid-mission learns the mission in its first step, nobody resending it;
- ``pause`` holds every robot at zero, ``resume`` drives again;
- ``stop`` is latched: every driver POSTs exact zero, ``resume`` is refused and changes nothing,
  a driver restarted during the stop learns it (from the holders), ``release`` drives again;
- ``status``: the table agrees with what the services are (alive, the emulation's battery).
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from agent.node import AgentNode
from agent.service import drive
from agent.service import main as agent_main
from contract import keys
from contract.config.fleet import load_fleet
from contract.config.loader import builtin_dir
from contract.messages import Command, PoseFrame, RunState, Telemetry
from contract.sdnotify import Notifier
from contract.wire import Decoder
from contract.zenoh_bus import ZenohBus
from palanquin.cli import main as cli
from palanquin.commands.operator import collect_status, current_mode
from palanquin.swarm import free_port, tcp_accepts
from robotino_driver.service import DriverService
from sim.rest import FirstOrderRobot, RestEmulation
from tests.waiting import wait_for

FLEET_FILE = builtin_dir("fleets") / "four_rectangle.yaml"
FLEET = load_fleet(FLEET_FILE)
GOAL = np.array([1.5, 0.5])



class Lab:
    """Router process, camera stand-in, agents, drivers and an observer, all on 127.0.0.1."""

    def __init__(self, tmp: Path) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.router_log = (tmp / "router.log").open("w")
        self.router = subprocess.Popen(
            [sys.executable, "-m", "palanquin.cli", "router", "--listen", self.endpoint],
            stdout=self.router_log, stderr=subprocess.STDOUT)
        wait_for(lambda: tcp_accepts("127.0.0.1", self.port), 30.0, "the router")
        self.stop_all = threading.Event()
        self.buses: list[ZenohBus] = []
        self.observer = self.bus()
        self.cmds = self.observer.subscribe(keys.cmd(FLEET.name, "*"), depth=4096)
        self.telemetry = self.observer.subscribe(keys.robot(FLEET.name, "*", "telemetry"), depth=4096)
        self.heard_cmds: list[tuple[float, Command]] = []
        self.heard_tel: list[Telemetry] = []
        self.camera = threading.Thread(target=self._camera, daemon=True)
        self.camera.start()
        self.agents: dict[str, tuple[threading.Thread, threading.Event]] = {}
        for rid in FLEET.ids:
            self.start_agent(rid)
        self.emus = {rid: RestEmulation(FirstOrderRobot((*FLEET.offsets_m[i], 0.0)))
                     for i, rid in enumerate(FLEET.ids)}
        for emu in self.emus.values():
            emu.start()
        self.drivers = {rid: self.start_driver(rid) for rid in FLEET.ids}

    def bus(self) -> ZenohBus:
        bus = ZenohBus.open(FLEET.network, Decoder.for_fleet(FLEET), mode="client",
                            connect=[self.endpoint], listen=[])
        self.buses.append(bus)
        return bus

    def argv(self, *verb: str) -> list[str]:
        return ["operator", "--config", str(FLEET_FILE), "--mode", "client", "--connect", self.endpoint,
                *verb]

    def _camera(self) -> None:
        """Pose frames at T_s: the robots stand in their formation around the origin."""
        bus = self.bus()
        n, k = FLEET.n, 0
        while not self.stop_all.is_set():
            frame = PoseFrame(k, time.time(), FLEET.offsets_m.copy(), np.zeros(n), np.zeros((n, 2)),
                              np.ones(n), np.ones(n, dtype=bool))
            bus.publish(keys.pose(FLEET.name), frame)
            k += 1
            self.stop_all.wait(FLEET.controller.ts_s)

    def start_agent(self, rid: str) -> None:
        stop = threading.Event()
        bus = self.bus()
        t = threading.Thread(target=agent_main, args=(FLEET, rid, bus),
                             kwargs=dict(lockstep=False, stop=stop, notifier=Notifier({})), daemon=True)
        t.start()
        self.agents[rid] = (t, stop)

    def stop_agent(self, rid: str) -> None:
        t, stop = self.agents.pop(rid)
        stop.set()
        t.join(timeout=10)

    def start_driver(self, rid: str) -> DriverService:
        svc = DriverService(FLEET.driver, self.bus(), robot_id=rid, robot_index=FLEET.index(rid),
                            url=self.emus[rid].url)
        svc.start()
        return svc

    def pump(self) -> None:
        now = time.monotonic()
        self.heard_cmds += [(now, r.msg) for r in self.cmds.take() if isinstance(r.msg, Command)]
        self.heard_tel += [r.msg for r in self.telemetry.take() if isinstance(r.msg, Telemetry)]

    def commands_after(self, t_s: float) -> dict[int, list[Command]]:
        self.pump()
        out: dict[int, list[Command]] = {i: [] for i in range(FLEET.n)}
        for t, c in self.heard_cmds:
            if t >= t_s:
                out[c.robot].append(c)
        return out

    def every_robot(self, t_s: float, pred: Callable[[Command], bool], count: int = 2) -> bool:
        """Every robot has sent at least ``count`` commands since t_s, the last ``count`` all ``pred``."""
        cmds = self.commands_after(t_s)
        return all(len(c) >= count and all(pred(x) for x in c[-count:]) for c in cmds.values())

    def close(self) -> None:
        for rid in list(self.agents):
            self.stop_agent(rid)
        for d in self.drivers.values():
            d.stop()
        self.stop_all.set()
        self.camera.join(timeout=5)
        for emu in self.emus.values():
            emu.close()
        for bus in self.buses:
            bus.close()
        self.router.terminate()
        self.router.wait(timeout=10)
        self.router_log.close()


def speed(c: Command) -> float:
    return float(np.hypot(*c.velocity))


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory):
    lab = Lab(tmp_path_factory.mktemp("operator"))
    yield lab
    lab.close()


def test_without_a_mission_every_agent_holds_its_robot(lab: Lab) -> None:
    t0 = time.monotonic()
    wait_for(lambda: lab.every_robot(t0, lambda c: speed(c) == 0.0, count=3), 20.0, "zero commands")
    lab.pump()
    assert all(t.stopped for t in lab.heard_tel[-FLEET.n:])


def test_the_mission_drives_every_robot_towards_the_goal(lab: Lab) -> None:
    t0 = time.monotonic()
    assert cli(lab.argv("mission", "--goal", *map(str, GOAL))) == 0
    # The stand-in camera keeps the formation at rest around the origin: every robot's first
    # commands point from the formation's centre (0, 0) towards the goal.
    wait_for(lambda: lab.every_robot(t0, lambda c: float(np.dot(c.velocity, GOAL)) > 0.0, count=3),
             20.0, "every robot commanding towards the goal")


def test_an_agent_restarted_mid_mission_learns_the_mission_in_its_first_step(lab: Lab) -> None:
    lab.stop_agent("r3")
    bus = lab.bus()
    node = AgentNode(FLEET, "r3", bus, lockstep=False)
    try:
        frame = wait_for(node.latest_pose, 10.0, "a pose frame")
        drive(node.step(frame), bus, lockstep_timeout_s=1.0, notifier=Notifier({}), stop=threading.Event())
        assert node.path is not None, "the restarted agent has no mission after its first step"
        assert np.array_equal(node.path.waypoints_m, GOAL[None])
        assert node.stop_reason != "no mission path"
    finally:
        node.close()
        lab.start_agent("r3")
    t1 = time.monotonic()
    wait_for(lambda: lab.every_robot(t1, lambda c: float(np.dot(c.velocity, GOAL)) > 0.0), 20.0,
             "the formation driving again after the restart")


def test_pause_holds_every_robot_and_resume_drives_again(lab: Lab) -> None:
    assert cli(lab.argv("pause")) == 0
    t0 = time.monotonic()
    wait_for(lambda: lab.every_robot(t0, lambda c: speed(c) == 0.0, count=3), 10.0, "zero after pause")
    assert cli(lab.argv("resume")) == 0
    t1 = time.monotonic()
    wait_for(lambda: lab.every_robot(t1, lambda c: speed(c) > 0.0), 10.0, "motion after resume")


def test_stop_is_latched_in_agents_and_drivers_until_release(lab: Lab) -> None:
    assert cli(lab.argv("stop")) == 0
    t0 = time.monotonic()
    wait_for(lambda: all(d.status()["stop"] == "operator_stop" for d in lab.drivers.values()), 5.0,
             "every driver in the operator's stop")
    wait_for(lambda: lab.every_robot(t0, lambda c: speed(c) == 0.0, count=2), 10.0, "zero commands")
    # resume does not lift a stop: refused, and nothing changes
    assert cli(lab.argv("resume")) == 1
    # a driver restarted during the stop learns it from the holders (nobody resends it)
    lab.drivers["r2"].stop()
    lab.drivers["r2"] = lab.start_driver("r2")
    wait_for(lambda: lab.drivers["r2"].status()["stop"] == "operator_stop", 10.0,
             "the restarted driver stopped")
    t1 = time.monotonic()
    k1 = max(t.k for t in lab.heard_tel) if lab.heard_tel else 0
    wait_for(lambda: (lab.pump(), max(t.k for t in lab.heard_tel) >= k1 + 3)[1], 10.0, "three more steps")
    assert all(d.status()["stop"] == "operator_stop" for d in lab.drivers.values())
    for rid, emu in lab.emus.items():
        posts = emu.commands_since(t1)
        assert len(posts) > 0 and np.all(posts[:, 1:] == 0.0), f"{rid}'s driver POSTed motion while stopped"
    assert all(speed(c) == 0.0 for cs in lab.commands_after(t1).values() for c in cs)
    assert current_mode(lab.observer).state is RunState.STOPPED

    assert cli(lab.argv("release")) == 0
    t2 = time.monotonic()
    wait_for(lambda: all(d.status()["stop"] != "operator_stop" for d in lab.drivers.values()), 5.0,
             "every driver released")
    wait_for(lambda: lab.every_robot(t2, lambda c: speed(c) > 0.0), 10.0, "motion after release")
    wait_for(lambda: all(np.any(emu.commands_since(t2)[:, 1:] != 0.0) for emu in lab.emus.values()), 10.0,
             "every driver POSTing motion again")


def test_status_reports_every_robot_as_it_is(lab: Lab) -> None:
    st = collect_status(lab.observer, FLEET, listen_s=1.5)
    assert st.run_state == "run" and st.mission == [list(GOAL)]
    for i, row in enumerate(st.robots):
        assert row.robot == FLEET.ids[i]
        assert row.agent_alive and row.driver_alive
        assert row.step is not None and row.stopped is False
        assert row.last_cmd_age_s is not None and row.pose_age_s is not None and row.seen
        assert row.battery_v == lab.emus[row.robot].robot.voltage_v  # the emulation's own figure
        assert row.driver_state == "none"


def test_bad_mission_arguments_exit_2_naming_the_problem(lab: Lab, tmp_path: Path, capsys) -> None:
    bad = tmp_path / "wp.yaml"
    bad.write_text("waypoints: [[0, 1], [2]]\n")
    assert cli(lab.argv("mission", "--file", str(bad))) == 2
    assert "waypoints" in capsys.readouterr().err
    assert cli(lab.argv("mission", "--goal", "nan", "1")) == 2
