"""Key expressions of the palanquin keyspace (docs/keyspace.md is the authority).

Every key lives under ``palanquin/<fleet>/``::

    palanquin/<fleet>/pose                          PoseFrame (all robots of one frame k)
    palanquin/<fleet>/robot/<id>/plan               Plan       (SDMPC predicted states)
    palanquin/<fleet>/robot/<id>/iterate            Iterate    (IDMPC input sequence, round n)
    palanquin/<fleet>/robot/<id>/cmd                Command
    palanquin/<fleet>/robot/<id>/scan               Scan
    palanquin/<fleet>/robot/<id>/odom               Odometry
    palanquin/<fleet>/robot/<id>/bumper             Bumper
    palanquin/<fleet>/robot/<id>/laser              Scan       (laser scanner, where fitted)
    palanquin/<fleet>/robot/<id>/release            Bumper     (pressed=False: release the latch)
    palanquin/<fleet>/robot/<id>/telemetry          Telemetry  (the robot's agent)
    palanquin/<fleet>/service/<role>/<id>/telemetry Telemetry  (any other service)
    palanquin/<fleet>/path                          Path
    palanquin/<fleet>/reference                     Reference  (the navigator's r_rc and scale)
    palanquin/<fleet>/map                           Map
    palanquin/<fleet>/plate                         PlateTruth (simulator only)
    palanquin/<fleet>/camera/<cam>/image            CameraImage
    palanquin/<fleet>/probe/<id>/ping|pong          Probe      (latency measurement)
    palanquin/<fleet>/alive/<role>/<id>             liveliness tokens (no payload)
    palanquin/<fleet>/operator/mission              Mission    (latched; the operator or a scenario)
    palanquin/<fleet>/operator/mode                 Mode       (latched; run, paused, stopped)

``<id>`` is a robot id of the fleet file (``r1``), ``<role>`` one of :data:`ROLES`. Chunks
are 1-32 characters of ``A-Z a-z 0-9 _ -``, so no key ever contains a wildcard by accident.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

ROOT = "palanquin"
ROBOT_TOPICS = ("plan", "iterate", "cmd", "scan", "odom", "bumper", "telemetry", "laser", "release")
ROLES = ("agent", "sim", "driver", "localization", "mapper", "router", "swarm", "tool", "operator")
_CHUNK = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


def _chunk(value: str, what: str) -> str:
    if not isinstance(value, str) or not _CHUNK.match(value):
        raise ValueError(f"{what}: must be 1-32 letters, digits, '_' or '-', got {value!r}")
    return value


def _role(role: str) -> str:
    if role not in ROLES:
        raise ValueError(f"role: must be one of {', '.join(ROLES)}, got {role!r}")
    return role


def fleet_root(fleet: str) -> str:
    """``palanquin/<fleet>``."""
    return f"{ROOT}/{_chunk(fleet, 'fleet')}"


def everything(fleet: str | None = None) -> str:
    """``palanquin/<fleet>/**``, or ``palanquin/**`` for every fleet."""
    return f"{ROOT}/**" if fleet is None else f"{fleet_root(fleet)}/**"


def pose(fleet: str) -> str:
    return f"{fleet_root(fleet)}/pose"


def robot(fleet: str, robot_id: str, topic: str) -> str:
    """``palanquin/<fleet>/robot/<id>/<topic>``; ``robot_id`` may be ``*`` for all robots."""
    if topic not in ROBOT_TOPICS:
        raise ValueError(f"topic: must be one of {', '.join(ROBOT_TOPICS)}, got {topic!r}")
    rid = robot_id if robot_id == "*" else _chunk(robot_id, "robot_id")
    return f"{fleet_root(fleet)}/robot/{rid}/{topic}"


def plan(fleet: str, robot_id: str) -> str:
    return robot(fleet, robot_id, "plan")


def iterate(fleet: str, robot_id: str) -> str:
    return robot(fleet, robot_id, "iterate")


def cmd(fleet: str, robot_id: str) -> str:
    return robot(fleet, robot_id, "cmd")


def scan(fleet: str, robot_id: str) -> str:
    return robot(fleet, robot_id, "scan")


def odom(fleet: str, robot_id: str) -> str:
    return robot(fleet, robot_id, "odom")


def bumper(fleet: str, robot_id: str) -> str:
    return robot(fleet, robot_id, "bumper")


def telemetry(fleet: str, robot_id: str) -> str:
    return robot(fleet, robot_id, "telemetry")


def laser(fleet: str, robot_id: str) -> str:
    """The driver's laser scan (``/data/scan0``, where a scanner is fitted): a Scan message."""
    return robot(fleet, robot_id, "laser")


def release(fleet: str, robot_id: str) -> str:
    """Release request for the driver's bumper latch: a Bumper message with ``pressed = False``."""
    return robot(fleet, robot_id, "release")


def service_telemetry(fleet: str, role: str, service_id: str) -> str:
    return f"{fleet_root(fleet)}/service/{_role(role)}/{_chunk(service_id, 'service_id')}/telemetry"


def path(fleet: str) -> str:
    return f"{fleet_root(fleet)}/path"


def reference(fleet: str) -> str:
    return f"{fleet_root(fleet)}/reference"


def map_(fleet: str) -> str:
    return f"{fleet_root(fleet)}/map"


def plate(fleet: str) -> str:
    return f"{fleet_root(fleet)}/plate"


def camera_image(fleet: str, camera: str) -> str:
    return f"{fleet_root(fleet)}/camera/{_chunk(camera, 'camera')}/image"


def probe_ping(fleet: str, prober_id: str) -> str:
    return f"{fleet_root(fleet)}/probe/{_chunk(prober_id, 'prober_id')}/ping"


def probe_pong(fleet: str, prober_id: str) -> str:
    return f"{fleet_root(fleet)}/probe/{_chunk(prober_id, 'prober_id')}/pong"


def alive(fleet: str, role: str, service_id: str) -> str:
    """Liveliness token key ``palanquin/<fleet>/alive/<role>/<id>``; ``service_id`` may be ``*``."""
    sid = service_id if service_id == "*" else _chunk(service_id, "service_id")
    return f"{fleet_root(fleet)}/alive/{_role(role)}/{sid}"


def alive_all(fleet: str) -> str:
    """Every liveliness token of a fleet: ``palanquin/<fleet>/alive/**``."""
    return f"{fleet_root(fleet)}/alive/**"


# -- the operator's commands (issue 19): latched state under palanquin/<fleet>/operator/ ------
OPERATOR_TOPICS = ("mission", "mode")


def mission(fleet: str) -> str:
    """The formation's mission (Mission, latched): ``palanquin/<fleet>/operator/mission``."""
    return f"{fleet_root(fleet)}/operator/mission"


def mode(fleet: str) -> str:
    """The operator's run state (Mode, latched): ``palanquin/<fleet>/operator/mode``."""
    return f"{fleet_root(fleet)}/operator/mode"


def operator_all(fleet: str | None = None) -> str:
    """Every operator key of a fleet (``palanquin/<fleet>/operator/*``), or of every fleet."""
    return f"{ROOT}/*/operator/*" if fleet is None else f"{fleet_root(fleet)}/operator/*"


# REAL_TIME, express
HOT_KINDS = frozenset(
    {"pose", "plan", "iterate", "cmd", "reference", "scan", "laser", "probe_ping", "probe_pong", "mode"}
)


@dataclass(frozen=True)
class KeyInfo:
    """What a concrete key names: ``kind`` is the last chunk's meaning (``pose``, ``plan``, ...,
    ``alive``), ``owner`` the robot id, camera, prober or service id ('' if none)."""

    fleet: str
    kind: str
    owner: str = ""
    role: str = ""


def parse(key: str) -> KeyInfo | None:
    """The meaning of a concrete palanquin key, or None if it is not one."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT or not all(_CHUNK.match(p) for p in parts[1:]):
        return None
    fleet, rest = parts[1], parts[2:]
    if len(rest) == 1 and rest[0] in ("pose", "path", "map", "plate", "reference"):
        return KeyInfo(fleet, rest[0])
    if len(rest) == 3 and rest[0] == "robot" and rest[2] in ROBOT_TOPICS:
        return KeyInfo(fleet, rest[2], rest[1])
    if len(rest) == 3 and rest[0] == "camera" and rest[2] == "image":
        return KeyInfo(fleet, "camera_image", rest[1])
    if len(rest) == 3 and rest[0] == "probe" and rest[2] in ("ping", "pong"):
        return KeyInfo(fleet, f"probe_{rest[2]}", rest[1])
    if len(rest) == 3 and rest[0] == "alive" and rest[1] in ROLES:
        return KeyInfo(fleet, "alive", rest[2], rest[1])
    if len(rest) == 2 and rest[0] == "operator" and rest[1] in OPERATOR_TOPICS:
        return KeyInfo(fleet, rest[1])
    if len(rest) == 4 and rest[0] == "service" and rest[1] in ROLES and rest[3] == "telemetry":
        return KeyInfo(fleet, "service_telemetry", rest[2], rest[1])
    return None


@functools.lru_cache(maxsize=8192)
def intersects(key_expr_a: str, key_expr_b: str) -> bool:
    """Whether two key expressions (with ``*`` and ``**`` chunks) match a common key.

    The in-memory bus routes every message with this, so answers are cached (a fleet has
    few keys); it agrees with ``zenoh.KeyExpr.intersects`` for the chunk wildcards (``$*``
    inside a chunk is not supported here).
    """
    return _intersect(tuple(key_expr_a.split("/")), tuple(key_expr_b.split("/")))


def _intersect(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    # Classic two-pattern matching: '**' matches zero or more chunks, '*' exactly one.
    if not a or not b:
        rest = a or b
        return all(c == "**" for c in rest)
    if a[0] == "**":
        return _intersect(a[1:], b) or _intersect(a, b[1:])
    if b[0] == "**":
        return _intersect(a, b[1:]) or _intersect(a[1:], b)
    if a[0] == "*" or b[0] == "*" or a[0] == b[0]:
        return _intersect(a[1:], b[1:])
    return False
