"""Fuzzing the decoder: it never raises, and whatever it accepts is a valid message.

"Valid" is checked independently of the decoder: the encoder (which refuses non-finite
values, bad shapes and out-of-range fields) must reproduce the exact bytes, and every array
must have the fleet's sizes.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from contract_helpers import ALL_MESSAGES, FLEET, HEADERS, H, N, reseal
from hypothesis import given, settings
from hypothesis import strategies as st

from contract.messages import Iterate, Plan, PlateTruth, PoseFrame, Telemetry
from contract.wire import (
    HEADER_SIZE,
    MAGIC,
    TELEMETRY_COUNT,
    VERSION,
    Decoder,
    Envelope,
    Reason,
    Rejected,
    encode,
)

DECODER = Decoder(FLEET, N, H)
FUZZ = settings(max_examples=400, deadline=None)


def assert_valid_or_rejected(data: bytes) -> Envelope | Rejected:
    got = DECODER.decode(data)  # must not raise
    assert isinstance(got, (Envelope, Rejected))
    if isinstance(got, Rejected):
        assert got.reason != Reason.INTERNAL, got.detail
        return got
    # Accepted: canonical bytes, so the encoder's own validation passed on it too.
    assert encode(got.msg, fleet=got.fleet, seq=got.seq, send_time_s=got.send_time_s) == bytes(data)
    msg = got.msg
    if isinstance(msg, PoseFrame):
        assert msg.positions.shape == (N, 2) and msg.seen.shape == (N,)
    if isinstance(msg, PlateTruth):
        assert msg.friction_force_n.shape == (N, 2)
    if isinstance(msg, Plan):
        assert msg.states.shape == (H + 1, 4) and 0 <= msg.robot < N
    if isinstance(msg, Iterate):
        assert msg.du.shape == (H, 2) and 0 <= msg.robot < N
    return got


@FUZZ
@given(st.binary(max_size=400))
def test_random_bytes_are_rejected_without_raising(data: bytes) -> None:
    assert isinstance(assert_valid_or_rejected(data), Rejected)


_MTYPES = st.one_of(st.integers(1, 16), st.integers(0, 255))
_ROBOTS = st.one_of(st.integers(-1, N), st.integers(-(2**31), 2**31 - 1))
_SIZES = st.sampled_from([0, 1, 2, 3, N, H, 13, TELEMETRY_COUNT])
_COUNTS = st.lists(st.one_of(_SIZES, st.integers(0, 2**32 - 1)), max_size=4)


@FUZZ
@given(_MTYPES, _ROBOTS, _COUNTS, st.binary(max_size=300))
def test_random_payloads_behind_a_sealed_header_never_raise(mtype, robot, counts, tail) -> None:
    head = struct.pack("<4sBBH32siiqQdII", MAGIC, VERSION, mtype, 0, FLEET.encode(), robot, 0, 3, 0, 0.0,
                       0, 0)
    payload = struct.pack(f"<{len(counts)}I", *counts) + tail
    assert_valid_or_rejected(reseal(head + payload))


@FUZZ
@given(ALL_MESSAGES, HEADERS, st.data())
def test_truncated_messages_are_rejected(msg, hdr, data) -> None:
    wire = encode(msg, fleet=FLEET, **hdr)
    cut = data.draw(st.integers(0, len(wire) - 1))
    got = assert_valid_or_rejected(wire[:cut])
    assert isinstance(got, Rejected)
    assert got.reason in (Reason.TOO_SHORT, Reason.LENGTH_MISMATCH)


@FUZZ
@given(ALL_MESSAGES, HEADERS, st.data())
def test_one_to_three_flipped_bits_are_always_detected(msg, hdr, data) -> None:
    # CRC-32 has Hamming distance >= 4 for messages under 11 kB: every flip of 1-3 bits shows.
    wire = bytearray(encode(msg, fleet=FLEET, **hdr))
    bits = data.draw(st.sets(st.integers(0, 8 * len(wire) - 1), min_size=1, max_size=3))
    for b in bits:
        wire[b // 8] ^= 1 << (b % 8)
    assert isinstance(assert_valid_or_rejected(bytes(wire)), Rejected)


@FUZZ
@given(ALL_MESSAGES, HEADERS, st.data())
def test_bit_flipped_messages_with_a_recomputed_checksum_are_valid_or_rejected(msg, hdr, data) -> None:
    # Past the checksum: flips anywhere (header, counts, values), then length and CRC fixed up.
    wire = bytearray(encode(msg, fleet=FLEET, **hdr))
    for b in data.draw(st.lists(st.integers(0, 8 * len(wire) - 1), min_size=1, max_size=4)):
        if not 72 * 8 <= b < 80 * 8:  # leave the length and CRC fields to reseal
            wire[b // 8] ^= 1 << (b % 8)
    assert_valid_or_rejected(reseal(bytes(wire)))


@FUZZ
@given(ALL_MESSAGES, HEADERS, st.data())
def test_payload_edits_with_a_recomputed_checksum_are_valid_or_rejected(msg, hdr, data) -> None:
    wire = encode(msg, fleet=FLEET, **hdr)
    payload = bytearray(wire[HEADER_SIZE:])
    edit = data.draw(st.sampled_from(["cut", "append", "count", "nan", "inf"]))
    if edit == "cut" and payload:
        del payload[data.draw(st.integers(0, len(payload) - 1)) :]
    elif edit == "append":
        payload += data.draw(st.binary(min_size=1, max_size=24))
    elif edit == "count" and len(payload) >= 4:
        at = 4 * data.draw(st.integers(0, min(len(payload) // 4, 4) - 1))
        payload[at : at + 4] = struct.pack("<I", data.draw(st.integers(0, 2**32 - 1)))
    elif edit in ("nan", "inf") and len(payload) >= 8:
        at = data.draw(st.integers(0, len(payload) // 8 - 1)) * 8
        payload[at : at + 8] = np.float64(np.nan if edit == "nan" else -np.inf).tobytes()
    assert_valid_or_rejected(reseal(wire[:HEADER_SIZE] + bytes(payload)))


def test_a_nan_in_a_plan_is_rejected_as_not_finite() -> None:
    wire = bytearray(
        encode(Plan(0, 1, np.zeros((H + 1, 4)), np.zeros((H, 2))), fleet=FLEET, seq=0, send_time_s=0)
    )
    wire[HEADER_SIZE + 8 + 8 * 17 : HEADER_SIZE + 8 + 8 * 18] = np.float64(np.nan).tobytes()
    got = DECODER.decode(reseal(bytes(wire)))
    assert isinstance(got, Rejected) and got.reason == Reason.NOT_FINITE


@pytest.mark.parametrize("version", [VERSION - 1, VERSION + 1])
def test_an_older_or_future_format_version_is_rejected_as_such(version: int) -> None:
    wire = bytearray(
        encode(Plan(0, 1, np.zeros((H + 1, 4)), np.zeros((H, 2))), fleet=FLEET, seq=0, send_time_s=0)
    )
    wire[4] = version
    got = DECODER.decode(reseal(bytes(wire)))
    assert isinstance(got, Rejected) and got.reason == Reason.BAD_VERSION


def test_a_version_1_telemetry_of_13_fields_is_rejected_by_its_size() -> None:
    # What a reader of version 1 sent: F = 13 (no rejected counts). Relabelled as version 2 it
    # still cannot pass for a version-2 Telemetry.
    wire = bytearray(encode(Telemetry(0, 1), fleet=FLEET, seq=0, send_time_s=0))
    wire[HEADER_SIZE : HEADER_SIZE + 4] = (13).to_bytes(4, "little")
    got = DECODER.decode(reseal(bytes(wire[: HEADER_SIZE + 8 + 8 * 13])))
    assert isinstance(got, Rejected) and got.reason == Reason.BAD_SIZE
