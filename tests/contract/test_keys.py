"""Key expressions: well-formed for Zenoh, parsed back, and the in-memory matcher agrees
with Zenoh's own intersection."""

from __future__ import annotations

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from contract import keys

CONCRETE = [
    (keys.pose("five"), keys.KeyInfo("five", "pose")),
    (keys.path("five"), keys.KeyInfo("five", "path")),
    (keys.map_("five"), keys.KeyInfo("five", "map")),
    (keys.plate("five"), keys.KeyInfo("five", "plate")),
    (keys.plan("five", "r1"), keys.KeyInfo("five", "plan", "r1")),
    (keys.iterate("five", "r2"), keys.KeyInfo("five", "iterate", "r2")),
    (keys.cmd("five", "r3"), keys.KeyInfo("five", "cmd", "r3")),
    (keys.scan("five", "r4"), keys.KeyInfo("five", "scan", "r4")),
    (keys.odom("five", "r5"), keys.KeyInfo("five", "odom", "r5")),
    (keys.bumper("five", "r1"), keys.KeyInfo("five", "bumper", "r1")),
    (keys.telemetry("five", "r1"), keys.KeyInfo("five", "telemetry", "r1")),
    (keys.service_telemetry("five", "sim", "main"), keys.KeyInfo("five", "service_telemetry", "main", "sim")),
    (keys.camera_image("five", "cam0"), keys.KeyInfo("five", "camera_image", "cam0")),
    (keys.probe_ping("five", "bench"), keys.KeyInfo("five", "probe_ping", "bench")),
    (keys.probe_pong("five", "bench"), keys.KeyInfo("five", "probe_pong", "bench")),
    (keys.alive("five", "agent", "r2"), keys.KeyInfo("five", "alive", "r2", "agent")),
]


@pytest.mark.parametrize("key, info", CONCRETE)
def test_every_key_is_canonical_for_zenoh_and_parses_back(key: str, info: keys.KeyInfo) -> None:
    assert str(zenoh.KeyExpr.autocanonize(key)) == key
    assert key.startswith("palanquin/five/")
    assert keys.parse(key) == info
    assert zenoh.KeyExpr(keys.everything()).intersects(zenoh.KeyExpr(key))
    assert zenoh.KeyExpr(keys.everything("five")).intersects(zenoh.KeyExpr(key))
    assert not zenoh.KeyExpr(keys.everything("other")).intersects(zenoh.KeyExpr(key))


def test_the_wildcard_helpers_select_what_they_say() -> None:
    plans = zenoh.KeyExpr(keys.plan("five", "*"))
    assert plans.intersects(zenoh.KeyExpr(keys.plan("five", "r4")))
    assert not plans.intersects(zenoh.KeyExpr(keys.cmd("five", "r4")))
    agents = zenoh.KeyExpr(keys.alive("five", "agent", "*"))
    assert agents.intersects(zenoh.KeyExpr(keys.alive("five", "agent", "r1")))
    assert not agents.intersects(zenoh.KeyExpr(keys.alive("five", "sim", "main")))
    assert zenoh.KeyExpr(keys.alive_all("five")).intersects(zenoh.KeyExpr(keys.alive("five", "sim", "main")))


@pytest.mark.parametrize(
    "build, match",
    [
        (lambda: keys.pose("five/x"), "fleet"),
        (lambda: keys.pose("*"), "fleet"),
        (lambda: keys.plan("five", "r 1"), "robot_id"),
        (lambda: keys.plan("five", ""), "robot_id"),
        (lambda: keys.robot("five", "r1", "speed"), "topic"),
        (lambda: keys.alive("five", "wizard", "x"), "role"),
        (lambda: keys.camera_image("five", "a" * 33), "camera"),
    ],
)
def test_bad_chunks_are_refused(build, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        build()


@pytest.mark.parametrize(
    "key", ["palanquin/five", "other/five/pose", "palanquin/five/robot/r1/speed", "palanquin/f/x/y"]
)
def test_non_palanquin_keys_parse_to_none(key: str) -> None:
    assert keys.parse(key) is None


_CHUNKS = st.sampled_from(["a", "b", "c", "*", "**"])


def _canonical(chunks: list[str]) -> str:
    return str(zenoh.KeyExpr.autocanonize("/".join(chunks)))


@settings(max_examples=300, deadline=None)
@given(st.lists(_CHUNKS, min_size=1, max_size=5), st.lists(_CHUNKS, min_size=1, max_size=5))
def test_memory_matcher_agrees_with_zenoh_intersects(a: list[str], b: list[str]) -> None:
    ka, kb = _canonical(a), _canonical(b)
    assert keys.intersects(ka, kb) == zenoh.KeyExpr(ka).intersects(zenoh.KeyExpr(kb))
