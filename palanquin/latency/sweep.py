"""The sweep: the swarm for every combination of scheme, T_s, delay, jitter and loss.

For each combination :func:`run_sweep` calls ``palanquin.swarm.run_swarm`` in real-time mode
with a ``connect_via`` that puts a fresh :class:`~palanquin.latency.relay.TcpRelay` in front
of the simulator's endpoint for every agent, so every agent's Zenoh session reaches the others
only through its own impaired link. By default (``direction="up"``) the impairment applies to
what each agent *sends*, as netem on each robot's egress: a plan or iterate from robot i to
robot j crosses one impaired link (i's), so one hop gets exactly the configured delay, jitter
and loss; pose frames from the simulator (the wired camera PC) are not impaired.
``direction="both"`` impairs both directions of every agent's link (two impaired links per
robot-to-robot hop). With "up" the agents' *commands* to the simulator cross the impaired link
too (the simulator counts those that arrive after their step as late_commands and does not
apply them); ``direction="down"`` impairs what reaches each agent instead — pose frames,
others' plans and iterates — and leaves its commands alone, as when each agent runs on its
robot beside the driver and only the camera's frames and the other robots' messages cross the
radio.

Each run also has a :class:`TelemetryTap`: a client session of the sweep's own, connected
straight to the simulator (a router), that records every agent's Telemetry by step into a
:class:`~palanquin.latency.steps.StepLog` (written to ``<run>/steps.csv``). The step latency
figures, deadline misses and candidates of a row are those of the steps after the warm-up
(:func:`~palanquin.latency.steps.warmup_steps`: the first second of steps, at least two), so
that PIQP's set-up and the sessions' first messages do not decide the p99. The control quality
(com_error_rms_m, formation_error_rms_m, plate.max_slip_m, plate.delivered) and
dropped_messages come from the swarm's summary of the whole run; the model's prediction from
each robot's own work per round after the warm-up and the loopback hop plus the impairment.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from palanquin.latency.model import CriticalPathModel, simple_path_s
from palanquin.latency.probe import Prober, ProbeResponder, probe_values
from palanquin.latency.relay import Delays, Impairment, TcpRelay, UdpRelay, parse_hostport
from palanquin.latency.report import met_deadline, write_results
from palanquin.latency.steps import WARMUP_S, StepLog, warmup_steps

log = logging.getLogger(__name__)

STEPS_PER_RUN = 200  # steps after the warm-up a run aims for, so that a p99 means something
MAX_RUN_S = 11.0  # ... but no run longer than this by default (the full grid in ~30 minutes)

OUTAGE_AT_S = 4.0  # an outage starts when the tap sees the first frame this long into the run (sim time) [s]
OUTAGE_ROBOT = 0  # the robot whose traffic the outage takes (fleet order)
OUTAGE_WINDOW_S = 3.0  # formation error compared from the outage's start for this long [s]
TRANSPORTS = ("tcp", "udp")  # tcp: a TCP link per agent; udp: a mixed-reliability QUIC link over UDP

DEFAULTS = {
    "schemes": ("sdmpc", "idmpc"),
    "ts_s": (0.2, 0.1, 0.05, 0.02),
    "delays_ms": (0.0, 5.0, 20.0, 50.0),
    "jitters_ms": (0.0, 10.0),
    "losses": (0.0, 0.01),
    "burst_lens": (0.0,),
    "outages_s": (0.0,),
    "transports": ("tcp",),
}


def combo_name(scheme: str, ts_s: float, delay_ms: float, jitter_ms: float, loss: float,
               burst_len: float = 0.0, outage_s: float = 0.0, transport: str = "tcp") -> str:
    extra = (f"-b{burst_len:g}" if burst_len else "") + (f"-o{outage_s:g}" if outage_s else "")
    extra += f"-{transport}" if transport != "tcp" else ""
    return f"{scheme}-ts{ts_s:g}-d{delay_ms:g}-j{jitter_ms:g}-l{loss:g}{extra}"


def formation_error_steps(trace_csv: Path, offsets_m: np.ndarray) -> np.ndarray:
    """(K+1,) per step k the largest distance of a robot from its place, ||q_i - mean_j q_j - r_i||,
    from a run's trace.csv and the nominal offsets r (N, 2) [m] (unscaled: for scenarios whose
    formation does not change size, such as formation_acquisition)."""
    import csv

    by_k: dict[int, dict[str, tuple[float, float]]] = {}
    with trace_csv.open(newline="") as fh:
        for r in csv.DictReader(fh):
            by_k.setdefault(int(r["k"]), {})[r["robot"]] = (float(r["x"]), float(r["y"]))
    n = offsets_m.shape[0]
    out = np.full(max(by_k) + 1 if by_k else 0, np.nan)
    for k, robots in by_k.items():
        if len(robots) != n:
            continue
        q = np.array(list(robots.values()))  # trace rows come in fleet order
        out[k] = float(np.max(np.linalg.norm(q - q.mean(axis=0) - offsets_m, axis=1)))
    return out


def exchange_figures(arrivals: Mapping[tuple[int, int, int], float], captures: Mapping[int, float],
                     frame_age_s: float, order: Sequence[int], n: int, scheme: str, ts_s: float,
                     slot_fraction: float, k_from: int, iterations: int = 1) -> dict:
    """Plans (SDMPC) or final iterates (IDMPC) of the steps k >= k_from, as the telemetry tap saw
    them cross the sim: ``lost`` never arrived, ``late`` arrived after the deadline of the robot
    that needs it first, capture_k + frame age + share x slot_fraction x T_s (SDMPC: the next
    robot in the order, share (p + 1) / N for the robot at position p, the last one's plan is
    needed by nobody this step; IDMPC n_max = 1: share 1), ``on_time`` the rest. The tap hangs
    off the sim unimpaired, so with ``direction="up"`` it sees a message when its receivers do."""
    counts = {"expected": 0, "on_time": 0, "late": 0, "lost": 0}
    for k, cap in captures.items():
        if k < k_from:
            continue
        for pos, j in enumerate(order):
            if scheme == "sdmpc" and pos == n - 1:
                continue
            share = (pos + 1) / n if scheme == "sdmpc" else 1.0
            deadline = cap + frame_age_s + share * slot_fraction * ts_s
            counts["expected"] += 1
            t = arrivals.get((k, j, 0 if scheme == "sdmpc" else iterations))
            counts["lost" if t is None else "late" if t > deadline else "on_time"] += 1
    return counts


def outage_excursion_m(err: np.ndarray, free: np.ndarray, k0: int, steps: int) -> float:
    """Largest e(k) - e_free(k) over k0 <= k < k0 + steps: how far the outage took the formation
    beyond the loss-free run of the same combination [m] (NaN if no step overlaps)."""
    hi = min(k0 + steps, err.size, free.size)
    if k0 < 0 or k0 >= hi:
        return math.nan
    d = err[k0:hi] - free[k0:hi]
    d = d[np.isfinite(d)]
    return float(d.max()) if d.size else math.nan


def default_duration_s(ts_s: float, warmup_s: float = WARMUP_S) -> float:
    """Simulated duration of a run when none is given: the warm-up plus STEPS_PER_RUN steps,
    at most MAX_RUN_S (so T_s = 0.02 and 0.05 s get 200 steps, 0.1 s 100, 0.2 s 50) [s]."""
    return min(MAX_RUN_S, round((warmup_steps(ts_s, warmup_s) + STEPS_PER_RUN) * ts_s, 6))


class TelemetryTap:
    """A client session straight to the simulator's endpoint recording every agent's Telemetry.

    Not behind a relay: it only listens (the agents' Telemetry still crosses their own relays),
    and what it records is each agent's own timing, which the path to the tap does not change.
    A daemon thread drains the subscription into :attr:`log` until :meth:`stop`.
    """

    def __init__(self, endpoint: str, fleet, on_frame: Callable[[int], None] | None = None) -> None:
        import threading

        from contract import keys
        from contract.config.network import NetworkConfig
        from contract.wire import Decoder
        from contract.zenoh_bus import ZenohBus

        self.log = StepLog(fleet.n)
        self.captures: dict[int, float] = {}  # k -> pose frame k's capture stamp (wall clock) [s]
        self._on_frame = on_frame
        self._bus = ZenohBus.open(NetworkConfig(mode="client", connect=(endpoint,)), Decoder.for_fleet(fleet),
                                  mode="client")
        self._sub = self._bus.subscribe(keys.telemetry(fleet.name, "*"), depth=1 << 16)
        self._poses = self._bus.subscribe(keys.pose(fleet.name), depth=1 << 12)
        # plans and iterates as they cross the sim (the router): when each arrived, or never
        # (k, robot, iteration; 0 for a plan) -> first arrival (wall clock) [s]
        self.arrivals: dict[tuple[int, int, int], float] = {}
        self._plans = self._bus.subscribe(keys.plan(fleet.name, "*"), depth=1 << 14)
        self._iterates = self._bus.subscribe(keys.iterate(fleet.name, "*"), depth=1 << 14)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._loop, daemon=True, name="telemetry-tap")
        self._thread.start()

    def _drain(self) -> None:
        from contract.messages import Iterate, Plan, PoseFrame, Telemetry

        with self._lock:
            for got in self._sub.take():
                if isinstance(got.msg, Telemetry):
                    self.log.add(got.msg)
            for got in [*self._plans.take(), *self._iterates.take()]:
                msg = got.msg
                if isinstance(msg, (Plan, Iterate)):
                    key = (int(msg.k), int(msg.robot), int(getattr(msg, "iteration", 0)))
                    self.arrivals.setdefault(key, got.recv_time_s)
            for got in self._poses.take():
                if isinstance(got.msg, PoseFrame):
                    self.log.frame(got.msg.k, got.recv_time_s - got.msg.capture_time_s)
                    self.captures.setdefault(int(got.msg.k), float(got.msg.capture_time_s))
                    if self._on_frame is not None:
                        self._on_frame(int(got.msg.k))

    def _loop(self) -> None:
        while not self._stop.is_set():
            if self._bus.wait([self._sub, self._poses, self._plans, self._iterates], self._bus.now_s() + 0.1):
                self._drain()

    def stop(self) -> StepLog:
        """Stop the thread, take what is queued, close the session; returns :attr:`log`."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._drain()
        self._bus.close()
        return self.log


def write_steps_csv(log: StepLog, k_warmup: int, path: Path) -> None:
    """The run's per-step critical path and each robot's step latency, warm-up steps flagged."""
    import csv

    rows = log.rows(k_warmup)
    fields = ["k", "warmup", "complete", "critical_path_ms", "frame_age_ms",
              *[f"r{i}_{what}_ms" for i in range(log.n) for what in ("latency", "wait", "solve", "cpu")]]
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({f: (f"{v:.4f}" if isinstance(v, float) else v) for f, v in r.items()})


def measure_base_hop_s(rounds: int = 40, period_s: float = 0.02, horizon: int = 20) -> float:
    """Median one-way hop (RTT / 2) between two Zenoh sessions on 127.0.0.1, one of them behind a
    relay that adds nothing, in the control traffic pattern (one plan-sized probe per period) [s]."""
    import socket
    import threading

    from contract.config.network import NetworkConfig
    from contract.wire import Decoder
    from contract.zenoh_bus import ZenohBus

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        hub_ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    dec = Decoder("latency", 1, horizon)

    def client(endpoint: str) -> ZenohBus:
        return ZenohBus.open(NetworkConfig(mode="client", connect=(endpoint,)), dec, mode="client")

    with ZenohBus.open(NetworkConfig(mode="router", listen=(hub_ep,)), dec, mode="router"), \
            TcpRelay(parse_hostport(hub_ep)) as relay, client(relay.endpoint) as rb, client(hub_ep) as pb:
        responder = ProbeResponder(rb, "base")
        stop = threading.Event()

        def serve() -> None:
            while not stop.is_set():
                if rb.wait([responder.subscription], rb.now_s() + 0.05):
                    responder.poll()

        thread = threading.Thread(target=serve, daemon=True)
        thread.start()
        try:
            prober = Prober(pb, ["base"], period_s=period_s, data_values=probe_values("plan", horizon))
            if not prober.warm_up(10.0):
                raise RuntimeError("the base-hop responder never answered")
            stats = prober.run(rounds * period_s)["base"]
        finally:
            stop.set()
            thread.join(timeout=5.0)
    return stats.rtt_s["median"] / 2.0


def hop_samples_s(
    base_hop_s: float, imp: Impairment, nbytes: int, count: int = 4000, seed: int = 0
) -> np.ndarray:
    """(count,) one-way hops through the relay's model: base + d + U(-j, j) + retransmissions [s]."""
    d = Delays(imp, np.random.default_rng(seed))
    return np.array([base_hop_s + d.transit_s() + d.retransmission_s(nbytes) for _ in range(count)])


def _get(m: Mapping, *path: str) -> object:
    for p in path:
        if not isinstance(m, Mapping) or p not in m:
            return None
        m = m[p]  # type: ignore[assignment]
    return m


def _f(v: object) -> float:
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


def build_row(
    summary: Mapping, *, scenario: str, scheme: str, iterations: int, n_robots: int, ts_s: float,
    imp: Impairment, slot_fraction: float, base_hop_s: float, horizon: int, relay_held: int, out: str,
    direction: str = "up", steps_fig: Mapping | None = None, cores: float | None = None,
    transport: str = "tcp", outage: Mapping | None = None, exchange: Mapping | None = None,
) -> dict:
    """One results.csv row from a swarm summary (see the module docstring for the fields read).

    ``steps_fig`` is :meth:`StepLog.figures` of the run (the steps after the warm-up): when
    given, the step latency figures, deadline misses, candidates and the per-robot medians come
    from it instead of the swarm's summary of every step.

    The model (:func:`~palanquin.latency.model.simple_path_s` with a frame age and cores):
    a is the pose frames' median age at the tap (the simulator's lateness plus a hop; plus the
    delay with ``direction="both"``), or the loopback hop without a tap; s is each agent's
    process CPU time per round (``cpu_ms``, the median over robots: its own work, measured apart
    from the critical path), or without it ``compute_ms``, each robot's own wall time per round
    after the frame arrived (step latency minus waits minus a, over the rounds; meaningful for
    SDMPC: an IDMPC agent's last wait comes after its command); C = ``cores``, the CPUs the
    agents share (None: one per agent); h the loopback hop plus the impaired links' delay (one
    per robot-to-robot hop, two with ``direction="both"``). ``model_p99_ms`` adds to the closed
    form the tail that the relay's jitter and loss add (bootstrap over the relay's own draws).
    """
    src: Mapping = steps_fig if steps_fig is not None else summary
    steps = _f(src.get("steps") if steps_fig is not None else _get(summary, "telemetry", "steps"))
    steps = int(steps) if math.isfinite(steps) else 0
    misses = _f(src.get("deadline_misses"))
    misses = int(misses) if math.isfinite(misses) else 0
    miss_fraction = misses / (steps * n_robots) if steps else math.nan
    deadline_ms = 1000.0 * slot_fraction * ts_s
    p99 = _f(_get(src, "step_time_ms", "p99"))
    per_robot = _get(summary, "telemetry", "per_robot") or {}
    rounds = iterations if scheme == "idmpc" else 1
    links = 2 if direction == "both" else 1
    down_ms = imp.delay_ms if direction in ("both", "down") else 0.0
    frame_ms = 1000.0 * base_hop_s + down_ms
    if steps_fig is not None and math.isfinite(_f(steps_fig.get("frame_age_ms"))):
        frame_ms = _f(steps_fig.get("frame_age_ms")) + down_ms

    def robot_median(field: str) -> list[float]:
        return [_f(_get(v, field, "median")) for v in per_robot.values()]  # type: ignore[union-attr]

    cpus: list[float] = []
    if steps_fig is not None:
        solves = [v for v in steps_fig["solve_ms"] if math.isfinite(v)]
        own = [v - frame_ms for v in steps_fig["own_ms"]]
        cpus = [v / rounds for v in steps_fig.get("cpu_ms", []) if math.isfinite(v)]
    else:
        solves = [v for v in robot_median("solve_time_ms") if math.isfinite(v)]
        own = [lat - wait - frame_ms for lat, wait in zip(robot_median("step_latency_ms"),
                                                          robot_median("wait_time_ms"), strict=True)]
    solve_ms = float(np.median(solves)) if solves else math.nan
    own = [max(v, 0.0) / rounds for v in own if math.isfinite(v)]
    compute_ms = float(np.median(own)) if own else math.nan
    cpu_ms = float(np.median(cpus)) if cpus else math.nan
    model_ms = model_p99_ms = math.nan
    work_ms = cpu_ms if math.isfinite(cpu_ms) else compute_ms  # the model's s: CPU work when known
    if math.isfinite(work_ms):
        s_s = work_ms / 1000.0
        # over UDP a lost message is a candidate, not a later arrival: no retransmission tail
        hop_loss = 0.0 if transport == "udp" else 1.0 - (1.0 - imp.loss) ** links
        imp_hop = Impairment(delay_ms=links * imp.delay_ms, jitter_ms=links * imp.jitter_ms,
                             loss=hop_loss, rto_min_ms=imp.rto_min_ms)
        hop_s = base_hop_s + imp_hop.delay_ms / 1000.0
        share = dict(cpu_s=s_s, cores=cores) if cores is not None else {}
        model_ms = 1000.0 * simple_path_s(scheme, n_robots, rounds, s_s, hop_s, frame_s=frame_ms / 1000.0,
                                          **share)
        hops = hop_samples_s(base_hop_s, imp_hop, 8 * (6 * horizon + 4) + 88)
        pred = CriticalPathModel(np.array([s_s]), hops).predict(scheme, n_robots, rounds, draws=2000)
        model_p99_ms = model_ms + 1000.0 * max(0.0, pred.p99_s - pred.formula_s)
    return {
        "scenario": scenario, "scheme": scheme, "iterations": rounds, "robots": n_robots, "ts_s": ts_s,
        "delay_ms": imp.delay_ms, "jitter_ms": imp.jitter_ms, "loss": imp.loss, "status": "ok",
        "steps": steps, "warmup_steps": steps_fig.get("warmup_steps") if steps_fig is not None else 0,
        "deadline_ms": deadline_ms,
        "step_median_ms": _f(_get(src, "step_time_ms", "median")), "step_p99_ms": p99,
        "step_max_ms": _f(_get(src, "step_time_ms", "max")),
        "deadline_misses": misses, "deadline_miss_fraction": miss_fraction,
        "met_deadline": met_deadline(p99, deadline_ms, miss_fraction),
        "candidates_used": src.get("candidates_used"),
        "dropped_messages": summary.get("dropped_messages"), "late_commands": summary.get("late_commands"),
        "solve_median_ms": solve_ms, "compute_ms": compute_ms, "cpu_ms": cpu_ms, "frame_age_ms": frame_ms,
        "cores": cores if cores is not None else "",
        "com_rms_m": _f(summary.get("com_error_rms_m")),
        "formation_rms_m": _f(summary.get("formation_error_rms_m")),
        "max_slip_m": _get(summary, "plate", "max_slip_m"), "delivered": _get(summary, "plate", "delivered"),
        "model_ms": model_ms, "model_p99_ms": model_p99_ms, "relay_held_chunks": relay_held,
        "transport": transport, "burst_len": imp.burst_len, "outage_s": imp.outage_s,
        "outage_k": (outage or {}).get("k", ""), "outage_excursion_m": (outage or {}).get("excursion_m", ""),
        "outage_formation_max_m": (outage or {}).get("max_m", ""),
        **_exchange_columns(exchange, p99, deadline_ms), "out": out,
    }


def _exchange_columns(exchange: Mapping | None, p99_ms: float, deadline_ms: float) -> dict:
    """messages_expected / _late / _lost and met_losses_covered: the step's p99 within its deadline
    and at most 1 % of the exchanged messages late (a lost one is covered by its candidate)."""
    if not exchange or not exchange.get("expected"):
        return {"messages_expected": "", "messages_late": "", "messages_lost": "", "met_losses_covered": ""}
    late_fraction = exchange["late"] / exchange["expected"]
    return {"messages_expected": exchange["expected"], "messages_late": exchange["late"],
            "messages_lost": exchange["lost"],
            "met_losses_covered": met_deadline(p99_ms, deadline_ms, late_fraction)}


def run_sweep(
    scenario: str,
    *,
    schemes: Sequence[str] = DEFAULTS["schemes"],
    ts_s: Sequence[float] = DEFAULTS["ts_s"],
    delays_ms: Sequence[float] = DEFAULTS["delays_ms"],
    jitters_ms: Sequence[float] = DEFAULTS["jitters_ms"],
    losses: Sequence[float] = DEFAULTS["losses"],
    burst_lens: Sequence[float] = DEFAULTS["burst_lens"],
    outages_s: Sequence[float] = DEFAULTS["outages_s"],
    transports: Sequence[str] = DEFAULTS["transports"],
    conditions: Sequence[Sequence[float]] | None = None,
    iterations: int | None = None,
    duration_s: float | None = None,
    out: str | Path = "runs/latency-sweep",
    direction: str = "up",
    seed: int = 0,
    warmup_s: float = WARMUP_S,
    cores: float | None = -1.0,
    base_hop_s: float | None = None,
    swarm: Callable[..., Mapping] | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[dict]:
    """Run the swarm for every combination and write results.csv, summary.json and pictures.

    Parameters
    ----------
    scenario : str
        Built-in scenario name or path.
    schemes, ts_s, delays_ms, jitters_ms, losses : sequences
        The grid; delay and jitter are per impaired link, one-way [ms]; loss per segment.
    burst_lens : sequence of float
        Mean loss-run lengths [packets] (Gilbert-Elliott, :class:`Impairment`); 0: independent.
    outages_s : sequence of float
        Outage lengths [s] of robot OUTAGE_ROBOT's link (both directions), from the first frame
        OUTAGE_AT_S into the run as the telemetry tap sees it; 0: none.
    transports : sequence of {"tcp", "udp"}
        "tcp": each agent's one link is TCP (everything over TCP, through a TcpRelay); "udp": Zenoh's
        mixed-reliability link, one QUIC connection over UDP through a UdpRelay (reliable keys on
        a QUIC stream, the hot keys' best-effort messages as datagrams).
    conditions : sequence of (delay_ms, jitter_ms, loss, burst_len, outage_s), optional
        Instead of the product of the five lists above: exactly these network conditions.
    iterations : int, optional
        IDMPC n_max (default: the fleet's).
    duration_s : float, optional
        Simulated duration of each run (default: :func:`default_duration_s` of its T_s).
    out : path
        Sweep directory; each run goes to ``out/<combination>``.
    direction : {"up", "down", "both"}
        Impair what each agent sends (default), or both directions of its link.
    seed : int
        Seed of the relays' draws (combination c, agent a: seed + 1000 c + a).
    warmup_s : float
        Steps in the first ``warmup_s`` of a run (at least two; none if 0) are left out of the
        step figures (:func:`~palanquin.latency.steps.warmup_steps`).
    cores : float, optional
        CPUs the agents share, for the model (:func:`build_row`); -1 (default): this host's
        ``os.cpu_count()``, as every process of the swarm runs here; None: one per agent.
    base_hop_s : float, optional
        One-way loopback hop for the model; measured with :func:`measure_base_hop_s` if None.
    swarm : callable, optional
        ``palanquin.swarm.run_swarm`` (the default); same keyword arguments.
    progress : callable, optional
        Called with one line per finished combination.

    Returns
    -------
    list of dict: the rows of results.csv.
    """
    from contract.config.scenario import load_scenario

    if direction not in ("up", "down", "both"):
        raise ValueError(f"direction: must be 'up', 'down' or 'both', got {direction!r}")
    interrupted: tuple[type[BaseException], ...] = (KeyboardInterrupt,)
    try:
        from palanquin.swarm import SwarmInterrupted

        interrupted = (SwarmInterrupted, KeyboardInterrupt)
    except ImportError:
        pass
    if swarm is None:
        from palanquin.swarm import run_swarm as swarm  # the integrator's swarm; imported late
    sc = load_scenario(scenario)
    fleet = sc.fleet
    n_max = iterations or fleet.controller.idmpc.iterations
    if cores is not None and cores < 0:
        cores = float(os.cpu_count() or 1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if base_hop_s is None:
        base_hop_s = measure_base_hop_s(horizon=fleet.controller.horizon)
    for t in transports:
        if t not in TRANSPORTS:
            raise ValueError(f"transports: each must be one of {', '.join(TRANSPORTS)}, got {t!r}")
    rows: list[dict] = []
    if conditions is None:
        conditions = list(itertools.product(delays_ms, jitters_ms, losses, burst_lens, outages_s))
    grid = [(scheme, ts, *cond, tr) for scheme, ts, cond, tr in
            itertools.product(schemes, ts_s, [tuple(float(v) for v in c) for c in conditions], transports)]
    errors: dict[tuple, np.ndarray] = {}  # loss-free runs' formation error by (scheme, ts, d, j, transport)
    for c, (scheme, ts, d, j, p, b, o, transport) in enumerate(grid):
        imp = Impairment(delay_ms=d, jitter_ms=j, loss=p, burst_len=b)  # the outage: started by the tap
        relays: list[TcpRelay | UdpRelay] = []
        taps: list[TelemetryTap] = []
        k_outage = int(round(OUTAGE_AT_S / float(ts)))
        outage_started: list[float] = []  # wall clock [s]

        def on_frame(k: int, o: float = o, relays: list = relays, started: list = outage_started,
                     k_outage: int = k_outage) -> None:
            if o > 0.0 and not started and k >= k_outage and relays:
                started.append(relays[OUTAGE_ROBOT].start_outage(o))

        def connect_via(endpoint: str, imp: Impairment = imp, c: int = c, relays: list = relays,
                        taps: list = taps) -> str:
            udp = endpoint.startswith("udp/")
            if not taps:  # the first agent is about to start: listen before any telemetry is sent
                taps.append(TelemetryTap(endpoint, fleet, on_frame))  # straight to the sim, unimpaired
            robot = len(relays)  # one relay per agent, in fleet order (OUTAGE_ROBOT's takes the outage)
            up = Impairment() if direction == "down" else imp
            down = imp if direction in ("both", "down") else Impairment()
            address, _, metadata = endpoint.partition("?")  # udp/...?rel=1;mixed_rel=1 keeps its metadata
            if udp:  # in order, as on Wi-Fi (TCP keeps order anyway); docs/results.md "Lossy links"
                up, down = (dataclasses.replace(x, reorder=False) for x in (up, down))
            kind = UdpRelay if udp else TcpRelay
            relay = kind(parse_hostport(address), up, down, seed=seed + 1000 * c + robot).start()
            relays.append(relay)
            return relay.endpoint + (f"?{metadata}" if metadata else "")

        name = combo_name(scheme, ts, d, j, p, b, o, transport)
        run_dir = out / name
        common = dict(scenario=sc.name, scheme=scheme, iterations=n_max, n_robots=fleet.n, ts_s=float(ts),
                      imp=dataclasses.replace(imp, outage_at_s=OUTAGE_AT_S, outage_s=o),
                      slot_fraction=fleet.network.slot_fraction, base_hop_s=base_hop_s,
                      horizon=fleet.controller.horizon, out=str(run_dir), direction=direction, cores=cores,
                      transport=transport)
        k_warmup = warmup_steps(float(ts), warmup_s)
        run_s = duration_s if duration_s is not None else default_duration_s(float(ts), warmup_s)
        try:
            try:
                summary = swarm(scenario, scheme=scheme, iterations=n_max if scheme == "idmpc" else None,
                                lockstep=False, duration_s=run_s, ts_s=float(ts), connect_via=connect_via,
                                out=run_dir, udp=transport == "udp")
            finally:
                step_log = taps[0].stop() if taps else None
            fig = None
            if step_log is not None:
                write_steps_csv(step_log, k_warmup, run_dir / "steps.csv")
                fig = step_log.figures(k_warmup)
            held = sum(r.stats.up.held + r.stats.down.held for r in relays)
            outage = None
            trace = run_dir / "trace.csv"
            err = formation_error_steps(trace, fleet.offsets_m) if trace.is_file() else None
            key = (scheme, float(ts), d, j, transport)
            if err is not None and p == 0.0 and o == 0.0:
                errors[key] = err
            if o > 0.0 and taps and outage_started:
                start_wall = outage_started[0]
                caps = taps[0].captures
                k0 = min((k for k, t in caps.items() if t >= start_wall), default=-1)
                steps = int(math.ceil(OUTAGE_WINDOW_S / float(ts)))
                outage = {"k": k0}
                if err is not None and k0 >= 0:
                    seg = err[k0:k0 + steps]
                    outage["max_m"] = float(np.nanmax(seg)) if np.isfinite(seg).any() else math.nan
                    if key in errors:
                        outage["excursion_m"] = outage_excursion_m(err, errors[key], k0, steps)
            exchange = None
            if taps and fig is not None and scheme in ("sdmpc", "idmpc"):
                age = _f(fig.get("frame_age_ms")) / 1000.0
                # the last step's messages may still be in flight when the run ends: leave it out
                caps = {k: t for k, t in taps[0].captures.items() if k < max(taps[0].captures, default=0)}
                exchange = exchange_figures(taps[0].arrivals, caps, age if math.isfinite(age) else 0.0,
                                            list(fleet.sdmpc_order()), fleet.n, scheme, float(ts),
                                            fleet.network.slot_fraction, k_warmup, n_max)
            row = build_row(summary, relay_held=held, steps_fig=fig, outage=outage, exchange=exchange,
                            **common)  # type: ignore[arg-type]
        except interrupted:
            raise
        except Exception as exc:  # a failed run is a row, and the sweep goes on
            log.warning("%s failed: %s", name, exc)
            row = build_row({}, relay_held=0, **common)  # type: ignore[arg-type]
            row["status"] = f"failed: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        finally:
            for r in relays:
                r.stop()
        rows.append(row)
        if progress is not None:
            progress(f"[{c + 1}/{len(grid)}] {name}: {row['status']}, step p99 {row['step_p99_ms']:.3g} ms "
                     f"(deadline {row['deadline_ms']:.3g} ms), model {row['model_ms']:.3g} ms")
        write_results(rows, out, meta=_meta(sc.name, direction, base_hop_s, n_max, warmup_s))  # every run
    return rows


def _meta(scenario: str, direction: str, base_hop_s: float, n_max: int, warmup_s: float) -> dict:
    return {"scenario": scenario, "direction": direction, "base_hop_ms": 1000.0 * base_hop_s,
            "idmpc_iterations": n_max, "warmup": f"steps in the first {warmup_s:g} s of each run (at least "
            "two) left out of the step figures"}


def read_steps_csv(path: Path, n_robots: int) -> StepLog:
    """A :class:`StepLog` back from a run's steps.csv (latency, wait, solve, CPU, frame age;
    counters are not in the file and read as 0)."""
    import csv

    from contract.messages import Telemetry

    log = StepLog(n_robots)
    with path.open(newline="") as fh:
        for r in csv.DictReader(fh):
            k = int(r["k"])
            if r.get("frame_age_ms") not in (None, "", "nan"):
                log.frame(k, float(r["frame_age_ms"]) / 1000.0)
            for i in range(n_robots):
                lat = r.get(f"r{i}_latency_ms")
                if lat in (None, ""):
                    continue
                ms = {w: _f(r.get(f"r{i}_{w}_ms")) for w in ("wait", "solve", "cpu")}
                log.add(Telemetry(robot=i, k=k, step_latency_s=float(lat) / 1000.0,
                                  wait_time_s=ms["wait"] / 1000.0 if math.isfinite(ms["wait"]) else 0.0,
                                  solve_time_s=ms["solve"] / 1000.0 if math.isfinite(ms["solve"]) else 0.0,
                                  cpu_time_s=ms["cpu"] / 1000.0 if math.isfinite(ms["cpu"]) else 0.0))
    return log


def rebuild(out: str | Path, *, warmup_s: float = WARMUP_S, cores: float | None = -1.0) -> list[dict]:
    """Re-derive every row of a sweep directory from its runs' summary.json and steps.csv with
    this version's :func:`build_row` (the model columns above all), keeping each row's deadline
    misses and candidates (steps.csv has no counters); rewrite results.csv, summary.json and the
    pictures. Rows of failed runs, or of runs without steps.csv, are kept as they are."""
    import json

    from contract.config.scenario import load_scenario
    from palanquin.latency.report import read_csv

    out = Path(out)
    old = read_csv(out / "results.csv")
    meta = json.loads((out / "summary.json").read_text()) if (out / "summary.json").is_file() else {}
    base_hop_s = float(meta.get("base_hop_ms", 0.35)) / 1000.0
    direction = str(meta.get("direction", "up"))
    if cores is not None and cores < 0:
        cores = float(os.cpu_count() or 1)
    rows: list[dict] = []
    fleets: dict[str, object] = {}
    for r in old:
        run_dir = out / Path(r["out"]).name
        if r["status"] != "ok" or not (run_dir / "steps.csv").is_file():
            rows.append(dict(r))
            continue
        sc = fleets.setdefault(r["scenario"], load_scenario(r["scenario"]))
        fleet = sc.fleet  # type: ignore[attr-defined]
        ts = float(r["ts_s"])
        fig = read_steps_csv(run_dir / "steps.csv", fleet.n).figures(warmup_steps(ts, warmup_s))
        fig["deadline_misses"] = int(float(r["deadline_misses"]))
        fig["candidates_used"] = r["candidates_used"]
        summary = json.loads((run_dir / "summary.json").read_text())
        imp = Impairment(delay_ms=float(r["delay_ms"]), jitter_ms=float(r["jitter_ms"]),
                         loss=float(r["loss"]), burst_len=float(r.get("burst_len") or 0.0),
                         outage_at_s=OUTAGE_AT_S, outage_s=float(r.get("outage_s") or 0.0))
        kept = {f: r.get(f, "") for f in ("outage_k", "outage_excursion_m", "outage_formation_max_m")}
        rows.append(build_row(
            summary, scenario=r["scenario"], scheme=r["scheme"], iterations=int(r["iterations"]),
            n_robots=fleet.n, ts_s=ts, imp=imp, slot_fraction=fleet.network.slot_fraction,
            base_hop_s=base_hop_s, horizon=fleet.controller.horizon,
            relay_held=int(float(r["relay_held_chunks"] or 0)), out=r["out"], direction=direction,
            steps_fig=fig, cores=cores, transport=r.get("transport") or "tcp",
            outage={"k": kept["outage_k"], "excursion_m": kept["outage_excursion_m"],
                    "max_m": kept["outage_formation_max_m"]}))
    n_max = int(meta.get("idmpc_iterations", 1))
    meta_out = _meta(str(meta.get("scenario", "")), direction, base_hop_s, n_max, warmup_s)
    write_results(rows, out, meta=meta_out)
    return rows


def run_lossy(
    scenario: str,
    *,
    scheme: str,
    imp: Impairment,
    out: str | Path,
    transport: str = "udp",
    duration_s: float | None = None,
    iterations: int | None = None,
    seed: int = 0,
    swarm: Callable[..., Mapping] | None = None,
) -> dict:
    """One real-time swarm run with ``imp`` on both directions of every agent's link.

    The agents reach the sim (a router) only through their own relay: a UdpRelay in front of
    the sim's mixed-reliability endpoint (``transport="udp"``) or a TcpRelay (``"tcp"``). UDP
    relays keep each direction in order (``reorder=False``, as on Wi-Fi). Returns the swarm's
    summary plus ``relays``: per agent the datagrams (or TCP segments) each direction lost.
    """
    if transport not in TRANSPORTS:
        raise ValueError(f"transport: must be one of {', '.join(TRANSPORTS)}, got {transport!r}")
    if swarm is None:
        from palanquin.swarm import run_swarm as swarm
    relays: list[TcpRelay | UdpRelay] = []
    link = dataclasses.replace(imp, reorder=False) if transport == "udp" else imp

    def connect_via(endpoint: str) -> str:
        address, _, metadata = endpoint.partition("?")
        kind = UdpRelay if endpoint.startswith("udp/") else TcpRelay
        relay = kind(parse_hostport(address), link, link, seed=seed + len(relays)).start()
        relays.append(relay)
        return relay.endpoint + (f"?{metadata}" if metadata else "")

    try:
        summary = dict(swarm(scenario, scheme=scheme, iterations=iterations, lockstep=False,
                             duration_s=duration_s, connect_via=connect_via, out=out, udp=transport == "udp"))
    finally:
        for r in relays:
            r.stop()
    summary["relays"] = [{"transport": transport, "up": dataclasses.asdict(r.stats.up),
                          "down": dataclasses.asdict(r.stats.down)} for r in relays]
    return summary
