"""formation_acquisition with the rendered camera and the localizer in the loop (in process).

A minimal lockstep loop over the committed control core (Algorithm 1, SDMPC): per step the
simulator's truth becomes a frame, the frame is measured through the rendered camera, the
agents solve in order and their commands advance the simulator.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from agent.core import SdmpcAgent
from agent.reference import Reference
from contract.config.scenario import ScenarioConfig, load_scenario
from contract.messages import PoseFrame
from palanquin.inloop import RenderedLocalization
from sim.simulator import Simulator


def _truth_frame(sim: Simulator) -> PoseFrame:
    n = sim.n
    return PoseFrame(sim.k, sim.t_s, sim.positions, np.zeros(n), sim.velocities, np.ones(n),
                     np.ones(n, dtype=bool))


def _lockstep(scenario: ScenarioConfig, measure: Callable[[PoseFrame], PoseFrame]) -> np.ndarray:
    """(K+1, N, 2) positions of a lockstep SDMPC run whose agents see ``measure(truth)``."""
    fleet = scenario.fleet
    sim = Simulator(fleet, scenario.start_m)
    agents = [SdmpcAgent(i, fleet) for i in range(fleet.n)]
    reference = Reference.constant(scenario.reference.com_m, fleet.offsets_m, fleet.controller.horizon)
    positions = [sim.positions]
    for _ in range(int(round(scenario.duration_s / fleet.controller.ts_s))):
        frame = measure(_truth_frame(sim))
        for a in agents:
            a.begin_step(frame, reference)
        for i in fleet.sdmpc_order():
            plan, _ = agents[i].solve()
            for j, other in enumerate(agents):
                if j != i:
                    other.receive(plan)
        sim.advance([a.command() for a in agents])
        positions.append(sim.positions)
    return np.array(positions)


def test_formation_acquisition_completes_with_localization_in_the_loop():
    # 20 s of the scenario's 30: the formation has settled by 18 s (the camera-fed run is within
    # 0.2 mm of its goal and shape from then on); the rest only repeats it
    scenario = replace(load_scenario("formation_acquisition"), duration_s=20.0)
    assert scenario.fleet.controller.scheme == "sdmpc"
    truth_run = _lockstep(scenario, lambda frame: frame)
    loop = RenderedLocalization.overhead(scenario.fleet, ((0.0, 0.0), (7.0, 7.0)))  # 1600x1600
    seen_run = _lockstep(scenario, loop.measure)
    assert loop.frames == len(seen_run) - 1 and loop.missing == 0
    final = seen_run[-1]
    com = final.mean(axis=0)
    assert np.linalg.norm(com - scenario.reference.com_m) < 5e-3
    assert np.abs(final - com - scenario.fleet.offsets_m).max() < 5e-3
    # Sub-millimetre positions, but velocities from finite differences over one T_s (they lag
    # by T_s / 2): the closed loop stays within a few centimetres of the truth-fed one.
    assert np.abs(seen_run - truth_run).max() < 0.05


def test_configured_simulated_camera_measures_a_truth_frame():
    scenario = load_scenario("formation_acquisition")
    fleet = scenario.fleet
    sim = replace(fleet.camera.simulated, position_m=(3.0, 3.0, 5.5), target_m=(3.5, 3.5, 0.0), roll_deg=15.0,
                  width_px=1600, height_px=1200, hfov_deg=95.0)
    loop = RenderedLocalization.from_config(replace(fleet, camera=replace(fleet.camera, simulated=sim)),
                                            ((0.0, 0.0), (7.0, 7.0)))
    truth = PoseFrame(3, 0.6, np.array(scenario.start_m), np.array([0.1, 1.0, -2.0, 3.0]), np.zeros((4, 2)),
                      np.ones(4), np.ones(4, dtype=bool))
    frame = loop.measure(truth)
    assert (frame.k, frame.capture_time_s) == (3, 0.6)
    assert frame.seen.all()
    assert np.abs(frame.positions - truth.positions).max() < 5e-3
