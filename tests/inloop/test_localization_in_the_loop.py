"""Localization in the loop (issue 6): the simulator renders the overhead camera, the localizer
turns each frame into the pose frame the agents use, and the formation still completes.

In process: :func:`palanquin.runner.run` with the rendered camera + localizer as its ``measure``
hook, formation_acquisition until the formation has settled (20 s of its 30). As a swarm:
``palanquin sim --with-localization``, a ``palanquin localize --source zenoh`` process and four
agents over Zenoh in lockstep, short, compared step by step with the in-process run (the same
images, the same localizer, from the calibration files the sim wrote).
"""

from __future__ import annotations

import csv

import numpy as np

from contract.config.scenario import load_scenario
from palanquin.runner import run
from palanquin.sim_service import rendered_localization
from palanquin.swarm import run_swarm

SCENARIO = "formation_acquisition"
SWARM_DURATION_S = 10.0  # 50 lockstep steps: the swarm case stays short
# In process: the camera-fed run is within 0.2 mm of the goal and its shape from 18 s on, and its
# largest distance from the truth-fed run (2.7 cm) is reached by 10 s (measured 10:05 UTC, 2026-12-17);
# the scenario's 30 s only repeat the settled formation
IN_PROCESS_S = 20.0


def _com_error_m(positions: np.ndarray, com_ref: np.ndarray) -> np.ndarray:
    """(K+1,) distance of the robots' centroid from the setpoint [m]."""
    return np.linalg.norm(positions.mean(axis=1) - com_ref, axis=1)


def test_formation_acquisition_completes_in_process_with_the_camera_in_the_loop():
    scenario = load_scenario(SCENARIO)
    loop = rendered_localization(scenario)
    result = run(scenario, duration_s=IN_PROCESS_S, measure=loop.measure)
    steps = int(round(IN_PROCESS_S / scenario.fleet.controller.ts_s))
    assert loop.frames == steps and loop.missing == 0  # every robot seen in every frame
    final = result.positions[-1]
    assert _com_error_m(result.positions, scenario.reference.com_m)[-1] < 0.01
    assert np.abs(final - final.mean(axis=0) - scenario.fleet.offsets_m).max() < 0.01
    # The evidence is the simulator's truth, not the measurement: the truth-fed run differs
    # (the agents saw camera poses and finite-difference velocities), but by centimetres only.
    truth = run(scenario, duration_s=IN_PROCESS_S)
    gap = np.abs(result.positions - truth.positions).max()
    assert 0.0 < gap < 0.05


def test_swarm_with_localization_runs_the_camera_loop_like_the_in_process_runner(tmp_path):
    summary = run_swarm(SCENARIO, lockstep=True, duration_s=SWARM_DURATION_S, out=tmp_path / "run",
                        with_localization=True, timeout_s=180.0)
    scenario = load_scenario(SCENARIO)
    n = scenario.fleet.n
    steps = int(round(SWARM_DURATION_S / scenario.fleet.controller.ts_s))
    # The sim published camera images, the localizer every pose frame (each robot seen in each).
    assert summary["in_loop"] == {"localization": True, "driver": False, "camera_frames": steps}
    assert summary["swarm"]["localization"] == {"frames": steps, "frames_incomplete": 0,
                                                "robot_frames_missing": 0}
    names = {p["name"] for p in summary["swarm"]["processes"]}
    assert {"sim", "localize"} <= names
    assert summary["late_commands"] == 0 and summary["stopped_steps"] == 0
    with (tmp_path / "run" / "trace.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    swarm_xy = np.array([[float(r["x"]), float(r["y"])] for r in rows]).reshape(-1, n, 2)
    # The same camera, noise seed and localizer in one process: the same closed loop. Only the
    # frames' capture stamps differ, by a constant (the swarm's wall clock at the start, ~1.7e9 s,
    # resolved to 2.4e-7 s): the localizer's finite-difference velocities differ by ~1e-6
    # relative, the positions by micrometres (the camera itself moves them by centimetres).
    local = run(scenario, duration_s=SWARM_DURATION_S, measure=rendered_localization(scenario).measure)
    assert swarm_xy.shape == local.positions.shape
    assert np.abs(swarm_xy[-1] - swarm_xy[0]).max() > 0.5  # the robots did move
    np.testing.assert_allclose(swarm_xy, local.positions, rtol=0.0, atol=1e-4)
