"""Scenario files: a simulated world for a fleet.

Top-level keys::

    scenario: formation_acquisition
    description: ...
    fleet: four_rectangle        # a built-in fleet name, a path relative to this file
    start: {r1: [x, y], ...}     # initial positions [m], robots at rest
    reference: {com: [x, y]}     # constant COM setpoint [m]; or {goal: [x, y]} through the
                                 # unknown world, or {path: [[x, y], ...]} given a priori
    duration_s: 30
    plate: {...}                 # optional: the carried plate  (config/world.py)
    world: {obstacles: [...]}    # optional: obstacle polygons
    sensors: {...}               # optional: simulated scanners and infrared sensors
    physics: {dt_s: 0.002}       # optional: the physics step of the plate simulation

Built-in scenarios and fleets live in ``contract/data`` and are found by name.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace

import numpy as np

from contract.config.fleet import FleetConfig, load_fleet
from contract.config.formation import plate_size_m as plate_size_for
from contract.config.loader import ConfigError, Section, as_vector, read_yaml, resolve
from contract.config.world import (
    PhysicsConfig,
    PlateConfig,
    SensorsConfig,
    WorldConfig,
    parse_physics,
    parse_plate,
    parse_sensors,
    parse_world,
)
from contract.geometry import point_segment_distance, points_in_polygon
from contract.support import supports_hold

COORD_MAX_M = 1.0e4  # |x|, |y| of a position in the world [m]: 10 km around the origin
DURATION_MAX_S = 86_400.0  # a day of simulated time
STEPS_MAX = 100_000  # duration_s / T_s: the run keeps ~40 floats per robot and step for its
#   evidence (100k steps of 5 robots: ~160 MB)
WAYPOINTS_MAX = 10_000  # reference.path
_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


@dataclass(frozen=True)
class ReferenceConfig:
    """The mission: ``com`` a constant COM setpoint; ``goal`` a goal reached through the
    unknown world (needs the fleet's navigation section); ``path`` an a-priori COM path."""

    com_m: np.ndarray  # (2,) where the COM must end up [m] (the last waypoint)
    kind: str = "com"  # "com", "goal" or "path"
    waypoints_m: np.ndarray | None = None  # (M, 2) the mission as sent to the robots [m]

    @property
    def mission_m(self) -> np.ndarray:
        return self.com_m[None, :] if self.waypoints_m is None else self.waypoints_m


@dataclass(frozen=True)
class ScenarioConfig:
    name: str
    description: str
    fleet: FleetConfig
    start_m: np.ndarray  # (N, 2) initial positions, fleet order [m]
    reference: ReferenceConfig
    duration_s: float
    source: str
    plate: PlateConfig | None = None  # None: robots only
    world: WorldConfig = field(default_factory=WorldConfig)
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)


def load_scenario(name_or_path: str) -> ScenarioConfig:
    """Load a scenario by built-in name or path, with its fleet."""
    path = resolve(name_or_path, "scenarios")
    s = Section(read_yaml(path), str(path))
    name = s.string("scenario")
    if not _NAME.match(name):
        raise s.error("scenario", f"must be 1-64 letters, digits, '_', '-' or '.' (it names the run "
                      f"directory), got {name!r:.80}")
    description = s.string("description") if s.has("description") else ""
    fleet_ref = s.string("fleet")
    try:
        fleet_path = resolve(fleet_ref, "fleets", relative_to=path)
    except ConfigError as exc:  # no such file: this file's key is wrong
        raise s.error("fleet", exc.message) from None
    fleet = load_fleet(fleet_path)  # errors inside name the fleet file
    start = _parse_start(s.section("start"), fleet)
    reference = _parse_reference(s.section("reference"), fleet)
    duration = s.number("duration_s", gt=0.0, le=DURATION_MAX_S)
    problem = duration_problem(duration, fleet)
    if problem:
        raise s.error("duration_s", problem)
    plate = parse_plate(s.section("plate")) if s.has("plate") else None
    world = parse_world(s.section("world", {}))
    sensors = parse_sensors(s.section("sensors", {}), fleet.ids)
    physics = parse_physics(s.section("physics", {}), fleet.ids)
    s.done()
    _check_no_overlap(s, start, fleet)
    _check_clear_of_obstacles(s, start, fleet, world)
    if plate is not None:
        _check_physics_step(s, physics, fleet)
        _check_plate_rests(s, start, fleet, plate)
    return ScenarioConfig(name, description, fleet, start, reference, duration, str(path),
                          plate, world, sensors, physics)


def duration_problem(duration_s: float, fleet: FleetConfig) -> str | None:
    """What is wrong with a run of ``duration_s`` for this fleet's T_s (at least one step, at most
    :data:`STEPS_MAX`), or None. The command line's ``--duration`` and ``--ts`` are checked too."""
    ts = fleet.controller.ts_s
    if not duration_s >= ts - 1e-12:
        return f"must be at least one sampling period T_s = {ts:g} s, got {duration_s:g}"
    if duration_s / ts > STEPS_MAX:
        return f"gives {duration_s / ts:.0f} steps of T_s = {ts:g} s, at most {STEPS_MAX}"
    return None


def _parse_reference(ref: Section, fleet: FleetConfig) -> ReferenceConfig:
    given = [k for k in ("com", "goal", "path") if ref.has(k)]
    if len(given) != 1:
        raise ref.error("com", "give exactly one of com (setpoint), goal (navigation) or path (a priori)")
    kind = given[0]
    if kind == "path":
        rows = ref.items("path", max_len=WAYPOINTS_MAX)
        if len(rows) < 2:
            raise ref.error("path", f"needs at least 2 waypoints, got {len(rows)}")
        pts = np.array([as_vector(r, ref.file, f"{ref.key('path')}[{j}]", 2, COORD_MAX_M)
                        for j, r in enumerate(rows)])
        if np.any(np.linalg.norm(np.diff(pts, axis=0), axis=1) < 1e-9):
            raise ref.error("path", "consecutive waypoints must differ")
        out = ReferenceConfig(pts[-1], "path", pts)
    else:
        point = ref.vector(kind, length=2, limit=COORD_MAX_M)
        out = ReferenceConfig(point, kind, point[None, :] if kind == "goal" else None)
    if kind != "com" and fleet.navigation is None:
        raise ref.error(kind, f"a {kind} needs the fleet's navigation section ({fleet.source})")
    ref.done()
    return out


def _parse_start(s: Section, fleet: FleetConfig) -> np.ndarray:
    start = np.zeros((fleet.n, 2))
    for i, rid in enumerate(fleet.ids):
        start[i] = s.vector(rid, length=2, limit=COORD_MAX_M)
    s.done()
    return start


def _check_no_overlap(s: Section, start: np.ndarray, fleet: FleetConfig) -> None:
    d = fleet.robot.diameter_m
    for i in range(fleet.n):
        for j in range(i):
            gap = np.linalg.norm(start[i] - start[j])
            if gap < d:
                raise s.error(
                    f"start.{fleet.ids[i]}",
                    f"overlaps robot {fleet.ids[j]} (centres {gap:.3f} m apart, diameter {d} m)",
                )


def _check_clear_of_obstacles(s: Section, start: np.ndarray, fleet: FleetConfig, world: WorldConfig) -> None:
    """No robot's disc may touch an obstacle: centre inside the polygon or an edge closer than r."""
    radius = 0.5 * fleet.robot.diameter_m
    for obstacle in world.obstacles:
        poly = np.asarray(obstacle.polygon_m, dtype=float)
        near = point_segment_distance(start, poly, np.roll(poly, -1, axis=0)).min(axis=1) < radius
        for i in np.nonzero(near | points_in_polygon(start, poly))[0]:
            raise s.error(f"start.{fleet.ids[i]}", f"robot overlaps obstacle {obstacle.name!r}")


def _check_physics_step(s: Section, physics: PhysicsConfig, fleet: FleetConfig) -> None:
    period = 1.0 / fleet.controller.pi.rate_hz
    steps = period / physics.dt_s
    if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
        raise s.error("physics.dt_s", f"must divide the velocity-loop period {period:g} s ({steps:g} steps)")


def _check_plate_rests(s: Section, start: np.ndarray, fleet: FleetConfig, plate: PlateConfig) -> None:
    """The plate must start on its footprint over >= 3 non-aligned robots around its COM."""
    pose = plate.pose if plate.pose is not None else np.r_[start.mean(axis=0), 0.0]
    c, sn = np.cos(pose[2]), np.sin(pose[2])
    r = start - pose[0:2]
    local = np.column_stack([c * r[:, 0] + sn * r[:, 1], -sn * r[:, 0] + c * r[:, 1]])
    key = "plate.pose" if plate.pose is not None else "plate"
    for i, p in enumerate(local):
        if abs(p[0]) > plate.size_m[0] / 2 or abs(p[1]) > plate.size_m[1] / 2:
            raise s.error(f"start.{fleet.ids[i]}", f"robot is not under the plate ({key} and plate.size_m)")
    ok, reason = supports_hold(local, np.zeros(2))
    if not ok:
        raise s.error(key, f"the plate does not rest on at least three non-aligned robots: {reason}")


def with_robots(scenario: ScenarioConfig, n: int, shape: str | None = None) -> ScenarioConfig:
    """The scenario for ``n`` robots (command line ``--robots``): the fleet's formation
    generated for ``n`` (:meth:`FleetConfig.with_robots`); robots that started in formation
    start in the new one around the same COM, robots that started elsewhere (formation
    acquisition) start scattered, at 1.5 times the formation's size turned by 90 degrees; a
    plate keeps its overhang, areal mass and element size; every robot that had a sensor
    type and every new one has it if all did. Checked like a scenario file."""
    old = scenario.fleet
    fleet = old.with_robots(n, shape)
    com = scenario.start_m.mean(axis=0)
    in_formation = np.allclose(scenario.start_m - com, old.offsets_m, atol=1e-6)
    offsets = fleet.offsets_m
    start = com + (offsets if in_formation else 1.5 * np.column_stack([-offsets[:, 1], offsets[:, 0]]))
    plate = scenario.plate
    if plate is not None:
        ext_old = old.offsets_m.max(axis=0) - old.offsets_m.min(axis=0)
        overhang = max(0.5 * min(np.asarray(plate.size_m) - ext_old), 0.0)
        size = plate_size_for(offsets, overhang)
        ratio = np.asarray(size) / np.asarray(plate.size_m)
        mesh = tuple(max(2, int(round(m * r))) for m, r in zip(plate.mesh, ratio, strict=True))
        plate = replace(plate, size_m=size, mass_kg=plate.mass_kg * float(np.prod(ratio)), mesh=mesh,
                        pose=None)

    def sensors_for(robots: tuple[str, ...]) -> tuple[str, ...]:
        if set(robots) >= set(old.ids):
            return fleet.ids
        return tuple(r for r in robots if r in fleet.ids)

    scanner, infrared = scenario.sensors.scanner, scenario.sensors.infrared
    sensors = replace(scenario.sensors, scanner=replace(scanner, robots=sensors_for(scanner.robots)),
                      infrared=replace(infrared, robots=sensors_for(infrared.robots)))
    s = Section({}, "command line", "--robots")
    _check_no_overlap(s, start, fleet)
    _check_clear_of_obstacles(s, start, fleet, scenario.world)
    if plate is not None:
        _check_plate_rests(s, start, fleet, plate)
    return replace(scenario, name=f"{scenario.name}-{n}", fleet=fleet, start_m=start, plate=plate,
                   sensors=sensors)
