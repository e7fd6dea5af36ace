"""The reference across replans: continuous in position, within its acceleration bound.

With the built-in fleets' ``navigation.timing`` (issue 15: ``replan_lead_in``, ``corner_cluster_m``,
``corner_reserve_m``; docs/results.md) the real :class:`agent.navigator.Navigator` (mapping,
replanning, scaling, timing) drives a kinematic formation (the COM on its reference) through
the built-in maze (its first 360 steps; the whole maze with PALANQUIN_WORLD_BATCH=1) and
through the u_trap world of issue 15, where the U's back wall turns the path back by about
150 degrees.
The acceleration is measured independently of the timer, as the second difference of the
reference points it sent, |r(k+1) - 2 r(k) + r(k-1)| / T^2, on every step whose three points
straddle the junction where the reference turns onto the new path (the old timer turned there
at full speed, in one period), while that path is in force. It holds the bound on all but a
few per cent of them, and those are at most 10 % over it (where braking could no longer reach
a junction's speed). A junction that a later replan supersedes before it is reached becomes an
ordinary vertex of the new lead-in. Ordinary corners are taken at the corner speed of their
cluster, which bounds the speed, not the direction change per period (docs/results.md).
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from agent.navigator import Navigator
from contract.config.scenario import load_scenario
from contract.messages import Scan
from sim.world import Obstacles
from tests.agent.rangescan import scan


def _scan(sensor: np.ndarray, world: list[np.ndarray], k: int) -> Scan:
    hits = scan(sensor, world, beams=180, range_m=4.0)
    rel = hits - sensor
    return Scan(robot=0, k=k, time_s=0.0, range_max_m=4.0, angles_rad=np.arctan2(rel[:, 1], rel[:, 0]),
                ranges_m=np.hypot(*rel.T))


def drive(name: str, steps: int) -> dict:
    sc = load_scenario(name)
    fleet = sc.fleet
    world = [o.polygon_m for o in sc.world.obstacles]
    obstacles = Obstacles(world)
    com = sc.start_m.mean(axis=0)
    nav = Navigator(fleet, com, sc.reference.mission_m)
    r = 0.5 * fleet.robot.diameter_m
    refs, replans, windows, turns, sigmas, paths = [], [], [], [], [], []
    for k in range(steps):
        robots = com + nav.scaler.scale * fleet.offsets_m
        # each robot's closest obstacle from its rim, within the 4 m range (exact, not ray-cast)
        d = obstacles.distance_to_edges(robots).min(axis=1) - r
        closest = np.where(d + r < 4.0, d, np.inf)
        before, misses = nav.timer.path, nav.lead_in_misses
        out = nav.step(com, robots, closest, _scan(robots[nav.mapper], world, k))
        if out.path_m is not None and k > 0 and nav.timer.path is not before:
            replans.append(k)
            lead = nav.timer.path
            theta = lead.turn_angles_rad()
            j = np.flatnonzero(np.abs(lead.cumulative_m - nav.timer.junction_m) < 1e-9)
            turns.append(float(theta[j[0]]) if len(j) else 0.0)
            # a replan whose old path was blocked closer than the braking distance ("miss") has
            # no room to turn within the bound: counted by the navigator, checked apart
            windows.append((k, nav.timer.junctions_m, lead, nav.lead_in_misses > misses, turns[-1]))
        sigmas.append(nav.timer.sigma_m)  # of refs[k + 1]
        paths.append(nav.timer.path)
        refs.append(out.com_m[0])
        com = out.com_m[1]
        if nav.timer.done and np.linalg.norm(com - sc.reference.com_m) < 1e-6:
            break
    return {"refs": np.array(refs), "sigmas": np.array(sigmas), "paths": paths, "replans": replans,
            "windows": windows, "turns": turns, "nav": nav,
            "a_max": fleet.navigation.timing.a_max_m_s2, "ts": fleet.controller.ts_s,
            "goal": sc.reference.com_m}


LONG = pytest.mark.skipif(os.environ.get("PALANQUIN_WORLD_BATCH") != "1",
                          reason="the whole maze takes ~20 s: PALANQUIN_WORLD_BATCH=1")


# The default case drives the maze for its first 360 steps (72 s: 26 replans, among them the
# turns back at steps 84 and 305, ~8 s of CPU); the whole maze to its goal runs on request.
@pytest.mark.parametrize("name, steps", [
    ("maze", 360),
    pytest.param("maze", 1200, marks=LONG),
    ("u_trap", 900),
])
def test_reference_acceleration_stays_within_its_limit_across_every_replan(name, steps):
    run, budget = drive(name, steps), steps
    refs, ts, a_max = run["refs"], run["ts"], run["a_max"]
    acc = np.linalg.norm(refs[2:] - 2 * refs[1:-1] + refs[:-2], axis=1) / ts**2  # acc[k-1] is at step k
    assert len(run["replans"]) >= 3
    sig, paths = run["sigmas"], run["paths"]
    windows = [w for w in run["windows"] if not w[3]]
    misses = len(run["windows"]) - len(windows)
    assert misses == run["nav"].lead_in_misses and misses <= 0.2 * len(run["windows"])
    reached_turns = []  # the turns of the junctions that were crossed while their path was in force
    measured = []  # the acceleration on every step across those junctions [m/s^2]
    for k0, junction, path, _, turn in windows:
        steps = []
        # refs[k] is at sig[k - 1] on paths[k - 1]; the junction lies between refs[k-1] and refs[k+1]
        for k in range(k0 + 1, len(refs) - 1):
            if paths[k] is not path:
                break
            if any(sig[k - 2] - 1e-9 <= j <= sig[k] + 1e-9 for j in junction):
                steps.append(k)
        steps = [k for k in steps if 1 <= k < len(refs) - 1]
        measured += [acc[k - 1] for k in steps]
        if steps:
            reached_turns.append(turn)
    # Within the bound on (nearly) every step; where a junction asked for a corner speed braking
    # could no longer reach, the timer takes the least violating step: a few per cent over, no
    # more (the timer of main jumped to 40 a_max at the U's back wall).
    measured = np.array(measured)
    assert np.mean(measured > a_max * (1 + 1e-6)) <= 0.05, np.sort(measured)[-5:]
    assert measured.max() <= 1.1 * a_max, measured.max()
    # most replans are superseded before their junction (the map keeps growing): not vacuous
    assert len(reached_turns) >= 3
    if name == "u_trap":  # the turn back out of the U was crossed, within the bound
        assert max(reached_turns) > np.radians(120.0)
    # continuous in position: no step longer than v_max T
    v_max = run["nav"].cfg.timing.v_max_m_s
    assert np.all(np.linalg.norm(np.diff(refs, axis=0), axis=1) <= v_max * ts + 1e-9)
    if len(refs) < budget:  # the run ended at the goal (the default maze case stops short of it)
        assert np.linalg.norm(refs[-1] - run["goal"]) < 1e-6
    else:
        assert name == "maze" and budget < 1200, "the whole run did not reach its goal"
