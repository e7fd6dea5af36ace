"""The messages that cross the network, as plain typed records.

These are what every service and the in-process runner exchange; the binary codec
(:mod:`contract.wire`) turns them into bytes and back. Arrays are float64 with the shapes
given; robots are referred to by their index in the fleet file (0-based).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np


class CommandMode(IntEnum):
    FORCE = 0  # SDMPC: apply ``force`` (eq. 1 input) for one T_s
    VELOCITY = 1  # IDMPC / central: track ``velocity`` with the low-level velocity loop


@dataclass(frozen=True)
class PoseFrame:
    """All robots' states of one localization frame k (published by the camera or simulator).

    positions (N, 2) [m], yaw (N,) [rad], velocities (N, 2) [m/s] world frame,
    quality (N,) in [0, 1], seen (N,) bool: a robot not seen has seen=False and its values
    must not be used (they are NaN-free placeholders, never stale values).
    """

    k: int
    capture_time_s: float
    positions: np.ndarray
    yaw: np.ndarray
    velocities: np.ndarray
    quality: np.ndarray
    seen: np.ndarray


@dataclass(frozen=True)
class Plan:
    """SDMPC: robot ``robot``'s optimal predicted states x*(t..t+H | t), (H+1, 4), and
    inputs u*(t..t+H-1 | t), (H, 2), of step k = t."""

    robot: int
    k: int
    states: np.ndarray
    inputs: np.ndarray


@dataclass(frozen=True)
class Iterate:
    """IDMPC: robot ``robot``'s iterate u_i^{n}(.|t) of step k after round ``iteration``.

    du (H, 2): the Δ-velocity sequence (the decision variable of (17)); v_prev (2,): the
    velocity ū_i(t-1) it starts from, so a receiver needs no memory to use it [m/s].
    """

    robot: int
    k: int
    iteration: int
    du: np.ndarray
    v_prev: np.ndarray


@dataclass(frozen=True)
class Command:
    """Robot ``robot``'s command for step k: both the force and the velocity it implies, so a
    force-driven simulator and a velocity-driven Robotino can each use what they take."""

    robot: int
    k: int
    mode: CommandMode
    force: np.ndarray  # (2,) [N], world frame
    velocity: np.ndarray  # (2,) [m/s], world frame


# --- sensors, services and the simulator (added with the wire format, issue 5) -------------


class ImageEncoding(IntEnum):
    JPEG = 0  # data is a JPEG file
    GRAY8 = 1  # data is height*width bytes, row-major
    BGR8 = 2  # data is height*width*3 bytes, row-major, OpenCV channel order


@dataclass(frozen=True)
class Scan:
    """Robot ``robot``'s distance scan (Robotino IR ring, or a laser), robot frame.

    angles_rad (M,) counter-clockwise from the robot's x axis; ranges_m (M,) in
    [0, range_max_m]; a ray that sees nothing within range reports exactly range_max_m.
    k is the step the scan belongs to (simulator) or the driver's sample counter.
    """

    robot: int
    k: int
    time_s: float
    range_max_m: float
    angles_rad: np.ndarray
    ranges_m: np.ndarray


@dataclass(frozen=True)
class Odometry:
    """Robot ``robot``'s wheel odometry: pose (3,) [x_m, y_m, yaw_rad] in the odometry frame,
    twist (3,) [vx_m_s, vy_m_s, omega_rad_s] in the robot frame (Robotino ``/data/odometry``)."""

    robot: int
    k: int
    time_s: float
    pose: np.ndarray
    twist: np.ndarray


@dataclass(frozen=True)
class Bumper:
    """Robot ``robot``'s bumper: pressed is True while the bumper strip is in contact."""

    robot: int
    k: int
    time_s: float
    pressed: bool


TELEMETRY_REASONS = 14  # Telemetry.rejected: one count per contract.wire.Reason (1..14)


@dataclass(frozen=True)
class Telemetry:
    """One service's figures after step k (robot = -1 for a service that is not a robot's).

    Times are of the last step; counters are cumulative since the service started.
    """

    robot: int
    k: int
    solve_time_s: float = 0.0  # all QP solves of the step
    wait_time_s: float = 0.0  # waiting for neighbours' plans / iterates
    step_latency_s: float = 0.0  # pose frame capture -> command published
    cpu_time_s: float = 0.0  # process CPU time, cumulative
    solver_iterations: int = 0  # PIQP iterations of the last solve
    solver_status: int = 0  # PIQP status of the last solve (1: solved, < 0: failed, 0: none)
    deadline_misses: int = 0  # steps or rounds whose deadline passed
    candidates_used: int = 0  # neighbour data replaced by the shifted previous plan
    dropped_messages: int = 0  # received messages rejected by the decoder or lost in queues
    stale_poses: int = 0  # steps skipped because the newest pose was too old
    neighbours_missing: int = 0  # neighbours whose liveliness token is absent now
    rss_bytes: int = 0  # resident memory of the process
    stopped: bool = False  # True while the robot is held at zero command
    rejected: tuple[int, ...] = ()  # dropped inputs by contract.wire.Reason: [r - 1] counts reason r

    def __post_init__(self) -> None:  # one count per reason, zeros for the ones not given
        given = tuple(self.rejected)
        object.__setattr__(self, "rejected", given + (0,) * max(0, TELEMETRY_REASONS - len(given)))


@dataclass(frozen=True)
class Path:
    """The formation's path for the COM: waypoints_m (M, 2) [m], world frame, from the robot
    that builds the map (robot = -1 when another service publishes it)."""

    robot: int
    k: int
    waypoints_m: np.ndarray


@dataclass(frozen=True)
class Reference:
    """The reference every controller tracks at step k, from the robot that navigates (the
    mapping robot; see agent/navigator.py): com_m (H+1, 2) is r_rc(k..k+H|k) [m], scale (H+1,)
    the formation scale s(k..k+H|k) in (0, 1], so that r_i^Δ(k+j) = scale[j] * offset_i."""

    robot: int
    k: int
    com_m: np.ndarray
    scale: np.ndarray


@dataclass(frozen=True)
class Map:
    """The obstacle map: convex polygons, each (V_j, 2) vertices [m] in counter-clockwise
    order, world frame (the paper's memorised convex polytopes)."""

    robot: int
    k: int
    polygons: tuple[np.ndarray, ...]


@dataclass(frozen=True)
class PlateTruth:
    """Simulator ground truth of the plate at step k.

    pose (6,) [x, y, z, alpha, beta, gamma] ([m], Cardan angles [rad]) and twist (6,) their
    rates; per robot contact i (fleet order): normal_force_n (N,) >= 0, friction_force_n (N, 2)
    in the floor plane, in_contact (N,) bool.
    """

    k: int
    time_s: float
    pose: np.ndarray
    twist: np.ndarray
    normal_force_n: np.ndarray
    friction_force_n: np.ndarray
    in_contact: np.ndarray


@dataclass(frozen=True)
class Probe:
    """A latency probe: the pinger sends reply=False with origin_time_s its own clock; the
    echoer sends the same probe back with reply=True and echo_time_s its clock. ``origin``
    names the pinger (any integer >= -1), k numbers the probes, data (M,) pads the size."""

    origin: int
    k: int
    origin_time_s: float
    echo_time_s: float
    reply: bool
    data: np.ndarray


@dataclass(frozen=True)
class CameraImage:
    """One overhead camera frame: ``camera`` its index, k its frame number."""

    camera: int
    k: int
    capture_time_s: float
    width: int
    height: int
    encoding: ImageEncoding
    data: bytes


# --- the operator's commands (issue 19) ------------------------------------------------------
# Both are latched state, not events: every service that acts on them keeps the newest (highest
# revision) and answers queries for it (contract.bus.Bus.latch), so a service that starts or
# restarts mid-mission learns them at once. ``revision`` is the operator's clock at issue [ns
# since the UNIX epoch] (the wire header's k): the higher revision wins, whoever relays it.


class RunState(IntEnum):
    RUN = 0  # drive the mission
    PAUSED = 1  # every agent holds its robot at zero velocity; ``resume`` continues
    STOPPED = 2  # latched stop: agents command zero AND drivers send zero until ``release``


@dataclass(frozen=True)
class Mission:
    """The formation's mission from the operator (or a scenario): the COM's waypoints_m (M, 2)
    [m], world frame; the formation tracks them in order and holds at the last one."""

    revision: int
    waypoints_m: np.ndarray

    @property
    def k(self) -> int:
        """The wire header's k: the revision."""
        return self.revision


@dataclass(frozen=True)
class Mode:
    """The operator's run state of the whole formation (run, paused, latched stop)."""

    revision: int
    state: RunState

    @property
    def k(self) -> int:
        """The wire header's k: the revision."""
        return self.revision


Message = (
    PoseFrame | Plan | Iterate | Command | Scan | Odometry | Bumper | Telemetry | Path | Map
    | PlateTruth | Probe | CameraImage | Reference | Mission | Mode
)
