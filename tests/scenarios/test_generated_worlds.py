"""A batch of generated worlds (palanquin/worlds.py) in closed loop, both schemes, in process.

Twenty seeded fair worlds, each run with SDMPC and with IDMPC (n_max = 2) through the whole
runtime (simulator peer, one agent per robot, the navigator, every message through the wire
codec), no plate. Every goal must be reached without a single collision, and the smallest
clearance of the batch is reported per scheme. The runs end once the formation has settled at
its goal.

The batch costs 12-27 s of CPU per run on this machine (docs/results.md), some 40 runs × 18 s
= 12 minutes in all: far beyond the suite's budget, so it runs only when asked for:
``PALANQUIN_WORLD_BATCH=1 pytest tests/scenarios/test_generated_worlds.py``.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from contract.config.scenario import load_scenario
from palanquin.evidence import summarize
from palanquin.runner import run
from palanquin.worlds import write_worlds

SEEDS = list(range(20))
pytestmark = pytest.mark.skipif(os.environ.get("PALANQUIN_WORLD_BATCH") != "1",
                                reason="the 20-world batch takes ~12 min of CPU: PALANQUIN_WORLD_BATCH=1")


@pytest.fixture(scope="module")
def worlds(tmp_path_factory):
    return write_worlds(SEEDS, tmp_path_factory.mktemp("worlds"), duration_s=150.0)


@pytest.mark.parametrize("scheme, iterations", [("sdmpc", None), ("idmpc", 2)])
def test_every_generated_world_is_crossed_without_collision_and_every_goal_reached(
    worlds, scheme, iterations
):
    failures, smallest = [], np.inf
    for path in worlds:
        sc = load_scenario(str(path))
        sc = dataclasses.replace(sc, fleet=sc.fleet.with_scheme(scheme, iterations))
        s = summarize(run(sc, settle_s=2.0))
        smallest = min(smallest, s["clearance_m"]["robot_obstacle"]["min_m"])
        if s["collisions"]["total"] or s["outcome"] != "reached":
            failures.append((path.stem, s["outcome"], s["collision_events"]))
    print(f"{scheme}: smallest robot-obstacle clearance of the batch {smallest:.3f} m")
    assert not failures
    assert smallest > 0.0
