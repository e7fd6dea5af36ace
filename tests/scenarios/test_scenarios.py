"""The built-in navigation scenarios in closed loop, both schemes (paper Sections 4.2 and 4.3).

Every run is the whole runtime in one process: the simulator peer, one agent per robot, the
mapping robot's navigator, every message through the wire codec. For the suite's time budget
the plate runs use a 0.01 s physics step (it divides the 0.02 s velocity loop) and some runs a
shorter duration; the full built-in scenarios run with ``palanquin run`` (docs/results.md).
The assertions are measured from the simulator's ground truth (positions, plate, contacts).

The runs are among the suite's longest: conftest.py starts every selected one in the background
once the session is collected (``background_jobs``), and each test waits for its own.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agent.formation import footprint_m
from agent.planning import plan
from contract.geometry import points_in_polygon
from tests.scenarios.scenario_helpers import (
    BACKGROUND,
    com_m,
    entries,
    in_box,
    measured_scale,
    nominal_shape_error_m,
    run_scenario,
)

COARSE = {"physics": {"dt_s": 0.01}}
# scenario -> a run ends once the formation has rested at its goal this long (COM within 5 cm,
# every robot slower than 1 cm/s; its duration is then a cap). Not for the plate runs: there the
# COM rests while the shape still converges under the plate (narrow_passage, SDMPC: 6 cm off
# when its COM had rested, against the test's 5 cm), so they run their whole duration.
SETTLE_S = {"maze": 2.0, "hardware_experiment": 2.0}
# scenario -> the overrides of its test copy (besides the duration)
OVERRIDES = {"plate_transport": COARSE, "narrow_passage": COARSE, "maze": {}, "hardware_experiment": {}}


def _job(name: str, scheme: str, iterations: int | None, duration_s: float, tmp: Path) -> tuple:
    where = tmp / f"{name}-{scheme}"
    where.mkdir(parents=True, exist_ok=True)
    kwargs = {"duration_s": duration_s, "settle_s": SETTLE_S.get(name), **OVERRIDES[name]}
    return run_scenario, (name, scheme, where, iterations), kwargs


def background_jobs(items, tmp: Path) -> dict:
    """(scenario, scheme) -> the run of each selected test, longest first (the duration times
    IDMPC's iterations), started in the background by conftest.py."""
    jobs = {}
    for item in items:
        p = item.callspec.params
        jobs[(item.function.scenario, p["scheme"])] = (item.function.scenario, p["scheme"], p["iterations"],
                                                       p["duration_s"])
    order = sorted(jobs, key=lambda k: -jobs[k][3] * (jobs[k][2] or 1))
    return {k: _job(*jobs[k], tmp) for k in order}


def result_of(name: str, scheme: str, iterations: int | None, duration_s: float, tmp_path: Path):
    """(summary, result) of the scenario's run: the background's, or run here when none was started."""
    summary, result = BACKGROUND.result((name, scheme), _job(name, scheme, iterations, duration_s, tmp_path))
    c = summary["clearance_m"]["robot_obstacle"]
    print(f"{name} {scheme}: {summary['outcome']} in {result.steps} steps, smallest robot-obstacle clearance "
          f"{c['min_m']:.4f} m ({c['robot']}, {c['obstacle']}, t = {c['t_s']:.1f} s)")
    return summary, result


def scenario(name: str):
    """Mark a test function as checking the built-in scenario ``name`` (for ``runs``)."""
    def mark(fn):
        fn.scenario = name
        return fn
    return mark


# durations: the time to the goal at full settings (docs/results.md) and 15 s or more to settle
@pytest.mark.parametrize("scheme, iterations, duration_s", [("sdmpc", None, 130.0), ("idmpc", 2, 115.0)])
@scenario("plate_transport")
def test_plate_transport_delivers_the_plate_through_the_upper_passage_without_slip_or_collision(
    tmp_path, scheme, iterations, duration_s
):
    summary, result = result_of("plate_transport", scheme, iterations, duration_s, tmp_path)
    plate = summary["plate"]
    assert plate["delivered"] and not plate["dropped"]
    assert plate["goal_error_m"] < 0.05
    assert plate["max_slip_m"] < 0.05
    assert summary["collisions"]["total"] == 0
    # the route of the paper's narrative: the block is passed above it, in shrunken form
    com = com_m(result)
    crossing = (com[:, 0] > 6.0) & (com[:, 0] < 7.0)
    assert crossing.any() and np.all(com[crossing, 1] > 2.5)
    assert np.all(measured_scale(result)[crossing] < 0.8)  # the fleet's minimum scale is 0.6
    assert summary["replans"] >= 2
    assert com[:, 1].min() < -0.3  # after the straight attempt it looked below the block first


@pytest.mark.parametrize("scheme, iterations, duration_s", [("sdmpc", None, 62.0), ("idmpc", 2, 75.0)])
@scenario("narrow_passage")
def test_narrow_passage_is_passed_shrunken_and_the_goal_reached_at_full_size(
    tmp_path, scheme, iterations, duration_s
):
    summary, result = result_of("narrow_passage", scheme, iterations, duration_s, tmp_path)
    assert summary["collisions"]["total"] == 0
    assert summary["plate"]["delivered"] and not summary["plate"]["dropped"]
    assert summary["min_formation_scale"] < 1.0 and result.scales[-1] == 1.0
    com, size = com_m(result), measured_scale(result)
    # the 1.3 m opening in the cross wall (x in [4.0, 4.4]) is narrower than the 1.37 m the
    # nominal formation's bodies span: the robots are measured shrunk while the COM crosses it
    crossing = (com[:, 0] > 4.0) & (com[:, 0] < 4.4)
    assert crossing.any() and np.all(np.abs(com[crossing, 1]) < 0.65)
    assert np.all(size[crossing] < 0.8)  # the minimum is 0.6; SDMPC lags it, pushing against friction
    # and back at full size, in the nominal formation, at the goal
    assert np.linalg.norm(com[-1] - [8.5, 0.0]) < 0.05
    assert nominal_shape_error_m(result)[-1] < 0.05


# caps (the runs end once settled): to the goal in 185 s (SDMPC) and 237 s (IDMPC, which lags its
# reference by ~0.1 m and is slowed for that) with the lead-in, corner clusters and rounded corners
@pytest.mark.parametrize("scheme, iterations, duration_s", [("sdmpc", None, 200.0), ("idmpc", 2, 255.0)])
@scenario("maze")
def test_maze_enters_each_dead_end_at_most_once_and_reaches_the_goal(
    tmp_path, scheme, iterations, duration_s
):
    summary, result = result_of("maze", scheme, iterations, duration_s, tmp_path)
    assert summary["collisions"]["total"] == 0
    com = com_m(result)
    assert np.linalg.norm(com[-1] - [14.0, 0.0]) < 0.05
    pocket = in_box(com, 2.0, -2.2, 9.0, 1.6)  # open towards the start, back wall at x = 9
    upper = in_box(com, 2.0, 1.8, 11.0, 6.7)  # the corridor above it, closed at x = 11
    assert entries(pocket) == 1  # the straight attempt drives in once ...
    assert entries(upper) <= 1  # ... and neither dead end is entered again
    # the way out below the pocket was found: the COM passed beneath its bottom wall
    assert np.any(in_box(com, 2.0, -6.7, 9.2, -2.4))
    # The memory is what keeps it out: from the deepest point in the upper corridor, the planner
    # on the map memorised by then goes round below, clear of the pocket; on the same map with
    # the pocket's back wall forgotten, its path runs through where that wall is (into the
    # pocket, or, where the scans merged the wall with what lies behind it, through both).
    k = int(np.argmax(np.where(upper, com[:, 0], -np.inf)))
    polygons = [m for kk, m in result.maps if kk <= k][-1]
    fleet = result.fleet
    nav = fleet.navigation
    footprint = footprint_m(fleet.offsets_m, nav.scaling.min_scale, 0.5 * fleet.robot.diameter_m,
                            nav.margin_m)  # the clearance the navigator plans with
    # the pocket's back wall as mapped: the polygons holding part of the line 1 cm behind its face
    # (x = 9.0, what the scans see), clear of its ends. A scan may have merged the wall with the
    # unseen space behind it, and then the polygon's centroid lies behind the wall.
    line = np.c_[np.full(50, 9.01), np.linspace(-2.0, 1.4, 50)]
    back = [p for p in polygons if points_in_polygon(line, p).any()]
    assert len(back) >= 1
    forgetful = [p for p in polygons if not any(p is b for b in back)]
    for polys, remembers in ((polygons, True), (forgetful, False)):
        path = plan(com[k], result.scenario.reference.com_m, polys, footprint)
        along = path.point_at(np.linspace(0.0, path.length_m, 500))
        through_wall = any(points_in_polygon(along, b).any() for b in back)
        if remembers:
            assert not np.any(in_box(along, 2.0, -2.2, 9.0, 1.6)) and not through_wall
        else:
            assert through_wall


@pytest.mark.parametrize("scheme, iterations, duration_s", [("idmpc", 1, 115.0), ("sdmpc", None, 85.0)])
@scenario("hardware_experiment")
def test_hardware_experiment_takes_up_the_formation_shrinks_in_the_passage_and_arrives_full_size(
    tmp_path, scheme, iterations, duration_s
):
    summary, result = result_of("hardware_experiment", scheme, iterations, duration_s, tmp_path)
    assert summary["collisions"]["total"] == 0
    assert summary["replans"] == 0 and not result.maps  # the path is given a priori: no mapping
    com, shape, size = com_m(result), nominal_shape_error_m(result), measured_scale(result)
    assert shape[0] > 1.0  # disparate starts
    # the formation is taken up (nominal shape within 5 cm) before anything makes it shrink
    first_shrink = int(np.argmax(result.scales < 1.0))
    assert first_shrink > 0 and shape[:first_shrink].min() < 0.05
    # shrunk (the fleet's minimum scale is 0.5) while the COM crosses the 1.2 m passage
    crossing = (com[:, 0] > 4.0) & (com[:, 0] < 4.4)
    assert crossing.any() and np.all(size[crossing] < 0.6)
    # the goal, the path's last waypoint, at full size
    assert np.linalg.norm(com[-1] - [9.0, 1.5]) < 0.05
    assert result.scales[-1] == 1.0 and shape[-1] < 0.05
