"""The service side of the round-trip probes: every service answers pings on its own key.

The protocol (keys, the four timestamps, what a prober computes) is described in
:mod:`palanquin.latency.probe`; this part lives in the contract because every service embeds it.
"""

from __future__ import annotations

from contract import keys
from contract.bus import Bus
from contract.messages import Probe


class ProbeResponder:
    """Answers probes addressed to ``responder_id``; poll it from the service's own loop.

    Parameters
    ----------
    bus : Bus
        The service's bus (Zenoh or in-memory).
    responder_id : str
        The service's id in the keyspace (an agent: its robot id).

    Examples
    --------
    In an agent's loop::

        responder = ProbeResponder(bus, robot_id)       # once, next to the other subscriptions
        ...
        bus.wait([*my_subs, responder.subscription], deadline_s)   # optional: wake for pings
        responder.poll()                                 # every loop iteration; bad pings never raise
    """

    def __init__(self, bus: Bus, responder_id: str) -> None:
        self.bus = bus
        self.ping_key = keys.probe_ping(bus.fleet, responder_id)
        self.pong_key = keys.probe_pong(bus.fleet, responder_id)
        self.subscription = bus.subscribe(self.ping_key)
        self.answered = 0
        self.ignored = 0  # accepted messages on the ping key that were not pings

    def poll(self) -> int:
        """Answer every ping queued since the last call; return how many were answered."""
        n = 0
        for got in self.subscription.take():  # malformed data is dropped and counted by the bus
            ping = got.msg
            if not isinstance(ping, Probe) or ping.reply:
                self.ignored += 1
                continue
            # t1 = when the ping arrived (transport thread); t2 is the pong's header send time.
            pong = Probe(ping.origin, ping.k, ping.origin_time_s, got.recv_time_s, True, ping.data)
            try:
                self.bus.publish(self.pong_key, pong)
            except ValueError:  # a value the encoder refuses (e.g. a non-finite clock): drop it
                self.ignored += 1
                continue
            n += 1
        self.answered += n
        return n

    def serve(self, until_s: float) -> None:
        """Answer pings until the bus clock reaches ``until_s`` (a standalone responder)."""
        while self.bus.now_s() < until_s:
            if self.bus.wait([self.subscription], min(until_s, self.bus.now_s() + 0.5)):
                self.poll()

    def close(self) -> None:
        self.subscription.close()
