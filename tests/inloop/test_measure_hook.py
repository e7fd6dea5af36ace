"""The in-process measurement hook and the in-loop options' input checks (no processes)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from contract.config.loader import ConfigError
from contract.config.scenario import load_scenario
from contract.messages import PoseFrame
from palanquin.runner import run
from palanquin.swarm import plan_swarm

SCENARIO = "formation_acquisition"
HIDDEN = range(10, 20)  # steps in which robot r3's marker is not found


def _hide_r3(frame: PoseFrame) -> PoseFrame:
    if frame.k not in HIDDEN:
        return frame
    seen = frame.seen.copy()
    seen[2] = False
    return replace(frame, seen=seen)


def test_identity_measure_reproduces_the_truth_fed_run():
    scenario = load_scenario(SCENARIO)
    a = run(scenario, duration_s=3.0)
    b = run(scenario, duration_s=3.0, measure=lambda frame: frame)
    np.testing.assert_array_equal(a.positions, b.positions)


def test_a_robot_missing_from_the_measured_frame_stops_the_formation():
    scenario = load_scenario(SCENARIO)
    result = run(scenario, duration_s=6.0, measure=_hide_r3)
    cmd_speed = np.abs(result.commands_v).max(axis=(1, 2))  # (K,) largest commanded speed per step
    assert np.all(cmd_speed[list(HIDDEN)] == 0.0)  # every robot held while r3 is not seen
    assert cmd_speed[HIDDEN.start - 1] > 0.05 and cmd_speed[HIDDEN.stop + 2] > 0.05  # moving around it


def test_driver_in_the_loop_refuses_lockstep_before_any_process_starts(tmp_path):
    with pytest.raises(ConfigError, match="--with-driver"):
        plan_swarm(SCENARIO, lockstep=True, with_driver=True, out=tmp_path)


def test_in_loop_options_reach_the_sim_and_name_the_fleet_file(tmp_path):
    plan, scenario = plan_swarm(SCENARIO, lockstep=False, with_localization=True, with_driver=True,
                                out=tmp_path)
    assert "--with-localization" in plan.sim_args and "--with-driver" in plan.sim_args
    # localize and drive read the scenario's own fleet file, by absolute path (children share no cwd)
    assert plan.fleet_file == str(Path(scenario.fleet.source).resolve())
    assert Path(plan.fleet_file).is_absolute() and Path(plan.fleet_file).name == "four_rectangle.yaml"
