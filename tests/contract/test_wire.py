"""The wire format: round trips, the documented layout, and what the encoder refuses."""

from __future__ import annotations

import re
import struct
import zlib
from pathlib import Path as FsPath

import numpy as np
import pytest
from contract_helpers import ALL_MESSAGES, FLEET, HEADERS, H, N, doc_decode, same
from hypothesis import given, settings

from contract.messages import Command, CommandMode, Iterate, Map, Plan, PoseFrame, Telemetry
from contract.wire import HEADER_SIZE, Decoder, Envelope, MsgType, Reason, Rejected, encode, message_type

DECODER = Decoder(FLEET, N, H)
DOCS = FsPath(__file__).resolve().parents[2] / "docs" / "keyspace.md"


@settings(max_examples=300, deadline=None)
@given(msg=ALL_MESSAGES, hdr=HEADERS)
def test_every_message_survives_encode_then_decode_exactly(msg, hdr) -> None:
    data = encode(msg, fleet=FLEET, **hdr)
    got = DECODER.decode(data)
    assert isinstance(got, Envelope), got
    assert got.type == message_type(msg)
    assert (got.fleet, got.seq, got.send_time_s) == (FLEET, hdr["seq"], hdr["send_time_s"])
    assert same(got.msg, msg)
    # Canonical: re-encoding the decoded message gives the same bytes, bit for bit.
    assert encode(got.msg, fleet=FLEET, **hdr) == data


@settings(max_examples=100, deadline=None)
@given(msg=ALL_MESSAGES, hdr=HEADERS)
def test_header_fields_sit_where_the_documentation_says(msg, hdr) -> None:
    data = encode(msg, fleet=FLEET, **hdr)
    fields = doc_decode(data)
    assert fields["type"] == int(message_type(msg))
    assert (fields["fleet"], fields["seq"], fields["send_time_s"]) == (FLEET, hdr["seq"], hdr["send_time_s"])
    assert fields["k"] == msg.k
    assert fields["iteration"] == (msg.iteration if isinstance(msg, Iterate) else 0)
    if isinstance(msg, (Plan, Command)):
        assert fields["robot"] == msg.robot
    if isinstance(msg, Plan):
        assert np.array_equal(fields["states"], msg.states) and np.array_equal(fields["inputs"], msg.inputs)
    if isinstance(msg, Command):
        assert fields["mode"] == int(msg.mode)
        assert np.array_equal(fields["force"], msg.force) and np.array_equal(fields["velocity"], msg.velocity)


def _doc_example() -> tuple[str, bytes]:
    text = DOCS.read_text(encoding="utf-8")
    block = re.search(r"<!-- example-hex -->\s*```text\n(.*?)```", text, re.S)
    assert block, "docs/keyspace.md lost its example-hex block"
    lines = block.group(1).strip().splitlines()
    hexdigits = "".join(line.split("|")[0].split(":", 1)[1] for line in lines)
    return text, bytes.fromhex(hexdigits.replace(" ", ""))


def test_the_documented_hex_example_is_what_the_encoder_produces() -> None:
    _, documented = _doc_example()
    msg = Command(1, 42, CommandMode.VELOCITY, np.array([1.5, -2.0]), np.array([0.25, -0.125]))
    assert encode(msg, fleet="five", seq=7, send_time_s=1700000000.25) == documented
    got = DECODER.decode(documented)
    assert isinstance(got, Envelope) and same(got.msg, msg)


def test_the_documented_example_checks_by_hand() -> None:
    # The worked example in the docs, field by field with struct and zlib only.
    _, data = _doc_example()
    assert len(data) == HEADER_SIZE + 8 + 32
    assert data[:4] == b"PLQN" and data[4] == 2 and data[5] == int(MsgType.COMMAND)
    assert data[8:40] == b"five" + b"\0" * 28
    assert struct.unpack_from("<iiqQd", data, 40) == (1, 0, 42, 7, 1700000000.25)
    assert struct.unpack_from("<II", data, 72)[0] == 40
    assert struct.unpack_from("<I", data, 76)[0] == zlib.crc32(data[:76] + data[80:])
    assert struct.unpack_from("<II4d", data, 80) == (1, 0, 1.5, -2.0, 0.25, -0.125)


def _plan(h: int = H) -> Plan:
    return Plan(2, 3, np.zeros((h + 1, 4)), np.zeros((h, 2)))


@pytest.mark.parametrize(
    "msg, match",
    [
        (Plan(0, 0, np.zeros((H, 4)), np.zeros((H, 2))), "states"),
        (Plan(0, 0, np.zeros((H + 1, 4)), np.full((H, 2), np.nan)), "inputs"),
        (Iterate(0, 0, 1, np.zeros((H, 2)), np.zeros(3)), "v_prev"),
        (Command(0, 0, CommandMode.FORCE, np.zeros(2), np.array([np.inf, 0.0])), "velocity"),
        (
            PoseFrame(0, 0.0, np.zeros((N, 2)), np.zeros(N), np.zeros((N, 2)), np.full(N, 1.5), np.ones(N)),
            "quality",
        ),
        (Telemetry(0, 0, deadline_misses=-1), "deadline_misses"),
        (Telemetry(0, 0, solver_iterations=2.5), "solver_iterations"),  # type: ignore[arg-type]
        (Map(0, 0, (np.zeros((3, 3)),)), r"polygons\[0\]"),
    ],
)
def test_encoder_refuses_what_it_must_not_send(msg, match) -> None:
    with pytest.raises(ValueError, match=match):
        encode(msg, fleet=FLEET, seq=0, send_time_s=0.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"fleet": "five/x", "seq": 0, "send_time_s": 0.0}, "fleet"),
        ({"fleet": "", "seq": 0, "send_time_s": 0.0}, "fleet"),
        ({"fleet": FLEET, "seq": -1, "send_time_s": 0.0}, "seq"),
        ({"fleet": FLEET, "seq": 0, "send_time_s": float("nan")}, "send_time_s"),
    ],
)
def test_encoder_refuses_bad_header_fields(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        encode(_plan(), **kwargs)


def test_decoder_checks_array_sizes_against_the_fleet() -> None:
    data = encode(_plan(H + 1), fleet=FLEET, seq=0, send_time_s=0.0)
    got = DECODER.decode(data)
    assert isinstance(got, Rejected) and got.reason == Reason.BAD_SIZE
    assert isinstance(Decoder(FLEET, N, H + 1).decode(data), Envelope)
    pose = PoseFrame(
        0, 0.0, np.zeros((N + 1, 2)), np.zeros(N + 1), np.zeros((N + 1, 2)), np.ones(N + 1), np.ones(N + 1)
    )
    got = DECODER.decode(encode(pose, fleet=FLEET, seq=0, send_time_s=0.0))
    assert isinstance(got, Rejected) and got.reason == Reason.BAD_SIZE


def test_decoder_rejects_another_fleets_messages_and_unknown_robots() -> None:
    got = DECODER.decode(encode(_plan(), fleet="other", seq=0, send_time_s=0.0))
    assert isinstance(got, Rejected) and got.reason == Reason.WRONG_FLEET
    got = DECODER.decode(
        encode(Plan(N, 0, np.zeros((H + 1, 4)), np.zeros((H, 2))), fleet=FLEET, seq=0, send_time_s=0)
    )
    assert isinstance(got, Rejected) and got.reason == Reason.BAD_HEADER


def test_decoded_arrays_are_read_only_views() -> None:
    got = DECODER.decode(encode(_plan(), fleet=FLEET, seq=0, send_time_s=0.0))
    assert isinstance(got, Envelope)
    with pytest.raises(ValueError):
        got.msg.states[0, 0] = 1.0
