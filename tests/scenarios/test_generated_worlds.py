"""A batch of generated worlds (palanquin/worlds.py) in closed loop, both schemes, in process.

Twenty seeded fair worlds (the batch of docs/results.md "Navigation in generated worlds"), each
run with SDMPC and with IDMPC (n_max = 2) through the whole runtime (simulator peer, one agent
per robot, the navigator, every message through the wire codec), no plate. Every goal must be
reached without a single collision, and the robots' clearance is measured here, independently
of the simulator's collision events, from the true positions against the true obstacles, and must
be at least what the navigation promises (:func:`promised_clearance_m`).

What makes the batch cheaper: the fleet ``four_worlds`` (five_maze's corner robots: the
same 1.6 m x 1.0 m formation, one agent fewer), 6 m x 6 m arenas with one feature each (seed s
gets ``FEATURES[s % 5]``: four each of block, passage, dead end, U-trap and S-bend), runs that
end once the formation has settled at its goal, and the runs started in the background once the
session is collected (conftest.py: worker processes under SCHED_IDLE, one per core, each the whole
in-process runtime), so they use the core the rest of the suite leaves idle. The robots are
still the dynamic model under the MPC and the scanner has its 180 beams: at 90, sparse returns
from a wall seen at a grazing angle fell below the mapping's cluster size, the wall stayed partly
unmapped, and the path led a robot into it (docs/results.md). No plate: only the bodies against
the obstacles are the question. One test case per world and scheme reports each world's outcome
and clearance.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from contract.config.fleet import load_fleet
from contract.config.loader import resolve
from contract.config.scenario import load_scenario
from contract.geometry import depth_in_convex, distance_to_convex
from palanquin.worlds import FEATURES, generate, write_worlds
from sim.world import Obstacles
from tests.scenarios.scenario_helpers import BACKGROUND, run_world

SEEDS = list(range(20))
BATCH = {"length_m": 6.0, "half_width_m": 3.0, "beams": 180, "duration_s": 70.0, "cycle": True}
FLEET = "four_worlds"


def signed_gap_m(points_m: np.ndarray, poly_m: np.ndarray) -> float:
    """The smallest signed distance of points (M, 2) to a convex polygon (< 0: inside, by the depth)."""
    depth = depth_in_convex(points_m, poly_m)
    return float(np.min(np.where(depth > 0.0, -depth, distance_to_convex(points_m, poly_m))))


@pytest.fixture(scope="module")
def fleet():
    return load_fleet(resolve(FLEET, "fleets"))


@pytest.fixture(scope="module")
def worlds(tmp_path_factory) -> list[Path]:
    return write_worlds(SEEDS, tmp_path_factory.mktemp("worlds"), FLEET, **BATCH)


def test_the_batch_is_fair_and_holds_every_hard_feature_and_goals_on_every_side(fleet, worlds):
    nav, r = fleet.navigation, 0.5 * fleet.robot.diameter_m
    drawn = [generate(s, fleet, length_m=BATCH["length_m"], half_width_m=BATCH["half_width_m"],
                      kinds=(FEATURES[s % len(FEATURES)],)) for s in SEEDS]
    counts = {k: sum(w.features == (k,) for w in drawn) for k in FEATURES}
    assert counts == {k: len(SEEDS) // len(FEATURES) for k in FEATURES}
    sides = {int(np.floor((np.arctan2(w.goal_m[1], w.goal_m[0]) + np.pi) / (np.pi / 2))) % 4 for w in drawn}
    assert sides == {0, 1, 2, 3}
    passages = 0
    for w, path in zip(drawn, worlds, strict=True):
        sc = load_scenario(str(path))  # the written file is the drawn world
        assert np.allclose(sc.reference.com_m, w.goal_m)
        assert [o.name for o in sc.world.obstacles] == [n for n, _ in w.obstacles]
        # fairness, checked with the simulator's geometry: the smallest formation's robot discs
        # keep the planning margin from the true obstacles all along the generator's witness path
        obs = Obstacles([p for _, p in w.obstacles])
        along = w.path.point_at(np.linspace(0.0, w.path.length_m, int(w.path.length_m / 0.02) + 2))
        robots = (along[:, None, :] + nav.scaling.min_scale * fleet.offsets_m[None]).reshape(-1, 2)
        assert not obs.inside(robots).any()
        assert (obs.distance_to_edges(robots).min(axis=1) - r).min() >= nav.margin_m - 1e-6, w.seed
        for p in (w.start_m, w.goal_m):  # the nominal formation stands clear at start and goal
            assert (obs.distance_to_edges(p + fleet.offsets_m).min(axis=1) - r).min() >= nav.margin_m - 1e-6
        # a passage lies between the shrunken formation's extent along its wall and the nominal one's
        by_name = dict(w.obstacles)
        for name in (n for n in by_name if n.startswith("passage") and n.endswith("lower")):
            lower, upper = by_name[name], by_name[name.replace("lower", "upper")]
            gap = Obstacles([upper]).distance_to_edges(lower).min()
            u = upper.mean(axis=0) - lower.mean(axis=0)
            spans = np.ptp(fleet.offsets_m @ (u / np.linalg.norm(u)))
            assert nav.scaling.min_scale * spans + 2 * (r + nav.margin_m) < gap < spans + 2 * r
            passages += 1
    assert passages == counts["passage"]


KNOWN: dict[tuple[str, int], str] = {}  # (scheme, seed) -> the failure it showed, marked xfail (non-strict)


def _cases():
    for scheme in ("sdmpc", "idmpc"):
        for seed in SEEDS:
            reason = KNOWN.get((scheme, seed))
            marks = [pytest.mark.xfail(reason=reason, strict=False)] if reason else []
            yield pytest.param(scheme, seed, marks=marks, id=f"{scheme}-world_{seed}")


def background_jobs(items, tmp: Path) -> dict:
    """("world", scheme, seed) -> the run of each selected batch case, started in the background by
    conftest.py on worlds written here (the same seeded files as the ``worlds`` fixture's)."""
    cases = [i.callspec.params for i in items if hasattr(i, "callspec") and "seed" in i.callspec.params]
    if not cases:
        return {}
    paths = write_worlds(SEEDS, tmp, FLEET, **BATCH)
    return {("world", c["scheme"], c["seed"]): (run_world, (str(paths[SEEDS.index(c["seed"])]), c["scheme"]),
                                                {}) for c in cases}


@pytest.mark.parametrize("scheme, seed", list(_cases()))
def test_every_generated_world_is_crossed_without_collision_and_every_goal_reached(worlds, scheme, seed):
    path = worlds[SEEDS.index(seed)]
    sc = load_scenario(str(path))
    s = BACKGROUND.result(("world", scheme, seed), (run_world, (str(path), scheme), {}))
    # independent of the simulator's collision events and of the evidence's clearance (both
    # sim.world): every robot's rim against every true obstacle at every sampling instant,
    # signed (< 0: overlapping by the depth), with the planner's convex geometry
    pos = s["positions"].reshape(-1, 2)
    r = 0.5 * sc.fleet.robot.diameter_m
    gap = min(signed_gap_m(pos, o.polygon_m) for o in sc.world.obstacles) - r
    print(f"{scheme} {path.stem} ({sc.description.split(': ')[-1]}): {s['outcome']} in {s['steps']} steps, "
          f"smallest robot-obstacle clearance {gap:.4f} m")
    assert abs(s["clearance_m"]["robot_obstacle"]["min_m"] - gap) < 1e-6
    assert s["outcome"] == "reached", s["outcome_reason"]
    assert s["collisions"]["total"] == 0, s["collision_events"]
    assert gap > 0.0
    assert gap >= promised_clearance_m(sc.fleet) - 1e-9, (gap, promised_clearance_m(sc.fleet))


def promised_clearance_m(fleet) -> float:
    """What the navigation promises between a robot's rim and a true obstacle [m] (docs/results.md,
    "Clearance: the margin against what the controller does"): the waiting rule lets the reference
    bodies come within half of ``margin_m`` of the mapped surfaces, the rounded corners may spend
    ``timing.corner_reserve_m`` of that, and the MPC's deviation from the reference must fit in the
    rest plus what the map overstates a surface by (``mapping.pad_m`` >= 3 sigma of the scan noise):
    measured by this batch, not enforced."""
    nav = fleet.navigation
    return 0.5 * nav.margin_m - nav.timing.corner_reserve_m
