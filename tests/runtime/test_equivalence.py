"""`palanquin swarm --lockstep` (separate processes, real Zenoh on 127.0.0.1) reproduces the
in-process runner's trajectories to 1e-9 — both schemes, with and without the plate and the
navigation pipeline (design principle 2).

formation_acquisition with SDMPC (the fleet's own scheme) is not run here: the module-scoped swarm
of tests/swarm/test_swarm_processes.py is that run (6 s of it), and its tests make the same
comparison (positions and velocities to 1e-9, no candidate used, no late command)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from contract.config.scenario import load_scenario
from palanquin.runner import run
from palanquin.swarm import run_swarm

CASES = [
    ("formation_acquisition", "idmpc", 1, 5.0),
    ("plate_transport", "sdmpc", None, 10.0),
    ("plate_transport", "idmpc", 2, 10.0),
]


@pytest.mark.parametrize(("scenario", "scheme", "iterations", "duration_s"), CASES)
def test_lockstep_swarm_reproduces_the_in_process_run(tmp_path, scenario, scheme, iterations, duration_s):
    summary = run_swarm(scenario, scheme=scheme, iterations=iterations, lockstep=True, duration_s=duration_s,
                        out=tmp_path / "swarm", timeout_s=240.0)
    with (tmp_path / "swarm" / "trace.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    n = len(summary["robots"])
    swarm_xy = np.array([[float(r["x"]), float(r["y"])] for r in rows]).reshape(-1, n, 2)
    swarm_v = np.array([[float(r["vx"]), float(r["vy"])] for r in rows]).reshape(-1, n, 2)
    base = load_scenario(scenario)
    fleet = base.fleet.with_scheme(scheme, iterations)
    local = run(type(base)(**{**base.__dict__, "fleet": fleet}), duration_s=duration_s)
    assert swarm_xy.shape == local.positions.shape
    assert np.abs(local.positions[-1] - local.positions[0]).max() > 0.1  # the robots did move
    np.testing.assert_allclose(swarm_xy, local.positions, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(swarm_v, local.velocities, rtol=0.0, atol=1e-9)
    assert summary["candidates_used"] == 0 and summary["late_commands"] == 0
