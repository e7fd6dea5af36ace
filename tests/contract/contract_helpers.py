"""Shared pieces of the contract tests: hypothesis strategies of valid messages, exact
comparison, free loopback ports and an independent decoder written from docs/keyspace.md."""

from __future__ import annotations

import dataclasses
import socket
import struct
import zlib

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from contract.messages import (
    Bumper,
    CameraImage,
    Command,
    CommandMode,
    ImageEncoding,
    Iterate,
    Map,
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

FLEET = "five"
N = 5
H = 20

_FINITE = st.floats(allow_nan=False, allow_infinity=False, width=64)
_UNIT = st.floats(0.0, 1.0)
_K = st.integers(0, 2**63 - 1)


def arrays(shape: tuple[int, ...], elements: st.SearchStrategy = _FINITE) -> st.SearchStrategy:
    return hnp.arrays(np.float64, shape, elements=elements)


def bools(n: int) -> st.SearchStrategy:
    return hnp.arrays(np.bool_, (n,))


def robot_index() -> st.SearchStrategy:
    return st.integers(0, N - 1)


@st.composite
def pose_frames(draw: st.DrawFn) -> PoseFrame:
    return PoseFrame(
        draw(_K),
        draw(_FINITE),
        draw(arrays((N, 2))),
        draw(arrays((N,))),
        draw(arrays((N, 2))),
        draw(arrays((N,), _UNIT)),
        draw(bools(N)),
    )


@st.composite
def plans(draw: st.DrawFn) -> Plan:
    return Plan(draw(robot_index()), draw(_K), draw(arrays((H + 1, 4))), draw(arrays((H, 2))))


@st.composite
def iterates(draw: st.DrawFn) -> Iterate:
    return Iterate(
        draw(robot_index()),
        draw(_K),
        draw(st.integers(0, 2**31 - 1)),
        draw(arrays((H, 2))),
        draw(arrays((2,))),
    )


@st.composite
def commands(draw: st.DrawFn) -> Command:
    return Command(
        draw(robot_index()),
        draw(_K),
        draw(st.sampled_from(CommandMode)),
        draw(arrays((2,))),
        draw(arrays((2,))),
    )


@st.composite
def scans(draw: st.DrawFn) -> Scan:
    m = draw(st.integers(1, 12))
    rmax = draw(st.floats(1e-3, 100.0))
    ranges = draw(arrays((m,), st.floats(0.0, rmax)))
    return Scan(draw(robot_index()), draw(_K), draw(_FINITE), rmax, draw(arrays((m,))), ranges)


@st.composite
def odometries(draw: st.DrawFn) -> Odometry:
    return Odometry(draw(robot_index()), draw(_K), draw(_FINITE), draw(arrays((3,))), draw(arrays((3,))))


@st.composite
def bumpers(draw: st.DrawFn) -> Bumper:
    return Bumper(draw(robot_index()), draw(_K), draw(_FINITE), draw(st.booleans()))


@st.composite
def telemetries(draw: st.DrawFn) -> Telemetry:
    whole = st.integers(0, 2**53 - 1)
    return Telemetry(
        draw(st.integers(-1, N - 1)),
        draw(_K),
        solve_time_s=draw(_FINITE),
        wait_time_s=draw(_FINITE),
        step_latency_s=draw(_FINITE),
        cpu_time_s=draw(_FINITE),
        solver_iterations=draw(whole),
        solver_status=draw(st.integers(-(2**53) + 1, 2**53 - 1)),
        deadline_misses=draw(whole),
        candidates_used=draw(whole),
        dropped_messages=draw(whole),
        stale_poses=draw(whole),
        neighbours_missing=draw(whole),
        rss_bytes=draw(whole),
        stopped=draw(st.booleans()),
        rejected=tuple(draw(st.lists(whole, max_size=14))),
    )


@st.composite
def paths(draw: st.DrawFn) -> Path:
    return Path(draw(st.integers(-1, N - 1)), draw(_K), draw(arrays((draw(st.integers(1, 10)), 2))))


@st.composite
def maps(draw: st.DrawFn) -> Map:
    sizes = draw(st.lists(st.integers(1, 6), max_size=4))
    return Map(draw(st.integers(-1, N - 1)), draw(_K), tuple(draw(arrays((v, 2))) for v in sizes))


@st.composite
def plate_truths(draw: st.DrawFn) -> PlateTruth:
    return PlateTruth(
        draw(_K),
        draw(_FINITE),
        draw(arrays((6,))),
        draw(arrays((6,))),
        draw(arrays((N,), st.floats(0.0, 1e6))),
        draw(arrays((N, 2))),
        draw(bools(N)),
    )


@st.composite
def probes(draw: st.DrawFn) -> Probe:
    return Probe(
        draw(st.integers(-1, 2**31 - 1)),
        draw(_K),
        draw(_FINITE),
        draw(_FINITE),
        draw(st.booleans()),
        draw(arrays((draw(st.integers(0, 8)),))),
    )


@st.composite
def camera_images(draw: st.DrawFn) -> CameraImage:
    enc = draw(st.sampled_from(ImageEncoding))
    w, h = draw(st.integers(1, 6)), draw(st.integers(1, 6))
    size = {
        ImageEncoding.JPEG: draw(st.integers(1, 40)),
        ImageEncoding.GRAY8: w * h,
        ImageEncoding.BGR8: 3 * w * h,
    }
    data = draw(st.binary(min_size=size[enc], max_size=size[enc]))
    return CameraImage(draw(st.integers(0, 7)), draw(_K), draw(_FINITE), w, h, enc, data)


@st.composite
def references(draw: st.DrawFn) -> Reference:
    scale = draw(arrays((H + 1,), st.floats(1e-3, 1.0)))
    return Reference(draw(st.integers(0, N - 1)), draw(_K), draw(arrays((H + 1, 2))), scale)


@st.composite
def missions(draw: st.DrawFn) -> Mission:
    return Mission(draw(_K), draw(arrays((draw(st.integers(1, 10)), 2))))


@st.composite
def modes(draw: st.DrawFn) -> Mode:
    return Mode(draw(_K), draw(st.sampled_from(RunState)))


ALL_MESSAGES = st.one_of(
    pose_frames(),
    plans(),
    iterates(),
    commands(),
    scans(),
    odometries(),
    bumpers(),
    telemetries(),
    paths(),
    maps(),
    plate_truths(),
    probes(),
    camera_images(),
    references(),
    missions(),
    modes(),
)
HEADERS = st.fixed_dictionaries({"seq": st.integers(0, 2**64 - 1), "send_time_s": _FINITE})


def same(a: object, b: object) -> bool:
    """Exact equality of two messages, arrays compared element by element."""
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):  # type: ignore[arg-type]
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, tuple):
            if len(x) != len(y) or not all(np.array_equal(p, q) for p, q in zip(x, y, strict=True)):
                return False
        elif isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if np.shape(x) != np.shape(y) or not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def reseal(data: bytes) -> bytes:
    """Fix the payload length and CRC-32 of (mutated) message bytes, per docs/keyspace.md."""
    data = bytearray(data)
    data[72:76] = struct.pack("<I", len(data) - 80)
    data[76:80] = struct.pack("<I", zlib.crc32(bytes(data[80:]), zlib.crc32(bytes(data[:76]))))
    return bytes(data)


# --- an independent reader, written from docs/keyspace.md alone -----------------------------

DOC_HEADER = struct.Struct("<4sBBH32siiqQdII")


def doc_decode(data: bytes) -> dict:
    """Header fields and, for plans and commands, the arrays: what an outside client would do."""
    magic, ver, mtype, flags, fleet, robot, it, k, seq, t_s, plen, crc = DOC_HEADER.unpack_from(data)
    assert magic == b"PLQN" and ver == 2 and flags == 0 and plen == len(data) - 80
    assert crc == zlib.crc32(data[:76] + data[80:])
    out = {
        "type": mtype,
        "fleet": fleet.rstrip(b"\0").decode(),
        "robot": robot,
        "iteration": it,
        "k": k,
        "seq": seq,
        "send_time_s": t_s,
    }
    payload = data[80:]
    if mtype == 2:  # Plan: u32 H, u32 0, states (H+1)x4, inputs Hx2
        h = struct.unpack_from("<I", payload)[0]
        vals = struct.unpack_from(f"<{4 * (h + 1) + 2 * h}d", payload, 8)
        out["states"] = np.array(vals[: 4 * (h + 1)]).reshape(h + 1, 4)
        out["inputs"] = np.array(vals[4 * (h + 1) :]).reshape(h, 2)
    elif mtype == 4:  # Command: u32 mode, u32 0, force 2, velocity 2
        out["mode"] = struct.unpack_from("<I", payload)[0]
        vals = struct.unpack_from("<4d", payload, 8)
        out["force"], out["velocity"] = np.array(vals[:2]), np.array(vals[2:])
    return out
