"""Lossy links (issue 16): which link a best-effort publisher really uses when a session has a
TCP and a UDP link, measured with the relays; the Gilbert-Elliott burst-loss model against its
analytic loss rate and burst length; the outage window."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from contract import keys
from contract.config.network import NetworkConfig
from contract.messages import Path, PoseFrame
from contract.wire import Decoder, encode
from contract.zenoh_bus import ZenohBus
from palanquin.latency.relay import Delays, Impairment, TcpRelay, UdpRelay

_PACE = threading.Event()  # never set: wait(x) paces the publisher (notes/zenoh.md: DROP queues need pacing)
FLEET, N = "lossy", 3
_WARM = 10**6  # k of the warm-up messages (not counted)


def _port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _frame(k: int) -> PoseFrame:
    n = N
    return PoseFrame(k, 0.0, np.zeros((n, 2)), np.zeros(n), np.zeros((n, 2)), np.ones(n), np.ones(n, bool))


class _Pair:
    """A router listening on tcp and udp; two sessions ("clients" here), each linked to it only
    through its own TCP and UDP relay.

    Each UDP relay starts forwarding only once its client's TCP link is up. Zenoh numbers the
    reliable messages of one priority in a single sequence across all links of a transport and
    its receiver drops any frame whose number is not the next (no reordering across links). When
    the UDP link came up first, the first link-state message went over it, the next one over the
    TCP link that joined a moment later, and whenever UDP was the slower path (the relay's thread
    on a loaded host) the later one overtook it and the first was dropped ("Frame with invalid SN
    dropped", then "Received LinkState ... with unknown link mapping 0" in Zenoh's log). Link
    state is sent only on change, so the router never learnt that peer and dropped all its
    declarations ("unknown routing context"): a subscription that never reached the publisher,
    in about 1 run in 10 with one core busy. With TCP first, every reliable message goes over
    TCP from the start and only best-effort ones ever take the UDP link.
    """

    def __init__(self, hot_reliability: str) -> None:
        tcp, udp = f"tcp/127.0.0.1:{_port()}", f"udp/127.0.0.1:{_port()}"
        dec = Decoder(FLEET, N, 10)
        self.router = ZenohBus.open(NetworkConfig(mode="router", listen=(tcp, udp)), dec, mode="router")
        self.relays = []
        self.clients = []
        for i in range(2):
            t = TcpRelay(("127.0.0.1", int(tcp.rsplit(":", 1)[1]))).start()
            u = UdpRelay(("127.0.0.1", int(udp.rsplit(":", 1)[1])))  # bound, not yet forwarding
            self.relays.append((t, u))
            # a router, as the sweep's agents: a Zenoh client keeps one link only
            net = NetworkConfig(mode="router", connect=(t.endpoint, u.endpoint), listen=("tcp/127.0.0.1:0",),
                                hot_reliability=hot_reliability)
            self.clients.append(ZenohBus.open(net, dec))
            deadline = self.clients[i].now_s() + 10.0
            while "tcp" not in self.links(i) and self.clients[i].now_s() < deadline:
                _PACE.wait(0.005)
            assert "tcp" in self.links(i), f"client {i}: no TCP link within 10 s ({self.links(i)})"
            u.start()  # the handshake datagrams waiting in its socket go on now

    def links(self, i: int) -> list[str]:
        return sorted(str(link.src).split("/")[0] for link in self.clients[i].session.info.links())

    def close(self) -> None:
        for c in self.clients:
            c.close()
        self.router.close()
        for t, u in self.relays:
            t.stop()
            u.stop()


def _bytes(relay) -> int:
    return relay.stats.up.bytes + relay.stats.down.bytes


def _deliver(pair: _Pair, publish, key: str, count: int, timeout_s: float = 10.0) -> int:
    """Publish ``count`` messages from client 0 (paced), return how many reached client 1."""
    sub = pair.clients[1].subscribe(key, depth=4 * count)
    got = 0
    deadline = pair.clients[1].now_s() + 10.0
    # the subscription must be known to the publisher's side before the counted messages
    while got == 0 and pair.clients[1].now_s() < deadline:
        publish(_WARM)
        pair.clients[1].wait([sub], pair.clients[1].now_s() + 0.05)
        got = len(sub.take())
    assert got > 0, (f"the subscriber never received a warm-up message; links {pair.links(0)} "
                     f"{pair.links(1)}, relay bytes {[(_bytes(t), _bytes(u)) for t, u in pair.relays]}, "
                     f"rejected {pair.clients[1].stats.rejected}")
    before = [(_bytes(t), _bytes(u)) for t, u in pair.relays]
    for k in range(count):
        publish(k)
        _PACE.wait(0.002)
    received = 0
    end = pair.clients[1].now_s() + timeout_s
    while received < count and pair.clients[1].now_s() < end:
        pair.clients[1].wait([sub], end)
        received += sum(1 for r in sub.take() if r.msg.k < count)
    after = [(_bytes(t), _bytes(u)) for t, u in pair.relays]
    pair.delta = [(a[0] - b[0], a[1] - b[1]) for a, b in zip(after, before, strict=True)]
    sub.close()
    return received


@pytest.fixture(scope="module")
def pair():
    p = _Pair("best_effort")
    yield p
    p.close()


def test_both_links_are_up_with_max_links_two(pair):
    # max_links 2 on both ends (the NetworkConfig default): one tcp and one udp link per client
    for i in range(2):
        deadline = pair.clients[i].now_s() + 5.0
        while pair.links(i) != ["tcp", "udp"] and pair.clients[i].now_s() < deadline:
            _PACE.wait(0.02)
        assert pair.links(i) == ["tcp", "udp"]


def test_best_effort_hot_keys_go_over_udp_only_and_reliable_keys_over_tcp_only(pair):
    count = 100
    bus = pair.clients[0]
    # a pose frame is a hot key: best-effort, so Zenoh puts it on the udp link, both hops
    got = _deliver(pair, lambda k: bus.publish(keys.pose(FLEET), _frame(k)), keys.pose(FLEET), count)
    assert got >= 0.95 * count
    hot = pair.delta
    frame_bytes = count * len(encode(_frame(0), fleet=FLEET, seq=0, send_time_s=0.0))
    for tcp_d, udp_d in hot:  # publisher's link (up) and subscriber's link (down) alike
        assert udp_d >= 0.9 * frame_bytes
        assert tcp_d < 0.05 * udp_d  # keep-alives and acks only
    # a mission Path is not hot: reliable, over the tcp link, none of it over udp
    mission = np.tile(np.array([[1.0, 2.0]]), (40, 1))
    got = _deliver(pair, lambda k: bus.publish(keys.path(FLEET), Path(-1, k, mission)), keys.path(FLEET),
                   count)
    assert got == count
    for tcp_d, udp_d in pair.delta:
        assert tcp_d >= count * mission.nbytes
        assert udp_d < 0.05 * tcp_d


def _runs(lost: np.ndarray) -> np.ndarray:
    """Lengths of the runs of True in a boolean sequence."""
    edges = np.diff(np.concatenate([[0], lost.astype(np.int8), [0]]))
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


@pytest.mark.parametrize("p, burst_len", [(0.05, 4.0), (0.01, 2.0), (0.2, 8.0)])
def test_gilbert_elliott_loss_rate_and_mean_burst_length_are_the_analytic_ones(p, burst_len):
    d = Delays(Impairment(loss=p, burst_len=burst_len), np.random.default_rng(7))
    n = 400_000
    lost = np.array([d.lose() for _ in range(n)])
    runs = _runs(lost)
    # stationary P(bad) = q / (q + r) with q = p / (L (1 - p)), r = 1 / L  ->  p;
    # the chain's samples are correlated: variance of the mean ~ p (1 - p) (1 + rho) / (1 - rho) / n,
    # rho = 1 - q - r the chain's lag-1 correlation
    q, r = p / (burst_len * (1 - p)), 1 / burst_len
    rho = 1 - q - r
    sigma = np.sqrt(p * (1 - p) * (1 + rho) / (1 - rho) / n)
    assert abs(lost.mean() - p) < 5 * sigma
    # a run lasts Geometric(r) packets: mean L, standard deviation sqrt(1 - r) / r
    assert abs(runs.mean() - burst_len) < 5 * np.sqrt(1 - r) / r / np.sqrt(runs.size)
    # and the runs are geometric, not fixed: P(run = 1) = r
    assert abs(np.mean(runs == 1) - r) < 5 * np.sqrt(r * (1 - r) / runs.size)


@pytest.mark.parametrize("spacing_s", [0.005, 0.05, 0.5])
def test_continuous_time_bursts_last_burst_s_however_dense_the_traffic(spacing_s):
    p, burst_s = 0.05, 0.05
    d = Delays(Impairment(loss=p, burst_s=burst_s), np.random.default_rng(11))
    n = 200_000
    lost = np.array([d.lose(i * spacing_s) for i in range(n)])
    runs = _runs(lost)
    # the chain sampled every spacing_s: P(bad -> bad) = p + (1 - p) exp(-dt / (burst_s (1 - p)))
    stay = p + (1 - p) * np.exp(-spacing_s / (burst_s * (1 - p)))
    enter = p * (1 - np.exp(-spacing_s / (burst_s * (1 - p))))
    rho = stay - enter
    assert abs(lost.mean() - p) < 5 * np.sqrt(p * (1 - p) * (1 + rho) / (1 - rho) / n)
    r = 1 - stay  # runs are geometric with mean 1 / (1 - P(bad -> bad)) packets
    assert abs(runs.mean() - 1 / r) < 5 * np.sqrt(1 - r) / r / np.sqrt(runs.size)


def test_independent_losses_have_the_bernoulli_burst_length():
    p = 0.05
    d = Delays(Impairment(loss=p), np.random.default_rng(3))
    lost = np.array([d.lose() for _ in range(200_000)])
    runs = _runs(lost)
    assert abs(runs.mean() - 1 / (1 - p)) < 0.02  # Bernoulli: geometric runs with mean 1 / (1 - p)


def test_burst_length_shorter_than_the_loss_allows_is_refused():
    with pytest.raises(ValueError, match="burst_len"):
        Impairment(loss=0.6, burst_len=1.0)  # entering bad would need probability 1.5


def test_outage_drops_every_datagram_inside_its_window_and_none_outside():
    imp = Impairment(outage_at_s=1.0, outage_s=0.3)
    d = Delays(imp, np.random.default_rng(0))
    d.set_outage(10.0)
    times = np.linspace(10.0, 12.0, 2001)
    released = np.array([d.udp_release_s(t) is not None for t in times])
    inside = (times >= 11.0) & (times < 11.3)
    assert not released[inside].any() and released[~inside].all()


@pytest.mark.parametrize("outage_s", [0.3, 1.0])
def test_outage_holds_a_tcp_segment_until_the_first_retransmission_after_it(outage_s):
    imp = Impairment(delay_ms=50.0, outage_at_s=0.0, outage_s=outage_s)
    rto = imp.rto_s()  # 0.2 + 2 * 0.05 = 0.3 s
    for sent in (0.0, 0.1, 0.25):
        d = Delays(imp, np.random.default_rng(0))
        d.set_outage(0.0)
        # retransmissions at sent + rto (1 + 2 + 4 + ...): the first one at or after the outage's end
        extra, step = 0.0, rto
        while True:
            extra += step
            if sent + extra >= outage_s:
                break
            step *= 2
        assert d.retransmission_s(1000, sent) == pytest.approx(extra)
    d = Delays(imp, np.random.default_rng(0))
    d.set_outage(0.0)
    assert d.retransmission_s(1000, outage_s) == 0.0  # after the outage: through at once


def test_on_the_mixed_udp_link_an_outage_costs_the_hot_messages_sent_in_it_and_delays_nothing_else():
    """Zenoh's mixed-reliability link (udp/...?rel=1;mixed_rel=1, the sweep's and the lab's hot
    path), one client through a UdpRelay: of the pose frames published during an outage of the
    link some are lost for good (best-effort datagrams are not sent again), the frames before and
    after it arrive; mission paths published during it all arrive (the QUIC stream retransmits)."""
    from contract.config.network import MIXED_RELIABILITY

    udp = f"udp/127.0.0.1:{_udp_port()}"
    dec = Decoder(FLEET, N, 10)
    hub_net = NetworkConfig(mode="router", listen=(udp + MIXED_RELIABILITY,))
    with ZenohBus.open(hub_net, dec, mode="router") as hub, \
            UdpRelay(("127.0.0.1", int(udp.rsplit(":", 1)[1])), Impairment(reorder=False)) as relay, \
            ZenohBus.open(NetworkConfig(mode="client", connect=(relay.endpoint + MIXED_RELIABILITY,)), dec,
                          mode="client") as bus:
        links = sorted(str(link.reliability) for link in bus.session.info.links())
        assert links == ["Reliability.BEST_EFFORT", "Reliability.RELIABLE"]  # one QUIC connection, two links
        frames = bus.subscribe(keys.pose(FLEET), depth=1000)
        paths = bus.subscribe(keys.path(FLEET), depth=1000)
        mission = np.ones((5, 2))
        got: dict[str, set[int]] = {"frames": set(), "paths": set()}

        def take() -> None:  # a warm-up message may still arrive late: not counted
            got["frames"].update(r.msg.k for r in frames.take() if r.msg.k != _WARM)
            got["paths"].update(r.msg.k for r in paths.take() if r.msg.k != _WARM)

        deadline = bus.now_s() + 10.0
        warm = {"frames": 0, "paths": 0}
        while not (warm["frames"] and warm["paths"]) and bus.now_s() < deadline:  # subscriptions known
            hub.publish(keys.pose(FLEET), _frame(_WARM))
            hub.publish(keys.path(FLEET), Path(-1, _WARM, mission))
            bus.wait([frames, paths], bus.now_s() + 0.05)
            warm["frames"] += len(frames.take())
            warm["paths"] += len(paths.take())
        assert warm["frames"] and warm["paths"]
        got = {"frames": set(), "paths": set()}
        during = range(100, 120)
        for k in range(0, 140):
            if k == during.start:
                relay.start_outage(3600.0)  # until we end it
            if k == during.stop:
                relay.end_outage()  # the link is back
            hub.publish(keys.pose(FLEET), _frame(k))
            hub.publish(keys.path(FLEET), Path(-1, k, mission))
            _PACE.wait(0.005)
        deadline = bus.now_s() + 10.0
        while len(got["paths"]) < 140 and bus.now_s() < deadline:
            bus.wait([frames, paths], bus.now_s() + 0.05)
            take()
        assert got["paths"] == set(range(140))  # reliable: every one, the outage's late
        # best-effort: datagrams the relay dropped are not sent again. (QUIC may hold some
        # datagrams while its congestion window is full and send them after the outage: late,
        # not lost; the receivers check every message's step and age.)
        assert set(during) - got["frames"]
        assert got["frames"] >= set(range(0, 100)) | set(range(125, 140))  # before and after: all in
