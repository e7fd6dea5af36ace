"""Shared helpers of the driver tests: condition waits with deadlines, free ports, Zenoh buses."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator

import pytest

from contract.config.network import NetworkConfig
from contract.wire import Decoder
from contract.zenoh_bus import ZenohBus

FLEET = "drv"
N_ROBOTS = 2
HORIZON = 5
_POLL = threading.Event()


def wait_for(cond: Callable[[], object], timeout_s: float = 10.0, what: str = "condition") -> object:
    """Poll ``cond`` until it is truthy; fail after ``timeout_s`` (a deadline, not a timing check)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        _POLL.wait(0.005)  # the wait's polling interval (never set)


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
