"""The generator of random navigation worlds: seeded, varied and fair for the fleet.

Fairness is checked here independently of the planner that the generator's own check uses:
along the witness path, the smallest formation's robot discs (plus the navigation margin) are
measured against the true obstacles with the simulator's geometry (sim.world.Obstacles).
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from contract.config.fleet import load_fleet
from contract.config.loader import resolve
from contract.config.scenario import load_scenario
from palanquin.cli import main as cli_main
from palanquin.worlds import FEATURES, generate
from sim.world import Obstacles

SEEDS = range(20)


@pytest.fixture(scope="module")
def fleet():
    return load_fleet(resolve("five_maze", "fleets"))


@pytest.fixture(scope="module")
def worlds(fleet):
    return [generate(seed, fleet) for seed in SEEDS]


def test_a_seed_names_one_world_and_seeds_differ(fleet, worlds):
    again = generate(3, fleet)
    assert all(np.array_equal(a[1], b[1]) for a, b in zip(worlds[3].obstacles, again.obstacles, strict=True))
    assert np.array_equal(worlds[3].goal_m, again.goal_m)
    assert len({tuple(np.round(w.goal_m, 6)) for w in worlds}) == len(worlds)


def test_the_batch_holds_every_kind_of_feature_and_goals_on_every_side(worlds):
    kinds = {k for w in worlds for k in w.features}
    assert kinds == set(FEATURES)
    sides = {int(np.floor((np.arctan2(w.goal_m[1], w.goal_m[0]) + np.pi) / (np.pi / 2))) % 4 for w in worlds}
    assert sides == {0, 1, 2, 3}


def test_passages_lie_between_the_shrunken_and_the_nominal_footprint(fleet, worlds):
    nav = fleet.navigation
    r = 0.5 * fleet.robot.diameter_m
    gaps = 0
    for w in worlds:
        by_name = dict(w.obstacles)
        for name in by_name:
            if name.startswith("passage") and name.endswith("lower"):
                lower, upper = by_name[name], by_name[name.replace("lower", "upper")]
                gap = Obstacles([upper]).distance_to_edges(lower).min()  # collinear wall pieces
                u = upper.mean(axis=0) - lower.mean(axis=0)
                u /= np.linalg.norm(u)  # along the wall: the formation (not rotating) spans this much
                spans = np.ptp(fleet.offsets_m @ u)
                shrunk = nav.scaling.min_scale * spans + 2 * (r + nav.margin_m)
                nominal = spans + 2 * r
                assert shrunk < gap < nominal, (w.seed, shrunk, gap, nominal)
                gaps += 1
    assert gaps >= 2


def test_every_world_is_fair_the_smallest_formation_fits_along_the_witness_path(fleet, worlds):
    nav = fleet.navigation
    r = 0.5 * fleet.robot.diameter_m
    for w in worlds:
        obs = Obstacles([p for _, p in w.obstacles])
        path = w.path
        assert np.allclose(path.points_m[0], w.start_m) and np.allclose(path.points_m[-1], w.goal_m)
        along = path.point_at(np.linspace(0.0, path.length_m, int(path.length_m / 0.02) + 2))
        robots = (along[:, None, :] + nav.scaling.min_scale * fleet.offsets_m[None]).reshape(-1, 2)
        gap = obs.distance_to_edges(robots).min(axis=1) - r
        assert not obs.inside(robots).any()
        # the planner's octagon circumscribes the margin disc: at least the margin everywhere
        assert gap.min() >= nav.margin_m - 1e-6, (w.seed, gap.min())
        # and the nominal formation stands clear at start and goal
        for p in (w.start_m, w.goal_m):
            assert (obs.distance_to_edges(p + fleet.offsets_m).min(axis=1) - r).min() >= nav.margin_m - 1e-6


def test_palanquin_worlds_writes_scenarios_that_load(tmp_path, capsys):
    assert cli_main(["worlds", "--seed", "5", "--count", "2", "--out", str(tmp_path)]) == 0
    files = sorted(tmp_path.glob("world_*.yaml"))
    assert [f.name for f in files] == ["world_5.yaml", "world_6.yaml"]
    sc = load_scenario(str(files[0]))
    assert sc.reference.kind == "goal" and sc.fleet.navigation is not None and sc.plate is None
    assert len(sc.world.obstacles) == len(yaml.safe_load(files[0].read_text())["world"]["obstacles"])
    assert cli_main(["worlds", "--count", "0", "--out", str(tmp_path)]) == 2
