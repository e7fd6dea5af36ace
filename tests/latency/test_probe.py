"""Probes: the NTP arithmetic against synthetic clocks with a known offset, payload sizes
against the real messages, and live round trips over Zenoh on 127.0.0.1, straight and through
a relay with a known added delay (beside a control through a relay that adds nothing, whose
own spread is what a loaded host is allowed to add: tests/latency/test_relay.py explains)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import FLEET, Responder, client

from contract.bus import MemoryHub
from contract.messages import Iterate, Plan, Probe
from contract.wire import Decoder, encode
from palanquin.latency.probe import Prober, ProbeResponder, estimate_offset, link_stats, probe_values
from palanquin.latency.relay import Impairment, TcpRelay, parse_hostport


def synthetic_trips(offset_s: float, out_s: np.ndarray, back_s: np.ndarray, hold_s: np.ndarray) -> np.ndarray:
    """(M, 4) t0..t3 for a responder clock = prober clock + offset_s."""
    t0 = np.arange(len(out_s)) * 0.2 + 1000.0
    t1 = t0 + out_s + offset_s
    t2 = t1 + hold_s
    t3 = t2 - offset_s + back_s
    return np.column_stack([t0, t1, t2, t3])


def test_offset_estimate_recovers_a_known_offset_from_noisy_symmetric_round_trips() -> None:
    rng = np.random.default_rng(0)
    m = 200
    base = 0.002
    out = base + rng.exponential(0.004, m)  # queueing delays: long tails, different each way
    back = base + rng.exponential(0.004, m)
    trips = synthetic_trips(0.137, out, back, rng.uniform(0.0, 0.05, m))
    est = estimate_offset(trips)
    assert est is not None
    assert abs(est.offset_s - 0.137) < 0.001  # min-RTT samples are nearly symmetric
    assert abs(est.offset_s - 0.137) <= est.uncertainty_s + 0.0005
    assert est.uncertainty_s == pytest.approx((out + back).min() / 2)


def test_rtt_takes_out_the_responders_hold_and_one_way_figures_add_up() -> None:
    rng = np.random.default_rng(1)
    out, back = np.full(50, 0.003), np.full(50, 0.003)
    trips = synthetic_trips(-2.5, out, back, rng.uniform(0.0, 0.1, 50))
    s = link_stats("r1", trips, sent=52, lost=2)
    assert s.rtt_s["median"] == pytest.approx(0.006) and s.rtt_s["max"] == pytest.approx(0.006)
    assert s.round_trip_s["max"] > 0.05  # the hold is in what the prober waited
    assert s.offset is not None and s.offset.offset_s == pytest.approx(-2.5)
    assert s.one_way_out_s == pytest.approx(0.003) and s.one_way_back_s == pytest.approx(0.003)
    assert s.loss == pytest.approx(2 / 52)


def test_an_asymmetric_path_biases_the_offset_by_half_the_asymmetry() -> None:
    trips = synthetic_trips(0.0, np.full(20, 0.011), np.full(20, 0.001), np.zeros(20))
    est = estimate_offset(trips)
    assert est is not None and est.offset_s == pytest.approx(0.005)  # (11 - 1) / 2 ms


def test_no_round_trips_give_no_offset_and_no_one_way_figures() -> None:
    s = link_stats("r2", np.zeros((0, 4)), sent=5, lost=5)
    assert s.offset is None and s.one_way_out_s is None and s.loss == 1.0
    with pytest.raises(ValueError, match="times_s"):
        estimate_offset(np.zeros((3, 3)))


@pytest.mark.parametrize("horizon", [1, 10, 20])
def test_probe_payloads_are_exactly_as_long_as_plans_and_iterates(horizon: int) -> None:
    def size(msg: object) -> int:
        return len(encode(msg, fleet=FLEET, seq=0, send_time_s=0.0))  # type: ignore[arg-type]

    def probe(kind: str) -> Probe:
        return Probe(0, 0, 0.0, 0.0, False, np.zeros(probe_values(kind, horizon)))

    plan = Plan(0, 0, np.zeros((horizon + 1, 4)), np.zeros((horizon, 2)))
    it = Iterate(0, 0, 1, np.zeros((horizon, 2)), np.zeros(2))
    assert size(probe("plan")) == size(plan) and size(probe("idmpc")) == size(it)


def test_responder_answers_only_pings_on_its_own_key_with_the_arrival_time() -> None:
    hub = MemoryHub(ts_s=0.1)
    dec = Decoder(FLEET, 2, 5)
    a, b, c = hub.connect(dec), hub.connect(dec), hub.connect(dec)
    r1, r2 = ProbeResponder(b, "r1"), ProbeResponder(c, "r2")
    prober = Prober(a, ["r1"], period_s=0.1, data_values=7, origin=42)
    hub.set_step(3)
    prober.send_round()
    assert (r1.poll(), r2.poll()) == (1, 0)
    prober.collect(hub.now_s())
    s = prober.results()["r1"]
    assert (s.sent, s.received, s.lost) == (1, 1, 0)
    assert s.rtt_s["median"] == 0.0 and s.offset is not None and s.offset.offset_s == 0.0


def test_two_probers_keep_only_their_own_answers() -> None:
    hub = MemoryHub()
    dec = Decoder(FLEET, 2, 5)
    a, b, c = hub.connect(dec), hub.connect(dec), hub.connect(dec)
    responder = ProbeResponder(c, "r1")
    p1, p2 = Prober(a, ["r1"], period_s=0.1, origin=1), Prober(b, ["r1"], period_s=0.1, origin=2)
    p1.send_round()
    p1.send_round()
    p2.send_round()
    responder.poll()
    p1.collect(0.0)
    p2.collect(0.0)
    assert p1.results()["r1"].received == 2 and p2.results()["r1"].received == 1
    assert p1.results()["r1"].late == 0 and p2.results()["r1"].late == 0


def measure(endpoint_of_responder: str, prober_endpoint: str, rounds: int = 25) -> dict:
    responder = Responder(endpoint_of_responder, "r1")
    bus = client(prober_endpoint)
    try:
        prober = Prober(bus, ["r1"], period_s=0.02, data_values=probe_values("plan", 10))
        assert prober.warm_up(10.0) == {"r1"}
        return prober.run(rounds * 0.02)
    finally:
        bus.close()
        responder.close()


def test_round_trips_over_zenoh_on_loopback_are_short_lossless_and_show_no_offset(router: str) -> None:
    s = measure(router, router)["r1"]
    assert (s.sent, s.received, s.lost) == (25, 25, 0)
    assert 0.0 < s.rtt_s["median"] < 0.05
    assert np.all(np.array(list(s.rtt_s.values())) <= s.round_trip_s["max"] + 1e-12)
    assert s.offset is not None  # one clock: the true offset is 0, within the estimate's bound
    assert abs(s.offset.offset_s) <= s.offset.uncertainty_s + 0.0005


@pytest.mark.parametrize(("delay_up_ms", "delay_down_ms"), [(10.0, 10.0), (10.0, 0.0)],
                         ids=["symmetric", "only-pongs-delayed"])
def test_a_relay_in_front_of_the_responder_adds_its_delay_to_the_rtt(
    router: str, delay_up_ms: float, delay_down_ms: float
) -> None:
    base = measure(router, router)["r1"].rtt_s["median"]
    # The control: the same round trips through a relay that adds nothing (its threads, the
    # host's load meanwhile). Its median's excess over its fastest round trip is what the host
    # added to a typical one; the min-RTT filter's uncertainty is half the fastest (estimate_offset).
    with TcpRelay(parse_hostport(router), Impairment()) as relay:
        c = measure(relay.endpoint, router)["r1"]
    assert c.offset is not None
    control_min = 2.0 * c.offset.uncertainty_s
    host_ms = 1000.0 * (c.rtt_s["median"] - control_min)
    # The responder's session connects through the relay: its pongs go 'up', pings come 'down'.
    with TcpRelay(parse_hostport(router), Impairment(delay_ms=delay_up_ms),
                  Impairment(delay_ms=delay_down_ms)) as relay:
        s = measure(relay.endpoint, router)["r1"]
    added_ms = 1000.0 * (s.rtt_s["median"] - base)
    assert abs(added_ms - (delay_up_ms + delay_down_ms)) < 1.5 + host_ms, (
        f"added {added_ms:.2f} ms (the host added {host_ms:.2f} ms to the control's median)")
    # the fastest round trips of both: the host only ever adds, so these show the relay's hold alone
    assert s.offset is not None
    fastest_ms = 1000.0 * (2.0 * s.offset.uncertainty_s - control_min)
    assert abs(fastest_ms - (delay_up_ms + delay_down_ms)) < 1.5, (
        f"the fastest round trip: added {fastest_ms:.2f} ms")
    # Offsets assume symmetry: delaying only the pongs reads as a responder clock behind by half.
    assert s.offset is not None
    assert abs(1000.0 * s.offset.offset_s - (delay_down_ms - delay_up_ms) / 2.0) < 1.5
