"""Round-trip probes between live services: RTT per link, loss, and clock offsets.

Keys (per *responder*, so each link is measured on its own)::

    palanquin/<fleet>/probe/<responder id>/ping   Probe, reply = 0, from any prober
    palanquin/<fleet>/probe/<responder id>/pong   Probe, reply = 1, the responder's answer

A prober names itself in the Probe's ``origin`` (a random integer unless given), so several
probers can measure the same responder at once; each keeps only its own pongs.

Four timestamps per round trip (NTP, RFC 5905)
----------------------------------------------
t0 = ping's ``origin_time_s`` (prober's clock at sending), t1 = pong's ``echo_time_s`` (the
responder's clock when the ping *arrived*, stamped on the transport thread), t2 = the pong's
header send time (responder's clock when it answered), t3 = the prober's clock when the pong
arrived. Then::

    round trip   t3 - t0                       what the prober waited
    hold         t2 - t1                       the responder's loop took this long to answer
    RTT  δ     = (t3 - t0) - (t2 - t1)         the network's part: no clock synchronisation needed
    offset θ   = ((t1 - t0) + (t2 - t3)) / 2   responder clock - prober clock, exact when both
                                               directions take equally long; off by half the
                                               asymmetry otherwise, and always within ± δ / 2

The offset estimate is min-RTT filtered (as NTP's clock filter): the median θ of the samples
whose δ lies in the lowest fifth, with uncertainty δ_min / 2. One-way figures use it:
out = t1 - t0 - θ, back = t3 - t2 + θ.

A responder polled from a busy control loop answers late, but the hold is measured and taken
out of the RTT; give :attr:`ProbeResponder.subscription` to ``bus.wait`` to answer promptly.
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from contract import keys
from contract.bus import Bus
from contract.messages import Probe
from contract.probe import ProbeResponder  # noqa: F401 (the service side, re-exported here)


def probe_values(kind: str, horizon: int) -> int:
    """Filler length M that makes a Probe exactly as many bytes as a Plan or an Iterate of H.

    Plan: 6H + 4 float64 after one count word; Iterate: 2H + 2; Probe: 2 + M (two counts in
    the same 8-byte word). ``kind`` is ``plan``, ``iterate`` (or the scheme, ``sdmpc`` /
    ``idmpc``).
    """
    if horizon < 1:
        raise ValueError(f"horizon: must be >= 1, got {horizon}")
    if kind in ("plan", "sdmpc"):
        return 6 * horizon + 2
    if kind in ("iterate", "idmpc"):
        return 2 * horizon
    raise ValueError(f"kind: must be plan, iterate, sdmpc or idmpc, got {kind!r}")


@dataclass(frozen=True)
class Offset:
    """Clock offset responder - prober [s] with its uncertainty (half the best RTT) [s]."""

    offset_s: float
    uncertainty_s: float
    samples: int  # how many round trips the min-RTT filter kept


def estimate_offset(times_s: np.ndarray, keep_fraction: float = 0.2) -> Offset | None:
    """NTP-style offset from round trips, min-RTT filtered.

    Parameters
    ----------
    times_s : (M, 4) array
        Rows t0, t1, t2, t3 of each round trip (see the module docstring) [s].
    keep_fraction : float
        Share of the round trips with the smallest δ that vote (at least one).

    Returns
    -------
    Offset, or None when there is no round trip.
    """
    t = np.asarray(times_s, dtype=float)
    if t.ndim != 2 or t.shape[1] != 4:
        raise ValueError(f"times_s: expected shape (M, 4), got {t.shape}")
    if t.shape[0] == 0:
        return None
    t0, t1, t2, t3 = t.T
    delta = (t3 - t0) - (t2 - t1)  # RTT without the responder's hold
    theta = ((t1 - t0) + (t2 - t3)) / 2.0  # exact for symmetric paths
    keep = max(1, int(math.ceil(keep_fraction * len(delta))))
    best = np.argsort(delta, kind="stable")[:keep]
    return Offset(float(np.median(theta[best])), float(max(delta.min(), 0.0) / 2.0), keep)


def _quantiles(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        nan = float("nan")
        return {"median": nan, "p90": nan, "p99": nan, "max": nan}
    return {
        "median": float(np.median(values)),
        "p90": float(np.percentile(values, 90)),
        "p99": float(np.percentile(values, 99)),
        "max": float(values.max()),
    }


@dataclass(frozen=True)
class LinkStats:
    """One prober-responder link over a measurement.

    ``rtt_s`` (network RTT, hold removed), ``round_trip_s`` (what the prober waited) and
    ``hold_s`` hold median/p90/p99/max [s]. ``lost`` probes got no pong within the timeout;
    ``late`` pongs came after it. One-way medians are None without an offset estimate.
    """

    target: str
    sent: int
    received: int
    lost: int
    late: int
    rtt_s: dict[str, float]
    round_trip_s: dict[str, float]
    hold_s: dict[str, float]
    offset: Offset | None
    one_way_out_s: float | None
    one_way_back_s: float | None

    @property
    def loss(self) -> float:
        """Lost / (received + lost): the share of probes that never came back in time."""
        done = self.received + self.lost
        return self.lost / done if done else float("nan")

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("target", "sent", "received", "lost", "late", "rtt_s",
                                             "round_trip_s", "hold_s", "one_way_out_s", "one_way_back_s")}
        d["loss"] = self.loss
        d["offset_s"] = None if self.offset is None else self.offset.offset_s
        d["offset_uncertainty_s"] = None if self.offset is None else self.offset.uncertainty_s
        return d


def link_stats(target: str, times_s: np.ndarray, *, sent: int, lost: int, late: int = 0) -> LinkStats:
    """The figures of one link from its round trips ``times_s`` (M, 4) of (t0, t1, t2, t3) [s]."""
    t = np.asarray(times_s, dtype=float).reshape(-1, 4)
    t0, t1, t2, t3 = t.T
    offset = estimate_offset(t)
    out = back = None
    if offset is not None:
        out = float(np.median(t1 - t0 - offset.offset_s))
        back = float(np.median(t3 - t2 + offset.offset_s))
    return LinkStats(
        target=target, sent=sent, received=t.shape[0], lost=lost, late=late,
        rtt_s=_quantiles((t3 - t0) - (t2 - t1)), round_trip_s=_quantiles(t3 - t0), hold_s=_quantiles(t2 - t1),
        offset=offset, one_way_out_s=out, one_way_back_s=back,
    )


class Prober:
    """Sends one probe per period to each responder and collects the round trips.

    Parameters
    ----------
    bus : Bus
        The prober's bus.
    targets : sequence of str
        Responder ids (an agent's is its robot id).
    period_s : float
        One round of probes per period, all targets at once, as one control exchange per T_s.
    data_values : int
        Filler length M (:func:`probe_values` gives a plan's or an iterate's size).
    origin : int, optional
        This prober's id in the probes (>= 0); random by default.
    timeout_s : float, optional
        A probe without a pong after this is lost; default max(1 s, 5 periods).
    """

    def __init__(
        self,
        bus: Bus,
        targets: Sequence[str],
        *,
        period_s: float,
        data_values: int = 0,
        origin: int | None = None,
        timeout_s: float | None = None,
    ) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s: must be > 0, got {period_s}")
        if not targets:
            raise ValueError("targets: at least one responder id is needed")
        if data_values < 0:
            raise ValueError(f"data_values: must be >= 0, got {data_values}")
        self.bus = bus
        self.targets = tuple(targets)
        self.period_s = float(period_s)
        self.timeout_s = float(timeout_s) if timeout_s is not None else max(1.0, 5.0 * self.period_s)
        self.origin = int(origin) if origin is not None else random.SystemRandom().randrange(1, 2**31 - 1)
        self._data = np.zeros(int(data_values))
        self._ping = {t: keys.probe_ping(bus.fleet, t) for t in self.targets}
        pongs = {t: bus.subscribe(keys.probe_pong(bus.fleet, t), depth=1024) for t in self.targets}
        self._pong_subs = list(pongs.items())
        self._k = 0
        self._k_first = 1  # pongs of earlier probes (a warm-up) are ignored
        self._outstanding: dict[tuple[str, int], float] = {}  # (target, k) -> monotonic send time
        self._times: dict[str, list[tuple[float, float, float, float]]] = {t: [] for t in self.targets}
        self._sent = dict.fromkeys(self.targets, 0)
        self._lost = dict.fromkeys(self.targets, 0)
        self._late = dict.fromkeys(self.targets, 0)

    def send_round(self) -> None:
        """Publish one ping to every target."""
        self._k += 1
        now = self.bus.now_s()
        for target in self.targets:
            ping = Probe(self.origin, self._k, self.bus.wall_s(), 0.0, False, self._data)
            self._outstanding[(target, self._k)] = now
            self._sent[target] += 1
            self.bus.publish(self._ping[target], ping)

    def collect(self, until_s: float, *, until_answered: bool = False) -> None:
        """Take pongs until the bus clock reaches ``until_s`` (or, with ``until_answered``, until
        no probe is outstanding); then expire probes older than the timeout."""
        subs = [s for _, s in self._pong_subs]
        while True:
            self._take()
            now = self.bus.now_s()
            if now >= until_s or (until_answered and not self._outstanding):
                break
            if not self.bus.wait(subs, until_s) and self.bus.now_s() == now:
                break  # a lockstep bus: nothing more arrives before the clock moves
        self._expire(self.bus.now_s())

    def _take(self) -> None:
        for target, sub in self._pong_subs:
            for got in sub.take():
                pong = got.msg
                if not isinstance(pong, Probe) or not pong.reply or pong.origin != self.origin:
                    continue  # another prober's answer
                if self._outstanding.pop((target, pong.k), None) is None:
                    self._late[target] += pong.k >= self._k_first
                    continue
                self._times[target].append((pong.origin_time_s, pong.echo_time_s, got.send_time_s,
                                            got.recv_time_s))

    def _expire(self, now_s: float) -> None:
        for key, sent_s in list(self._outstanding.items()):
            if now_s - sent_s >= self.timeout_s:
                del self._outstanding[key]
                self._lost[key[0]] += 1

    def warm_up(self, timeout_s: float, period_s: float = 0.1) -> frozenset[str]:
        """Ping every ``period_s`` until every target has answered once or ``timeout_s`` passed
        (subscriptions take a moment to propagate); return the targets that answered. The
        counters start afresh afterwards."""
        answered: set[str] = set()
        end = self.bus.now_s() + timeout_s
        while len(answered) < len(self.targets) and (before := self.bus.now_s()) < end:
            self.send_round()
            self.collect(min(end, before + period_s), until_answered=True)
            answered.update(t for t in self.targets if self._times[t])
            if self.bus.now_s() == before and len(answered) < len(self.targets):
                break  # a lockstep bus: its clock does not move here
        self._outstanding.clear()
        self._k_first = self._k + 1
        for t in self.targets:
            self._times[t].clear()
            self._sent[t] = self._lost[t] = self._late[t] = 0
        return frozenset(answered)

    def run(self, duration_s: float) -> dict[str, LinkStats]:
        """Probe for ``duration_s`` (one round per period), wait out the timeout, return the links."""
        rounds = max(1, int(round(duration_s / self.period_s)))
        start = self.bus.now_s()
        for r in range(rounds):
            due = start + r * self.period_s
            self.collect(due)  # also waits for the round's start time
            self.send_round()
        self.collect(start + rounds * self.period_s)
        self.collect(self.bus.now_s() + self.timeout_s, until_answered=True)
        self._expire(math.inf)
        return self.results()

    def keep_only(self, targets: Sequence[str]) -> None:
        """Stop probing every target not in ``targets`` (e.g. those that never answered)."""
        keep = [t for t in self.targets if t in set(targets)]
        if not keep:
            raise ValueError("targets: at least one of the current targets must be kept")
        for t, sub in self._pong_subs:
            if t not in keep:
                sub.close()
        self._pong_subs = [(t, s) for t, s in self._pong_subs if t in keep]
        self._outstanding = {k: v for k, v in self._outstanding.items() if k[0] in keep}
        self.targets = tuple(keep)

    def round_trips(self, target: str) -> np.ndarray:
        """(M, 4) the (t0, t1, t2, t3) of every round trip to ``target`` so far [s]."""
        return np.array(self._times[target], dtype=float).reshape(-1, 4)

    def results(self) -> dict[str, LinkStats]:
        """Per target, the figures so far (outstanding probes are neither received nor lost)."""
        return {
            t: link_stats(t, np.array(self._times[t]).reshape(-1, 4), sent=self._sent[t], lost=self._lost[t],
                          late=self._late[t])
            for t in self.targets
        }

    def close(self) -> None:
        for _, sub in self._pong_subs:
            sub.close()


def format_links(links: Mapping[str, LinkStats]) -> str:
    """A table of the links: loss, RTT quantiles, offset and one-way figures [ms]."""

    def ms(v: float | None) -> str:
        return "-" if v is None or not math.isfinite(v) else f"{1000.0 * v:.2f}"

    head = (f"{'link':<12} {'sent':>5} {'recv':>5} {'loss%':>6} {'rtt_med':>8} {'p90':>8} {'p99':>8} "
            f"{'max':>8} {'hold_med':>8} {'offset':>8} {'+-':>6} {'out_med':>8} {'back_med':>8}")
    rows = [head, "  (all times in ms; rtt excludes the responder's hold; offset = its clock - ours)"]
    for t, s in links.items():
        loss = "-" if math.isnan(s.loss) else f"{100.0 * s.loss:.1f}"
        off, unc = (None, None) if s.offset is None else (s.offset.offset_s, s.offset.uncertainty_s)
        rows.append(
            f"{t:<12} {s.sent:>5} {s.received:>5} {loss:>6} {ms(s.rtt_s['median']):>8} "
            f"{ms(s.rtt_s['p90']):>8} {ms(s.rtt_s['p99']):>8} {ms(s.rtt_s['max']):>8} "
            f"{ms(s.hold_s['median']):>8} {ms(off):>8} "
            f"{ms(unc):>6} {ms(s.one_way_out_s):>8} {ms(s.one_way_back_s):>8}"
        )
    return "\n".join(rows)
