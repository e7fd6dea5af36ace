"""Shared helpers of the driver tests: condition waits with deadlines, free ports, Zenoh buses."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import pytest

from contract.config.network import NetworkConfig
from contract.wire import Decoder
from contract.zenoh_bus import ZenohBus

FLEET = "drv"
N_ROBOTS = 2
HORIZON = 5



def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def decoder() -> Decoder:
    return Decoder(FLEET, N_ROBOTS, HORIZON)


@pytest.fixture
def buses() -> Iterator[tuple[ZenohBus, ZenohBus]]:
    """Two Zenoh buses on 127.0.0.1 (multicast off): the driver's (listening) and the test's."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    a = ZenohBus.open(NetworkConfig(listen=(endpoint,)), decoder())
    b = ZenohBus.open(NetworkConfig(connect=(endpoint,)), decoder())
    try:
        yield a, b
    finally:
        b.close()
        a.close()
