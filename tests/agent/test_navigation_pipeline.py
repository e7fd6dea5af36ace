"""The whole navigation pipeline in closed loop with a kinematic formation (robots on their
references): mapping from range scans, replanning, shrinking and timing through an unknown world
with a dead end and a passage only the shrunken formation fits through (paper Section 4.2)."""

from __future__ import annotations

import numpy as np

from agent.formation import FormationScaler, ScalingConfig, footprint_m, formation_radius_m
from agent.mapping import Map
from agent.planning import Replanner, free_arc_length
from agent.timing import TimingConfig, TrajectoryTimer
from contract.geometry import distance_to_convex
from tests.agent.rangescan import scan

FIVE = np.array([[-0.8, 0.5], [-0.8, -0.5], [0.8, -0.5], [0.8, 0.5], [0.0, 0.0]])
MAPPER = 3  # front left when driving towards +x
RADIUS_M, MARGIN_M = 0.185, 0.05
TS, H = 0.2, 20


def box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


# Corridor walls at y = -4 and y = 5; a block whose lower part closes the corridor (a dead end
# for a path going below it) and a passage y in [2.5, 3.75] (1.25 m: the formation needs
# 1.0 + 2 (0.185 + 0.05) = 1.47 m at full size, 1.07 m at scale 0.6).
WORLD = [
    box(-2.0, -4.3, 16.0, -4.0),
    box(-2.0, 5.0, 16.0, 5.3),
    box(6.0, -4.0, 7.0, 2.5),
    box(6.0, 3.75, 7.0, 5.0),
]


def run_pipeline(world=WORLD, goal=(12.0, 0.0), max_steps: int = 1500):
    start, goal = np.array([0.0, 0.0]), np.asarray(goal, dtype=float)
    scaler = FormationScaler(
        FIVE, TS, H, ScalingConfig(min_scale=0.6, shrink_below_m=1.0, grow_above_m=1.3, hold_s=1.0)
    )
    replanner = Replanner(
        goal,
        footprint_m(FIVE, 0.6, RADIUS_M, MARGIN_M),
        nominal_clearance_m=footprint_m(FIVE, 1.0, RADIUS_M, MARGIN_M),
    )
    timer = TrajectoryTimer(start, TS, H, TimingConfig(), formation_radius_m=formation_radius_m(FIVE))
    world_map = Map()
    com, scale = start.copy(), 1.0
    log = {"com": [], "scale": [], "clearance": [], "replans": 0}
    for _ in range(max_steps):
        robots = com + scale * FIVE
        pts = scan(robots[MAPPER], world, beams=360, range_m=4.0)
        world_map.update(pts, robots[MAPPER])
        closest = []
        for r in robots:
            hits = scan(r, world, beams=72, range_m=4.0)
            closest.append(np.min(np.hypot(*(hits - r).T)) - RADIUS_M if len(hits) else np.inf)
        state = scaler.step(np.array(closest))
        if replanner.update(com, timer.remaining_path() if replanner.path else None, world_map.polygons):
            timer.set_path(replanner.path)
        # the reference waits where the formation at its present size would not fit
        here = footprint_m(FIVE, state.scale, RADIUS_M, MARGIN_M / 2)
        stop = free_arc_length(timer.path, timer.sigma_m, world_map.polygons, here)
        ref = timer.step(scale_rate_per_s=state.rates_per_s, stop_at_m=stop)
        com, scale = ref[1], state.scales[1]
        robots = com + scale * FIVE
        gap = min(float(distance_to_convex(robots, w).min()) for w in world) - RADIUS_M
        log["com"].append(com)
        log["scale"].append(scale)
        log["clearance"].append(gap)
        if timer.done and np.allclose(com, goal) and scale == 1.0:
            break
    log["replans"] = replanner.replans
    log["map"] = world_map
    return {k: np.array(v) if isinstance(v, list) else v for k, v in log.items()}


def test_formation_finds_the_passage_shrinks_through_it_and_arrives_at_full_size_without_contact():
    log = run_pipeline()
    com, scale = log["com"], log["scale"]
    assert np.allclose(com[-1], [12.0, 0.0]) and scale[-1] == 1.0
    assert log["clearance"].min() > 0.0  # no robot ever touches an obstacle
    assert log["replans"] >= 2  # the straight attempt and the dead end below are given up
    crossing = (com[:, 0] > 6.0) & (com[:, 0] < 7.0)
    assert np.all((com[crossing, 1] > 2.5) & (com[crossing, 1] < 3.75))  # through the passage
    assert np.all(scale[crossing] <= 0.6 + 1e-9)  # fully shrunk inside it
    assert com[:, 1].min() < -0.5  # it tried the lower route first


def test_a_dead_end_is_entered_once_and_remembered_after_leaving_it():
    # A pocket open towards the start with the goal behind it, in a corridor: the straight
    # attempt drives into the pocket, sees its back wall, leaves and goes around; the memorised
    # walls keep every later path out of it.
    pocket = [box(3.0, 1.8, 8.0, 2.0), box(3.0, -2.0, 8.0, -1.8), box(8.0, -2.0, 8.2, 2.0)]
    corridor = [box(-2.0, -6.2, 20.0, -6.0), box(-2.0, 6.0, 20.0, 6.2)]
    log = run_pipeline([*pocket, *corridor], goal=(12.0, 0.0), max_steps=2000)
    com = log["com"]
    assert np.allclose(com[-1], [12.0, 0.0])
    assert log["clearance"].min() > 0.0
    inside = (com[:, 0] > 3.0) & (com[:, 0] < 8.0) & (np.abs(com[:, 1]) < 1.8)
    assert np.sum(np.diff(inside.astype(int)) == 1) <= 1
    assert log["replans"] >= 1
