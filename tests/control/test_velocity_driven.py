"""SDMPC on robots that take velocity setpoints (the Robotino's REST API): the command's
velocity, tracked by the robots' own velocity loop, must still bring the formation home."""

from __future__ import annotations

import dataclasses

import numpy as np

from agent.core import SdmpcAgent
from agent.reference import Reference
from contract.config.scenario import load_scenario
from contract.messages import CommandMode
from sim.peer import pose_frame
from sim.simulator import Simulator


def test_sdmpc_velocity_commands_settle_formation_acquisition_on_velocity_driven_robots():
    sc = load_scenario("formation_acquisition")
    fleet = sc.fleet
    sim = Simulator(fleet, sc.start_m)
    agents = [SdmpcAgent(i, fleet) for i in range(fleet.n)]
    ref = Reference.constant(sc.reference.com_m, fleet.offsets_m, fleet.controller.horizon)
    errors = []
    for _ in range(150):  # 30 s
        frame = pose_frame(sim)
        for a in agents:
            a.begin_step(frame, ref)
        for i in fleet.sdmpc_order():
            plan, _ = agents[i].solve()
            for j, other in enumerate(agents):
                if j != i:
                    other.receive(plan)
        # The robots ignore the force and track the velocity with their own loop.
        cmds = [dataclasses.replace(a.command(), mode=CommandMode.VELOCITY) for a in agents]
        sim.advance(cmds)
        errors.append(np.linalg.norm(sim.positions.mean(axis=0) - sc.reference.com_m))
    errors = np.array(errors)
    assert errors[0] > 2.0
    assert errors[-1] < 1e-3
    assert errors[100:].max() < 0.01  # settled from 20 s on, no ringing around the goal
