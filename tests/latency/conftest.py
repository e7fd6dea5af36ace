"""Latency tests: real Zenoh sessions on 127.0.0.1 (multicast off, a free port each) and
responders polled by their own threads, as an agent's loop would poll them."""

from __future__ import annotations

import socket
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from contract.config.network import NetworkConfig
from contract.wire import Decoder
from contract.zenoh_bus import ZenohBus
from palanquin.latency.probe import ProbeResponder

_HERE = str(Path(__file__).resolve().parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)

FLEET = "lat"
ROBOTS = ("r1", "r2", "r3")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def decoder(n: int = 3, horizon: int = 10) -> Decoder:
    return Decoder(FLEET, n, horizon)


def client(endpoint: str) -> ZenohBus:
    """A client session connected to ``endpoint`` (a router, or a relay in front of it)."""
    return ZenohBus.open(NetworkConfig(mode="client", connect=(endpoint,)), decoder(), mode="client")


class Responder:
    """A ProbeResponder on its own client session, polled by a thread until closed."""

    def __init__(self, endpoint: str, responder_id: str) -> None:
        self.bus = client(endpoint)
        self.responder = ProbeResponder(self.bus, responder_id)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            if self.bus.wait([self.responder.subscription], self.bus.now_s() + 0.05):
                self.responder.poll()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.responder.close()
        self.bus.close()


def fleet_file(tmp_path: Path, router: str) -> str:
    """A three-robot fleet file whose services connect to ``router`` as clients."""
    robots = "\n".join(f"  - {{id: {r}, marker: {i + 1}, offset: [{i - 1.0}, 0.0]}}"
                       for i, r in enumerate(ROBOTS))  # offsets average to zero
    text = (f"fleet: {FLEET}\nrobots:\n{robots}\ncontroller:\n  ts_s: 0.1\n  horizon: 10\n"
            f"network:\n  mode: client\n  connect: [\"{router}\"]\n")
    path = tmp_path / "fleet.yaml"
    path.write_text(text)
    return str(path)


@pytest.fixture
def router() -> Iterator[str]:
    """A router session listening on a free port; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = ZenohBus.open(NetworkConfig(mode="router", listen=(endpoint,)), decoder(), mode="router")
    try:
        yield endpoint
    finally:
        bus.close()
