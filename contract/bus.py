"""The transport seam: a small bus interface and its in-memory lockstep implementation.

Services talk only to a :class:`Bus`: ``publish(key, msg)``, ``subscribe(key_expr)``,
``wait(subs, deadline_s)`` for data until a deadline, and liveliness tokens. Two
implementations share everything above the transport:

- :class:`MemoryBus` (here), participants of one :class:`MemoryHub`: the in-process runner's
  bus. Single-threaded and deterministic: messages go through the same codec (encode ->
  bytes -> decode), are delivered at once or ``delay_steps`` steps later, and are lost with a
  seeded probability (:class:`Fault`).
- :class:`contract.zenoh_bus.ZenohBus`: the same interface over a Zenoh session.

Subscriptions queue raw bytes; decoding happens in the caller's :meth:`Subscription.take`, so
a transport thread never does real work. A message the decoder rejects is dropped and counted
in :class:`BusStats` by reason; nothing malformed raises into a service loop.
"""

from __future__ import annotations

import heapq
import threading
from collections import Counter, deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from contract.keys import intersects
from contract.messages import Message
from contract.wire import Decoder, Envelope, Reason, encode, message_type


@dataclass(frozen=True)
class Received:
    """One accepted message with where and when it came from.

    ``send_time_s`` is the publisher's clock (header), ``recv_time_s`` this bus's wall clock
    when the bytes arrived (virtual time on the :class:`MemoryBus`).
    """

    key: str
    msg: Message
    seq: int
    send_time_s: float
    recv_time_s: float


@dataclass
class BusStats:
    """Counters of one bus. ``dropped`` is everything sent to us that we could not use."""

    published: int = 0
    accepted: int = 0
    rejected: Counter = field(default_factory=Counter)  # Reason -> count
    overflow: int = 0  # samples pushed out of a full queue before anyone took them
    lost: int = 0  # MemoryBus: messages this participant sent that a loss fault removed

    def by_reason(self) -> tuple[int, ...]:
        """``rejected`` as Telemetry carries it: one count per Reason, in Reason order."""
        return tuple(int(self.rejected.get(r, 0)) for r in Reason)

    @property
    def dropped(self) -> int:
        """Received messages we could not use: rejected by the decoder or pushed out of a queue."""
        return sum(self.rejected.values()) + self.overflow


class Subscription:
    """Samples of one key expression, queued as bytes until :meth:`take` decodes them.

    ``latest_only`` keeps just the newest sample (a state stream: poses); otherwise up to
    ``depth`` samples in arrival order, the oldest pushed out (and counted) when full.
    """

    def __init__(self, bus: Bus, key_expr: str, latest_only: bool, depth: int) -> None:
        self.bus = bus
        self.key_expr = key_expr
        self.latest_only = latest_only
        self._queue: deque[tuple[str, bytes, float]] = deque(maxlen=1 if latest_only else depth)
        self._closed = False

    def _push(self, key: str, data: bytes, recv_time_s: float) -> None:
        """Called by the transport (possibly on its own thread): queue and wake waiters."""
        with self.bus._cond:
            if self._closed:
                return
            if not self.latest_only and len(self._queue) == self._queue.maxlen:
                self.bus.stats.overflow += 1
            self._queue.append((key, data, recv_time_s))
            if self in self.bus._armed:  # wake the loop only if it waits for this subscription
                self.bus._cond.notify_all()

    def pending(self) -> bool:
        """Whether samples are waiting to be taken."""
        return bool(self._queue)

    def take(self) -> list[Received]:
        """Decode and return every queued sample, oldest first; rejected ones are counted."""
        if not self._queue:  # nothing queued (a sample pushed just now is taken next time)
            return []
        with self.bus._cond:
            raw = list(self._queue)
            self._queue.clear()
        out = []
        for key, data, t_s in raw:
            got = self.bus.decoder.decode(data)
            if isinstance(got, Envelope):
                out.append(Received(key, got.msg, got.seq, got.send_time_s, t_s))
            else:
                self.bus._count_rejected(got.reason)
        with self.bus._cond:
            self.bus.stats.accepted += len(out)
        return out

    def take_raw(self) -> list[tuple[str, bytes, float]]:
        """Every queued sample as it arrived, ``(key, bytes, recv_time_s)``, oldest first, not
        decoded (a recorder keeps what travelled, also what the decoder would reject)."""
        if not self._queue:
            return []
        with self.bus._cond:
            raw = list(self._queue)
            self._queue.clear()
        return raw

    def latest(self) -> Received | None:
        """The newest valid sample queued (the rest are discarded), or None."""
        got = self.take()
        return got[-1] if got else None

    def refresh(self) -> None:
        """Ask every :class:`Latch` on the network for what it holds under this key expression;
        the answers arrive in this queue like any sample (on Zenoh: shortly, on Zenoh's thread)."""
        self.bus._query(self)

    def close(self) -> None:
        with self.bus._cond:
            self._closed = True
            self._queue.clear()
        self.bus._detach(self)


class Latch:
    """The newest sample of every key under ``key_expr``, held to answer queries (a latched
    publication): a service that (re)starts asks with ``subscribe(..., latched=True)`` and gets
    the current state at once instead of waiting for the next publication.

    It holds raw bytes as they arrived (its own bus's publications included) and decodes
    nothing: the asker's decoder checks them like any sample.
    """

    def __init__(self, bus: Bus, key_expr: str) -> None:
        self.bus = bus
        self.key_expr = key_expr
        self._held: dict[str, bytes] = {}

    def keep(self, key: str, data: bytes) -> None:
        """Called by the transport (possibly on its own thread)."""
        with self.bus._cond:
            self._held[key] = data

    def held(self, key_expr: str) -> list[tuple[str, bytes]]:
        """What is held under keys that intersect ``key_expr``."""
        with self.bus._cond:
            return [(k, d) for k, d in self._held.items() if intersects(key_expr, k)]

    def close(self) -> None:
        self.bus._detach_latch(self)


class AliveWatch:
    """The set of liveliness tokens alive under a key expression.

    :meth:`alive` returns the current keys; :meth:`pending` is True while a change has not
    been looked at, so :meth:`Bus.wait` wakes up when a token appears or goes.
    """

    def __init__(self, bus: Bus, key_expr: str) -> None:
        self.bus = bus
        self.key_expr = key_expr
        self._alive: set[str] = set()
        self._changed = False

    def _event(self, key: str, present: bool) -> None:
        with self.bus._cond:
            if present:
                self._alive.add(key)
            else:
                self._alive.discard(key)
            self._changed = True
            if self in self.bus._armed:
                self.bus._cond.notify_all()

    def pending(self) -> bool:
        return self._changed

    def alive(self) -> frozenset[str]:
        with self.bus._cond:
            self._changed = False
            return frozenset(self._alive)

    def close(self) -> None:
        self.bus._detach(self)


class Token:
    """A declared liveliness token; :meth:`undeclare` removes it (also done by the bus's close)."""

    def __init__(self, bus: Bus, key: str) -> None:
        self.bus = bus
        self.key = key
        self.live = True

    def undeclare(self) -> None:
        if self.live:
            self.live = False
            self.bus._undeclare_token(self)


class Bus:
    """What services need from a transport. Subclasses implement the ``_``-methods.

    Parameters
    ----------
    decoder : Decoder
        Checks every received message against the fleet (name, N, H).
    queue_depth : int
        Default depth of queued subscriptions.
    """

    def __init__(self, decoder: Decoder, queue_depth: int = 64) -> None:
        self.decoder = decoder
        self.fleet = decoder.fleet
        self.queue_depth = queue_depth
        self.stats = BusStats()
        self._cond = threading.Condition()
        # What waiting threads wait for, with how many threads wait for it (under _cond): a
        # sample for anything else is queued without waking anyone (see _arm).
        self._armed: Counter = Counter()
        self._seq: dict[str, int] = {}

    # -- the interface ---------------------------------------------------------------------
    def now_s(self) -> float:
        """The clock deadlines are measured on [s]."""
        raise NotImplementedError

    def wall_s(self) -> float:
        """The clock put into headers as send time [s]."""
        raise NotImplementedError

    def publish(self, key: str, msg: Message) -> None:
        """Encode and send one message on a concrete key (sequence numbers per key)."""
        seq = self._seq.get(key, 0)
        self._seq[key] = seq + 1
        data = encode(msg, fleet=self.fleet, seq=seq, send_time_s=self.wall_s())
        with self._cond:
            self.stats.published += 1
        self._send(key, data, message_type(msg))

    def publish_raw(self, key: str, data: bytes) -> None:
        """Send bytes as they are (tools, fault injection, tests of the decoder path)."""
        with self._cond:
            self.stats.published += 1
        self._send(key, bytes(data), None)

    def subscribe(
        self, key_expr: str, *, latest_only: bool = False, depth: int | None = None, latched: bool = False
    ) -> Subscription:
        """A subscription; ``latest_only`` for state streams, else a queue of ``depth``.

        ``latched``: also ask the network's :class:`Latch` es for the current values at once
        (:meth:`Subscription.refresh`), for state that is published once (the operator's).
        """
        sub = Subscription(self, key_expr, latest_only, depth or self.queue_depth)
        self._attach(sub)
        if latched:
            sub.refresh()
        return sub

    def latch(self, key_expr: str) -> Latch:
        """Hold the newest sample of every key under ``key_expr`` and answer queries with it."""
        latch = Latch(self, key_expr)
        self._attach_latch(latch)
        return latch

    def wait(self, waitables: Sequence[Subscription | AliveWatch], deadline_s: float) -> bool:
        """Block until one of ``waitables`` is pending or the clock reaches ``deadline_s``.

        Returns True if something is pending. On the lockstep :class:`MemoryBus` this never
        blocks: what has not arrived yet is late by definition.
        """
        raise NotImplementedError

    def declare_token(self, key: str) -> Token:
        """Announce this service as alive under ``key`` until undeclared or closed."""
        raise NotImplementedError

    def watch_alive(self, key_expr: str) -> AliveWatch:
        """Follow the liveliness tokens under ``key_expr`` (already present ones included)."""
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- for subclasses ----------------------------------------------------------------------
    def _send(self, key: str, data: bytes, mtype: object) -> None:
        raise NotImplementedError

    def _attach(self, sub: Subscription) -> None:
        raise NotImplementedError

    def _detach(self, item: Subscription | AliveWatch) -> None:
        raise NotImplementedError

    def _undeclare_token(self, token: Token) -> None:
        raise NotImplementedError

    def _attach_latch(self, latch: Latch) -> None:
        raise NotImplementedError

    def _detach_latch(self, latch: Latch) -> None:
        raise NotImplementedError

    def _query(self, sub: Subscription) -> None:
        raise NotImplementedError

    def _count_rejected(self, reason: Reason) -> None:
        with self._cond:
            self.stats.rejected[reason] += 1

    def _arm(self, waitables: Sequence[Subscription | AliveWatch]) -> None:
        """A thread starts waiting for ``waitables`` (call under ``_cond``)."""
        self._armed.update(waitables)

    def _disarm(self, waitables: Sequence[Subscription | AliveWatch]) -> None:
        """It stopped waiting (under ``_cond``); entries at zero go, so closed ones are not kept."""
        self._armed.subtract(waitables)
        for w in waitables:
            if self._armed[w] <= 0:
                self._armed.pop(w, None)

    def reject(self, reason: Reason) -> None:
        """Count a message that decoded but cannot be used where it came (a plan of robot 3 on
        robot 1's key): dropped like any malformed one, in ``stats.rejected``."""
        self._count_rejected(reason)


@dataclass(frozen=True)
class Fault:
    """Injected on the :class:`MemoryBus` for every message published on a key that
    intersects ``key_expr``: delivery ``delay_steps`` steps later, loss with probability
    ``loss`` (drawn from the bus's seeded generator, in publish order)."""

    key_expr: str
    delay_steps: int = 0
    loss: float = 0.0

    def __post_init__(self) -> None:
        if self.delay_steps < 0:
            raise ValueError(f"delay_steps: must be >= 0, got {self.delay_steps}")
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"loss: must be in [0, 1], got {self.loss}")


class MemoryHub:
    """The in-process runner's lockstep network: every :class:`MemoryBus` connected to one
    hub sees the others' messages and liveliness tokens (as Zenoh sessions of one fleet do).

    Time is the step index: :meth:`set_step` moves it (virtual clock k * ts_s) and releases
    the delayed messages that are due. Everything is deterministic for a given seed and
    publish order.

    Parameters
    ----------
    ts_s : float
        Step length for the virtual clock [s].
    seed : int
        Seed of the loss draws.
    faults : iterable of Fault
        Delay and loss per key expression; the first fault that matches a key applies.
    """

    def __init__(self, *, ts_s: float = 0.2, seed: int = 0, faults: Iterable[Fault] = ()) -> None:
        self.ts_s = ts_s
        self.k = 0
        self.faults = tuple(faults)
        self._rng = np.random.default_rng(seed)
        self._buses: list[MemoryBus] = []
        self._tokens: list[Token] = []
        self._delayed: list[tuple[int, int, str, bytes]] = []  # (due step, order, key, data)
        self._order = 0
        self._fault_of: dict[str, Fault | None] = {}
        self.lost = 0  # messages removed by loss faults, all publishers

    def connect(self, decoder: Decoder, *, queue_depth: int = 64) -> MemoryBus:
        """A new participant (one per service, like one Zenoh session per process)."""
        bus = MemoryBus(self, decoder, queue_depth=queue_depth)
        self._buses.append(bus)
        return bus

    def set_step(self, k: int) -> None:
        """Advance the virtual clock to step k and deliver what is due by then."""
        if k < self.k:
            raise ValueError(f"k: steps only go forward ({self.k} -> {k})")
        self.k = k
        while self._delayed and self._delayed[0][0] <= k:
            _, _, key, data = heapq.heappop(self._delayed)
            self._deliver(key, data)

    def now_s(self) -> float:
        return self.k * self.ts_s

    def in_flight(self) -> int:
        """Messages delayed and not yet delivered."""
        return len(self._delayed)

    def _fault(self, key: str) -> Fault | None:
        if key not in self._fault_of:
            self._fault_of[key] = next((f for f in self.faults if intersects(f.key_expr, key)), None)
        return self._fault_of[key]

    def _send(self, sender: MemoryBus, key: str, data: bytes) -> None:
        fault = self._fault(key)
        if fault is not None and fault.loss > 0.0 and self._rng.random() < fault.loss:
            self.lost += 1
            sender.stats.lost += 1
            return
        if fault is not None and fault.delay_steps > 0:
            heapq.heappush(self._delayed, (self.k + fault.delay_steps, self._order, key, data))
            self._order += 1
            return
        self._deliver(key, data)

    def _deliver(self, key: str, data: bytes) -> None:
        t_s = self.now_s()
        for bus in list(self._buses):
            for sub in list(bus._subs):
                if intersects(sub.key_expr, key):
                    sub._push(key, data, t_s)
            for latch in bus._latches:
                if intersects(latch.key_expr, key):
                    latch.keep(key, data)

    def _query(self, sub: Subscription) -> None:
        """Every participant's latches answer at once (a query on one Zenoh network)."""
        t_s = self.now_s()
        for bus in list(self._buses):
            for latch in bus._latches:
                for key, data in latch.held(sub.key_expr):
                    sub._push(key, data, t_s)

    def _token_event(self, key: str, present: bool) -> None:
        for bus in self._buses:
            for w in bus._watches:
                if intersects(w.key_expr, key):
                    w._event(key, present)


class MemoryBus(Bus):
    """One participant of a :class:`MemoryHub`; made by :meth:`MemoryHub.connect`.

    Never blocks: :meth:`wait` reports whether something is pending right now, because in
    lockstep whatever has not arrived yet is late by definition (it is delayed to a later
    step or lost), and the caller falls back to its candidate at once.
    """

    def __init__(self, hub: MemoryHub, decoder: Decoder, *, queue_depth: int = 64) -> None:
        super().__init__(decoder, queue_depth)
        self.hub = hub
        self._subs: list[Subscription] = []
        self._watches: list[AliveWatch] = []
        self._latches: list[Latch] = []
        self._closed = False

    def now_s(self) -> float:
        return self.hub.now_s()

    def wall_s(self) -> float:
        return self.hub.now_s()

    def wait(self, waitables: Sequence[Subscription | AliveWatch], deadline_s: float) -> bool:
        return any(w.pending() for w in waitables)

    def _send(self, key: str, data: bytes, mtype: object) -> None:
        if not self._closed:
            self.hub._send(self, key, data)

    def _attach(self, sub: Subscription) -> None:
        self._subs.append(sub)

    def _detach(self, item: Subscription | AliveWatch) -> None:
        for group in (self._subs, self._watches):
            if item in group:
                group.remove(item)  # type: ignore[arg-type]

    def _attach_latch(self, latch: Latch) -> None:
        self._latches.append(latch)

    def _detach_latch(self, latch: Latch) -> None:
        if latch in self._latches:
            self._latches.remove(latch)

    def _query(self, sub: Subscription) -> None:
        if not self._closed:
            self.hub._query(sub)

    def declare_token(self, key: str) -> Token:
        token = Token(self, key)
        present = any(t.key == key for t in self.hub._tokens)
        self.hub._tokens.append(token)
        if not present:
            self.hub._token_event(key, True)
        return token

    def _undeclare_token(self, token: Token) -> None:
        if token in self.hub._tokens:
            self.hub._tokens.remove(token)
        if not any(t.key == token.key for t in self.hub._tokens):
            self.hub._token_event(token.key, False)

    def watch_alive(self, key_expr: str) -> AliveWatch:
        watch = AliveWatch(self, key_expr)
        self._watches.append(watch)
        for key in sorted({t.key for t in self.hub._tokens}):
            if intersects(key_expr, key):
                watch._event(key, True)
        return watch

    def close(self) -> None:
        """Leave the hub: tokens vanish (watchers see it), subscriptions stop."""
        if self._closed:
            return
        self._closed = True
        for t in [t for t in self.hub._tokens if t.bus is self]:
            t.undeclare()
        self._subs.clear()
        self._watches.clear()
        self._latches.clear()
        if self in self.hub._buses:
            self.hub._buses.remove(self)
