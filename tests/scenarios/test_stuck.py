"""A formation that cannot go on is reported stuck: outcome, reason, exit code 1.

The world: a wall across the arena with a passage that only the shrunken formation fits. The
fleet (four_worlds with two changes written into tmp_path) shrinks a thousand times too slowly
(``scaling.rate_per_s``), so the reference waits in front of the passage for ever (the waiting
rule: the formation at its present size would not fit), and ``navigation.stuck_s`` is 4 s. What
is asserted about the motion is measured from trace.csv, not taken from the navigator.
"""

from __future__ import annotations

import json

import numpy as np
import yaml

from contract.config.loader import resolve
from palanquin.cli import main as cli_main

START = {"r1": [-0.8, 0.5], "r2": [-0.8, -0.5], "r3": [0.8, -0.5], "r4": [0.8, 0.5]}
WALL_X = 2.5  # the near face of the wall [m]; its passage |y| < 0.65 m fits the shrunken formation only


def test_a_formation_that_cannot_go_on_is_reported_stuck_with_exit_code_1(tmp_path, capsys):
    fleet = tmp_path / "slow_shrink.yaml"
    fleet.write_text(yaml.safe_dump({
        "extends": str(resolve("four_worlds", "fleets")),
        "navigation": {"stuck_s": 4.0, "scaling": {"rate_per_s": 1.0e-4}},
    }))
    wall = [{"name": "wall south", "polygon": [[WALL_X, -3.0], [WALL_X + 0.2, -3.0], [WALL_X + 0.2, -0.65],
                                                [WALL_X, -0.65]]},
            {"name": "wall north", "polygon": [[WALL_X, 0.65], [WALL_X + 0.2, 0.65], [WALL_X + 0.2, 3.0],
                                                [WALL_X, 3.0]]},
            {"name": "arena south", "polygon": [[-2.0, -3.2], [8.0, -3.2], [8.0, -3.0], [-2.0, -3.0]]},
            {"name": "arena north", "polygon": [[-2.0, 3.0], [8.0, 3.0], [8.0, 3.2], [-2.0, 3.2]]},
            {"name": "arena west", "polygon": [[-2.2, -3.2], [-2.0, -3.2], [-2.0, 3.2], [-2.2, 3.2]]},
            {"name": "arena east", "polygon": [[8.0, -3.2], [8.2, -3.2], [8.2, 3.2], [8.0, 3.2]]}]
    scenario = tmp_path / "stuck.yaml"
    scenario.write_text(yaml.safe_dump({
        "scenario": "stuck", "fleet": str(fleet), "start": START, "reference": {"goal": [5.5, 0.0]},
        "duration_s": 14.0, "world": {"obstacles": wall},
        "sensors": {"scanner": {"robots": list(START), "fov_deg": 360.0, "beams": 90, "max_range_m": 4.0}},
    }, sort_keys=False))
    out = tmp_path / "run"
    assert cli_main(["run", str(scenario), "--out", str(out)]) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "stuck", summary["outcome_reason"]
    assert "short of the goal" in summary["outcome_reason"] and "4 s" in summary["outcome_reason"]
    captured = capsys.readouterr()
    assert "stuck" in captured.out
    # independent: the COM from trace.csv moved less than 0.1 m over the last 4 s, far from the
    # goal, in front of the wall, and no robot touched anything
    rows = np.genfromtxt(out / "trace.csv", delimiter=",", names=True, dtype=None, encoding=None)
    r1 = rows[rows["robot"] == "r1"]
    com = np.c_[r1["com_x"], r1["com_y"]]
    last = com[r1["t"] >= r1["t"][-1] - 4.0]
    assert np.linalg.norm(last - last[0], axis=1).max() < 0.1
    assert np.linalg.norm(com[-1] - [5.5, 0.0]) > 2.0
    x_max = max(rows["x"].max(), 0.0)
    assert x_max < WALL_X - 0.5 * 0.37
    assert summary["collisions"]["total"] == 0
