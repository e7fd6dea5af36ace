"""The lab rehearsal (issue 19): the whole deployment of docs/deploy.md on this machine, one network
namespace per machine, the installed units (``install.sh --prefix``, its own virtual environment)
under a live systemd as the unprivileged service user, the secure set-up (TLS certificates made by
the rehearsal, one user per service, the operator role), the world's physics behind the Robotino
REST APIs, localization on the world's rendered camera, the operator's mission, a plate carried to
its setpoint, a watchdog drill, a latched stop, a robot acting as another and as the operator.
One run; the checks read its run directory.

Skips (with the reason) where the machine cannot: not root, no iproute2 / util-linux / systemd /
openssl, or no network namespaces. The run directory is ``runs/rehearsal-test`` of the checkout,
wherever the checkout is (under /tmp too: the namespace binds it back over its private /tmp).
"""

from __future__ import annotations

import csv
import json
import secrets
from pathlib import Path

import numpy as np
import pytest

from contract.config.scenario import load_scenario
from palanquin.rehearsal import DEFAULT_SCENARIO, preflight, rehearse, stop_figures, verdict
from sim.peer import SCENARIO_REVISION

OUT = Path(__file__).resolve().parents[2] / "runs" / "rehearsal-test"


@pytest.fixture(scope="module")
def run() -> dict:
    reason = preflight()
    if reason is not None:
        pytest.skip(f"the rehearsal cannot run here: {reason}")
    # The host's /tmp must come out untouched (a bare systemd boot would empty it: notes/systemd.md)
    sentinel = Path("/tmp") / f"pq-rehearsal-sentinel-{secrets.token_hex(4)}"
    token = secrets.token_hex(8)
    sentinel.write_text(token)
    try:
        summary = rehearse(OUT, secure=True)
        summary["host_tmp_untouched"] = sentinel.exists() and sentinel.read_text() == token
    finally:
        sentinel.unlink(missing_ok=True)
    return summary


def test_the_rehearsal_runs_the_lab_as_deployed(run: dict) -> None:
    scenario = load_scenario(DEFAULT_SCENARIO)
    n = scenario.fleet.n
    assert scenario.plate is not None, "the rehearsal's scenario must carry a plate"
    assert run["host_tmp_untouched"]
    # every installed unit was started by systemd and ran; the drilled agent was restarted
    units = {u: dict(kv.split("=", 1) for kv in v) for u, v in run["units"].items()}
    assert len(units) == 3 + 2 * n
    for u, props in units.items():
        if u != "palanquin-world.service":
            assert props["ActiveState"] == "active", (u, props)
    victim = scenario.fleet.ids[1]
    assert int(units[f"palanquin-agent@{victim}.service"]["NRestarts"]) >= 1
    # every service ran as the unprivileged service user, on the installed prefix's interpreter
    procs = run["processes"]
    assert set(procs) == set(units) - {"palanquin-world.service"}
    for u, p in procs.items():
        assert p["user"] == "palanquin" and p["uid"] != 0, (u, p)
        venv = "/opt/palanquin/venv/bin"
        assert p["argv"][:2] == [f"{venv}/python", f"{venv}/palanquin"], (u, p)
    assert run["first_step_all_agents"] and run["start_to_first_step_s"] > 0
    # the doctor on r1 reports all well (its report is in the run directory)
    assert run["doctor_exit"] == 0, (OUT / "doctor.txt").read_text()
    # the mission came from the operator (the world publishes none): the operator's revision
    status = json.loads((OUT / "status.json").read_text())
    assert run["mission_exit"] == 0 and status["mission_revision"] > SCENARIO_REVISION
    # the watchdog killed the stalled agent, systemd restarted it, it stepped again, and the
    # formation drove on (every agent's last steps before the stop not holding its robot)
    assert run["watchdog_restarted"] and run["watchdog_agent_back"] and run["formation_recovered"]
    assert run["formation_recovery_s"] >= run["watchdog_recovery_s"] > 0
    assert run["arrived"], "the formation did not arrive (seen by the camera PC's pose frames)"
    # the secure set-up: robot r1's certificate with r2-agent's (valid) password opens a session
    # but publishes nothing on r2's command key; r2's own certificate does; r1's certificate with
    # the operator's password stops nobody (no holder confirms, every robot is driven on)
    acl = run["acl"]
    assert acl["impostor_session"] is True and acl["impostor_probe_heard"] and acl["impostor_cmd_heard"] == 0
    assert acl["genuine_session"] is True and acl["genuine_probe_heard"] and acl["genuine_cmd_heard"] == 3
    assert acl["impostor_stop_exit"] == 1 and all(acl["driven_after_impostor_stop"].values())
    # the latched stop met a driven formation (every robot driven within the second before it; an
    # agent may hold its robot a step on a late plan); every driver POSTed exact zero and nothing
    # else until the release; resume was refused; after the release every robot was driven again
    assert run["stop_exit"] == 0 and run["resume_while_stopped_exit"] == 1 and run["release_exit"] == 0
    assert all(run["driven_before_stop"].values()), (run["driven_before_stop"], run["moving_before_stop"])
    assert all(v is not None for v in run["stop_latency_s"].values())
    assert all(run["zero_while_stopped"].values()) and all(run["moving_after_release"].values())
    # the formation arrives: from the world's own trace, independently of its summary
    with (OUT / "world" / "trace.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    xy = np.array([[float(r["x"]), float(r["y"])] for r in rows]).reshape(-1, n, 2)
    com = xy[-1].mean(axis=0)
    goal = scenario.reference.com_m
    assert np.linalg.norm(xy[0].mean(axis=0) - goal) > 0.4
    assert np.linalg.norm(com - goal) < 0.05
    assert np.abs(xy[-1] - com - scenario.fleet.offsets_m).max() < 0.05
    assert run["world"]["in_loop"]["localization"] and run["world"]["in_loop"]["driver"]
    # the plate arrives: from the world's plate trace, never dropped, on every robot, at the goal
    with (OUT / "world" / "plate.csv").open() as fh:
        plate = list(csv.DictReader(fh))
    pose = np.array([[float(r["plate_x"]), float(r["plate_y"])] for r in plate])
    assert np.linalg.norm(pose[0] - goal) > 0.4 and np.linalg.norm(pose[-1] - goal) < 0.05
    assert not any(r["dropped"] == "1" for r in plate)
    assert all(r["active"] == "1" for r in plate[-n:])
    assert run["world"]["plate"]["delivered"]
    # the evidence: summary, pictures, every service's journal
    assert (OUT / "summary.json").exists() and (OUT / "world" / "topdown.png").exists()
    assert (OUT / "rehearsal.png").stat().st_size > 0
    # and `palanquin rehearse` reaches the same verdict (its exit code); the 300 ms bound of the
    # stop is a figure of this machine's load (docs/deploy.md), not asserted here
    assert verdict(run, timing=False) == []
    for u in units:
        assert (OUT / "journal" / f"{u}.log").stat().st_size > 0


def test_the_stop_figures_read_the_rest_posts_as_stated() -> None:
    # [t, vx, vy, omega] POSTs 50 ms apart; the stop is published at t = 1.02, released at 2.0
    driven = [[0.05 * i, 0.1 if i <= 20 or i == 41 else 0.0, 0.0, 0.0] for i in range(42)]
    idle = [[0.05 * i, 0.0, 0.0, 0.0] for i in range(40)]  # never moved: zero at once, but not moving
    leaky = [list(r) for r in driven]
    leaky[30][1] = 0.02  # one non-zero POST while stopped (t = 1.5)
    f = stop_figures({"a": driven, "b": idle, "c": leaky}, t_stop=1.02, t_release=2.0)
    assert f["stop_latency_s"]["a"] == pytest.approx(0.03) and f["stop_latency_s"]["b"] == pytest.approx(0.03)
    assert f["moving_before_stop"] == {"a": True, "b": False, "c": True}
    assert f["driven_before_stop"] == {"a": True, "b": False, "c": True}
    late = stop_figures({"a": driven}, t_stop=1.02 + 0.8, t_release=2.0)  # zero for 0.8 s before it
    assert late["moving_before_stop"] == {"a": False} and late["driven_before_stop"] == {"a": True}
    assert stop_figures({"a": driven}, t_stop=2.1, t_release=2.2)["driven_before_stop"] == {"a": True}
    assert f["zero_while_stopped"] == {"a": True, "b": True, "c": False}
    assert f["moving_after_release"] == {"a": True, "b": False, "c": True}
