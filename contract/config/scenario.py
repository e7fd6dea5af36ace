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

Built-in scenarios and fleets live in ``palanquin/data`` and are found by name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from palanquin.config.fleet import FleetConfig, load_fleet
from palanquin.config.loader import ConfigError, Section, as_vector, read_yaml
from palanquin.config.world import (
    PhysicsConfig,
    PlateConfig,
    SensorsConfig,
    WorldConfig,
    parse_physics,
    parse_plate,
    parse_sensors,
    parse_world,
)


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


def builtin_dir(kind: str) -> Path:
    """The folder of built-in ``fleets`` or ``scenarios``."""
    return Path(str(resources.files("palanquin") / "data" / kind))


def builtin_names(kind: str) -> list[str]:
    return sorted(p.stem for p in builtin_dir(kind).glob("*.yaml"))


def resolve(name_or_path: str, kind: str, relative_to: Path | None = None) -> Path:
    """A path for a built-in name, a path relative to another file, or a plain path."""
    candidates = []
    p = Path(name_or_path)
    if relative_to is not None and not p.is_absolute():
        candidates.append(relative_to.parent / p)
    candidates.append(p)
    candidates.append(builtin_dir(kind) / f"{name_or_path}.yaml")
    for c in candidates:
        if c.is_file():
            return c
    known = ", ".join(builtin_names(kind))
    raise ConfigError(name_or_path, "", f"no such file and no built-in {kind[:-1]} (built-in: {known})")


def load_scenario(name_or_path: str) -> ScenarioConfig:
    """Load a scenario by built-in name or path, with its fleet."""
    path = resolve(name_or_path, "scenarios")
    s = Section(read_yaml(path), str(path))
    name = s.string("scenario")
    description = s.string("description") if s.has("description") else ""
    fleet_ref = s.string("fleet")
    try:
        fleet = load_fleet(resolve(fleet_ref, "fleets", relative_to=path))
    except ConfigError as exc:
        if exc.key == "" and exc.file == fleet_ref:
            raise s.error("fleet", exc.message) from None
        raise
    start = _parse_start(s.section("start"), fleet)
    reference = _parse_reference(s.section("reference"), fleet)
    duration = s.number("duration_s", gt=0.0)
    plate = parse_plate(s.section("plate")) if s.has("plate") else None
    world = parse_world(s.section("world", {}))
    sensors = parse_sensors(s.section("sensors", {}), fleet.ids)
    physics = parse_physics(s.section("physics", {}))
    s.done()
    _check_no_overlap(s, start, fleet)
    _check_clear_of_obstacles(s, start, fleet, world)
    if plate is not None:
        _check_physics_step(s, physics, fleet)
        _check_plate_rests(s, start, fleet, plate)
    return ScenarioConfig(name, description, fleet, start, reference, duration, str(path),
                          plate, world, sensors, physics)


def _parse_reference(ref: Section, fleet: FleetConfig) -> ReferenceConfig:
    given = [k for k in ("com", "goal", "path") if ref.has(k)]
    if len(given) != 1:
        raise ref.error("com", "give exactly one of com (setpoint), goal (navigation) or path (a priori)")
    kind = given[0]
    if kind == "path":
        rows = ref.items("path")
        if len(rows) < 2:
            raise ref.error("path", f"needs at least 2 waypoints, got {len(rows)}")
        pts = np.array([as_vector(r, ref.file, f"{ref.key('path')}[{j}]", 2) for j, r in enumerate(rows)])
        if np.any(np.linalg.norm(np.diff(pts, axis=0), axis=1) < 1e-9):
            raise ref.error("path", "consecutive waypoints must differ")
        out = ReferenceConfig(pts[-1], "path", pts)
    else:
        point = ref.vector(kind, length=2)
        out = ReferenceConfig(point, kind, point[None, :] if kind == "goal" else None)
    if kind != "com" and fleet.navigation is None:
        raise ref.error(kind, f"a {kind} needs the fleet's navigation section ({fleet.source})")
    ref.done()
    return out


def _parse_start(s: Section, fleet: FleetConfig) -> np.ndarray:
    start = np.zeros((fleet.n, 2))
    for i, rid in enumerate(fleet.ids):
        start[i] = s.vector(rid)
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
    from sim.world import Obstacles

    obstacles = Obstacles([o.polygon_m for o in world.obstacles])
    if not len(obstacles):
        return
    hits = obstacles.disc_overlaps(start, 0.5 * fleet.robot.diameter_m)
    for i, j in zip(*np.nonzero(hits), strict=True):
        raise s.error(f"start.{fleet.ids[i]}", f"robot overlaps obstacle {world.obstacles[j].name!r}")


def _check_physics_step(s: Section, physics: PhysicsConfig, fleet: FleetConfig) -> None:
    period = 1.0 / fleet.controller.pi.rate_hz
    steps = period / physics.dt_s
    if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
        raise s.error("physics.dt_s", f"must divide the velocity-loop period {period:g} s ({steps:g} steps)")


def _check_plate_rests(s: Section, start: np.ndarray, fleet: FleetConfig, plate: PlateConfig) -> None:
    """The plate must start on its footprint over >= 3 non-aligned robots around its COM."""
    from sim.plate import supports_hold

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
