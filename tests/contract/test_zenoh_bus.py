"""ZenohBus over real Zenoh sessions on 127.0.0.1 (multicast off, a free port per test)."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import pytest
import zenoh
from contract_helpers import FLEET, H, N, doc_decode, free_port, same

from contract import keys
from contract.bus import Bus, Subscription
from contract.config.loader import Section
from contract.config.network import NetworkConfig, parse_network
from contract.messages import Command, CommandMode, Plan, Telemetry
from contract.wire import Decoder, MsgType, Reason, encode
from contract.zenoh_bus import ZenohBus, zenoh_config

TIMEOUT_S = 10.0  # generous: the 2-core machine runs other suites at the same time


def _decoder() -> Decoder:
    return Decoder(FLEET, N, H)


def _plan(k: int) -> Plan:
    rng = np.random.default_rng(k)
    return Plan(1, k, rng.normal(size=(H + 1, 4)), rng.normal(size=(H, 2)))


def _cmd(k: int) -> Command:
    return Command(1, k, CommandMode.VELOCITY, np.array([0.5, -0.5]), np.array([0.1, k * 0.01]))


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@contextmanager
def two_buses(endpoint: str, net: NetworkConfig | None = None) -> Iterator[tuple[ZenohBus, ZenohBus]]:
    net = net or NetworkConfig()
    a = ZenohBus.open(net, _decoder(), listen=[endpoint])
    try:
        b = ZenohBus.open(net, _decoder(), connect=[endpoint])
        try:
            yield a, b
        finally:
            b.close()
    finally:
        a.close()


def until_received(bus: Bus, sub: Subscription, publish: Callable[[], None]) -> list:
    """Publish until the subscriber has seen something (links and routes come up async)."""
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        publish()
        if bus.wait([sub], time.monotonic() + 0.05):
            return sub.take()
    raise AssertionError("nothing arrived")


def test_messages_cross_two_sessions_in_order_and_decoded(endpoint: str) -> None:
    with two_buses(endpoint) as (a, b):
        sub = b.subscribe(keys.plan(FLEET, "*"), depth=256)
        until_received(b, sub, lambda: a.publish(keys.plan(FLEET, "r2"), _plan(0)))
        sent = [_plan(k) for k in range(1, 21)]
        for p in sent:
            a.publish(keys.plan(FLEET, "r2"), p)
        got: list = []
        deadline = time.monotonic() + TIMEOUT_S
        while len(got) < len(sent) and b.wait([sub], deadline):
            got += [r for r in sub.take() if r.msg.k > 0]
        assert [r.msg.k for r in got] == list(range(1, 21))
        assert all(same(r.msg, p) for r, p in zip(got, sent, strict=True))
        seqs = [r.seq for r in got]
        assert seqs == list(range(seqs[0], seqs[0] + 20))


def test_a_plain_zenoh_subscriber_on_palanquin_decodes_what_zenohbus_publishes(endpoint: str) -> None:
    seen: list[zenoh.Sample] = []
    arrived = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        seen.append(sample)
        arrived.set()

    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    with ZenohBus.open(NetworkConfig(), _decoder(), listen=[endpoint]) as bus:
        with zenoh.open(conf) as plain:
            plain.declare_subscriber("palanquin/**", on_sample)
            deadline = time.monotonic() + TIMEOUT_S
            while not seen and time.monotonic() < deadline:
                bus.publish(keys.cmd(FLEET, "r2"), _cmd(0))
                arrived.wait(0.05)
            assert seen, "the plain subscriber saw nothing"
            bus.publish(keys.plan(FLEET, "r2"), _plan(3))
            bus.publish(keys.telemetry(FLEET, "r2"), Telemetry(1, 3, solve_time_s=0.002))
            relayed = encode(_cmd(5), fleet=FLEET, seq=0, send_time_s=0.0)
            bus.publish_raw(keys.cmd(FLEET, "r3"), relayed)  # e.g. a delaying proxy
            while len({str(s.key_expr) for s in seen}) < 4 and time.monotonic() < deadline:
                arrived.clear()
                arrived.wait(0.05)
            by_key = {str(s.key_expr): s for s in seen}
    plan_sample = by_key[keys.plan(FLEET, "r2")]
    fields = doc_decode(plan_sample.payload.to_bytes())  # layout from docs/keyspace.md only
    assert (fields["type"], fields["fleet"], fields["robot"], fields["k"]) == (int(MsgType.PLAN), FLEET, 1, 3)
    assert np.array_equal(fields["states"], _plan(3).states)
    cmd_fields = doc_decode(by_key[keys.cmd(FLEET, "r2")].payload.to_bytes())
    assert cmd_fields["mode"] == int(CommandMode.VELOCITY) and np.array_equal(
        cmd_fields["force"], [0.5, -0.5]
    )
    # Hot traffic goes out REAL_TIME, express, DROP; telemetry as ordinary data.
    assert plan_sample.priority == zenoh.Priority.REAL_TIME and plan_sample.express
    assert plan_sample.congestion_control == zenoh.CongestionControl.DROP
    tele = by_key[keys.telemetry(FLEET, "r2")]
    assert tele.priority == zenoh.Priority.DATA and not tele.express
    raw = by_key[keys.cmd(FLEET, "r3")]
    assert raw.priority == zenoh.Priority.REAL_TIME and raw.express  # QoS follows the key
    assert raw.payload.to_bytes() == relayed


def test_garbage_from_the_network_is_counted_and_never_raised(endpoint: str) -> None:
    with two_buses(endpoint) as (a, b):
        sub = b.subscribe(keys.cmd(FLEET, "r2"), depth=256)
        until_received(b, sub, lambda: a.publish(keys.cmd(FLEET, "r2"), _cmd(0)))
        a.publish_raw(keys.cmd(FLEET, "r2"), b"\x00" * 10)
        a.publish_raw(keys.cmd(FLEET, "r2"), encode(_cmd(1), fleet="intruder", seq=0, send_time_s=0.0))
        a.publish(keys.cmd(FLEET, "r2"), _cmd(7))
        got: list = []
        deadline = time.monotonic() + TIMEOUT_S
        while not any(r.msg.k == 7 for r in got) and b.wait([sub], deadline):
            got += sub.take()
        assert [r.msg.k for r in got if r.msg.k] == [7]
        assert b.stats.rejected[Reason.TOO_SHORT] == 1 and b.stats.rejected[Reason.WRONG_FLEET] == 1


def _wait_alive(bus: Bus, watch, want: frozenset[str]) -> frozenset[str]:
    deadline = time.monotonic() + TIMEOUT_S
    alive = watch.alive()
    while alive != want and bus.wait([watch], deadline):
        alive = watch.alive()
    return alive


def test_liveliness_tokens_are_seen_and_their_loss_too(endpoint: str) -> None:
    ka, kb = keys.alive(FLEET, "agent", "r1"), keys.alive(FLEET, "sim", "main")
    with two_buses(endpoint) as (a, b):
        a.declare_token(kb)
        watch = b.watch_alive(keys.alive_all(FLEET))
        assert _wait_alive(b, watch, frozenset({kb})) == {kb}
        token = a.declare_token(ka)
        assert _wait_alive(b, watch, frozenset({ka, kb})) == {ka, kb}
        token.undeclare()
        assert _wait_alive(b, watch, frozenset({kb})) == {kb}
        a.close()
        assert _wait_alive(b, watch, frozenset()) == frozenset()


KILLED_AGENT = """
import sys, threading, zenoh
from contract.config.network import NetworkConfig
from contract.zenoh_bus import ZenohBus
from contract.wire import Decoder
bus = ZenohBus.open(NetworkConfig(), Decoder("five", 5, 20), connect=[sys.argv[1]])
bus.declare_token(sys.argv[2])
print("ready", flush=True)
threading.Event().wait(600)  # alive until the test kills it
"""


def test_a_killed_process_loses_its_token_quickly(endpoint: str) -> None:
    key = keys.alive(FLEET, "agent", "r3")
    with ZenohBus.open(NetworkConfig(), _decoder(), listen=[endpoint]) as bus:
        watch = bus.watch_alive(keys.alive(FLEET, "agent", "*"))
        proc = subprocess.Popen(
            [sys.executable, "-c", KILLED_AGENT, endpoint, key], stdout=subprocess.PIPE, text=True
        )
        try:
            assert _wait_alive(bus, watch, frozenset({key})) == {key}
            proc.kill()  # SIGKILL: no undeclare, no close; the TCP link dies with the process
            proc.wait(TIMEOUT_S)
            assert _wait_alive(bus, watch, frozenset()) == frozenset()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(TIMEOUT_S)
            proc.stdout.close()  # type: ignore[union-attr]


def test_namespaces_separate_fleets_that_share_a_network(endpoint: str) -> None:
    # c and d only connect to a; they find each other through gossip and mesh (peer mode).
    lab1, lab2 = NetworkConfig(namespace="lab1"), NetworkConfig(namespace="lab2")
    raw: list[str] = []
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    with (
        ZenohBus.open(lab1, _decoder(), listen=[endpoint]) as a,
        ZenohBus.open(lab1, _decoder(), connect=[endpoint]) as b,
        ZenohBus.open(lab2, _decoder(), connect=[endpoint]) as c,
        ZenohBus.open(lab2, _decoder(), connect=[endpoint]) as d,
        zenoh.open(conf) as plain,
    ):
        plain.declare_subscriber("**", lambda sample: raw.append(str(sample.key_expr)))
        in_lab1, lab2_sees = b.subscribe(keys.cmd(FLEET, "*")), c.subscribe(keys.cmd(FLEET, "*"), depth=1024)
        got = until_received(b, in_lab1, lambda: a.publish(keys.cmd(FLEET, "r2"), _cmd(1)))
        assert got[0].key == keys.cmd(FLEET, "r2")  # the namespace is stripped again on receipt
        # lab2 works (it hears its own fleet) but has heard none of lab1's commands.
        from_lab2 = until_received(c, lab2_sees, lambda: d.publish(keys.cmd(FLEET, "r4"), _cmd(2)))
        assert {r.key for r in from_lab2} == {keys.cmd(FLEET, "r4")}
        assert all(r.key == keys.cmd(FLEET, "r4") for r in lab2_sees.take())
        # On the wire the keys carry the namespace (the plain subscriber's route may come up
        # after the first publications: publish until it has seen both, within the deadline).
        wanted = {"lab1/" + keys.cmd(FLEET, "r2"), "lab2/" + keys.cmd(FLEET, "r4")}
        deadline = time.monotonic() + TIMEOUT_S
        while not wanted <= set(raw) and time.monotonic() < deadline:
            a.publish(keys.cmd(FLEET, "r2"), _cmd(1))
            d.publish(keys.cmd(FLEET, "r4"), _cmd(2))
            a.wait([], time.monotonic() + 0.05)
    assert wanted <= set(raw)


def test_zenoh_config_comes_from_the_network_section() -> None:
    net = parse_network(
        Section(
            {
                "listen": ["tcp/127.0.0.1:7447"],
                "connect": ["tcp/10.0.0.2:7447"],
                "lease_s": 1.5,
                "namespace": "lab",
            },
            "fleet.yaml",
            "network",
        )
    )
    conf = zenoh_config(net)
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/10.0.0.2:7447"]
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 1500
    assert json.loads(conf.get_json("namespace")) == "lab"
    queue = json.loads(conf.get_json("transport/link/tx/queue"))
    assert queue["size"]["real_time"] == net.tx_queue_batches == 16
    assert queue["congestion_control"]["drop"]["wait_before_drop"] == round(net.drop_wait_s * 1e6)
    override = zenoh_config(net, mode="client", listen=["tcp/127.0.0.1:0"], connect=["tcp/127.0.0.1:9"])
    assert json.loads(override.get_json("mode")) == "client"
    assert json.loads(override.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(override.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9"]


def test_peers_that_only_connect_to_one_endpoint_reach_each_other(endpoint: str) -> None:
    # The swarm's shape: the simulator listens, every agent connects to it and nothing else;
    # agent-to-agent plans still flow (peers gossip their own ephemeral listen endpoints).
    net = NetworkConfig()
    with (
        ZenohBus.open(net, _decoder(), listen=[endpoint]),
        ZenohBus.open(net, _decoder(), connect=[endpoint]) as r1,
        ZenohBus.open(net, _decoder(), connect=[endpoint]) as r2,
    ):
        sub = r2.subscribe(keys.plan(FLEET, "r1"))
        got = until_received(r2, sub, lambda: r1.publish(keys.plan(FLEET, "r1"), _plan(4)))
        assert same(got[0].msg, _plan(4))
