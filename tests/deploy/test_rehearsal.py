"""The lab rehearsal (issue 19): the whole deployment of docs/deploy.md on this machine, one network
namespace per machine, the installed units under a live systemd, the world's physics behind the
Robotino REST APIs, localization on the world's rendered camera, the operator's mission, a
watchdog drill and a latched stop. One run; the checks read its run directory.

Skips (with the reason) where the machine cannot: not root, no iproute2 / util-linux / systemd,
or no network namespaces. The run directory is ``runs/rehearsal-test`` of the checkout (not under
/tmp: the namespace mounts its own).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from contract.config.scenario import load_scenario
from palanquin.rehearsal import DEFAULT_SCENARIO, preflight, rehearse
from sim.peer import SCENARIO_REVISION

OUT = Path(__file__).resolve().parents[2] / "runs" / "rehearsal-test"


@pytest.fixture(scope="module")
def run() -> dict:
    reason = preflight()
    if reason is None and Path("/tmp") in OUT.parents:
        reason = (f"this checkout ({OUT.parents[1]}) and its virtual environment are under /tmp, which the "
                  "systemd namespace replaces with its own; clone it elsewhere to run the rehearsal")
    if reason is not None:
        pytest.skip(f"the rehearsal cannot run here: {reason}")
    return rehearse(OUT)


def test_the_rehearsal_runs_the_lab_as_deployed(run: dict) -> None:
    scenario = load_scenario(DEFAULT_SCENARIO)
    n = scenario.fleet.n
    # every installed unit was started by systemd and ran; the drilled agent was restarted
    units = {u: dict(kv.split("=", 1) for kv in v) for u, v in run["units"].items()}
    assert len(units) == 3 + 2 * n
    for u, props in units.items():
        if u != "palanquin-world.service":
            assert props["ActiveState"] == "active", (u, props)
    victim = scenario.fleet.ids[1]
    assert int(units[f"palanquin-agent@{victim}.service"]["NRestarts"]) >= 1
    assert run["first_step_all_agents"] and run["start_to_first_step_s"] > 0
    # the doctor on r1 reports all well (its report is in the run directory)
    assert run["doctor_exit"] == 0, (OUT / "doctor.txt").read_text()
    # the mission came from the operator (the world publishes none): the operator's revision
    status = json.loads((OUT / "status.json").read_text())
    assert run["mission_exit"] == 0 and status["mission_revision"] > SCENARIO_REVISION
    # the watchdog killed the stalled agent, systemd restarted it, it stepped again
    assert run["watchdog_restarted"] and run["watchdog_agent_back"]
    assert run["arrived"], "the formation did not arrive (seen by the camera PC's pose frames)"
    # the latched stop: every driver POSTed exact zero and nothing else until the release;
    # resume was refused; after the release every robot was driven again
    assert run["stop_exit"] == 0 and run["resume_while_stopped_exit"] == 1 and run["release_exit"] == 0
    assert all(v is not None for v in run["stop_latency_s"].values())
    assert all(run["zero_while_stopped"].values()) and all(run["moving_after_release"].values())
    # the formation arrives: from the world's own trace, independently of its summary
    with (OUT / "world" / "trace.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    xy = np.array([[float(r["x"]), float(r["y"])] for r in rows]).reshape(-1, n, 2)
    com = xy[-1].mean(axis=0)
    assert np.linalg.norm(xy[0].mean(axis=0) - scenario.reference.com_m) > 2.0
    assert np.linalg.norm(com - scenario.reference.com_m) < 0.05
    assert np.abs(xy[-1] - com - scenario.fleet.offsets_m).max() < 0.05
    assert run["world"]["in_loop"]["localization"] and run["world"]["in_loop"]["driver"]
    # the evidence: summary, pictures, every service's journal
    assert (OUT / "summary.json").exists() and (OUT / "world" / "topdown.png").exists()
    for u in units:
        assert (OUT / "journal" / f"{u}.log").stat().st_size > 0
