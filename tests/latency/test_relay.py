"""The impairment relay over real sockets on 127.0.0.1: the delay it adds, its jitter bounds,
TCP loss as a retransmission hold with an intact stream, UDP loss, and the seeded draws.

On a loaded host a thread's wake-up may come late, and a relayed frame wakes two more threads
than a straight one (the relay's reader and writer). The live measurements therefore take a
control in the same test, the same frames through a relay that adds nothing, and allow for the
host what that control met: its median's excess over its fastest frame, its frames that waited
as long as a retransmission. The delay a relay adds is judged twice: between the fastest frames
of both (the host only ever adds, so these show the relay's hold alone) and between the medians,
within the fixed tolerance plus the control's own excess. On a quiet host the allowances are a
few hundredths of a millisecond."""

from __future__ import annotations

import math
import socket
import struct
import threading
import time

import numpy as np
import pytest

from palanquin.latency.relay import Delays, Impairment, TcpRelay, UdpRelay, parse_hostport

_PAUSE = threading.Event()  # never set: wait(x) paces traffic, it synchronises nothing

FRAME = struct.Struct("<Id")  # index, sender's monotonic time


class StampSink:
    """A TCP server that reads FRAME records and notes when each arrived (same clock)."""

    def __init__(self) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.arrivals: list[tuple[int, float, float]] = []  # (index, sent, received)
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    @property
    def address(self) -> tuple[str, int]:
        return self.server.getsockname()

    def _serve(self) -> None:
        conn, _ = self.server.accept()
        buf = b""
        with conn:
            while True:
                data = conn.recv(65536)
                now = time.monotonic()
                if not data:
                    break
                buf += data
                while len(buf) >= FRAME.size:
                    i, sent = FRAME.unpack_from(buf)
                    self.arrivals.append((i, sent, now))
                    buf = buf[FRAME.size :]
        self.done.set()

    def close(self) -> None:
        self.server.close()


def send_stamped(address: tuple[str, int], count: int, spacing_s: float) -> None:
    """Send ``count`` frames, one every ``spacing_s`` (paced by the clock, not by sleeping alone)."""
    with socket.create_connection(address) as s:
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        start = time.monotonic()
        for i in range(count):
            due = start + i * spacing_s
            while (now := time.monotonic()) < due:
                _PAUSE.wait(min(due - now, 0.002))  # pacing the sender by the clock
            s.sendall(FRAME.pack(i, time.monotonic()))


def frames(imp: Impairment | None, count: int, spacing_s: float, seed: int = 0) -> np.ndarray:
    """(count, 2) send and receive times of frames sent straight (imp None) or through a relay."""
    sink = StampSink()
    try:
        if imp is None:
            send_stamped(sink.address, count, spacing_s)
        else:
            with TcpRelay(sink.address, imp, seed=seed) as relay:
                send_stamped(relay.address, count, spacing_s)
                assert sink.done.wait(10.0), "the relay never closed the stream"
        assert sink.done.wait(10.0)
    finally:
        sink.close()
    idx = [a[0] for a in sink.arrivals]
    assert idx == list(range(count)), "the stream was reordered, lost or duplicated"
    return np.array([(a[1], a[2]) for a in sink.arrivals])


def one_way_s(imp: Impairment | None, count: int, spacing_s: float, seed: int = 0) -> np.ndarray:
    """(count,) one-way latencies [s]."""
    t = frames(imp, count, spacing_s, seed)
    return t[:, 1] - t[:, 0]


def host_excess_ms(control_s: np.ndarray) -> float:
    """What the host added to a typical frame of the control [ms]: its median over its fastest."""
    return 1000.0 * float(np.median(control_s) - np.min(control_s))


def test_tcp_relay_adds_the_configured_delay_within_one_millisecond_median() -> None:
    base = one_way_s(None, 60, 0.005)
    control = one_way_s(Impairment(), 60, 0.005)  # the relay's own threads, nothing added
    host_ms = host_excess_ms(control)
    for delay_ms in (5.0, 20.0):
        relayed = one_way_s(Impairment(delay_ms=delay_ms), 60, 0.005)
        added_ms = 1000.0 * (np.median(relayed) - np.median(base))
        assert abs(added_ms - delay_ms) < 1.0 + host_ms, (
            f"added {added_ms:.2f} ms for {delay_ms} ms (the host added {host_ms:.2f} ms to the control)")
        fastest_ms = 1000.0 * (np.min(relayed) - np.min(control))
        assert abs(fastest_ms - delay_ms) < 1.0, (
            f"the fastest frame: added {fastest_ms:.2f} ms for {delay_ms} ms")


def test_tcp_relay_jitter_stays_within_delay_plus_minus_jitter_and_keeps_order() -> None:
    # Frames 25 ms apart, more than 2 j, so the in-order rule never holds one behind another.
    control = one_way_s(Impairment(), 50, 0.025)
    lat_ms = 1000.0 * one_way_s(Impairment(delay_ms=15.0, jitter_ms=8.0), 50, 0.025, seed=3)
    assert lat_ms.min() > 15.0 - 8.0 - 0.5
    # a scheduling hiccup of the loaded machine may add to a few, never subtract: as much as it
    # added to the control's frames at the same percentile
    host_p90_ms = 1000.0 * float(np.percentile(control, 90) - np.min(control))
    assert np.percentile(lat_ms, 90) < 15.0 + 8.0 + 1.0 + host_p90_ms
    # uniform on [7, 23]: the sample spreads over most of the interval, centred on 15
    assert abs(np.median(lat_ms) - 15.5) < 3.5 + host_excess_ms(control)
    assert lat_ms.max() - lat_ms.min() > 8.0


def test_tcp_loss_holds_chunks_for_a_retransmission_timeout_and_delivers_every_byte() -> None:
    p, count, rto_ms = 0.2, 120, 10.0
    control = one_way_s(Impairment(), count, 0.025)  # the same frames through a relay that adds nothing
    sink = StampSink()
    with TcpRelay(sink.address, Impairment(loss=p, rto_min_ms=rto_ms), seed=11) as relay:
        send_stamped(relay.address, count, 0.025)
        assert sink.done.wait(10.0)
        held = relay.stats.up.held
    sink.close()
    assert [a[0] for a in sink.arrivals] == list(range(count)), "the stream was not delivered intact"
    lat_ms = 1000.0 * np.array([a[2] - a[1] for a in sink.arrivals])
    # Each 12-byte frame is one segment, held with probability p: 4.5 sigma binomial bounds.
    assert abs(held - count * p) < 4.5 * math.sqrt(count * p * (1 - p)), f"{held} held of {count}"
    # Every held frame waited at least the RTO; a loaded machine may delay a few others too: as
    # many as it delayed the control's frames by as much
    long = int(np.sum(lat_ms > rto_ms - 0.5))
    stalled = int(np.sum(1000.0 * (control - control.min()) > rto_ms - 0.5))
    assert held <= long <= held + max(3, count // 20) + stalled, (
        f"{long} frames waited >= RTO, {held} held, {stalled} of the control's waited as long")


def test_retransmission_hold_probability_grows_with_the_chunk_segments_and_backs_off() -> None:
    imp = Impairment(loss=0.05, delay_ms=10.0, rto_min_ms=200.0, mss_bytes=1000)
    d = Delays(imp, np.random.default_rng(5))
    draws = 40_000
    for nbytes, segments in ((100, 1), (5000, 5)):
        extra = np.array([d.retransmission_s(nbytes) for _ in range(draws)])
        expected = 1.0 - (1.0 - 0.05) ** segments
        got = np.mean(extra > 0)
        assert abs(got - expected) < 5 * math.sqrt(expected * (1 - expected) / draws)
        rto = 0.2 + 2 * 0.010
        # each held chunk waits rto, rto + 2 rto, ... : the possible sums of the backoff series
        assert np.allclose(np.unique(extra[extra > 0])[:2], [rto, 3 * rto])


def test_tcp_release_times_never_go_backwards() -> None:
    d = Delays(Impairment(delay_ms=5.0, jitter_ms=5.0, loss=0.1), np.random.default_rng(1))
    arrivals = np.cumsum(np.full(2000, 0.001))
    releases = np.array([d.tcp_release_s(t, 100) for t in arrivals])
    assert np.all(np.diff(releases) >= 0.0) and np.all(releases >= arrivals)


def test_the_same_seed_draws_the_same_delays() -> None:
    imp = Impairment(delay_ms=5.0, jitter_ms=3.0, loss=0.1)
    a, b = (Delays(imp, np.random.default_rng(9)) for _ in range(2))
    assert [a.tcp_release_s(0.01 * i, 500) for i in range(100)] == [b.tcp_release_s(0.01 * i, 500)
                                                                    for i in range(100)]


def test_udp_relay_drops_within_binomial_bounds_and_delays_what_it_passes() -> None:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(1.0)
    p, count = 0.1, 400
    got: list[tuple[int, float]] = []

    def read() -> None:  # concurrently, so the sink's socket buffer never overflows
        try:
            while len(got) < count:
                i, sent = FRAME.unpack(sink.recv(64))
                got.append((i, time.monotonic() - sent))
        except (TimeoutError, OSError):
            pass

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    with UdpRelay(sink.getsockname(), Impairment(delay_ms=10.0, loss=p), seed=2) as relay, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as src:
        for i in range(count):
            src.sendto(FRAME.pack(i, time.monotonic()), relay.address)
            if i % 10 == 9:
                _PAUSE.wait(0.001)  # pacing: bursts of 10, so the relay's receive thread keeps up
        reader.join(timeout=10.0)
        stats = relay.stats
    sink.close()
    sigma = math.sqrt(count * p * (1 - p))
    assert stats.up.overflow == 0
    assert len(got) == count - stats.up.lost
    assert abs(stats.up.lost - count * p) < 4.5 * sigma
    lat_ms = 1000.0 * np.array([g[1] for g in got])
    assert abs(np.median(lat_ms) - 10.0) < 1.5 and lat_ms.min() > 9.5


def test_udp_relay_routes_answers_back_to_the_client() -> None:
    echo = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    echo.bind(("127.0.0.1", 0))

    def serve() -> None:
        data, addr = echo.recvfrom(64)
        echo.sendto(data[::-1], addr)

    threading.Thread(target=serve, daemon=True).start()
    with UdpRelay(echo.getsockname()) as relay, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as c:
        c.settimeout(5.0)
        c.sendto(b"abc", relay.address)
        assert c.recvfrom(64) == (b"cba", relay.address)
    echo.close()


def test_stopping_a_relay_closes_its_connections() -> None:
    sink = socket.create_server(("127.0.0.1", 0))
    relay = TcpRelay(sink.getsockname(), Impairment(delay_ms=1.0)).start()
    client = socket.create_connection(relay.address)
    server_side, _ = sink.accept()
    relay.stop()
    server_side.settimeout(5.0)
    assert server_side.recv(10) == b""  # the relay closed its end towards the target
    client.close()
    server_side.close()
    sink.close()


@pytest.mark.parametrize(("field", "value"), [("delay_ms", -1.0), ("jitter_ms", math.nan), ("loss", 1.0),
                                              ("mss_bytes", 0)])
def test_impairment_rejects_values_outside_their_range(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        Impairment(**{field: value})


def test_parse_hostport_accepts_zenoh_endpoints() -> None:
    assert parse_hostport("tcp/127.0.0.1:7447") == ("127.0.0.1", 7447)
    assert parse_hostport("localhost:1") == ("localhost", 1)
    with pytest.raises(ValueError):
        parse_hostport("tcp/127.0.0.1")
