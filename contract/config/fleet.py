"""The fleet file: robots, their model and limits, the controller and the network.

One fleet file describes a real (or simulated) formation. Its top-level keys::

    fleet: lab-a            # name; also the Zenoh key prefix palanquin/<fleet>/...
    robot: {...}            # model (1) and limits, common to all robots
    robots: [{id, marker, offset}, ...]   # or generated for any N:
    formation: {shape, robots, spacing_m} # (config/formation.py)
    controller: {...}       # T_s, H, scheme and the weights of both schemes
    network: {...}          # deadlines and Zenoh endpoints       (config/network.py)
    camera: {...}           # overhead camera and calibration     (config/camera.py)
    driver: {...}           # Robotino driver rates and limits    (config/driver.py)
    navigation: {...}       # optional: mapping, planning, timing (config/navigation.py)
    recording: {...}        # optional: MCAP recorder and live view   (config/recording.py)

Each value below carries its unit and a one-line reason for its default.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from contract.config.camera import CameraConfig, parse_camera
from contract.config.driver import DriverConfig, parse_driver
from contract.config.formation import FormationSpec, formation_offsets_m, front_left, plate_size_m
from contract.config.loader import ConfigError, Section, read_yaml, resolve
from contract.config.navigation import NavigationConfig, parse_navigation
from contract.config.network import NetworkConfig, parse_network
from contract.config.recording import RecordingConfig, parse_recording

SCHEMES = ("sdmpc", "idmpc", "central")
_ID = re.compile(r"^[A-Za-z0-9_-]{1,32}$")

# Ranges shared by the fleet file and the command line (palanquin/commands/_common.py).
ROBOTS_MAX = 32  # the swarm starts one agent process per robot; the paper flies 4 and 5
TS_MIN_S, TS_MAX_S = 0.01, 10.0  # T_s [s]: a step must hold N solves and hops (~1 ms each);
#   beyond 10 s a robot drives v_max T_s = 5 m between decisions
HORIZON_MAX = 250  # H; with the next bound it keeps every QP small
DENSE_QP_MAX = 1000  # 2 N H: IDMPC and the central MPC build dense (2NH)^2 Hessians and a
#   (2(N+1)(H-1))^2 output weight; at 1000 that is < 1 s and ~130 MB per process (measured,
#   N = 5, H = 100), while H = 5000 asked for 1.5 GiB and H = 1e8 for petabytes
ITERATIONS_MAX = 20  # n_max: each IDMPC iteration is N solves and one exchange inside T_s
PI_PERIODS_MAX = 1000  # velocity-loop periods per T_s (ts_s * rate_hz) the simulator integrates
MARKER_MAX = 999  # the largest predefined ArUco dictionaries hold 1000 ids
OFFSET_MAX_M = 100.0  # |r_i^Δ| components [m]: a formation, not a continent


@dataclass(frozen=True)
class RobotModelConfig:
    """Point-mass model (1) M q'' + D q' = u with diagonal M, D, and the robot's limits."""

    mass_kg: float = 20.0  # Robotino 3 with its beam, about 20 kg (notes/robotino.md)
    damping_ns_per_m: float = 10.0  # rolling/motor losses; gives a 2 s velocity time constant
    diameter_m: float = 0.37  # footprint d (paper, Figure 7)
    u_max_n: float = 10.0  # |u|_inf; 0.5 m/s^2 at 20 kg, near the firmware's 0.4 m/s^2
    du_max_n: float = 2.0  # |Δu|_inf per T_s; keeps jerk low so the plate does not slip
    v_max_m_s: float = 0.5  # |v|_inf; well inside the 0.8 m/s firmware limit
    drive_watchdog_s: float = 0.2  # the drive stops when no command came for this long (restapid)


@dataclass(frozen=True)
class SdmpcConfig:
    """Weights of cost (7) and the first step h of the velocity bound in (8)."""

    q_com: np.ndarray = field(default_factory=lambda: 10.0 * np.eye(2))  # COM tracking
    q_formation: np.ndarray = field(default_factory=lambda: 10.0 * np.eye(2))  # relative errors
    r_input: np.ndarray = field(default_factory=lambda: 0.01 * np.eye(2))  # force effort [1/N^2]
    v_bound_from: int = 1  # h in (8): the current velocity is measured, not decided
    order: tuple[str, ...] = ()  # solve order of Algorithm 1 (robot ids); empty: fleet order


@dataclass(frozen=True)
class IdmpcConfig:
    """Weights of stage cost (21) on output (25), and Algorithm 2's iteration count."""

    q: np.ndarray = field(default_factory=lambda: 10.0 * np.eye(2))  # output tracking
    r: np.ndarray = field(default_factory=lambda: 50.0 * np.eye(2))  # Δ velocity [s^2/m^2]
    iterations: int = 1  # n_max; the paper uses 1 (Fig. 2, 7) and 2 (Fig. 4)


@dataclass(frozen=True)
class VelocityPiConfig:
    """The auxiliary PI velocity loop that turns IDMPC/central velocities into forces."""

    kp_ns_per_m: float = 60.0  # proportional gain; closes the loop ~4x faster than damping
    ki_n_per_m: float = 120.0  # integral gain; removes the damping's steady-state error
    rate_hz: float = 50.0  # inner loop rate, as the Robotino firmware's 50 Hz loop


@dataclass(frozen=True)
class SolverConfig:
    """PIQP settings for every local problem."""

    # Solved as far as a robot can act on the answer: 1e-4 m/s of velocity, i.e. 20 µm of
    # position per T_s, 150x below the overhead camera's ~3 mm (notes/opencv-aruco.md); for
    # SDMPC's forces that is m 1e-4 / T_s = 1e-2 N. PIQP's own defaults give, on 300 random
    # five_plate problems at H = 20, inputs within 4.5e-3 N (SDMPC) and 5.5e-5 m/s (IDMPC) of
    # a solve at 1e-10 (benchmarks/bench_solve.py --tolerances); 1e-6 would miss 1e-2 N.
    eps_abs: float = 1e-8
    eps_rel: float = 1e-9
    eps_gap_abs: float = 1e-8  # duality gap
    eps_gap_rel: float = 1e-9
    max_iter: int = 100  # a healthy solve takes 10-25 iterations; more means trouble
    # PIQP's Ruiz equilibration passes at every update (PIQP's default 10). The local problems
    # are scaled by construction (one robot's horizon, weights 0.01-50): with 0, 13.7-16.3
    # instead of 17.5-18.4 interior-point iterations on the closed-loop SDMPC solves of
    # plate_transport and formation_acquisition, 18-21 % less PIQP time (docs/benchmarks.md).
    preconditioner_iter: int = 0


@dataclass(frozen=True)
class OffsetFreeConfig:
    """Offset-free MPC: each agent estimates its robot's unmodelled disturbance and includes it
    in the prediction (Pannocchia and Rawlings 2003; Maeder, Borrelli and Morari 2009).

    SDMPC: a constant force d in model (4), x(k+1) = A x(k) + B (u(k) + d), estimated from the
    pose frames' positions and velocities and the applied forces; the target input u_s = -d
    replaces 0 in the effort term of (7). IDMPC: a constant velocity offset in the single
    integrator of (12), x(k+1) = x(k) + T_s (ū(k) + δ), estimated from the positions and the
    commanded velocities. Off (the default): the paper's (7)-(8) and (24) exactly.
    Both estimates are clipped to the bounds below; |u| <= u_max, |v| <= v_max stay hard.
    """

    # Off: the paper's (7)-(8). On, with the plate, 10x more rigid (docs/results.md, "Offset-free
    # MPC"); not the default because on velocity-driven robots (the Robotino's REST API) the
    # "disturbance" is the robot's own velocity loop, and the estimate saturates.
    sdmpc: bool = False
    idmpc: bool = False  # off: the velocity-offset estimate made IDMPC worse (docs/results.md)
    # How fast the unmodelled force may change: the std of its random walk per T_s [N]. 1 N
    # per step lets the estimate follow the plate's sliding friction (4-9 N, reversing as the
    # formation shrinks and grows) within about a second.
    force_walk_n: float = 1.0
    position_noise_m: float = 0.002  # std of a pose frame's position (camera: ~1-2 mm) [m]
    velocity_noise_m_s: float = 0.01  # std of a pose frame's velocity (differentiated) [m/s]
    # |d|_inf bound [N]: below u_max (10 N), so the cancelled disturbance always leaves the QP
    # force to stop the robot within the horizon, whatever the estimate.
    force_max_n: float = 8.0
    # IDMPC: the velocity offset's random walk per T_s [m/s] and its bound [m/s] (the offset is
    # the velocity loop's lag, at most a fraction of v_max = 0.5 m/s).
    velocity_walk_m_s: float = 0.02
    velocity_max_m_s: float = 0.2


@dataclass(frozen=True)
class SeparationConfig:
    """Robot-robot separation in the local problems (not in the paper's (8) and (24): its
    formation offsets keep the robots apart only in formation; issue 14).

    For every other robot j whose predicted positions come within ``activation_m`` of robot i's
    over the horizon, a keep-out half-plane per step, n_ij(t)' (p_i(t) - p_j(t)) >= d_min with
    d_min = robot.diameter_m + ``margin_m`` (agent/separation.py). Off: the paper's problems.
    """

    enabled: bool = True
    # [m] rim-to-rim clearance the plans keep: the camera's ~3 mm, the velocity loop's lag behind
    # IDMPC's planned velocities (a few cm while braking) and the half-planes' linearisation
    margin_m: float = 0.05
    # [m] centre distance (predicted, anywhere on the horizon) below which a neighbour is
    # constrained: above d_min by more than a plan changes in one step; below every built-in
    # formation's closest pair (0.94 m, five_plate), so formations at full scale never pay for it
    activation_m: float = 0.8
    # [rad] each half-plane's normal turned counter-clockwise: both robots of a head-on pair give
    # way to their right (a symmetric swap would otherwise stand face to face)
    turn_rad: float = 0.1
    # [m/s] γ: d_min grows by this per second of look-ahead, d_min + γ t T_s: room for the others'
    # plans to change before the robots get there (0.05: +0.2 m at the 4 s horizon)
    tighten_m_s: float = 0.05
    # [1/m] rho of the exact L1 penalty on the violation (one slack per neighbour): above any
    # multiplier of the hard constraint, so the soft problem has the hard one's solution when
    # that is feasible, and stays feasible when it is not (robots already closer than d_min)
    slack_weight: float = 1.0e4
    # PIQP's iteration limit for a problem with half-planes: the slacks' bounds carry multipliers
    # near slack_weight, and closing the duality gap takes 100-200 iterations in a four-robot swap
    max_iter: int = 400


@dataclass(frozen=True)
class ControllerConfig:
    ts_s: float = 0.2  # the paper's hardware sampling time (Section 4.3)
    horizon: int = 20  # H: 4 s look-ahead at 0.2 s, enough to stop from v_max
    scheme: str = "sdmpc"
    sdmpc: SdmpcConfig = field(default_factory=SdmpcConfig)
    idmpc: IdmpcConfig = field(default_factory=IdmpcConfig)
    pi: VelocityPiConfig = field(default_factory=VelocityPiConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    offset_free: OffsetFreeConfig = field(default_factory=OffsetFreeConfig)
    separation: SeparationConfig = field(default_factory=SeparationConfig)


@dataclass(frozen=True)
class RobotSpec:
    id: str
    marker: int  # ArUco id on the robot (localization)
    offset_m: np.ndarray  # r_i^Δ, desired position relative to the formation's COM [m]


@dataclass(frozen=True)
class FleetConfig:
    name: str
    robots: tuple[RobotSpec, ...]
    robot: RobotModelConfig
    controller: ControllerConfig
    network: NetworkConfig
    camera: CameraConfig = field(default_factory=CameraConfig)
    driver: DriverConfig = field(default_factory=DriverConfig)
    navigation: NavigationConfig | None = None  # None: track the mission's setpoint directly
    source: str = "<defaults>"
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    formation: FormationSpec | None = None  # what generated the robots (None: listed one by one)

    @property
    def n(self) -> int:
        return len(self.robots)

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(r.id for r in self.robots)

    @property
    def offsets_m(self) -> np.ndarray:
        """(N, 2) nominal formation offsets r_i^Δ."""
        return np.array([r.offset_m for r in self.robots])

    @property
    def separation_m(self) -> float:
        """d_min [m]: the centre distance the plans keep between two robots (diameter + margin)."""
        return self.robot.diameter_m + self.controller.separation.margin_m

    def with_separation(self, on: bool) -> FleetConfig:
        """A copy with ``controller.separation.enabled`` set (comparisons with the paper's problems)."""
        ctrl = self.controller
        return replace(self, controller=replace(ctrl, separation=replace(ctrl.separation, enabled=on)))

    def index(self, robot_id: str) -> int:
        try:
            return self.ids.index(robot_id)
        except ValueError:
            raise ConfigError(self.source, "robots", f"no robot with id {robot_id!r}") from None

    def sdmpc_order(self) -> tuple[int, ...]:
        """Robot indices in the solve order of Algorithm 1."""
        ids = self.controller.sdmpc.order or self.ids
        return tuple(self.index(i) for i in ids)

    def with_robots(self, n: int, shape: str | None = None) -> FleetConfig:
        """A copy with a generated formation of ``n`` robots (command line ``--robots``).

        The shape and spacing are the fleet's ``formation:`` section's, or for a fleet listed
        robot by robot a grid at its closest neighbour distance. Robots r1 ... rN, markers
        1 ... N, in the shape's solve order; with navigation, the mapping robot is the front
        left one and the plate is resized with the overhang it had over the old formation.
        """
        old = self.offsets_m
        try:
            if self.formation is not None:
                spec = replace(self.formation, robots=n, shape=shape or self.formation.shape)
            else:
                gaps = np.linalg.norm(old[:, None] - old[None], axis=2) + np.diag(np.full(len(old), np.inf))
                spec = FormationSpec(shape=shape or "grid", robots=n, spacing_m=float(gaps.min()))
        except ValueError as exc:  # the spec checks n and the shape
            raise ConfigError("command line", "--robots", str(exc).split(": ", 1)[-1]) from None
        offsets = formation_offsets_m(spec)
        robots = tuple(RobotSpec(f"r{i + 1}", i + 1, offsets[i]) for i in range(n))
        ctrl = replace(self.controller, sdmpc=replace(self.controller.sdmpc, order=()))
        nav = self.navigation
        if nav is not None:
            plate = nav.plate_size_m
            scaling = nav.scaling
            if plate is not None:
                from contract.support import minimum_supported_scale

                overhang = min(0.5 * np.asarray(plate) - np.abs(old).max(axis=0))
                plate = plate_size_m(offsets, max(overhang, 0.0))
                try:
                    smallest = minimum_supported_scale(
                        offsets, 0.5 * np.asarray(plate), contact_radius_m=0.0,
                        support_margin_m=nav.support_margin_m, max_overhang_m=nav.max_overhang_m)
                except ValueError as exc:
                    raise ConfigError("command line", "--robots", f"{n} robots in a {spec.shape} cannot "
                                      f"carry a rectangular plate: {exc}") from None
                # A bigger formation shrunk as far overhangs its plate more: it shrinks less.
                smallest = float(np.ceil(smallest * 100) / 100)
                scaling = replace(scaling, min_scale=max(scaling.min_scale, smallest))
            nav = replace(nav, mapper=robots[front_left(offsets)].id, plate_size_m=plate, scaling=scaling)
        return replace(self, robots=robots, controller=ctrl, navigation=nav, formation=spec)

    def with_scheme(
        self, scheme: str | None = None, iterations: int | None = None, ts_s: float | None = None
    ) -> FleetConfig:
        """A copy with the scheme, IDMPC iteration count and/or T_s replaced (command line)."""
        ctrl = self.controller
        if scheme is not None:
            if scheme not in SCHEMES:
                raise ConfigError("command line", "--scheme", f"must be one of {', '.join(SCHEMES)}")
            ctrl = replace(ctrl, scheme=scheme)
        if iterations is not None:
            if not 1 <= iterations <= ITERATIONS_MAX:
                raise ConfigError("command line", "--iterations", f"must be >= 1 and <= {ITERATIONS_MAX}, "
                                  f"got {iterations}")
            ctrl = replace(ctrl, idmpc=replace(ctrl.idmpc, iterations=iterations))
        if ts_s is not None:
            if not TS_MIN_S <= ts_s <= TS_MAX_S:  # also false for nan
                raise ConfigError("command line", "--ts", f"must be in [{TS_MIN_S:g}, {TS_MAX_S:g}] s, "
                                  f"got {ts_s}")
            # The velocity loop runs a whole number of periods per T_s: keep its rate where that
            # works, else take the next faster rate that does (T_s = 0.05 s: 60 Hz for 50 Hz).
            periods = max(1, int(np.ceil(ts_s * ctrl.pi.rate_hz - 1e-9)))
            rate = ctrl.pi.rate_hz if abs(ts_s * ctrl.pi.rate_hz - periods) < 1e-9 else periods / ts_s
            if periods > PI_PERIODS_MAX:
                raise ConfigError("command line", "--ts", f"gives {periods} velocity-loop periods per step "
                                  f"at {ctrl.pi.rate_hz:g} Hz, at most {PI_PERIODS_MAX}")
            ctrl = replace(ctrl, ts_s=ts_s, pi=replace(ctrl.pi, rate_hz=rate))
        return replace(self, controller=ctrl)

    def with_offset_free(self, on: bool) -> FleetConfig:
        """A copy with ``controller.offset_free`` switched on or off for this fleet's scheme
        (command line; the central MPC has no such option)."""
        ctrl = self.controller
        if ctrl.scheme == "central":
            raise ConfigError("command line", "--offset-free", "the central MPC has no disturbance estimate")
        of = replace(ctrl.offset_free, **{ctrl.scheme: on})
        return replace(self, controller=replace(ctrl, offset_free=of))


def parse_fleet(section: Section) -> FleetConfig:
    """Build a :class:`FleetConfig` from the fleet file's top-level section."""
    name = section.string("fleet")
    if not _ID.match(name):
        raise section.error("fleet", "must be 1-32 letters, digits, '_' or '-' (it is a key chunk)")
    robot = _parse_robot_model(section.section("robot", {}))
    formation = None
    if section.has("formation"):
        if section.has("robots"):
            raise section.error("formation", "give either robots (listed) or formation (generated), not both")
        formation = _parse_formation(section.section("formation"), robot.diameter_m)
        offsets = formation_offsets_m(formation)
        robots = tuple(RobotSpec(f"r{i + 1}", i + 1, offsets[i]) for i in range(formation.robots))
    else:
        robots = _parse_robots(section)
    controller = _parse_controller(section.section("controller", {}), robots)
    sep = controller.separation
    if sep.activation_m <= robot.diameter_m + sep.margin_m:
        raise ConfigError(section.file, "controller.separation.activation_m",
                          f"must be > robot.diameter_m + margin_m ({robot.diameter_m + sep.margin_m:g} m, "
                          f"the separation itself), got {sep.activation_m:g}")
    of = controller.offset_free
    if of.force_max_n >= robot.u_max_n:
        raise ConfigError(section.file, "controller.offset_free.force_max_n",
                          f"must be < robot.u_max_n ({robot.u_max_n:g} N), got {of.force_max_n:g}")
    if of.velocity_max_m_s >= robot.v_max_m_s:
        raise ConfigError(section.file, "controller.offset_free.velocity_max_m_s",
                          f"must be < robot.v_max_m_s ({robot.v_max_m_s:g} m/s), got {of.velocity_max_m_s:g}")
    network = parse_network(section.section("network", {}))
    camera = parse_camera(section.section("camera", {}))
    driver = parse_driver(section.section("driver", {}))
    recording = parse_recording(section.section("recording", {}))
    navigation = None
    if section.has("navigation"):
        offsets = np.array([r.offset_m for r in robots])
        navigation = parse_navigation(section.section("navigation"), tuple(r.id for r in robots), offsets,
                                      0.5 * robot.diameter_m)
    section.done()
    return FleetConfig(name, robots, robot, controller, network, camera, driver, navigation, section.file,
                       recording=recording, formation=formation)


def _parse_formation(s: Section, diameter_m: float) -> FormationSpec:
    d = FormationSpec()
    shape = s.string("shape", d.shape, choices=("grid", "ring", "two_rows"))
    n = s.integer("robots", d.robots, ge=2, le=ROBOTS_MAX)
    spacing = s.number("spacing_m", d.spacing_m, gt=0.0)
    s.done()
    spec = FormationSpec(shape, n, spacing)
    r = formation_offsets_m(spec)
    closest = float(np.min(np.linalg.norm(r[:, None] - r[None], axis=2)[np.triu_indices(n, 1)]))
    if closest <= diameter_m:
        raise s.error("spacing_m", f"robots {closest:.3f} m apart would touch (diameter {diameter_m} m)")
    return spec


def load_fleet(path: str | Path) -> FleetConfig:
    """Load and validate a fleet file.

    ``extends: OTHER`` (a file name next to this one, or a built-in fleet) takes OTHER's keys
    first; this file's keys replace them, mappings merged key by key (a ``formation:`` here
    replaces OTHER's ``robots:``)."""
    path = Path(path)
    data = read_yaml(path)
    seen = {path.resolve()}
    while "extends" in data:
        base = data.pop("extends")
        if not isinstance(base, str) or not base:
            raise ConfigError(str(path), "extends", f"must be a fleet file or a built-in fleet's name, "
                              f"got {base!r:.60}")
        try:
            base_path = resolve(base, "fleets", relative_to=path)
        except ConfigError as exc:
            raise ConfigError(str(path), "extends", exc.message) from None
        if base_path.resolve() in seen:
            raise ConfigError(str(path), "extends", f"cycle through {base_path}")
        seen.add(base_path.resolve())
        base = read_yaml(base_path)
        if "formation" in data and "robots" not in data:  # a generated formation replaces the list
            base = {k: v for k, v in base.items() if k != "robots"}
        data = _merged(base, data)
    return parse_fleet(Section(data, str(path)))


def _merged(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _parse_robot_model(s: Section) -> RobotModelConfig:
    d = RobotModelConfig()
    cfg = RobotModelConfig(
        # Upper bounds: a mobile robot, two orders of magnitude around a Robotino's values.
        mass_kg=s.number("mass_kg", d.mass_kg, gt=0.0, le=2000.0),
        damping_ns_per_m=s.number("damping_ns_per_m", d.damping_ns_per_m, ge=0.0, le=1.0e4),
        diameter_m=s.number("diameter_m", d.diameter_m, gt=0.0, le=10.0),
        u_max_n=s.number("u_max_n", d.u_max_n, gt=0.0, le=1.0e4),
        du_max_n=s.number("du_max_n", d.du_max_n, gt=0.0, le=1.0e4),
        v_max_m_s=s.number("v_max_m_s", d.v_max_m_s, gt=0.0, le=10.0),
        drive_watchdog_s=s.number("drive_watchdog_s", d.drive_watchdog_s, gt=0.0, le=10.0),
    )
    s.done()
    return cfg


def _parse_robots(section: Section) -> tuple[RobotSpec, ...]:
    entries = section.sections("robots", max_len=ROBOTS_MAX)
    if len(entries) < 2:
        raise section.error("robots", f"a formation needs at least 2 robots, got {len(entries)}")
    robots = []
    for s in entries:
        rid = s.string("id")
        if not _ID.match(rid):
            raise s.error("id", "must be 1-32 letters, digits, '_' or '-' (it is a key chunk)")
        robots.append(RobotSpec(rid, s.integer("marker", ge=0, le=MARKER_MAX),
                                s.vector("offset", length=2, limit=OFFSET_MAX_M)))
        s.done()
    ids = [r.id for r in robots]
    for i, rid in enumerate(ids):
        if rid in ids[:i]:
            raise section.error(f"robots[{i}].id", f"duplicate robot id {rid!r}")
    markers = [r.marker for r in robots]
    for i, m in enumerate(markers):
        if m in markers[:i]:
            raise section.error(f"robots[{i}].marker", f"duplicate marker id {m}")
    offsets = np.array([r.offset_m for r in robots])
    if np.linalg.norm(offsets.mean(axis=0)) > 1e-9:
        raise section.error(
            "robots", f"offsets must average to zero (they are relative to the COM), mean is "
            f"{offsets.mean(axis=0).round(6).tolist()}"
        )
    return tuple(robots)


def _parse_controller(s: Section, robots: tuple[RobotSpec, ...]) -> ControllerConfig:
    d = ControllerConfig()
    ts = s.number("ts_s", d.ts_s, gt=0.0, ge=TS_MIN_S, le=TS_MAX_S)
    horizon = s.integer("horizon", d.horizon, le=HORIZON_MAX)
    if horizon < 2:
        raise s.error("horizon", f"must be >= 2 (a terminal step and one free step), got {horizon}")
    if 2 * len(robots) * horizon > DENSE_QP_MAX:
        raise s.error("horizon", f"2 N H must be <= {DENSE_QP_MAX} (the dense QPs of IDMPC and the central "
                      f"MPC), got 2 x {len(robots)} x {horizon} = {2 * len(robots) * horizon}")
    scheme = s.string("scheme", d.scheme, choices=SCHEMES)

    sd = s.section("sdmpc", {})
    sdd = SdmpcConfig()
    order = tuple(sd.items("order", [], max_len=ROBOTS_MAX))
    ids = [r.id for r in robots]
    if order and sorted(map(str, order)) != sorted(ids):
        raise sd.error("order", f"must list every robot id exactly once ({', '.join(ids)})")
    sdmpc = SdmpcConfig(
        q_com=sd.matrix_weight("q_com", sdd.q_com),
        q_formation=sd.matrix_weight("q_formation", sdd.q_formation),
        r_input=sd.matrix_weight("r_input", sdd.r_input),
        v_bound_from=sd.integer("v_bound_from", sdd.v_bound_from, ge=0),
        order=tuple(map(str, order)),
    )
    if sdmpc.v_bound_from >= horizon:
        raise sd.error("v_bound_from", f"must be < horizon ({horizon})")
    sd.done()

    idm = s.section("idmpc", {})
    idmpc = IdmpcConfig(
        q=idm.matrix_weight("q", IdmpcConfig().q),
        r=idm.matrix_weight("r", IdmpcConfig().r),
        iterations=idm.integer("iterations", IdmpcConfig.iterations, ge=1, le=ITERATIONS_MAX),
    )
    idm.done()

    p = s.section("pi", {})
    pd = VelocityPiConfig()
    pi = VelocityPiConfig(
        kp_ns_per_m=p.number("kp_ns_per_m", pd.kp_ns_per_m, gt=0.0, le=1.0e5),
        ki_n_per_m=p.number("ki_n_per_m", pd.ki_n_per_m, ge=0.0, le=1.0e5),
        rate_hz=p.number("rate_hz", pd.rate_hz, gt=0.0, le=1000.0),  # a motor loop, not a current loop
    )
    p.done()
    steps = ts * pi.rate_hz
    if abs(steps - round(steps)) > 1e-9 or round(steps) < 1 or round(steps) > PI_PERIODS_MAX:
        raise s.error("pi.rate_hz", f"ts_s * rate_hz must be a whole number >= 1 and <= {PI_PERIODS_MAX}, "
                      f"got {steps:g}")

    so = s.section("solver", {})
    sod = SolverConfig()
    solver = SolverConfig(
        # Tolerances above 1e-2 no longer describe a solution; 1e4 iterations take seconds.
        eps_abs=so.number("eps_abs", sod.eps_abs, gt=0.0, le=1e-2),
        eps_rel=so.number("eps_rel", sod.eps_rel, gt=0.0, le=1e-2),
        eps_gap_abs=so.number("eps_gap_abs", sod.eps_gap_abs, gt=0.0, le=1e-2),
        eps_gap_rel=so.number("eps_gap_rel", sod.eps_gap_rel, gt=0.0, le=1e-2),
        max_iter=so.integer("max_iter", sod.max_iter, ge=1, le=10_000),
        preconditioner_iter=so.integer("preconditioner_iter", sod.preconditioner_iter, ge=0, le=100),
    )
    so.done()
    offset_free = _parse_offset_free(s.section("offset_free", {}))
    separation = _parse_separation(s.section("separation", {}))
    s.done()
    return ControllerConfig(ts, horizon, scheme, sdmpc, idmpc, pi, solver, offset_free, separation)


def _parse_separation(s: Section) -> SeparationConfig:
    d = SeparationConfig()
    cfg = SeparationConfig(
        enabled=s.boolean("enabled", d.enabled),
        margin_m=s.number("margin_m", d.margin_m, ge=0.0, le=1.0),  # a clearance, not a formation
        activation_m=s.number("activation_m", d.activation_m, gt=0.0, le=10.0),  # <= 2 v_max H T_s
        turn_rad=s.number("turn_rad", d.turn_rad, ge=0.0, le=0.5),  # cos 0.5 = 0.88: d_min / 0.88 kept
        tighten_m_s=s.number("tighten_m_s", d.tighten_m_s, ge=0.0, le=1.0),  # at most v_max-ish per second
        # below ~1 the penalty is not exact for the built-in weights; above 1e8 the QP's scale
        # (weights 0.01-50) is lost to the solver's absolute tolerances
        slack_weight=s.number("slack_weight", d.slack_weight, ge=1.0, le=1.0e8),
        max_iter=s.integer("max_iter", d.max_iter, ge=1, le=10_000),  # as solver.max_iter
    )
    s.done()
    return cfg


def _parse_offset_free(s: Section) -> OffsetFreeConfig:
    d = OffsetFreeConfig()
    cfg = OffsetFreeConfig(
        sdmpc=s.boolean("sdmpc", d.sdmpc),
        idmpc=s.boolean("idmpc", d.idmpc),
        force_walk_n=s.number("force_walk_n", d.force_walk_n, gt=0.0, le=100.0),
        position_noise_m=s.number("position_noise_m", d.position_noise_m, gt=0.0, le=1.0),
        velocity_noise_m_s=s.number("velocity_noise_m_s", d.velocity_noise_m_s, gt=0.0, le=10.0),
        force_max_n=s.number("force_max_n", d.force_max_n, ge=0.0),
        velocity_walk_m_s=s.number("velocity_walk_m_s", d.velocity_walk_m_s, gt=0.0, le=10.0),
        velocity_max_m_s=s.number("velocity_max_m_s", d.velocity_max_m_s, ge=0.0),
    )
    s.done()
    return cfg
