"""``palanquin view``: a live Foxglove WebSocket server for a running fleet, or for a recording.

The derived channels of :mod:`.derive` go to a ``foxglove.start_server`` sink (the Foxglove
app connects to ``ws://HOST:PORT``; ``deploy/foxglove/palanquin-layout.json`` arranges the
panels). Live, a Zenoh subscriber to ``palanquin/<fleet>/**`` feeds them (bytes queued on
Zenoh's thread, decoded in the loop, as in the recorder); from a file, the recording's raw
channels are decoded and derived anew at their recorded timing (``speed`` times faster).

Nothing is latched on the Foxglove WebSocket protocol: a client that subscribes late would never
see the map or the path, which are sent only when they change. The view therefore sends the
newest Map, Path and Reference again every ``recording.view_republish_s``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import foxglove

from contract import keys
from contract.bus import Bus
from contract.config.fleet import FleetConfig
from contract.messages import Map, Message, Reference
from contract.messages import Path as PathMsg
from contract.wire import Envelope
from palanquin.recording.derive import Deriver

log = logging.getLogger("palanquin.view")

VIEW_ID = "view"
REPUBLISHED = (Map, PathMsg, Reference)


class View:
    """A WebSocket server with the derived channels; :meth:`on` feeds it one decoded message.

    Parameters
    ----------
    fleet : FleetConfig
        Robots, decoder, and the ``recording`` section (``view_republish_s``).
    host, port : str, int
        Where the server listens (port 0: any free port, see :attr:`port`).
    plate_size_m, plate_thickness_m : optional
        The plate's box (the scenario's, when known).
    """

    def __init__(self, fleet: FleetConfig, *, host: str = "127.0.0.1", port: int = 8765,
                 plate_size_m: Sequence[float] | None = None, plate_thickness_m: float | None = None) -> None:
        self.fleet = fleet
        self.context = foxglove.Context()
        kw = {} if plate_thickness_m is None else {"plate_thickness_m": plate_thickness_m}
        self.deriver = Deriver(fleet, self.context, plate_size_m, **kw)
        self.server = foxglove.start_server(name=f"palanquin {fleet.name}", host=host, port=port,
                                            context=self.context)
        self.port = self.server.port
        self._latest: dict[tuple[type, int], tuple[Message, float]] = {}  # (type, robot) -> newest
        self._next_republish = time.monotonic() + fleet.recording.view_republish_s

    def on(self, msg: Message, send_time_s: float) -> None:
        self.deriver.on(msg, send_time_s)
        if isinstance(msg, REPUBLISHED):  # per sender: the mission's path and the navigator's
            self._latest[(type(msg), msg.robot)] = (msg, send_time_s)

    def tick(self) -> None:
        """Send the newest map, path and reference again if it is time (no latching in the protocol)."""
        now = time.monotonic()
        if now < self._next_republish:
            return
        self._next_republish = now + self.fleet.recording.view_republish_s
        for msg, t_s in list(self._latest.values()):
            self.deriver.on(msg, t_s)

    def close(self) -> None:
        self.server.stop()


def view_live(bus: Bus, view: View, stop: threading.Event) -> int:
    """Feed the view from the fleet on ``bus`` until ``stop``; returns the messages seen."""
    fleet = view.fleet
    sub = bus.subscribe(keys.everything(fleet.name), depth=fleet.recording.queue_depth)
    token = bus.declare_token(keys.alive(fleet.name, "tool", VIEW_ID))
    seen = 0
    try:
        while not stop.wait(fleet.recording.poll_s):  # in batches, as the recorder
            for _key, data, _t in sub.take_raw():
                got = bus.decoder.decode(data)
                if isinstance(got, Envelope):
                    view.on(got.msg, got.send_time_s)
                    seen += 1
            view.tick()
    finally:
        token.undeclare()
        sub.close()
    return seen


def view_file(path: Path, view: View, stop: threading.Event, *, speed: float = 1.0,
              loop: bool = False) -> int:
    """Play a recording's raw channels into the view at their recorded timing; returns messages."""
    from palanquin.recording.replay import read_raw

    messages, _ = read_raw(path, view.fleet)
    messages = [m for m in messages if m.env is not None]
    seen = 0
    while not stop.is_set() and messages:
        t0_ns, t0 = messages[0].log_time_ns, time.monotonic()
        for m in messages:
            due = t0 + (m.log_time_ns - t0_ns) * 1e-9 / speed
            while not stop.is_set() and time.monotonic() < due:
                stop.wait(min(0.05, due - time.monotonic()))
                view.tick()
            if stop.is_set():
                break
            view.on(m.env.msg, m.env.send_time_s)
            seen += 1
        if not loop:
            break
    return seen
