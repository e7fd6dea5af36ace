"""A run says how it ended and where it hit something: outcome, collision events, clearances.

Two small worlds written into tmp_path: a goal inside an obstacle (navigation fleet
``five_maze``), and a constant setpoint behind a wall the four_rectangle fleet (no navigation)
drives straight into. What is asserted is measured independently from the run's positions.
"""

from __future__ import annotations

import json

import numpy as np
import yaml

from contract.config.loader import resolve
from palanquin.cli import main as cli_main

FIVE_START = {"r1": [-0.8, 0.5], "r2": [-0.8, -0.5], "r3": [0.8, -0.5], "r4": [0.8, 0.5], "r5": [0.0, 0.0]}


def write(tmp_path, name: str, fleet: str, start: dict, reference: dict, obstacles: list, duration: float):
    doc = {"scenario": name, "fleet": str(resolve(fleet, "fleets")), "start": start, "reference": reference,
           "duration_s": duration, "world": {"obstacles": obstacles},
           "sensors": {"scanner": {"robots": list(start), "fov_deg": 360.0, "beams": 90, "max_range_m": 4.0}}}
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def test_a_goal_inside_an_obstacle_is_reported_unreachable_with_exit_code_1(tmp_path, capsys):
    box = [[3.0, -1.0], [5.0, -1.0], [5.0, 1.0], [3.0, 1.0]]
    path = write(tmp_path, "inside", "five_maze", FIVE_START, {"goal": [4.0, 0.0]},
                 [{"name": "crate", "polygon": box}], 15.0)
    out = tmp_path / "run"
    assert cli_main(["run", str(path), "--out", str(out)]) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "unreachable" and "crate" in summary["outcome_reason"]
    printed = capsys.readouterr().out
    assert "unreachable" in printed and "COM error final" not in printed
    # the formation (which has mapped only the crate's front, so it tries round it) never got
    # nearer than the crate's half-width plus its own, and never touched it
    assert summary["goal_error_final_m"] > 1.0 and summary["collisions"]["total"] == 0


def test_collisions_are_listed_with_robot_obstacle_time_and_depth_and_drawn(tmp_path):
    # four robots take up a rectangle around [4, 0] through a wall at x in [2.0, 2.2]
    start = {"r1": [-1.0, 0.6], "r2": [-1.0, -0.6], "r3": [1.0, -0.6], "r4": [1.0, 0.6]}
    wall = [[2.0, -3.0], [2.2, -3.0], [2.2, 3.0], [2.0, 3.0]]
    path = write(tmp_path, "wall", "four_rectangle", start, {"com": [4.0, 0.0]},
                 [{"name": "wall", "polygon": wall}], 12.0)
    out = tmp_path / "run"
    assert cli_main(["run", str(path), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    events = s["collision_events"]
    assert len(events) == s["collisions"]["total"] >= 4  # every robot crosses the wall
    assert {e["robot"] for e in events} == {"r1", "r2", "r3", "r4"}
    assert all(e["obstacle"] == "wall" and e["kind"] == "robot_obstacle" for e in events)
    # independent: from trace.csv, the deepest overlap of each robot with the wall's slab
    rows = np.genfromtxt(out / "trace.csv", delimiter=",", names=True, dtype=None, encoding=None)
    r = 0.5 * 0.37
    for e in events:
        x = np.array([row["x"] for row in rows if row["robot"] == e["robot"]])
        gap = np.where(x < 2.0, 2.0 - x, np.where(x > 2.2, x - 2.2, -np.minimum(x - 2.0, 2.2 - x))) - r
        assert e["penetration_m"] <= -gap.min() + 1e-9 and e["penetration_m"] > 0.0
        k = int(round(e["t_s"] / 0.2))
        assert gap[max(k - 1, 0)] > -0.2 and gap[min(k + 1, len(gap) - 1)] < 0.05  # the onset is there
    worst = s["clearance_m"]["robot_obstacle"]
    assert worst["min_m"] < -0.1 and worst["obstacle"] == "wall"
    assert s["clearance_m"]["robot_robot"]["min_m"] > 0.5
    # topdown.png: a red collision mark (BGR 0, 0, 255) is drawn
    import cv2

    img = cv2.imread(str(out / "topdown.png"))
    red = (img[:, :, 2] > 200) & (img[:, :, 1] < 60) & (img[:, :, 0] < 60)
    assert red.sum() > 50
