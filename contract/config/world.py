"""Scenario sections of the simulated world: ``plate``, ``world``, ``sensors`` and ``physics``.

(Owned by the simulator work.) All four are optional; a scenario without ``plate`` simulates
the robots alone. Example::

    plate:
      size_m: [2.0, 1.3]           # side lengths along the plate's x and y [m]
      mass_kg: 15.0                # uniform mass [kg]
      thickness_m: 0.012           # h [m]
      youngs_modulus_pa: 8.0e+9     # E (plywood) [Pa]
      poisson_ratio: 0.3
      mesh: [20, 13]               # Reissner-Mindlin elements along x and y
      pose: [1.0, 1.0, 0.0]        # start [x, y, yaw_rad]; default: robots' centroid, yaw 0
      support_height_m: 0.45       # height of the beam tips above the floor [m]
      friction: {gamma1: 0.5, gamma2_s_per_m: 100.0}   # eq. (2)
    world:
      bounds_m: [-1, -1, 6, 6]     # [x_min, y_min, x_max, y_max] of the pictures [m]
      obstacles:
        - {name: wall, polygon: [[2, 0], [2.2, 0], [2.2, 3], [2, 3]]}
    sensors:
      scanner: {robots: [r1], fov_deg: 270, beams: 271, max_range_m: 5.0,
                noise_std_m: 0.01, dropout: 0.0}
      infrared: {robots: [r1, r2], max_range_m: 0.3, noise_std_m: 0.005}
      seed: 0
    physics:
      dt_s: 0.002                  # physics step of the plate path [s]
      contact_update_m: 1.0e-4    # re-solve the contact problem when a contact moved this far
      external_force_n: {r1: [2.0, 0.0]}   # a constant push on r1 [N], world frame (tests)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from contract.config.loader import Section, as_vector

COORD_MAX_M = 1.0e4  # |x|, |y| of a world point [m] (as contract.config.scenario.COORD_MAX_M)
OBSTACLES_MAX = 1000  # obstacles of one world
VERTICES_MAX = 100  # vertices of one polygon: the self-intersection check is O(k^2) (walls are 4)
SEED_MAX = 2**32 - 1  # numpy seeds


@dataclass(frozen=True)
class FrictionConfig:
    """Eq. (2): F = gamma1 tanh(gamma2 |v|) F_N v/|v|."""

    gamma1: float = 0.5  # dry friction coefficient (wood on rubber pads ~0.5)
    gamma2_s_per_m: float = 100.0  # saturates at ~1 cm/s slip: nearly Coulomb, still smooth


@dataclass(frozen=True)
class PlateConfig:
    size_m: tuple[float, float] = (2.0, 1.3)  # covers the five_plate formation (1.6 x 1.0) with margin
    mass_kg: float = 15.0  # 12 mm plywood of this size weighs ~19 kg; a light panel
    thickness_m: float = 0.012
    youngs_modulus_pa: float = 8.0e9  # plywood
    poisson_ratio: float = 0.3
    mesh: tuple[int, int] = (20, 13)  # ~0.1 m elements: 2 % on a centre deflection (tests)
    pose: np.ndarray | None = None  # (3,) start [x, y, yaw]; None: centroid of the robots, yaw 0
    support_height_m: float = 0.45  # beam tips above the floor (the pictures' plate height)
    friction: FrictionConfig = field(default_factory=FrictionConfig)


@dataclass(frozen=True)
class Obstacle:
    name: str
    polygon_m: np.ndarray  # (k, 2) vertices in order (convex or not, not self-intersecting) [m]


@dataclass(frozen=True)
class WorldConfig:
    obstacles: tuple[Obstacle, ...] = ()
    bounds_m: np.ndarray | None = None  # (4,) [x_min, y_min, x_max, y_max]; None: fit the run


@dataclass(frozen=True)
class ScannerConfig:
    """A planar distance scanner (lidar-like) at the robot's centre."""

    robots: tuple[str, ...] = ()  # ids of the robots that carry one; empty: none
    fov_deg: float = 270.0
    beams: int = 271
    max_range_m: float = 5.0
    noise_std_m: float = 0.01  # Gaussian range noise
    dropout: float = 0.0  # probability that a beam returns nothing (NaN)


@dataclass(frozen=True)
class InfraredConfig:
    """The Robotino's nine infrared sensors, 40 degrees apart on the base's rim."""

    robots: tuple[str, ...] = ()
    max_range_m: float = 0.3  # Sharp sensors: 4-30 cm
    noise_std_m: float = 0.005
    dropout: float = 0.0


@dataclass(frozen=True)
class SensorsConfig:
    scanner: ScannerConfig = field(default_factory=ScannerConfig)
    infrared: InfraredConfig = field(default_factory=InfraredConfig)
    seed: int = 0  # noise and dropout are reproducible


@dataclass(frozen=True)
class PhysicsConfig:
    dt_s: float = 0.002  # fine enough for friction with gamma2 = 100 s/m (integrated implicitly)
    contact_update_m: float = 1.0e-4  # a contact moving 0.1 mm changes forces by < 0.1 %
    gravity_m_s2: float = 9.81
    # A constant force on listed robots [N], world frame, added to their propulsion in eq. (1):
    # the named test hook for disturbance rejection (an unmodelled push, a slope, a towed load).
    # Keys are robot ids; empty (the default): none.
    external_force_n: dict[str, np.ndarray] = field(default_factory=dict)


def parse_plate(s: Section) -> PlateConfig:
    d = PlateConfig()
    size = s.vector("size_m", list(d.size_m), length=2, limit=100.0)  # a plate carried by robots
    if np.any(size <= 0.0):
        raise s.error("size_m", f"both sides must be > 0, got {size.tolist()}")
    mesh = s.items("mesh", list(d.mesh))
    if len(mesh) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) for v in mesh):
        raise s.error("mesh", f"must be two integers [nx, ny], got {mesh!r}")
    if min(mesh) < 2 or max(mesh) > 100:
        raise s.error("mesh", f"each count must be in 2..100, got {mesh}")
    if (mesh[0] + 1) * (mesh[1] + 1) > 2601:
        # the condensed compliance is dense, n_nodes^2 floats, and costs ~n_nodes^2.5 to build
        raise s.error("mesh", f"at most 2601 nodes ((nx + 1) (ny + 1)), got {(mesh[0] + 1) * (mesh[1] + 1)}")
    pose = s.vector("pose", length=3, limit=COORD_MAX_M) if s.has("pose") else None
    f = s.section("friction", {})
    fd = FrictionConfig()
    friction = FrictionConfig(
        gamma1=f.number("gamma1", fd.gamma1, gt=0.0, le=2.0),
        gamma2_s_per_m=f.number("gamma2_s_per_m", fd.gamma2_s_per_m, gt=0.0, le=1.0e5),
    )
    f.done()
    cfg = PlateConfig(
        size_m=(float(size[0]), float(size[1])),
        mass_kg=s.number("mass_kg", d.mass_kg, gt=0.0, le=1.0e4),
        thickness_m=s.number("thickness_m", d.thickness_m, gt=0.0),
        # foams (1e5 Pa) to diamond (1.2e12 Pa): the plate's stiffness matrix stays well conditioned
        youngs_modulus_pa=s.number("youngs_modulus_pa", d.youngs_modulus_pa, gt=0.0, ge=1.0e5,
                                     le=1.0e13),
        poisson_ratio=s.number("poisson_ratio", d.poisson_ratio, gt=-1.0, lt=0.5),
        mesh=(int(mesh[0]), int(mesh[1])),
        pose=pose,
        support_height_m=s.number("support_height_m", d.support_height_m, gt=0.0, le=10.0),
        friction=friction,
    )
    if cfg.thickness_m >= 0.5 * min(cfg.size_m):
        raise s.error("thickness_m", f"must be well below the plate's sides (a plate), got {cfg.thickness_m}")
    s.done()
    return cfg


def parse_world(s: Section) -> WorldConfig:
    obstacles = []
    for o in s.sections("obstacles", [], max_len=OBSTACLES_MAX):
        name = o.string("name", f"obstacle{len(obstacles)}")
        pts = o.items("polygon", max_len=VERTICES_MAX)
        poly = np.array([_point(o, "polygon", i, p) for i, p in enumerate(pts)]) if pts else np.zeros((0, 2))
        problem = polygon_problem(poly)
        if problem:
            raise o.error("polygon", problem)
        obstacles.append(Obstacle(name, poly))
        o.done()
    bounds = s.vector("bounds_m", length=4, limit=COORD_MAX_M) if s.has("bounds_m") else None
    if bounds is not None and not (bounds[2] > bounds[0] and bounds[3] > bounds[1]):
        raise s.error("bounds_m", f"must be [x_min, y_min, x_max, y_max], max > min, got {bounds.tolist()}")
    s.done()
    return WorldConfig(tuple(obstacles), bounds)


def parse_sensors(s: Section, robot_ids: tuple[str, ...]) -> SensorsConfig:
    sc = s.section("scanner", {})
    d = ScannerConfig()
    scanner = ScannerConfig(
        robots=_robot_list(sc, robot_ids),
        fov_deg=sc.number("fov_deg", d.fov_deg, gt=0.0, le=360.0),
        beams=sc.integer("beams", d.beams, ge=1, le=10000),
        max_range_m=sc.number("max_range_m", d.max_range_m, gt=0.0, le=1000.0),  # long-range lidars: 300 m
        noise_std_m=sc.number("noise_std_m", d.noise_std_m, ge=0.0, le=10.0),
        dropout=sc.number("dropout", d.dropout, ge=0.0, lt=1.0),
    )
    sc.done()
    ir = s.section("infrared", {})
    di = InfraredConfig()
    infrared = InfraredConfig(
        robots=_robot_list(ir, robot_ids),
        max_range_m=ir.number("max_range_m", di.max_range_m, gt=0.0, le=10.0),  # Sharp sensors: 0.3 m
        noise_std_m=ir.number("noise_std_m", di.noise_std_m, ge=0.0, le=1.0),
        dropout=ir.number("dropout", di.dropout, ge=0.0, lt=1.0),
    )
    ir.done()
    seed = s.integer("seed", 0, ge=0, le=SEED_MAX)
    s.done()
    return SensorsConfig(scanner, infrared, seed)


def parse_physics(s: Section, robot_ids: tuple[str, ...] = ()) -> PhysicsConfig:
    d = PhysicsConfig()
    ext = s.section("external_force_n", {})
    forces = {}
    for rid in list(ext.data):
        if str(rid) not in robot_ids:
            raise ext.error(str(rid), f"no robot {rid!r} in the fleet ({', '.join(robot_ids)})")
        forces[str(rid)] = ext.vector(rid, length=2, limit=1.0e4)  # [N]: a push on a 20 kg robot
    ext.done()
    cfg = PhysicsConfig(
        # >= 0.1 ms: at most 200 physics steps per 20 ms velocity-loop period
        dt_s=s.number("dt_s", d.dt_s, gt=0.0, ge=1.0e-4, le=0.05),
        contact_update_m=s.number("contact_update_m", d.contact_update_m, ge=0.0, le=1.0),
        gravity_m_s2=s.number("gravity_m_s2", d.gravity_m_s2, gt=0.0, le=100.0),  # 10 g
        external_force_n=forces,
    )
    s.done()
    return cfg


def polygon_problem(poly: np.ndarray) -> str:
    """'' for a simple polygon (k >= 3, non-zero area, no self-intersection), else what is wrong."""
    if poly.ndim != 2 or poly.shape[0] < 3:
        return f"needs at least 3 vertices [x, y], got {len(poly)}"
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    if abs(area) < 1e-9:
        return "has zero area"
    k = len(poly)
    for i in range(k):
        for j in range(i + 1, k):
            if j == i + 1 or (i == 0 and j == k - 1):
                continue  # neighbours share a vertex
            if _segments_cross(poly[i], poly[(i + 1) % k], poly[j], poly[(j + 1) % k]):
                return f"edges {i} and {j} intersect (the polygon must not cross itself)"
    return ""


def _segments_cross(a, b, c, d) -> bool:
    def orient(p, q, r) -> float:
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])

    d1, d2, d3, d4 = orient(c, d, a), orient(c, d, b), orient(a, b, c), orient(a, b, d)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and d1 * d2 < 0 and d3 * d4 < 0:
        return True

    def on(p, q, r) -> bool:  # r on segment pq, given collinear
        return min(p[0], q[0]) <= r[0] <= max(p[0], q[0]) and min(p[1], q[1]) <= r[1] <= max(p[1], q[1])

    return any(
        abs(o) < 1e-12 and on(p, q, r)
        for o, p, q, r in ((d1, c, d, a), (d2, c, d, b), (d3, a, b, c), (d4, a, b, d))
    )


def _point(s: Section, name: str, i: int, value) -> np.ndarray:
    return as_vector(value, s.file, f"{s.key(name)}[{i}]", 2, COORD_MAX_M)


def _robot_list(s: Section, robot_ids: tuple[str, ...]) -> tuple[str, ...]:
    robots = tuple(map(str, s.items("robots", [], max_len=1000)))
    for i, rid in enumerate(robots):
        if rid not in robot_ids:
            raise s.error(f"robots[{i}]", f"no robot {rid!r} in the fleet ({', '.join(robot_ids)})")
    return robots
