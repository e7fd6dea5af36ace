"""Ten robots (a generated grid formation, ``--robots 10``): ``palanquin swarm --lockstep``,
eleven processes on real Zenoh sessions on 127.0.0.1, reproduces the in-process runner's
trajectories to 1e-9, as the five- and four-robot cases of test_equivalence.py do."""

from __future__ import annotations

import csv

import numpy as np

from contract.config.scenario import load_scenario, with_robots
from palanquin.runner import run
from palanquin.swarm import run_swarm

DURATION_S = 2.0  # 10 steps: every robot solves with all nine others' plans of the step


def test_lockstep_swarm_of_ten_robots_reproduces_the_in_process_run(tmp_path):
    summary = run_swarm("formation_acquisition", robots=10, lockstep=True, duration_s=DURATION_S,
                        out=tmp_path / "swarm", timeout_s=240.0)
    with (tmp_path / "swarm" / "trace.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(summary["robots"]) == 10
    swarm_xy = np.array([[float(r["x"]), float(r["y"])] for r in rows]).reshape(-1, 10, 2)
    swarm_v = np.array([[float(r["vx"]), float(r["vy"])] for r in rows]).reshape(-1, 10, 2)
    local = run(with_robots(load_scenario("formation_acquisition"), 10), duration_s=DURATION_S)
    assert swarm_xy.shape == local.positions.shape
    assert np.abs(local.positions[-1] - local.positions[0]).max() > 0.01  # the robots did move
    np.testing.assert_allclose(swarm_xy, local.positions, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(swarm_v, local.velocities, rtol=0.0, atol=1e-9)
    assert summary["candidates_used"] == 0 and summary["late_commands"] == 0
