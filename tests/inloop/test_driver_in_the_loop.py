"""The Robotino driver in the loop (issue 7): agents -> ``palanquin drive`` (one per robot) ->
the simulator's REST emulation (real HTTP on 127.0.0.1, 200 ms watchdog) -> simulator, in real
time at T_s = 0.2 s, the way a lab runs hardware in the loop.

One run of formation_acquisition serves the tests: it completes (within a few centimetres: the
REST path adds the driver's period and acceleration ramp to the loop), every robot was driven
over REST only, and the emulation's watchdog never fired while the drivers ran.

The run uses IDMPC, whose command *is* a velocity (what the REST API takes). SDMPC's command
is a force; its velocity (the plan's mean over the step) tracked by a velocity loop leaves
the formation ringing by a few centimetres at 30 s, with or without the REST path (the same
happens in process with velocity commands), so it would test the agents, not the drivers.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

from contract.config.scenario import load_scenario
from palanquin.swarm import run_swarm

SCENARIO = "formation_acquisition"
SCHEME = "idmpc"


@pytest.fixture(scope="module")
def driven(tmp_path_factory):
    out = tmp_path_factory.mktemp("inloop") / "driver"
    # 20 s: the in-process run is within 1 cm of the goal after 16 s (the scenario's 30 s settle)
    summary = run_swarm(SCENARIO, scheme=SCHEME, lockstep=False, with_driver=True, out=out, timeout_s=150.0,
                        duration_s=20.0)
    return summary, out


def _positions(out, n: int) -> np.ndarray:
    with (out / "trace.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    return np.array([[float(r["x"]), float(r["y"])] for r in rows]).reshape(-1, n, 2)


def test_formation_acquisition_completes_with_the_drivers_in_the_loop(driven):
    summary, out = driven
    scenario = load_scenario(SCENARIO)
    xy = _positions(out, scenario.fleet.n)
    com = xy.mean(axis=1)
    start_error = np.linalg.norm(com[0] - scenario.reference.com_m)
    final_error = np.linalg.norm(com[-1] - scenario.reference.com_m)
    assert summary["com_error_final_m"] == pytest.approx(final_error, abs=1e-9)
    assert start_error > 2.0 and final_error < 0.03
    assert np.abs(xy[-1] - com[-1] - scenario.fleet.offsets_m).max() < 0.03


def test_every_robot_was_driven_over_its_rest_api(driven):
    summary, _ = driven
    ids = load_scenario(SCENARIO).fleet.ids
    assert summary["swarm"]["mode"] == "realtime"
    assert summary["in_loop"]["driver"] is True
    names = {p["name"] for p in summary["swarm"]["processes"]}
    assert {f"driver-{rid}" for rid in ids} <= names
    steps = summary["steps"]
    for rid in ids:
        rest = summary["rest"][rid]
        # The drivers refresh faster than the agents command (20 Hz against 5 Hz).
        assert rest["posts"] > steps and rest["bad_posts"] == 0
    # A REST-driven robot takes no Command message, so none is counted late.
    assert summary["late_commands"] == 0


def test_the_emulations_watchdog_never_fires_during_a_healthy_run(driven):
    summary, _ = driven
    for rid, rest in summary["rest"].items():
        assert rest["watchdog_trips"] == 0, rid
        assert rest["watchdog_stops"] == 0, rid
