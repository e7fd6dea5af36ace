"""The versioned binary wire format of every message in :mod:`contract.messages`.

docs/keyspace.md is the authority on the layout; this module implements it. In short, a
message is an 80-byte header followed by a payload::

    offset size  field
       0    4   magic b"PLQN"
       4    1   format version (1)
       5    1   message type (MsgType)
       6    2   flags, u16, 0
       8   32   fleet name, ASCII, NUL-padded
      40    4   robot index, i32 (-1: not a robot's message)
      44    4   iteration, i32 (IDMPC round; 0 otherwise)
      48    8   step k, i64 (>= 0)
      56    8   sequence number, u64 (per publisher and key)
      64    8   send time [s], f64 (publisher's clock, UNIX epoch)
      72    4   payload length in bytes, u32
      76    4   CRC-32 (zlib / ISO-HDLC) of bytes 0..75 followed by the payload

    payload = counts (u32 each, zero-padded to a multiple of 8 bytes) + float64 data

All integers and floats are little-endian. Arrays are row-major float64; booleans are 0.0 or
1.0, integers are whole float64 values. The decoder (:class:`Decoder`) never raises: it returns
an :class:`Envelope` or a :class:`Rejected` with a :class:`Reason`, and it accepts only
canonical messages (re-encoding an accepted message reproduces its bytes exactly).
"""

from __future__ import annotations

import math
import re
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING

import numpy as np

from contract.messages import (
    TELEMETRY_REASONS,
    Bumper,
    CameraImage,
    Command,
    CommandMode,
    ImageEncoding,
    Iterate,
    Map,
    Message,
    Mission,
    Mode,
    Odometry,
    Path,
    Plan,
    PlateTruth,
    PoseFrame,
    Probe,
    Reference,
    RunState,
    Scan,
    Telemetry,
)

if TYPE_CHECKING:
    from contract.config.fleet import FleetConfig

MAGIC = b"PLQN"
VERSION = 2  # 2: Telemetry carries the rejected inputs by reason (F = 27)
HEADER = struct.Struct("<4sBBH32siiqQdII")
HEADER_SIZE = HEADER.size  # 80
_CRC_AT = HEADER_SIZE - 4
_FLEET_RE = re.compile(rb"^[A-Za-z0-9_-]{1,32}$")
_F64 = np.dtype("<f8")
_U32 = np.dtype("<u4")
_BIT_ONE = np.float64(1.0).view(np.uint64)

# Upper bounds on variable counts, so a hostile length never allocates much.
MAX_SCAN_RAYS = 65_536
MAX_PATH_POINTS = 100_000
MAX_POLYGONS = 10_000
MAX_POLYGON_VERTICES = 10_000
MAX_MAP_VERTICES = 1_000_000
MAX_PROBE_DATA = 1 << 20
MAX_IMAGE_BYTES = 64 << 20
MAX_IMAGE_SIDE = 16_384
_I32_MAX = 2**31 - 1
_INT_F64_MAX = 2.0**53

TELEMETRY_FLOATS = ("solve_time_s", "wait_time_s", "step_latency_s", "cpu_time_s")
TELEMETRY_INTS = (
    "solver_iterations",
    "solver_status",
    "deadline_misses",
    "candidates_used",
    "dropped_messages",
    "stale_poses",
    "neighbours_missing",
    "rss_bytes",
)
TELEMETRY_SIGNED = frozenset({"solver_status"})  # PIQP statuses are negative on failure
TELEMETRY_BOOLS = ("stopped",)
TELEMETRY_FIELDS = TELEMETRY_FLOATS + TELEMETRY_INTS + TELEMETRY_BOOLS
# Then the service's dropped inputs by reason, cumulative: one whole number per Reason 1..14,
# in Reason order (Telemetry.rejected). New reasons need a new format version.
TELEMETRY_COUNT = len(TELEMETRY_FIELDS) + TELEMETRY_REASONS  # F = 27


class MsgType(IntEnum):
    POSE_FRAME = 1
    PLAN = 2
    ITERATE = 3
    COMMAND = 4
    SCAN = 5
    ODOMETRY = 6
    BUMPER = 7
    TELEMETRY = 8
    PATH = 9
    MAP = 10
    PLATE_TRUTH = 11
    PROBE = 12
    CAMERA_IMAGE = 13
    REFERENCE = 14
    # the operator's commands (issue 19): latched state, k = revision, robot = -1
    MISSION = 15
    MODE = 16


_TYPE_OF: dict[type, MsgType] = {
    PoseFrame: MsgType.POSE_FRAME,
    Plan: MsgType.PLAN,
    Iterate: MsgType.ITERATE,
    Command: MsgType.COMMAND,
    Scan: MsgType.SCAN,
    Odometry: MsgType.ODOMETRY,
    Bumper: MsgType.BUMPER,
    Telemetry: MsgType.TELEMETRY,
    Path: MsgType.PATH,
    Map: MsgType.MAP,
    PlateTruth: MsgType.PLATE_TRUTH,
    Probe: MsgType.PROBE,
    CameraImage: MsgType.CAMERA_IMAGE,
    Reference: MsgType.REFERENCE,
    Mission: MsgType.MISSION,
    Mode: MsgType.MODE,
}
# Hot: the control loop waits for these. Scans are hot too, so that on one link they keep their
# order with the pose frame that follows them (Zenoh keeps order within a priority).
HOT_TYPES = frozenset({MsgType.POSE_FRAME, MsgType.PLAN, MsgType.ITERATE, MsgType.COMMAND, MsgType.PROBE,
                       MsgType.REFERENCE, MsgType.SCAN, MsgType.MODE})


class Reason(IntEnum):
    """Why a message was rejected (telemetry counts them by reason)."""

    TOO_SHORT = 1  # fewer bytes than a header
    BAD_MAGIC = 2
    BAD_VERSION = 3
    LENGTH_MISMATCH = 4  # header's payload length differs from the bytes received
    CHECKSUM = 5
    UNKNOWN_TYPE = 6
    BAD_HEADER = 7  # flags, fleet field, robot, k, iteration or send time not allowed
    WRONG_FLEET = 8
    BAD_SIZE = 9  # counts inconsistent with the payload or with the fleet (N, H)
    NOT_FINITE = 10
    OUT_OF_RANGE = 11  # a value outside its documented range (bool, quality, mode, ...)
    INTERNAL = 12  # a decoder bug caught by the safety net; never expected
    # Receiver-side checks of decoded messages (contract.bus.Bus.reject), not decoder results:
    OUT_OF_WINDOW = 13  # step k too far from the receiver's own step, or a pose source's k jump
    #   that the next frame did not confirm (agent/inputs.py)
    NOT_SOURCE = 14  # sent by a robot that does not send this (a Reference not from the navigator)


@dataclass(frozen=True)
class Envelope:
    """An accepted message with its header fields."""

    type: MsgType
    fleet: str
    seq: int
    send_time_s: float
    msg: Message


@dataclass(frozen=True)
class Rejected:
    reason: Reason
    detail: str


class _Reject(Exception):
    def __init__(self, reason: Reason, detail: str) -> None:
        self.reason = reason
        self.detail = detail


# --- encoding -------------------------------------------------------------------------------


def _counts(*values: int) -> bytes:
    vals = list(values) + ([0] if len(values) % 2 else [])
    return np.asarray(vals, dtype=_U32).tobytes()


def _arr(value: object, shape: tuple[int, ...], name: str) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: values must be finite")
    return a


def _num(value: float, name: str) -> float:
    v = float(value)
    if not np.isfinite(v):
        raise ValueError(f"{name}: must be finite, got {v}")
    return v


def _floats(*parts: object) -> bytes:
    return np.concatenate([np.asarray(p, dtype=_F64).reshape(-1) for p in parts]).tobytes()


def _bools(value: object, shape: tuple[int, ...], name: str) -> np.ndarray:
    a = np.asarray(value)
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    return a.astype(bool).astype(float)


def _rows(a: object, name: str, cols: int) -> int:
    shape = np.shape(a)
    if len(shape) != 2 or shape[1] != cols:
        raise ValueError(f"{name}: expected shape (M, {cols}), got {shape}")
    return shape[0]


def _payload(msg: Message) -> tuple[MsgType, int, int, int, bytes]:
    """(type, robot, iteration, k, payload) of a message; ValueError for bad arrays."""
    if isinstance(msg, PoseFrame):
        n = np.shape(msg.positions)[0] if np.ndim(msg.positions) == 2 else -1
        if n < 1:
            raise ValueError(f"positions: expected shape (N, 2), got {np.shape(msg.positions)}")
        quality = _arr(msg.quality, (n,), "quality")
        if np.any((quality < 0.0) | (quality > 1.0)):
            raise ValueError("quality: values must be in [0, 1]")
        data = _floats(
            _num(msg.capture_time_s, "capture_time_s"),
            _arr(msg.positions, (n, 2), "positions"),
            _arr(msg.yaw, (n,), "yaw"),
            _arr(msg.velocities, (n, 2), "velocities"),
            quality,
            _bools(msg.seen, (n,), "seen"),
        )
        return MsgType.POSE_FRAME, -1, 0, msg.k, _counts(n) + data
    if isinstance(msg, Plan):
        h = np.shape(msg.inputs)[0] if np.ndim(msg.inputs) == 2 else -1
        if h < 1:
            raise ValueError(f"inputs: expected shape (H, 2), got {np.shape(msg.inputs)}")
        data = _floats(_arr(msg.states, (h + 1, 4), "states"), _arr(msg.inputs, (h, 2), "inputs"))
        return MsgType.PLAN, msg.robot, 0, msg.k, _counts(h) + data
    if isinstance(msg, Iterate):
        h = np.shape(msg.du)[0] if np.ndim(msg.du) == 2 else -1
        if h < 1:
            raise ValueError(f"du: expected shape (H, 2), got {np.shape(msg.du)}")
        data = _floats(_arr(msg.du, (h, 2), "du"), _arr(msg.v_prev, (2,), "v_prev"))
        return MsgType.ITERATE, msg.robot, msg.iteration, msg.k, _counts(h) + data
    if isinstance(msg, Command):
        mode = CommandMode(msg.mode)
        data = _floats(_arr(msg.force, (2,), "force"), _arr(msg.velocity, (2,), "velocity"))
        return MsgType.COMMAND, msg.robot, 0, msg.k, _counts(int(mode)) + data
    if isinstance(msg, Reference):
        h = np.shape(msg.scale)[0] - 1 if np.ndim(msg.scale) == 1 else -1
        if h < 1:
            raise ValueError(f"scale: expected shape (H+1,), got {np.shape(msg.scale)}")
        scale = _arr(msg.scale, (h + 1,), "scale")
        if np.any((scale <= 0.0) | (scale > 1.0)):
            raise ValueError("scale: values must be in (0, 1]")
        data = _floats(_arr(msg.com_m, (h + 1, 2), "com_m"), scale)
        return MsgType.REFERENCE, msg.robot, 0, msg.k, _counts(h) + data
    if isinstance(msg, Scan):
        m = np.shape(msg.ranges_m)[0] if np.ndim(msg.ranges_m) == 1 else -1
        if not 1 <= m <= MAX_SCAN_RAYS:
            raise ValueError(f"ranges_m: expected shape (M,), 1 <= M <= {MAX_SCAN_RAYS}")
        rmax = _num(msg.range_max_m, "range_max_m")
        ranges = _arr(msg.ranges_m, (m,), "ranges_m")
        if not rmax > 0.0 or np.any((ranges < 0.0) | (ranges > rmax)):
            raise ValueError("ranges_m: values must be in [0, range_max_m], range_max_m > 0")
        data = _floats(_num(msg.time_s, "time_s"), rmax, _arr(msg.angles_rad, (m,), "angles_rad"), ranges)
        return MsgType.SCAN, msg.robot, 0, msg.k, _counts(m) + data
    if isinstance(msg, Odometry):
        pose, twist = _arr(msg.pose, (3,), "pose"), _arr(msg.twist, (3,), "twist")
        data = _floats(_num(msg.time_s, "time_s"), pose, twist)
        return MsgType.ODOMETRY, msg.robot, 0, msg.k, data
    if isinstance(msg, Bumper):
        data = _floats(_num(msg.time_s, "time_s"), float(bool(msg.pressed)))
        return MsgType.BUMPER, msg.robot, 0, msg.k, data
    if isinstance(msg, Telemetry):
        values = [_num(getattr(msg, f), f) for f in TELEMETRY_FLOATS]
        for f in TELEMETRY_INTS:
            v = getattr(msg, f)
            low = -_INT_F64_MAX if f in TELEMETRY_SIGNED else 0
            if isinstance(v, bool) or int(v) != v or not low <= v < _INT_F64_MAX:
                raise ValueError(f"{f}: must be a whole number in [{low:.0f}, 2**53), got {v!r}")
            values.append(float(v))
        values += [float(bool(getattr(msg, f))) for f in TELEMETRY_BOOLS]
        rejected = tuple(msg.rejected)
        if len(rejected) > TELEMETRY_REASONS or any(
            isinstance(v, bool) or int(v) != v or not 0 <= v < _INT_F64_MAX for v in rejected
        ):
            raise ValueError(f"rejected: at most {TELEMETRY_REASONS} whole numbers >= 0, got {rejected!r}")
        values += [float(v) for v in rejected] + [0.0] * (TELEMETRY_REASONS - len(rejected))
        return MsgType.TELEMETRY, msg.robot, 0, msg.k, _counts(TELEMETRY_COUNT) + _floats(values)
    if isinstance(msg, Path):
        m = _rows(msg.waypoints_m, "waypoints_m", 2)
        if not 1 <= m <= MAX_PATH_POINTS:
            raise ValueError(f"waypoints_m: need 1..{MAX_PATH_POINTS} points, got {m}")
        data = _floats(_arr(msg.waypoints_m, (m, 2), "waypoints_m"))
        return MsgType.PATH, msg.robot, 0, msg.k, _counts(m) + data
    if isinstance(msg, Map):
        polys = [np.asarray(p, dtype=float) for p in msg.polygons]
        sizes = [_rows(p, f"polygons[{j}]", 2) for j, p in enumerate(polys)]
        if len(polys) > MAX_POLYGONS or sum(sizes) > MAX_MAP_VERTICES:
            raise ValueError(f"polygons: at most {MAX_POLYGONS} polygons, {MAX_MAP_VERTICES} vertices")
        for j, v in enumerate(sizes):
            if not 1 <= v <= MAX_POLYGON_VERTICES:
                raise ValueError(f"polygons[{j}]: need 1..{MAX_POLYGON_VERTICES} vertices, got {v}")
            _arr(polys[j], (v, 2), f"polygons[{j}]")
        data = _floats(*polys) if polys else b""
        return MsgType.MAP, msg.robot, 0, msg.k, _counts(len(polys), *sizes) + data
    if isinstance(msg, PlateTruth):
        n = np.shape(msg.normal_force_n)[0] if np.ndim(msg.normal_force_n) == 1 else -1
        if n < 1:
            raise ValueError(f"normal_force_n: expected shape (N,), got {np.shape(msg.normal_force_n)}")
        normal = _arr(msg.normal_force_n, (n,), "normal_force_n")
        if np.any(normal < 0.0):
            raise ValueError("normal_force_n: values must be >= 0 (unilateral contact)")
        data = _floats(
            _num(msg.time_s, "time_s"),
            _arr(msg.pose, (6,), "pose"),
            _arr(msg.twist, (6,), "twist"),
            normal,
            _arr(msg.friction_force_n, (n, 2), "friction_force_n"),
            _bools(msg.in_contact, (n,), "in_contact"),
        )
        return MsgType.PLATE_TRUTH, -1, 0, msg.k, _counts(n) + data
    if isinstance(msg, Probe):
        m = np.shape(msg.data)[0] if np.ndim(msg.data) == 1 else -1
        if not 0 <= m <= MAX_PROBE_DATA:
            raise ValueError(f"data: expected shape (M,), M <= {MAX_PROBE_DATA}, got {np.shape(msg.data)}")
        data = _floats(
            _num(msg.origin_time_s, "origin_time_s"),
            _num(msg.echo_time_s, "echo_time_s"),
            _arr(msg.data, (m,), "data"),
        )
        return MsgType.PROBE, msg.origin, 0, msg.k, _counts(m, int(bool(msg.reply))) + data
    if isinstance(msg, CameraImage):
        enc = ImageEncoding(msg.encoding)
        raw = bytes(msg.data)
        _check_image(msg.width, msg.height, enc, len(raw), ValueError)
        counts = _counts(msg.width, msg.height, int(enc), len(raw))
        return MsgType.CAMERA_IMAGE, msg.camera, 0, msg.k, counts + _floats(
            _num(msg.capture_time_s, "capture_time_s")
        ) + raw
    # -- the operator's commands (issue 19): k carries the revision, robot is always -1 ----------
    if isinstance(msg, Mission):
        m = _rows(msg.waypoints_m, "waypoints_m", 2)
        if not 1 <= m <= MAX_PATH_POINTS:
            raise ValueError(f"waypoints_m: need 1..{MAX_PATH_POINTS} points, got {m}")
        data = _floats(_arr(msg.waypoints_m, (m, 2), "waypoints_m"))
        return MsgType.MISSION, -1, 0, int(msg.revision), _counts(m) + data
    if isinstance(msg, Mode):
        return MsgType.MODE, -1, 0, int(msg.revision), _counts(int(RunState(msg.state)))
    raise TypeError(f"not a palanquin message: {type(msg).__name__}")


def encode(msg: Message, *, fleet: str, seq: int, send_time_s: float) -> bytes:
    """The wire bytes of one message.

    Parameters
    ----------
    msg : Message
        Any message of :mod:`contract.messages`.
    fleet : str
        Fleet name (1-32 of ``A-Z a-z 0-9 _ -``).
    seq : int
        Sequence number, 0 <= seq < 2**64 (per publisher and key, +1 per message).
    send_time_s : float
        Publisher's clock at sending [s].

    Raises
    ------
    ValueError
        An array has the wrong shape, a value is not finite or outside its range, or a header
        field is not representable. Nothing invalid is ever put on the wire.
    """
    mtype, robot, iteration, k, payload = _payload(msg)
    name = fleet.encode("ascii", "replace")
    if not _FLEET_RE.match(name):
        raise ValueError(f"fleet: must be 1-32 letters, digits, '_' or '-', got {fleet!r}")
    if not -1 <= robot <= _I32_MAX:
        raise ValueError(f"robot: must be in [-1, 2**31), got {robot}")
    if not 0 <= iteration <= _I32_MAX:
        raise ValueError(f"iteration: must be in [0, 2**31), got {iteration}")
    if not 0 <= k < 2**63:
        raise ValueError(f"k: must be in [0, 2**63), got {k}")
    if not 0 <= seq < 2**64:
        raise ValueError(f"seq: must be in [0, 2**64), got {seq}")
    head = HEADER.pack(
        MAGIC, VERSION, int(mtype), 0, name, robot, iteration, k, seq, _num(send_time_s, "send_time_s"),
        len(payload), 0,
    )[:_CRC_AT]
    crc = zlib.crc32(payload, zlib.crc32(head))
    return head + struct.pack("<I", crc) + payload


# --- decoding -------------------------------------------------------------------------------


class _Payload:
    """Reads one payload: the counts block, then float64 data in order."""

    def __init__(self, buf: bytes, n_counts: int) -> None:
        self.buf = buf
        cb = 4 * (n_counts + n_counts % 2)
        if len(buf) < cb:
            raise _Reject(Reason.BAD_SIZE, f"payload of {len(buf)} bytes shorter than its counts")
        self.counts = [int(c) for c in np.frombuffer(buf, _U32, n_counts)]
        if n_counts % 2 and int.from_bytes(buf[cb - 4 : cb], "little") != 0:
            raise _Reject(Reason.BAD_HEADER, "counts padding is not zero")
        self.at = cb

    def expect_floats(self, n_floats: int, extra_bytes: int = 0) -> None:
        """Check the payload holds exactly n_floats float64 (+ extra bytes) and all are finite."""
        want = self.at + 8 * n_floats + extra_bytes
        if len(self.buf) != want:
            raise _Reject(Reason.BAD_SIZE, f"payload is {len(self.buf)} bytes, counts imply {want}")
        if not np.isfinite(np.frombuffer(self.buf, _F64, n_floats, self.at)).all():
            raise _Reject(Reason.NOT_FINITE, "a float64 value is NaN or infinite")

    def take(self, *shape: int) -> np.ndarray:
        size = math.prod(shape)
        a = np.frombuffer(self.buf, _F64, size, self.at)
        self.at += 8 * size
        return a.reshape(shape) if shape else a

    def scalar(self) -> float:
        return float(self.take()[0])

    def bools(self, n: int, name: str) -> np.ndarray:
        a = self.take(n)
        bits = a.view(np.uint64)
        if not np.all((bits == 0) | (bits == _BIT_ONE)):
            raise _Reject(Reason.OUT_OF_RANGE, f"{name}: booleans must be 0.0 or 1.0")
        return a == 1.0

    def whole(self, name: str, signed: bool = False) -> int:
        v = float(self.take()[0])
        low = -_INT_F64_MAX if signed else 0.0
        if not (low <= v < _INT_F64_MAX and v == np.floor(v)) or (v == 0.0 and np.signbit(v)):
            raise _Reject(Reason.OUT_OF_RANGE, f"{name}: must be a whole number in [{low:.0f}, 2**53)")
        return int(v)


@dataclass(frozen=True)
class _Header:
    mtype: MsgType
    fleet: str
    robot: int
    iteration: int
    k: int
    seq: int
    send_time_s: float


class Decoder:
    """Turns bytes into checked messages of one fleet; never raises.

    Parameters
    ----------
    fleet : str
        Fleet name; messages of other fleets are rejected (``Reason.WRONG_FLEET``).
    n_robots : int
        N: pose frames and plate truth must have N rows, robot indices must be < N.
    horizon : int
        H: plans and iterates must have this horizon.
    """

    def __init__(self, fleet: str, n_robots: int, horizon: int) -> None:
        if n_robots < 1 or horizon < 1:
            raise ValueError(f"n_robots and horizon must be >= 1, got {n_robots}, {horizon}")
        self.fleet = fleet
        self.n = n_robots
        self.h = horizon
        self._fleet_field = fleet.encode("ascii").ljust(32, b"\0")
        # The last few results by payload: in one process (the in-process runner) every
        # subscriber receives the same bytes object, decoded once. Decoding is a pure function
        # of the bytes and decoded arrays are read-only, so sharing a result is safe.
        self._memo: dict[bytes, Envelope | Rejected] = {}
        self._readers: dict[MsgType, Callable[[_Header, bytes], Message]] = {
            MsgType.POSE_FRAME: self._pose_frame,
            MsgType.PLAN: self._plan,
            MsgType.ITERATE: self._iterate,
            MsgType.COMMAND: self._command,
            MsgType.SCAN: self._scan,
            MsgType.ODOMETRY: self._odometry,
            MsgType.BUMPER: self._bumper,
            MsgType.TELEMETRY: self._telemetry,
            MsgType.PATH: self._path,
            MsgType.REFERENCE: self._reference,
            MsgType.MAP: self._map,
            MsgType.PLATE_TRUTH: self._plate_truth,
            MsgType.PROBE: self._probe,
            MsgType.CAMERA_IMAGE: self._camera_image,
            MsgType.MISSION: self._mission,
            MsgType.MODE: self._mode,
        }

    @classmethod
    def for_fleet(cls, fleet: FleetConfig) -> Decoder:
        """A decoder for a fleet file (its name, N and the controller's horizon H)."""
        return cls(fleet.name, fleet.n, fleet.controller.horizon)

    def decode(self, data: bytes | bytearray | memoryview) -> Envelope | Rejected:
        """The message in ``data``, or why it was rejected. Never raises."""
        memo = self._memo
        if type(data) is bytes:
            hit = memo.get(data)
            if hit is not None:
                return hit
        try:
            buf = bytes(data)
            hdr = self._header(buf)
            msg = self._readers[hdr.mtype](hdr, buf[HEADER_SIZE:])
            out: Envelope | Rejected = Envelope(hdr.mtype, hdr.fleet, hdr.seq, hdr.send_time_s, msg)
        except _Reject as rej:
            out = Rejected(rej.reason, rej.detail)
        except Exception as exc:  # a decoder bug must not reach a service loop either
            out = Rejected(Reason.INTERNAL, f"{type(exc).__name__}: {exc}")
        if type(data) is bytes:
            if len(memo) >= 64:
                memo.clear()
            memo[data] = out
        return out

    # -- header ----------------------------------------------------------------------------
    def _header(self, buf: bytes) -> _Header:
        if len(buf) < HEADER_SIZE:
            raise _Reject(Reason.TOO_SHORT, f"{len(buf)} bytes, a header needs {HEADER_SIZE}")
        (magic, version, mtype, flags, fleet, robot, iteration, k, seq, t_s, plen, crc) = HEADER.unpack_from(
            buf
        )
        if magic != MAGIC:
            raise _Reject(Reason.BAD_MAGIC, f"magic {magic!r}")
        if version != VERSION:
            raise _Reject(Reason.BAD_VERSION, f"format version {version}, this decoder reads {VERSION}")
        if plen != len(buf) - HEADER_SIZE:
            got = len(buf) - HEADER_SIZE
            raise _Reject(Reason.LENGTH_MISMATCH, f"header says {plen} payload bytes, got {got}")
        if zlib.crc32(buf[HEADER_SIZE:], zlib.crc32(buf[:_CRC_AT])) != crc:
            raise _Reject(Reason.CHECKSUM, "CRC-32 mismatch")
        if mtype not in self._readers:
            raise _Reject(Reason.UNKNOWN_TYPE, f"message type {mtype}")
        if flags != 0:
            raise _Reject(Reason.BAD_HEADER, f"flags {flags:#x}, must be 0")
        name = fleet.rstrip(b"\0")
        if not _FLEET_RE.match(name) or fleet != name.ljust(32, b"\0"):
            raise _Reject(Reason.BAD_HEADER, "fleet field is not a NUL-padded fleet name")
        if fleet != self._fleet_field:
            raise _Reject(Reason.WRONG_FLEET, f"fleet {name.decode()!r}, expected {self.fleet!r}")
        if k < 0 or iteration < 0 or robot < -1 or not np.isfinite(t_s):
            raise _Reject(Reason.BAD_HEADER, "negative k or iteration, robot < -1 or non-finite send time")
        mt = MsgType(mtype)
        if iteration != 0 and mt != MsgType.ITERATE:
            raise _Reject(Reason.BAD_HEADER, f"iteration {iteration} on a {mt.name} message")
        return _Header(mt, name.decode(), robot, iteration, k, seq, t_s)

    def _robot(self, hdr: _Header, *, optional: bool = False) -> int:
        if optional and hdr.robot == -1:
            return -1
        if not 0 <= hdr.robot < self.n:
            raise _Reject(Reason.BAD_HEADER, f"robot {hdr.robot} not in [0, {self.n})")
        return hdr.robot

    def _no_robot(self, hdr: _Header) -> None:
        if hdr.robot != -1:
            raise _Reject(Reason.BAD_HEADER, f"robot must be -1 on a {hdr.mtype.name}, got {hdr.robot}")

    def _fleet_count(self, got: int, want: int, what: str) -> None:
        if got != want:
            raise _Reject(Reason.BAD_SIZE, f"{what} is {got}, the fleet has {want}")

    # -- payloads: one reader per message type, in MsgType order ----------------------------
    def _pose_frame(self, hdr: _Header, buf: bytes) -> PoseFrame:
        self._no_robot(hdr)
        p = _Payload(buf, 1)
        (n,) = p.counts
        self._fleet_count(n, self.n, "N")
        p.expect_floats(1 + 7 * n)
        t, pos, yaw, vel, quality = p.scalar(), p.take(n, 2), p.take(n), p.take(n, 2), p.take(n)
        if np.any((quality < 0.0) | (quality > 1.0)):
            raise _Reject(Reason.OUT_OF_RANGE, "quality outside [0, 1]")
        return PoseFrame(hdr.k, t, pos, yaw, vel, quality, p.bools(n, "seen"))

    def _plan(self, hdr: _Header, buf: bytes) -> Plan:
        robot = self._robot(hdr)
        p = _Payload(buf, 1)
        (h,) = p.counts
        self._fleet_count(h, self.h, "H")
        p.expect_floats(4 * (h + 1) + 2 * h)
        return Plan(robot, hdr.k, p.take(h + 1, 4), p.take(h, 2))

    def _iterate(self, hdr: _Header, buf: bytes) -> Iterate:
        robot = self._robot(hdr)
        p = _Payload(buf, 1)
        (h,) = p.counts
        self._fleet_count(h, self.h, "H")
        p.expect_floats(2 * h + 2)
        return Iterate(robot, hdr.k, hdr.iteration, p.take(h, 2), p.take(2))

    def _reference(self, hdr: _Header, buf: bytes) -> Reference:
        robot = self._robot(hdr)
        p = _Payload(buf, 1)
        (h,) = p.counts
        self._fleet_count(h, self.h, "H")
        p.expect_floats(3 * (h + 1))
        com, scale = p.take(h + 1, 2), p.take(h + 1)
        if np.any((scale <= 0.0) | (scale > 1.0)):
            raise _Reject(Reason.OUT_OF_RANGE, "scale outside (0, 1]")
        return Reference(robot, hdr.k, com, scale)

    def _command(self, hdr: _Header, buf: bytes) -> Command:
        robot = self._robot(hdr)
        p = _Payload(buf, 1)
        (mode,) = p.counts
        if mode not in CommandMode._value2member_map_:
            raise _Reject(Reason.OUT_OF_RANGE, f"command mode {mode}")
        p.expect_floats(4)
        return Command(robot, hdr.k, CommandMode(mode), p.take(2), p.take(2))

    def _scan(self, hdr: _Header, buf: bytes) -> Scan:
        robot = self._robot(hdr)
        p = _Payload(buf, 1)
        (m,) = p.counts
        if not 1 <= m <= MAX_SCAN_RAYS:
            raise _Reject(Reason.BAD_SIZE, f"scan of {m} rays, allowed 1..{MAX_SCAN_RAYS}")
        p.expect_floats(2 + 2 * m)
        t, rmax, angles, ranges = p.scalar(), p.scalar(), p.take(m), p.take(m)
        if not rmax > 0.0 or np.any((ranges < 0.0) | (ranges > rmax)):
            raise _Reject(Reason.OUT_OF_RANGE, "ranges outside [0, range_max_m] or range_max_m <= 0")
        return Scan(robot, hdr.k, t, rmax, angles, ranges)

    def _odometry(self, hdr: _Header, buf: bytes) -> Odometry:
        robot = self._robot(hdr)
        p = _Payload(buf, 0)
        p.expect_floats(7)
        return Odometry(robot, hdr.k, p.scalar(), p.take(3), p.take(3))

    def _bumper(self, hdr: _Header, buf: bytes) -> Bumper:
        robot = self._robot(hdr)
        p = _Payload(buf, 0)
        p.expect_floats(2)
        t = p.scalar()
        return Bumper(robot, hdr.k, t, bool(p.bools(1, "pressed")[0]))

    def _telemetry(self, hdr: _Header, buf: bytes) -> Telemetry:
        robot = self._robot(hdr, optional=True)
        p = _Payload(buf, 1)
        (f,) = p.counts
        if f != TELEMETRY_COUNT:
            raise _Reject(Reason.BAD_SIZE, f"telemetry of {f} fields, format has {TELEMETRY_COUNT}")
        p.expect_floats(f)
        values: dict[str, object] = {name: p.scalar() for name in TELEMETRY_FLOATS}
        values.update({name: p.whole(name, name in TELEMETRY_SIGNED) for name in TELEMETRY_INTS})
        values.update({name: bool(p.bools(1, name)[0]) for name in TELEMETRY_BOOLS})
        values["rejected"] = tuple(p.whole("rejected") for _ in range(TELEMETRY_REASONS))
        return Telemetry(robot, hdr.k, **values)  # type: ignore[arg-type]

    def _path(self, hdr: _Header, buf: bytes) -> Path:
        robot = self._robot(hdr, optional=True)
        p = _Payload(buf, 1)
        (m,) = p.counts
        if not 1 <= m <= MAX_PATH_POINTS:
            raise _Reject(Reason.BAD_SIZE, f"path of {m} points, allowed 1..{MAX_PATH_POINTS}")
        p.expect_floats(2 * m)
        return Path(robot, hdr.k, p.take(m, 2))

    def _map(self, hdr: _Header, buf: bytes) -> Map:
        robot = self._robot(hdr, optional=True)
        if len(buf) < 4:
            raise _Reject(Reason.BAD_SIZE, "map payload has no polygon count")
        n_poly = int.from_bytes(buf[:4], "little")
        if n_poly > MAX_POLYGONS:
            raise _Reject(Reason.BAD_SIZE, f"{n_poly} polygons, allowed {MAX_POLYGONS}")
        p = _Payload(buf, 1 + n_poly)
        sizes = p.counts[1:]
        if any(not 1 <= v <= MAX_POLYGON_VERTICES for v in sizes) or sum(sizes) > MAX_MAP_VERTICES:
            raise _Reject(Reason.BAD_SIZE, "a polygon's vertex count is out of range")
        p.expect_floats(2 * sum(sizes))
        return Map(robot, hdr.k, tuple(p.take(v, 2) for v in sizes))

    def _plate_truth(self, hdr: _Header, buf: bytes) -> PlateTruth:
        self._no_robot(hdr)
        p = _Payload(buf, 1)
        (n,) = p.counts
        self._fleet_count(n, self.n, "N")
        p.expect_floats(13 + 4 * n)
        t, pose, twist, normal, friction = p.scalar(), p.take(6), p.take(6), p.take(n), p.take(n, 2)
        if np.any(normal < 0.0):
            raise _Reject(Reason.OUT_OF_RANGE, "negative normal force")
        return PlateTruth(hdr.k, t, pose, twist, normal, friction, p.bools(n, "in_contact"))

    def _probe(self, hdr: _Header, buf: bytes) -> Probe:
        p = _Payload(buf, 2)
        m, reply = p.counts
        if m > MAX_PROBE_DATA:
            raise _Reject(Reason.BAD_SIZE, f"probe of {m} values, allowed {MAX_PROBE_DATA}")
        if reply not in (0, 1):
            raise _Reject(Reason.OUT_OF_RANGE, f"probe reply flag {reply}")
        p.expect_floats(2 + m)
        return Probe(hdr.robot, hdr.k, p.scalar(), p.scalar(), bool(reply), p.take(m))

    def _camera_image(self, hdr: _Header, buf: bytes) -> CameraImage:
        if hdr.robot < 0:
            raise _Reject(Reason.BAD_HEADER, f"camera index {hdr.robot}")
        p = _Payload(buf, 4)
        w, h, enc, nbytes = p.counts
        _check_image(w, h, enc, nbytes, None)
        p.expect_floats(1, nbytes)
        t = p.scalar()
        return CameraImage(hdr.robot, hdr.k, t, w, h, ImageEncoding(enc), buf[p.at :])

    # -- the operator's commands (issue 19) ------------------------------------------------------
    def _mission(self, hdr: _Header, buf: bytes) -> Mission:
        self._no_robot(hdr)
        p = _Payload(buf, 1)
        (m,) = p.counts
        if not 1 <= m <= MAX_PATH_POINTS:
            raise _Reject(Reason.BAD_SIZE, f"mission of {m} waypoints, allowed 1..{MAX_PATH_POINTS}")
        p.expect_floats(2 * m)
        return Mission(hdr.k, p.take(m, 2))

    def _mode(self, hdr: _Header, buf: bytes) -> Mode:
        self._no_robot(hdr)
        p = _Payload(buf, 1)
        (state,) = p.counts
        if state not in RunState._value2member_map_:
            raise _Reject(Reason.OUT_OF_RANGE, f"run state {state}")
        p.expect_floats(0)
        return Mode(hdr.k, RunState(state))


def _check_image(w: int, h: int, enc: int, nbytes: int, exc: type[ValueError] | None) -> None:
    """Image counts: 1..16384 per side, a known encoding, raw sizes exact, at most 64 MiB."""
    channels = {ImageEncoding.JPEG: 0, ImageEncoding.GRAY8: 1, ImageEncoding.BGR8: 3}.get(enc)  # type: ignore[call-overload]
    problem = ""
    if channels is None:
        problem = f"image encoding {enc}"
    elif not (1 <= w <= MAX_IMAGE_SIDE and 1 <= h <= MAX_IMAGE_SIDE):
        problem = f"image size {w}x{h}"
    elif not 1 <= nbytes <= MAX_IMAGE_BYTES or (channels and nbytes != w * h * channels):
        problem = f"image of {nbytes} bytes for {w}x{h} {ImageEncoding(enc).name}"
    if problem:
        if exc is not None:
            raise exc(problem)
        raise _Reject(Reason.OUT_OF_RANGE if channels is None else Reason.BAD_SIZE, problem)


def message_type(msg: Message) -> MsgType:
    """The wire type of a message object."""
    return _TYPE_OF[type(msg)]
