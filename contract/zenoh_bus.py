"""The bus interface (:mod:`contract.bus`) over a Zenoh session.

- Hot traffic (pose frames, plans, iterates, references, commands) is published with
  ``CongestionControl.DROP``, ``Priority.REAL_TIME`` and ``express=True`` (no batching), and
  with ``network.hot_reliability`` (best-effort by default); everything else (missions, paths,
  maps, operator commands, telemetry) RELIABLE at ``Priority.DATA``. Zenoh sends each message on
  the link whose reliability fits. On a ``udp/host:port?rel=1;mixed_rel=1`` endpoint
  (:data:`contract.config.network.MIXED_RELIABILITY`; ``quic/`` with TLS) one QUIC connection
  carries both: reliable messages on a stream, best-effort ones as datagrams, so a lost datagram
  costs that one message and nothing waits behind it. With ``network.max_links`` >= 2 on both
  ends, a plain ``udp/`` link beside a ``tcp/`` one splits the same way (measured:
  tests/latency/test_lossy.py), but only between peers or routers (a client keeps one link) and
  only if the TCP link is up first: Zenoh numbers a priority's reliable messages in one sequence
  across all links and drops a frame that is overtaken, so a link-state or declaration sent over
  a UDP link that came up first is dropped whenever the TCP link that joins a moment later is the
  faster path, and a router that lost a peer's link state ignores that peer's declarations for
  good. With a TCP link alone everything goes over it, as before. BLOCK is never used: it closes the whole
  transport after 5 s of blocking (notes/zenoh.md).
- Subscriber callbacks run on Zenoh's thread and only copy the payload bytes into the
  subscription's queue and wake the waiting loop; decoding happens in the caller's loop.
- Liveliness: :meth:`ZenohBus.declare_token` and :meth:`ZenohBus.watch_alive` (PUT when a token
  appears, DELETE when it goes; a killed process is seen within milliseconds, a silent one only
  after the lease).
- :func:`zenoh_config` builds the session configuration from the fleet's ``network`` section,
  with multicast scouting off unless asked for and explicit listen/connect endpoints.

Close the bus (or use it as a context manager): sessions left open can hang the interpreter
at exit.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Sequence

import zenoh

from contract import keys
from contract.bus import AliveWatch, Bus, Latch, Subscription, Token
from contract.config.network import RELIABILITIES, NetworkConfig
from contract.wire import HOT_TYPES, Decoder, MsgType

log = logging.getLogger(__name__)


def zenoh_config(
    net: NetworkConfig,
    *,
    mode: str | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
) -> zenoh.Config:
    """A Zenoh configuration from the network section; arguments override its fields.

    Parameters
    ----------
    net : NetworkConfig
        Mode, endpoints, multicast scouting, namespace and lease.
    mode, listen, connect : optional
        Overrides (the swarm gives each process its own endpoints).
    """
    conf = zenoh.Config()
    # insert_json5 takes JSON5 text: strings quoted, booleans and lists as JSON (notes/zenoh.md).
    conf.insert_json5("mode", json.dumps(mode or net.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(net.multicast_scouting)))
    listen = list(net.listen if listen is None else listen)
    if listen:  # none given: Zenoh's default (a peer listens on an ephemeral port, so peers can mesh)
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    connect = list(net.connect if connect is None else connect)
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    if (mode or net.mode) == "client" and net.connect_timeout_s > 0 and any(
            e.startswith(("udp/", "quic/")) for e in connect):
        # a lost handshake datagram must not end the client: retry within connect_timeout_s
        conf.insert_json5("connect/timeout_ms", json.dumps(int(round(net.connect_timeout_s * 1000.0))))
        conf.insert_json5("connect/retry", json.dumps({"period_init_ms": 250, "period_max_ms": 1000,
                                                        "period_increase_factor": 2}))
    conf.insert_json5("transport/link/tx/lease", json.dumps(int(round(net.lease_s * 1000.0))))
    # DROP congestion control, but not on the first full queue: bursts of one step's messages
    # (N plans, N commands) were lost with Zenoh's defaults (2 batches, 1 ms) on loopback.
    queue = "transport/link/tx/queue"
    for prio in ("real_time", "interactive_high", "interactive_low", "data_high", "data", "data_low"):
        conf.insert_json5(f"{queue}/size/{prio}", json.dumps(net.tx_queue_batches))
    conf.insert_json5(
        f"{queue}/congestion_control/drop/wait_before_drop", json.dumps(int(round(net.drop_wait_s * 1e6)))
    )
    # One link per reliability class (notes/zenoh.md, "UDP, link choice"): both peers need >= 2.
    conf.insert_json5("transport/unicast/max_links", json.dumps(int(net.max_links)))
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(bool(net.shared_memory)))
    if net.namespace:
        conf.insert_json5("namespace", json.dumps(net.namespace))
    return conf


class _Handles:
    """Several Zenoh declarations undeclared as one (a latch's subscriber and queryable)."""

    def __init__(self, *handles: object) -> None:
        self.handles = handles

    def undeclare(self) -> None:
        for h in self.handles:
            h.undeclare()  # type: ignore[attr-defined]


class _ZenohToken(Token):
    def __init__(self, bus: ZenohBus, key: str, handle: zenoh.LivelinessToken) -> None:
        super().__init__(bus, key)
        self.handle = handle


class ZenohBus(Bus):
    """A :class:`contract.bus.Bus` on a Zenoh session.

    Parameters
    ----------
    session : zenoh.Session
        An open session.
    decoder : Decoder
        The fleet's decoder.
    queue_depth : int
        Default depth of queued subscriptions.
    owns_session : bool
        Close the session in :meth:`close` (True when made by :meth:`open`).
    hot_reliability : {"best_effort", "reliable"}
        Zenoh reliability of the hot keys' publishers (``network.hot_reliability``).
    """

    def __init__(
        self, session: zenoh.Session, decoder: Decoder, *, queue_depth: int = 64, owns_session: bool = False,
        hot_reliability: str = "best_effort",
    ) -> None:
        if hot_reliability not in RELIABILITIES:
            raise ValueError(f"hot_reliability: must be one of {', '.join(RELIABILITIES)}, "
                             f"got {hot_reliability!r}")
        super().__init__(decoder, queue_depth)
        self.session = session
        self.owns_session = owns_session
        self.hot_reliability = (zenoh.Reliability.BEST_EFFORT if hot_reliability == "best_effort"
                                else zenoh.Reliability.RELIABLE)
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._handles: dict[int, object] = {}  # id(sub or watch) -> zenoh subscriber
        self._tokens: list[_ZenohToken] = []
        self._lock = threading.Lock()
        self._closed = False

    @classmethod
    def open(
        cls,
        net: NetworkConfig,
        decoder: Decoder,
        *,
        mode: str | None = None,
        listen: Sequence[str] | None = None,
        connect: Sequence[str] | None = None,
    ) -> ZenohBus:
        """Open a session from the network section (see :func:`zenoh_config`) and own it."""
        session = zenoh.open(zenoh_config(net, mode=mode, listen=listen, connect=connect))
        return cls(session, decoder, queue_depth=net.queue_depth, owns_session=True,
                   hot_reliability=net.hot_reliability)

    # -- clocks --------------------------------------------------------------------------
    def now_s(self) -> float:
        return time.monotonic()

    def wall_s(self) -> float:
        return time.time()

    # -- publish ---------------------------------------------------------------------------
    def _send(self, key: str, data: bytes, mtype: object) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            # QoS by key, so relayed raw bytes on a hot key (a proxy) keep the hot QoS too.
            info = keys.parse(key)
            if info is not None:
                hot = info.kind in keys.HOT_KINDS
            else:
                hot = isinstance(mtype, MsgType) and mtype in HOT_TYPES
            pub = self.session.declare_publisher(
                key,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME if hot else zenoh.Priority.DATA,
                express=hot,
                reliability=self.hot_reliability if hot else zenoh.Reliability.RELIABLE,
            )
            self._publishers[key] = pub
        pub.put(data)

    # -- subscribe -------------------------------------------------------------------------
    def _attach(self, sub: Subscription) -> None:
        push = sub._push
        wall = time.time

        def on_sample(sample: zenoh.Sample) -> None:  # Zenoh's thread: copy and hand over only
            push(str(sample.key_expr), sample.payload.to_bytes(), wall())

        self._handles[id(sub)] = self.session.declare_subscriber(sub.key_expr, on_sample)

    def wait(self, waitables: Sequence[Subscription | AliveWatch], deadline_s: float) -> bool:
        def ready() -> bool:
            return any(w.pending() for w in waitables)

        with self._cond:
            self._arm(waitables)
            try:
                while not ready():
                    remaining = deadline_s - time.monotonic()
                    if remaining <= 0.0:
                        return False
                    self._cond.wait(remaining)
                return True
            finally:
                self._disarm(waitables)

    # -- liveliness ------------------------------------------------------------------------
    def declare_token(self, key: str) -> Token:
        token = _ZenohToken(self, key, self.session.liveliness().declare_token(key))
        self._tokens.append(token)
        return token

    def _undeclare_token(self, token: Token) -> None:
        if isinstance(token, _ZenohToken):
            token.handle.undeclare()
        if token in self._tokens:
            self._tokens.remove(token)  # type: ignore[arg-type]

    def watch_alive(self, key_expr: str) -> AliveWatch:
        watch = AliveWatch(self, key_expr)
        event = watch._event

        def on_token(sample: zenoh.Sample) -> None:  # Zenoh's thread
            event(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._handles[id(watch)] = self.session.liveliness().declare_subscriber(
            key_expr, on_token, history=True
        )
        return watch

    def _detach(self, item: Subscription | AliveWatch) -> None:
        handle = self._handles.pop(id(item), None)
        if handle is not None and not self._closed:
            handle.undeclare()  # type: ignore[attr-defined]

    # -- latched state (the operator's): a subscriber that keeps, a queryable that answers ----
    QUERY_TIMEOUT_S = 2.0  # a latch that has not answered by then is not waited for

    def _attach_latch(self, latch: Latch) -> None:
        keep = latch.keep

        def on_sample(sample: zenoh.Sample) -> None:  # Zenoh's thread (our own puts come here too)
            keep(str(sample.key_expr), sample.payload.to_bytes())

        def on_query(query: zenoh.Query) -> None:  # Zenoh's thread: answer from what is held
            for key, data in latch.held(str(query.key_expr)):
                query.reply(key, data)

        self._handles[id(latch)] = _Handles(self.session.declare_subscriber(latch.key_expr, on_sample),
                                            self.session.declare_queryable(latch.key_expr, on_query))

    def _detach_latch(self, latch: Latch) -> None:
        self._detach(latch)  # type: ignore[arg-type]

    def _query(self, sub: Subscription) -> None:
        push, wall = sub._push, time.time

        def on_reply(reply: zenoh.Reply) -> None:  # Zenoh's thread: every latch's answer is queued
            if reply.ok is not None:
                push(str(reply.ok.key_expr), reply.ok.payload.to_bytes(), wall())

        if not self._closed:
            self.session.get(sub.key_expr, on_reply, target=zenoh.QueryTarget.ALL,
                             consolidation=zenoh.ConsolidationMode.NONE, timeout=self.QUERY_TIMEOUT_S)

    # -- shutdown --------------------------------------------------------------------------
    def close(self) -> None:
        """Undeclare everything and close the session if this bus opened it. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        for token in list(self._tokens):
            token.undeclare()
        for handle in self._handles.values():
            handle.undeclare()  # type: ignore[attr-defined]
        self._handles.clear()
        for pub in self._publishers.values():
            pub.undeclare()
        self._publishers.clear()
        if self.owns_session:
            try:
                self.session.close()
            except zenoh.ZError as exc:
                # Seen when the router had gone (2 of 30 agents at the end of the real-time plate
                # runs over the mixed UDP link): "close operation timed out!" after Zenoh's 10 s.
                # The session is torn down either way; a service must still exit cleanly.
                log.warning("closing the Zenoh session: %s", exc)
