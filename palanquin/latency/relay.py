"""A user-space network impairment relay: delay, jitter and loss where netem would sit.

This machine's kernel has no netem, so the Zenoh sessions of a swarm connect to each other
through :class:`TcpRelay` (or :class:`UdpRelay`) endpoints instead: a session that would
connect to ``tcp/127.0.0.1:P`` connects to the relay's ``tcp/127.0.0.1:R``, and the relay
forwards every byte to P after the configured impairment. The agents' code is not altered.

The model (docs/latency.md says the same in prose)
-------------------------------------------------
Per direction an :class:`Impairment` gives delay d, jitter j and loss probability p.

- **Delay and jitter** (as netem's default distribution): each chunk read from the socket is
  held for ``d + U(-j, j)`` (clipped at 0), drawn from a seeded generator.
- **TCP keeps order.** On a real link netem with jitter reorders segments and the receiving
  TCP holds the later ones until the earlier arrive; after reassembly a byte is delivered at
  ``release_i = max(arrival_i + delay_i, release_{i-1})``. The relay applies exactly that.
- **TCP loss is a retransmission delay, not a hole in the stream.** A lost TCP segment is sent
  again after the retransmission timeout; the application sees the same bytes, late, and
  everything behind them waits (head-of-line blocking). With sparse control traffic (one
  message per T_s) no later segments produce duplicate ACKs, so fast retransmit does not
  help and the timeout is what counts. Linux's RTO is about srtt + 4 rttvar with a minimum
  of 200 ms (``TCP_RTO_MIN``); the relay uses ``rto = rto_min + 2 d`` (the emulated path's
  round trip on top of the minimum), doubling for every further loss of the same
  retransmission (exponential backoff). A chunk of L bytes is ``ceil(L / mss)`` segments, each
  lost with probability p, so it is held when any of them is: probability
  ``1 - (1 - p)^ceil(L/mss)``. Lost ACKs are not modelled.
- **UDP** datagrams are delayed independently (they may be reordered, as netem does; with
  ``reorder=False`` each direction keeps its order, as a Wi-Fi link does) and dropped with
  probability p.
- **Bursts** (Gilbert-Elliott, ``burst_len`` L > 0): losses come in runs, as on Wi-Fi. A
  two-state Markov chain per direction, stepped once per TCP segment or datagram: in the bad
  state every packet is lost, in the good state none. Leaving bad has probability 1 / L and
  entering it p / (L (1 - p)), so the stationary loss rate is p and a run of losses lasts L
  packets on average (geometric). ``burst_len`` 0: independent losses with probability p.
- **Outage** (``outage_s`` > 0): every packet of both directions that would be sent in
  [t0 + outage_at_s, t0 + outage_at_s + outage_s) is lost, t0 = the relay's start: all traffic
  of one robot gone for a while. UDP datagrams are dropped; a TCP segment is retransmitted with
  exponential backoff until a retransmission falls after the outage (and survives p).
- **Bounded.** At most ``max_buffer_bytes`` per TCP direction are held; beyond that the relay
  stops reading, so the sender's TCP flow control pushes back (as a full queue would). The
  UDP relay drops datagrams beyond ``max_queue`` held ones and counts them.

The relay terminates TCP on both sides on 127.0.0.1, so the real sockets never lose anything;
what the sessions see is the emulated path.
"""

from __future__ import annotations

import heapq
import logging
import math
import select
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)

_CHUNK_BYTES = 65536
_MAX_BACKOFFS = 12  # 200 ms * 2^12: the connection would have been given up long before


@dataclass(frozen=True)
class Impairment:
    """One direction of an emulated link.

    Parameters
    ----------
    delay_ms : float
        Added one-way delay d [ms], >= 0.
    jitter_ms : float
        Half-width j of the uniform jitter [ms], >= 0: each chunk waits d + U(-j, j), >= 0.
    loss : float
        Probability p in [0, 1) that a TCP segment (or a UDP datagram) is lost.
    rto_min_ms : float
        Minimum TCP retransmission timeout [ms] (Linux: 200).
    mss_bytes : int
        TCP segment size used to turn a chunk into segments (1448 on Ethernet with timestamps).
    burst_len : float
        Mean length L of a run of losses [packets] (Gilbert-Elliott); 0: independent losses.
        Needs L >= p / (1 - p) (the chain's entry probability is at most 1).
    burst_s : float
        Instead of ``burst_len``: the channel's bad periods last ``burst_s`` on average [s]
        (a continuous-time Gilbert-Elliott chain, stepped by the time between packets): a fade
        takes the packets sent during it, however many; an idle link does not stay bad for
        more packets. 0: not used.
    outage_at_s, outage_s : float
        An outage of ``outage_s`` [s] starting ``outage_at_s`` [s] after the relay's start
        (``outage_s`` 0: none).
    reorder : bool
        UDP only: jittered datagrams may overtake each other (netem's default); False keeps each
        direction in order, release_i = max(arrival_i + transit_i, release_{i-1}), as a Wi-Fi
        link does (802.11 delivers a flow in order; its delay varies, its order does not).
    """

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    rto_min_ms: float = 200.0
    mss_bytes: int = 1448
    burst_len: float = 0.0
    burst_s: float = 0.0
    outage_at_s: float = 0.0
    outage_s: float = 0.0
    reorder: bool = True

    def __post_init__(self) -> None:
        for name in ("delay_ms", "jitter_ms", "rto_min_ms"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: must be finite and >= 0, got {value}")
        if not (0.0 <= self.loss < 1.0):
            raise ValueError(f"loss: must be in [0, 1), got {self.loss}")
        if self.mss_bytes < 1:
            raise ValueError(f"mss_bytes: must be >= 1, got {self.mss_bytes}")
        for name in ("burst_len", "burst_s", "outage_at_s", "outage_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: must be finite and >= 0, got {value}")
        if self.burst_len > 0.0 and self.burst_s > 0.0:
            raise ValueError("burst_len and burst_s: give one of them, not both")
        if self.burst_len > 0.0 and self.loss > 0.0 and self.enter_bad > 1.0:
            raise ValueError(f"burst_len: must be >= loss / (1 - loss) = {self.loss / (1.0 - self.loss):.3g} "
                             f"for a loss of {self.loss:g}, got {self.burst_len:g}")

    @property
    def is_null(self) -> bool:
        return self.delay_ms == 0.0 and self.jitter_ms == 0.0 and self.loss == 0.0 and self.outage_s == 0.0

    @property
    def enter_bad(self) -> float:
        """Gilbert-Elliott P(good -> bad) = p / (L (1 - p)), so that P(bad) = p (0 without bursts)."""
        if self.burst_len == 0.0 or self.loss == 0.0:
            return 0.0
        return self.loss / (self.burst_len * (1.0 - self.loss))

    @property
    def leave_bad(self) -> float:
        """Gilbert-Elliott P(bad -> good) = 1 / L: runs of losses last L packets on average."""
        return 1.0 / self.burst_len if self.burst_len > 0.0 else 1.0

    def rto_s(self) -> float:
        """First retransmission timeout of the emulated path [s]: rto_min + 2 d."""
        return (self.rto_min_ms + 2.0 * self.delay_ms) / 1000.0


class Delays:
    """The seeded per-chunk hold times of one direction (pure: no sockets, no clocks).

    Parameters
    ----------
    imp : Impairment
    rng : numpy.random.Generator
        The direction's own generator, so results do not depend on thread interleaving.
    """

    def __init__(self, imp: Impairment, rng: np.random.Generator) -> None:
        self.imp = imp
        self.rng = rng
        self._d_s = imp.delay_ms / 1000.0
        self._j_s = imp.jitter_ms / 1000.0
        self._last_release_s = -math.inf
        self._bad = False  # Gilbert-Elliott state
        self._last_draw_s = -math.inf  # when the continuous-time chain was last stepped
        self.outage: tuple[float, float] | None = None  # [start, end) on the caller's clock [s]
        self.lost_segments = 0  # lost transmissions (a chunk lost twice counts 2)
        self.held_chunks = 0  # chunks held for at least one retransmission
        self.outage_lost = 0  # of which lost to the outage

    def set_outage(self, start_s: float) -> None:
        """Place the impairment's outage at ``start_s + outage_at_s`` on the caller's clock."""
        if self.imp.outage_s > 0.0:
            t0 = start_s + self.imp.outage_at_s
            self.outage = (t0, t0 + self.imp.outage_s)

    def in_outage(self, at_s: float | None) -> bool:
        return self.outage is not None and at_s is not None and self.outage[0] <= at_s < self.outage[1]

    def lose(self, at_s: float | None = None) -> bool:
        """One packet's loss draw: independent with probability p, or the Gilbert-Elliott chain's
        next state (stepped once per packet, or with ``burst_s`` over the time since the last
        packet, ``at_s`` [s] on the caller's clock: bad = lost)."""
        p = self.imp.loss
        if p == 0.0:
            return False
        if self.imp.burst_s > 0.0:
            # continuous time: leave bad at rate mu = 1 / burst_s, enter at lambda = p mu / (1 - p);
            # over dt, P(bad | bad) = p + (1 - p) e^{-(lambda + mu) dt}, P(bad | good) = p (1 - e^{..})
            t = self._last_draw_s if at_s is None else float(at_s)
            dt = max(0.0, t - self._last_draw_s) if math.isfinite(self._last_draw_s) else math.inf
            self._last_draw_s = t
            decay = math.exp(-dt / (self.imp.burst_s * (1.0 - p))) if math.isfinite(dt) else 0.0
            stay = p + (1.0 - p) * decay if self._bad else p * (1.0 - decay)
            self._bad = bool(self.rng.random() < stay)
            return self._bad
        if self.imp.burst_len == 0.0:
            return bool(self.rng.random() < p)
        u = self.rng.random()
        self._bad = u >= self.imp.leave_bad if self._bad else u < self.imp.enter_bad
        return self._bad

    def transit_s(self) -> float:
        """d + U(-j, j), clipped at 0 [s]."""
        if self._j_s == 0.0:
            return self._d_s
        return max(0.0, self._d_s + float(self.rng.uniform(-self._j_s, self._j_s)))

    def retransmission_s(self, nbytes: int, at_s: float | None = None) -> float:
        """Extra hold [s] of a chunk of ``nbytes`` sent at ``at_s`` from lost segments (0 when
        none is lost); ``at_s`` only matters for an outage."""
        p = self.imp.loss
        outage = self.in_outage(at_s)
        if p == 0.0 and not outage:
            return 0.0
        segments = max(1, math.ceil(nbytes / self.imp.mss_bytes))
        if outage:
            self.outage_lost += 1
        elif self.imp.burst_len == 0.0 and self.imp.burst_s == 0.0:
            # P(some segment of the chunk lost) = 1 - (1 - p)^segments
            if self.rng.random() >= 1.0 - (1.0 - p) ** segments:
                return 0.0
        elif not any([self.lose(at_s) for _ in range(segments)]):  # every segment steps the chain
            return 0.0
        self.held_chunks += 1
        extra, rto = 0.0, self.imp.rto_s()
        for _ in range(_MAX_BACKOFFS):
            extra += rto
            self.lost_segments += 1
            if at_s is not None and self.in_outage(at_s + extra):
                self.outage_lost += 1
                rto *= 2.0
                continue
            if not self.lose(None if at_s is None else at_s + extra):  # the retransmission got through
                break
            rto *= 2.0
        return extra

    def tcp_release_s(self, arrival_s: float, nbytes: int) -> float:
        """When a TCP chunk that arrived at ``arrival_s`` may be written on (in order)."""
        # release_i = max(arrival_i + transit_i + retransmission_i, release_{i-1})
        release = max(arrival_s + self.transit_s() + self.retransmission_s(nbytes, arrival_s),
                      self._last_release_s)
        self._last_release_s = release
        return release

    def udp_release_s(self, arrival_s: float) -> float | None:
        """When a datagram may be sent on, or None when it is lost."""
        if self.in_outage(arrival_s):
            self.lost_segments += 1
            self.outage_lost += 1
            return None
        if self.lose(arrival_s):
            self.lost_segments += 1
            return None
        release = arrival_s + self.transit_s()
        if not self.imp.reorder:
            release = max(release, self._last_release_s)
            self._last_release_s = release
        return release


@dataclass
class DirectionStats:
    chunks: int = 0
    bytes: int = 0
    lost: int = 0  # TCP: segment losses emulated (each retransmission); UDP: datagrams dropped
    held: int = 0  # TCP: chunks held for a retransmission
    overflow: int = 0  # UDP: datagrams dropped because the queue was full


@dataclass
class RelayStats:
    """Counters of a relay: connections accepted and each direction's traffic."""

    connections: int = 0
    failed_connects: int = 0
    up: DirectionStats = field(default_factory=DirectionStats)  # client -> target
    down: DirectionStats = field(default_factory=DirectionStats)  # target -> client


def _endpoint(proto: str, addr: tuple[str, int]) -> str:
    return f"{proto}/{addr[0]}:{addr[1]}"


class _Pump:
    """One TCP direction: a reader thread stamps and queues chunks, a writer releases them."""

    def __init__(self, conn: _Connection, src: socket.socket, dst: socket.socket, delays: Delays,
                 stats: DirectionStats, max_buffer_bytes: int, lock: threading.Lock) -> None:
        self.conn, self.src, self.dst = conn, src, dst
        self.delays, self.stats, self.max_buffer = delays, stats, max_buffer_bytes
        self._stats_lock = lock
        self._queue: deque[tuple[float, bytes | None]] = deque()  # (release, data); None = EOF
        self._held = 0
        self._cond = threading.Condition()
        self._done = False
        self.threads = [
            threading.Thread(target=self._read, daemon=True, name="relay-read"),
            threading.Thread(target=self._write, daemon=True, name="relay-write"),
        ]

    def start(self) -> None:
        for t in self.threads:
            t.start()

    def stop(self) -> None:
        with self._cond:
            self._done = True
            self._cond.notify_all()

    def _read(self) -> None:
        try:
            while True:
                data = self.src.recv(_CHUNK_BYTES)
                now = time.monotonic()
                with self._cond:
                    if self._done:
                        return
                    before = self.delays.lost_segments, self.delays.held_chunks
                    release = self.delays.tcp_release_s(now, len(data)) if data else (
                        max(now, self._queue[-1][0]) if self._queue else now)
                    self._queue.append((release, data or None))
                    self._held += len(data)
                    self._cond.notify_all()
                    with self._stats_lock:
                        self.stats.chunks += 1 if data else 0
                        self.stats.bytes += len(data)
                        self.stats.lost += self.delays.lost_segments - before[0]
                        self.stats.held += self.delays.held_chunks - before[1]
                    if not data:
                        return
                    while self._held > self.max_buffer and not self._done:  # back-pressure
                        self._cond.wait()
        except OSError:
            self.conn.close()

    def _write(self) -> None:
        try:
            while True:
                with self._cond:
                    while not self._done:
                        if self._queue:
                            wait = self._queue[0][0] - time.monotonic()
                            if wait <= 0.0:
                                break
                            self._cond.wait(wait)
                        else:
                            self._cond.wait()
                    if self._done:
                        return
                    _, data = self._queue.popleft()
                    self._held -= len(data) if data else 0
                    self._cond.notify_all()
                if data is None:
                    self.dst.shutdown(socket.SHUT_WR)
                    self.conn.half_closed()
                    return
                self.dst.sendall(data)
        except OSError:
            self.conn.close()


class _Connection:
    def __init__(self, relay: TcpRelay, client: socket.socket, upstream: socket.socket, index: int) -> None:
        self.relay = relay
        self.sockets = (client, upstream)
        self._lock = threading.Lock()
        self._closed = False
        self._half = 0
        seeds = np.random.SeedSequence([relay.seed, index]).spawn(2)
        delays = (Delays(relay.upstream, np.random.default_rng(seeds[0])),
                  Delays(relay.downstream, np.random.default_rng(seeds[1])))
        for d in delays:
            d.set_outage(relay.started_s)
            if relay.outage_window is not None:
                d.outage = relay.outage_window
        self.pumps = (
            _Pump(self, client, upstream, delays[0], relay.stats.up, relay.max_buffer_bytes, relay._lock),
            _Pump(self, upstream, client, delays[1], relay.stats.down, relay.max_buffer_bytes, relay._lock),
        )

    def start(self) -> None:
        for p in self.pumps:
            p.start()

    def half_closed(self) -> None:
        with self._lock:
            self._half += 1
            both = self._half == 2
        if both:
            self.close()

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        for p in self.pumps:
            p.stop()
        for s in self.sockets:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()
        self.relay._forget(self)


class TcpRelay:
    """Forward TCP connections from ``listen`` to ``target`` through an emulated link.

    Parameters
    ----------
    target : (host, port)
        Where every accepted connection is forwarded (e.g. a Zenoh session's listen endpoint).
    upstream : Impairment
        Applied to bytes from the connecting side to the target.
    downstream : Impairment, optional
        Applied to bytes coming back; default: the same as ``upstream`` (both directions, as
        netem on a shared interface).
    listen : (host, port)
        Where the relay listens; port 0 picks a free one (see :attr:`address`).
    seed : int
        Seed of every draw; connection c's directions use SeedSequence([seed, c]).
    max_buffer_bytes : int
        Bytes held per direction before the relay stops reading.

    Use as a context manager, or call :meth:`start` and :meth:`stop`.
    """

    def __init__(
        self,
        target: tuple[str, int],
        upstream: Impairment | None = None,
        downstream: Impairment | None = None,
        *,
        listen: tuple[str, int] = ("127.0.0.1", 0),
        seed: int = 0,
        max_buffer_bytes: int = 4 << 20,
        connect_timeout_s: float = 2.0,
    ) -> None:
        if max_buffer_bytes < _CHUNK_BYTES:
            raise ValueError(f"max_buffer_bytes: must be >= {_CHUNK_BYTES}, got {max_buffer_bytes}")
        self.target = (str(target[0]), int(target[1]))
        self.upstream = upstream or Impairment()
        self.downstream = downstream if downstream is not None else self.upstream
        self.seed = int(seed)
        self.max_buffer_bytes = int(max_buffer_bytes)
        self.connect_timeout_s = float(connect_timeout_s)
        self.stats = RelayStats()
        self._lock = threading.Lock()
        self._connections: set[_Connection] = set()
        self._accepted = 0
        self._sock = socket.create_server(listen, reuse_port=False)
        self._wake_r, self._wake_w = socket.socketpair()
        self._thread = threading.Thread(target=self._accept, daemon=True, name="tcp-relay")
        self._stopped = threading.Event()
        self._started = False
        self.started_s = time.monotonic()  # t0 of the outage (reset by start())
        self.started_wall_s = time.time()
        self.outage_window: tuple[float, float] | None = None  # set by start_outage()

    @property
    def address(self) -> tuple[str, int]:
        host, port = self._sock.getsockname()[:2]
        return host, port

    @property
    def endpoint(self) -> str:
        """The Zenoh endpoint to connect to instead of the target: ``tcp/host:port``."""
        return _endpoint("tcp", self.address)

    def start(self) -> TcpRelay:
        if not self._started:
            self._started = True
            self.started_s, self.started_wall_s = time.monotonic(), time.time()
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop accepting, close every forwarded connection (bytes still held are dropped)."""
        if self._stopped.is_set():
            return
        self._stopped.set()
        self._wake_w.send(b"x")
        if self._started:
            self._thread.join(timeout=5.0)
        self._sock.close()
        with self._lock:
            conns = list(self._connections)
        for c in conns:
            c.close()
        self._wake_r.close()
        self._wake_w.close()

    def start_outage(self, duration_s: float) -> float:
        """Lose every packet of both directions from now for ``duration_s`` [s] (live connections
        and later ones); returns the outage's start on the wall clock [s]."""
        now = time.monotonic()
        self.outage_window = (now, now + float(duration_s))
        with self._lock:
            conns = list(self._connections)
        for conn in conns:
            for pump in conn.pumps:
                pump.delays.outage = self.outage_window
        return time.time()

    def __enter__(self) -> TcpRelay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _forget(self, conn: _Connection) -> None:
        with self._lock:
            self._connections.discard(conn)

    def _accept(self) -> None:
        while not self._stopped.is_set():
            ready, _, _ = select.select([self._sock, self._wake_r], [], [])
            if self._wake_r in ready or self._stopped.is_set():
                return
            try:
                client, _ = self._sock.accept()
            except OSError:
                continue
            try:
                upstream = socket.create_connection(self.target, timeout=self.connect_timeout_s)
                upstream.settimeout(None)
            except OSError as exc:
                log.warning("relay %s: cannot reach %s: %s", self.endpoint, self.target, exc)
                with self._lock:
                    self.stats.failed_connects += 1
                client.close()
                continue
            for s in (client, upstream):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn = _Connection(self, client, upstream, self._accepted)
            self._accepted += 1
            with self._lock:
                self.stats.connections += 1
                self._connections.add(conn)
            conn.start()


class UdpRelay:
    """Forward UDP datagrams from ``listen`` to ``target`` and the answers back, impaired.

    Each client address gets its own socket towards the target, so answers find their way
    back. Datagrams are delayed independently (reordering allowed) and dropped with the loss
    probability; at most ``max_queue`` are held, further ones are dropped and counted.
    Parameters as :class:`TcpRelay` (``rto_min_ms`` and ``mss_bytes`` are not used).
    """

    def __init__(
        self,
        target: tuple[str, int],
        upstream: Impairment | None = None,
        downstream: Impairment | None = None,
        *,
        listen: tuple[str, int] = ("127.0.0.1", 0),
        seed: int = 0,
        max_queue: int = 10_000,
    ) -> None:
        self.target = (str(target[0]), int(target[1]))
        self.upstream = upstream or Impairment()
        self.downstream = downstream if downstream is not None else self.upstream
        self.max_queue = int(max_queue)
        self.stats = RelayStats()
        seeds = np.random.SeedSequence([int(seed), 0]).spawn(2)
        self._up = Delays(self.upstream, np.random.default_rng(seeds[0]))
        self._down = Delays(self.downstream, np.random.default_rng(seeds[1]))
        self.started_s, self.started_wall_s = time.monotonic(), time.time()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(listen)
        self._peers: dict[tuple[str, int], socket.socket] = {}  # client address -> its socket
        self._client_of: dict[socket.socket, tuple[str, int]] = {}
        self._heap: list[tuple[float, int, socket.socket, tuple[str, int], bytes]] = []
        self._order = 0
        self._cond = threading.Condition()
        self._wake_r, self._wake_w = socket.socketpair()
        self._stopped = threading.Event()
        self._threads = [
            threading.Thread(target=self._receive, daemon=True, name="udp-relay-recv"),
            threading.Thread(target=self._send, daemon=True, name="udp-relay-send"),
        ]
        self._started = False

    @property
    def address(self) -> tuple[str, int]:
        host, port = self._sock.getsockname()[:2]
        return host, port

    @property
    def endpoint(self) -> str:
        return _endpoint("udp", self.address)

    def start(self) -> UdpRelay:
        if not self._started:
            self._started = True
            self.started_s, self.started_wall_s = time.monotonic(), time.time()
            self._up.set_outage(self.started_s)
            self._down.set_outage(self.started_s)
            for t in self._threads:
                t.start()
        return self

    def stop(self) -> None:
        if self._stopped.is_set():
            return
        self._stopped.set()
        self._wake_w.send(b"x")
        with self._cond:
            self._cond.notify_all()
        if self._started:
            for t in self._threads:
                t.join(timeout=5.0)
        for s in [self._sock, *self._peers.values(), self._wake_r, self._wake_w]:
            s.close()

    def start_outage(self, duration_s: float) -> float:
        """As :meth:`TcpRelay.start_outage`: every datagram of both directions lost from now."""
        now = time.monotonic()
        self._up.outage = self._down.outage = (now, now + float(duration_s))
        return time.time()

    def end_outage(self) -> None:
        """End an outage now (datagrams arriving from now on pass again)."""
        self._up.outage = self._down.outage = None

    def __enter__(self) -> UdpRelay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _schedule(self, delays: Delays, stats: DirectionStats, out: socket.socket,
                  to: tuple[str, int], data: bytes) -> None:
        now = time.monotonic()
        with self._cond:
            stats.chunks += 1
            stats.bytes += len(data)
            release = delays.udp_release_s(now)
            if release is None:
                stats.lost += 1
                return
            if len(self._heap) >= self.max_queue:
                stats.overflow += 1
                return
            heapq.heappush(self._heap, (release, self._order, out, to, data))
            self._order += 1
            self._cond.notify_all()

    def _receive(self) -> None:
        while not self._stopped.is_set():
            ready, _, _ = select.select([self._sock, self._wake_r, *self._client_of], [], [])
            if self._wake_r in ready:
                return
            for s in ready:
                try:
                    data, addr = s.recvfrom(_CHUNK_BYTES)
                except OSError:
                    continue
                if s is self._sock:
                    peer = self._peers.get(addr)
                    if peer is None:
                        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                        peer.bind((self.address[0], 0))
                        self._peers[addr] = peer
                        self._client_of[peer] = addr
                        self.stats.connections += 1
                    self._schedule(self._up, self.stats.up, peer, self.target, data)
                else:
                    self._schedule(self._down, self.stats.down, self._sock, self._client_of[s], data)

    def _send(self) -> None:
        while True:
            with self._cond:
                while not self._stopped.is_set():
                    if self._heap:
                        wait = self._heap[0][0] - time.monotonic()
                        if wait <= 0.0:
                            break
                        self._cond.wait(wait)
                    else:
                        self._cond.wait()
                if self._stopped.is_set():
                    return
                _, _, out, to, data = heapq.heappop(self._heap)
            try:
                out.sendto(data, to)
            except OSError:
                pass


def parse_hostport(text: str) -> tuple[str, int]:
    """``host:port``, ``tcp/host:port`` or ``udp/host:port`` -> (host, port); ValueError if not."""
    body = text.split("/", 1)[1] if "/" in text else text
    host, sep, port = body.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"expected host:port, got {text!r}")
    return host, int(port)
