"""``palanquin latency``: network latency against the sampling time (docs/latency.md).

    palanquin latency probe --config FLEET.yaml [--duration S]      RTT, loss, clock offsets per link
    palanquin latency respond --config FLEET.yaml --id ID           a standalone ProbeResponder
    palanquin latency model --robots 5,10 --solve-ms 0.3 --hop-ms 1  the predicted critical path
    palanquin latency relay --target HOST:PORT --delay-ms 20         an impairment relay
    palanquin latency sweep SCENARIO --ts 0.2,0.1 --delay-ms 0,20    the swarm over the grid
    palanquin latency rebuild DIR                                   a sweep's rows again from steps.csv
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import threading
import time
from pathlib import Path

import numpy as np

from contract.config.fleet import TS_MAX_S, TS_MIN_S
from contract.config.loader import ConfigError
from palanquin.commands._common import (
    DURATION,
    ITERATIONS,
    SEED,
    WAIT_MAX_S,
    Endpoints,
    Number,
    NumberList,
    existing_dir,
    existing_file,
    output_dir,
    output_path,
    session_source,
    zenoh_errors,
)

log = logging.getLogger(__name__)
EXIT_OK, EXIT_PROBLEMS = 0, 1
PAYLOAD_MAX = 1_000_000  # float64 values of a probe's payload: 8 MB per message
DELAY_MS = NumberList(ge=0.0, le=60_000.0)  # [ms]: a minute of one-way delay is a dead link
WAIT_S = Number(gt=0.0, le=WAIT_MAX_S)  # [s]
WARMUP_S = Number(ge=0.0, le=3600.0)  # [s] of a run left out of the step figures


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("latency", help="measure network latency against the sampling time",
                              description="Probe live services, model the critical path, impair links, "
                              "sweep the swarm over delay, jitter, loss and T_s (docs/latency.md).")
    sub = p.add_subparsers(dest="latency_command", metavar="WHAT", required=True)

    pr = sub.add_parser("probe", help="round trips to every agent's ProbeResponder: RTT, loss, offsets")
    pr.add_argument("--config", required=True, metavar="FLEET.yaml", help="fleet file")
    pr.add_argument("--duration", type=WAIT_S, default=10.0, help="how long to measure [s] (default 10)")
    pr.add_argument("--period-s", type=Number(gt=0.0, le=60.0),
                    help="one probe per link per period (default: the fleet's T_s)")
    pr.add_argument("--payload", default=None, help="plan, iterate or a number of float64 values "
                    "(default: the size of the fleet scheme's message)")
    pr.add_argument("--target", action="append", metavar="ID", help="responder id (repeatable; default: "
                    "every robot of the fleet)")
    pr.add_argument("--connect", action=Endpoints, metavar="ENDPOINT",
                    help="connect here instead (repeatable)")
    pr.add_argument("--zenoh-config", metavar="FILE", help="Zenoh configuration file instead of the fleet's")
    pr.add_argument("--timeout-s", type=Number(gt=0.0, le=600.0), default=5.0,
                    help="wait this long for responders to answer [s]")
    pr.add_argument("--json", metavar="FILE", type=output_path,
                    help="also write the figures and samples as JSON")
    pr.set_defaults(func=_probe)

    rs = sub.add_parser("respond", help="answer probes as ID until stopped (a machine without an agent)")
    rs.add_argument("--config", required=True, metavar="FLEET.yaml")
    rs.add_argument("--id", required=True, help="responder id (key chunk)")
    rs.add_argument("--connect", action=Endpoints, metavar="ENDPOINT")
    rs.add_argument("--listen", action=Endpoints, metavar="ENDPOINT")
    rs.add_argument("--duration", type=WAIT_S, help="stop after this long [s] (default: until Ctrl-C)")
    rs.set_defaults(func=_respond)

    md = sub.add_parser("model", help="predicted critical path N (s + h) / h + n_max s + (n_max - 1) h")
    md.add_argument("--robots", type=NumberList(ge=1, le=1000, integer=True), default="5",
                    help="robot counts, comma-separated (default 5)")
    md.add_argument("--scheme", default="sdmpc,idmpc", help="sdmpc, idmpc or both (comma-separated)")
    md.add_argument("--iterations", type=ITERATIONS, default=1,
                    help="IDMPC n_max (default 1)")
    md.add_argument("--solve-ms", required=True, type=DELAY_MS,
                    help="solve time(s) of one local problem [ms], "
                    "one value or comma-separated samples")
    hop = md.add_mutually_exclusive_group(required=True)
    hop.add_argument("--hop-ms", type=DELAY_MS,
                     help="one-way hop(s) [ms], one value or comma-separated samples")
    hop.add_argument("--probe-json", type=existing_file, help="hops from `latency probe --json` (RTT / 2)")
    md.add_argument("--measured", type=existing_file,
                    help="a sweep's results.csv: print its measured paths beside")
    md.set_defaults(func=_model)

    rl = sub.add_parser("relay", help="a TCP (or UDP) relay adding delay, jitter and loss")
    rl.add_argument("--listen", default="127.0.0.1:0", metavar="HOST:PORT", help="default 127.0.0.1:0 (free)")
    rl.add_argument("--target", required=True, metavar="HOST:PORT", help="where to forward (tcp/ prefix ok)")
    ms = Number(ge=0.0, le=60_000.0)  # [ms]
    rl.add_argument("--delay-ms", type=ms, default=0.0,
                    help="one-way delay per direction [ms]")
    rl.add_argument("--jitter-ms", type=ms, default=0.0, help="uniform jitter half-width [ms]")
    rl.add_argument("--loss", type=Number(ge=0.0, lt=1.0), default=0.0,
                    help="loss probability per segment/datagram")
    rl.add_argument("--burst-len", type=Number(ge=0.0, le=1000.0), default=0.0,
                    help="mean length of a run of losses [packets] (Gilbert-Elliott; 0: independent)")
    rl.add_argument("--rto-min-ms", type=ms, default=200.0, help="TCP minimum RTO [ms] (Linux 200)")
    rl.add_argument("--direction", choices=("both", "up", "down"), default="both",
                    help="impair both directions (default), only towards the target, or only back")
    rl.add_argument("--udp", action="store_true", help="relay UDP datagrams instead of TCP")
    rl.add_argument("--seed", type=SEED, default=0)
    rl.add_argument("--duration", type=WAIT_S, help="stop after this long [s] (default: until Ctrl-C)")
    rl.set_defaults(func=_relay)

    sw = sub.add_parser("sweep", help="the swarm for every scheme, T_s, delay, jitter and loss")
    sw.add_argument("scenario", help="built-in scenario name or path")
    sw.add_argument("--scheme", default="sdmpc,idmpc")
    sw.add_argument("--ts", type=NumberList(ge=TS_MIN_S, le=TS_MAX_S), default="0.2,0.1,0.05,0.02",
                    help="T_s values [s]")
    sw.add_argument("--delay-ms", type=DELAY_MS, default="0,5,20,50",
                    help="one-way delays per impaired link [ms]")
    sw.add_argument("--jitter-ms", type=DELAY_MS, default="0,10",
                    help="jitter half-widths [ms]")
    sw.add_argument("--loss", type=NumberList(ge=0.0, lt=1.0), default="0,0.01", help="loss probabilities")
    sw.add_argument("--burst-len", type=NumberList(ge=0.0, le=1000.0), default="0",
                    help="mean loss-run lengths [packets] (Gilbert-Elliott; 0: independent losses)")
    sw.add_argument("--outage-s", type=NumberList(ge=0.0, le=60.0), default="0",
                    help="outage lengths of one robot's link [s] (0: none)")
    sw.add_argument("--transport", default="tcp", help="tcp, udp or both (comma-separated): tcp is a TCP "
                    "link per agent; udp the mixed-reliability link (one QUIC connection over UDP: "
                    "the hot keys best-effort as datagrams, the rest reliable on a stream)")
    sw.add_argument("--condition", action="append", metavar="D,J,P,L,O",
                    help="exactly this network condition: delay ms, jitter ms, loss, burst length, outage s "
                    "(repeatable; replaces the product of --delay-ms, --jitter-ms, --loss, --burst-len "
                    "and --outage-s)")
    sw.add_argument("--iterations", type=ITERATIONS, help="IDMPC n_max (default: the fleet's)")
    sw.add_argument("--duration", type=DURATION,
                    help="simulated duration per run [s] (default: 1 s of warm-up "
                    "plus 200 steps, at most 11 s)")
    sw.add_argument("--warmup-s", type=WARMUP_S, default=1.0,
                    help="leave the steps of the first S seconds (at least two) out of the step figures "
                    "(0: none; default 1)")
    sw.add_argument("--direction", choices=("up", "down", "both"), default="up",
                    help="impair what each agent sends (default; its commands too), what reaches it "
                    "(frames, plans, iterates), or both directions of its link")
    sw.add_argument("--seed", type=SEED, default=0)
    sw.add_argument("--out", type=output_dir, default=Path("runs/latency-sweep"))
    sw.set_defaults(func=_sweep)

    rb = sub.add_parser("rebuild", help="re-derive a sweep directory's rows from its runs' steps.csv")
    rb.add_argument("dir", type=existing_dir, help="the sweep's --out directory")
    rb.add_argument("--warmup-s", type=WARMUP_S, default=1.0, help="warm-up left out [s] (default 1)")
    rb.set_defaults(func=_rebuild)


# -- argument helpers ------------------------------------------------------------------------------
def _schemes(text: str, flag: str = "--scheme") -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in names if s not in ("sdmpc", "idmpc")]
    if not names or bad:
        raise ConfigError("command line", flag, f"must be sdmpc and/or idmpc, got {text!r}")
    return names


def _positive(value: float | None, flag: str) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ConfigError("command line", flag, f"must be > 0, got {value}")


# -- probe -----------------------------------------------------------------------------------------
def _probe(args: argparse.Namespace) -> int:
    return probe_main(args.config, duration_s=args.duration, period_s=args.period_s, payload=args.payload,
                      targets=args.target, connect=args.connect, zenoh_file=args.zenoh_config,
                      timeout_s=args.timeout_s, json_path=args.json)


def payload_values(payload: str | None, scheme: str, horizon: int) -> int:
    from palanquin.latency.probe import probe_values

    if payload is None:
        return probe_values("iterate" if scheme == "idmpc" else "plan", horizon)
    if payload in ("plan", "iterate"):
        return probe_values(payload, horizon)
    try:
        m = int(payload)
    except ValueError:
        m = -1
    if not 0 <= m <= PAYLOAD_MAX:
        raise ConfigError("command line", "--payload",
                          f"must be plan, iterate or a count in 0..{PAYLOAD_MAX}, got {payload[:40]!r}")
    return m


def probe_main(
    config: str,
    *,
    duration_s: float = 10.0,
    period_s: float | None = None,
    payload: str | None = None,
    targets: list[str] | None = None,
    connect: list[str] | None = None,
    zenoh_file: str | None = None,
    timeout_s: float = 5.0,
    json_path: Path | None = None,
    out=None,
) -> int:
    """Probe the fleet's responders, print the table; 0 when every target answered, else 1."""
    import zenoh

    from contract import keys
    from contract.config.fleet import load_fleet
    from contract.wire import Decoder
    from contract.zenoh_bus import ZenohBus
    from palanquin.commands.doctor import session_config
    from palanquin.latency.probe import Prober, format_links

    out = out or sys.stdout
    _positive(duration_s, "--duration")
    _positive(period_s, "--period-s")
    _positive(timeout_s, "--timeout-s")
    fleet = load_fleet(config)
    ids = list(targets or fleet.ids)
    period = period_s or fleet.controller.ts_s
    values = payload_values(payload, fleet.controller.scheme, fleet.controller.horizon)
    cfg = session_config(fleet, zenoh_file, connect, timeout_s)
    try:
        session = zenoh.open(cfg)
    except zenoh.ZError as exc:
        print(f"cannot open a Zenoh session ({cfg.get_json('connect/endpoints')}): {exc}", file=out)
        return EXIT_PROBLEMS
    with ZenohBus(session, Decoder(fleet.name, fleet.n, fleet.controller.horizon), owns_session=True) as bus:
        prober = Prober(bus, ids, period_s=period, data_values=values)
        answered = prober.warm_up(timeout_s)
        silent = [t for t in ids if t not in answered]
        for t in silent:
            print(f"no answer from {t} within {timeout_s:g} s on {keys.probe_ping(fleet.name, t)}: is its "
                  "service running, "
                  "on this network, and does it poll a ProbeResponder?", file=out)
        if not answered:
            return EXIT_PROBLEMS
        live = prober
        live.keep_only(sorted(answered, key=ids.index))
        print(f"probing {', '.join(live.targets)} for {duration_s:g} s: one probe per link every "
              f"{period:g} s, {values} float64 of payload ({8 * values + 88} bytes on the wire)", file=out)
        links = live.run(duration_s)
        print(format_links(links), file=out)
        if json_path is not None:
            per_link = {t: {**s.as_dict(), "round_trips_s": live.round_trips(t).tolist()}
                        for t, s in links.items()}
            doc = {"fleet": fleet.name, "period_s": period, "payload_values": values,
                   "duration_s": duration_s, "silent": silent, "links": per_link}
            json_path.write_text(json.dumps(doc, indent=2) + "\n")
        live.close()
    return EXIT_PROBLEMS if silent else EXIT_OK


# -- respond ---------------------------------------------------------------------------------------
def _respond(args: argparse.Namespace) -> int:
    from contract.config.fleet import load_fleet
    from contract.wire import Decoder
    from contract.zenoh_bus import ZenohBus
    from palanquin.latency.probe import ProbeResponder

    fleet = load_fleet(args.config)
    try:
        from contract import keys

        keys.probe_ping(fleet.name, args.id)
    except ValueError as exc:
        raise ConfigError("command line", "--id", str(exc)) from None
    with zenoh_errors(*session_source(fleet, args)):
        bus = ZenohBus.open(fleet.network, Decoder(fleet.name, fleet.n, fleet.controller.horizon),
                            listen=args.listen, connect=args.connect)
    with bus:
        responder = ProbeResponder(bus, args.id)
        print(f"answering probes on {responder.ping_key}", flush=True)
        try:
            responder.serve(bus.now_s() + (args.duration if args.duration else math.inf))
        except KeyboardInterrupt:
            pass
        print(f"answered {responder.answered} probes", flush=True)
    return EXIT_OK


# -- model -----------------------------------------------------------------------------------------
def _model(args: argparse.Namespace) -> int:
    from palanquin.latency.model import CriticalPathModel

    robots = args.robots
    schemes = _schemes(args.scheme)
    solve_s = np.array(args.solve_ms) / 1000.0
    if args.hop_ms is not None:
        hop_s = np.array(args.hop_ms) / 1000.0
        source = "given"
    else:
        hop_s, source = _hops_from_probe(args.probe_json)
    model = CriticalPathModel(solve_s, hop_s)
    print(f"solve median {1000 * np.median(solve_s):.3f} ms ({solve_s.size} samples), one-way hop median "
          f"{1000 * np.median(hop_s):.3f} ms ({hop_s.size} samples, {source})")
    print(f"{'scheme':<7} {'N':>4} {'n_max':>5} {'formula_ms':>11} {'median_ms':>10} {'p99_ms':>9}")
    for scheme in schemes:
        for n in robots:
            p = model.predict(scheme, n, args.iterations if scheme == "idmpc" else 1)
            print(f"{scheme:<7} {n:>4} {p.iterations:>5} {1000 * p.formula_s:>11.3f} "
                  f"{1000 * p.median_s:>10.3f} {1000 * p.p99_s:>9.3f}")
    if args.measured is not None:
        _print_measured(args.measured)
    return EXIT_OK


def _hops_from_probe(path: Path) -> tuple[np.ndarray, str]:
    try:
        doc = json.loads(path.read_text())
        trips = np.concatenate([np.asarray(link["round_trips_s"], dtype=float).reshape(-1, 4)
                                for link in doc["links"].values()])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(str(path), "links",
                          f"not the JSON of `palanquin latency probe --json`: {exc}") from None
    if trips.size == 0:
        raise ConfigError(str(path), "links", "no round trips recorded")
    t0, t1, t2, t3 = trips.T
    return ((t3 - t0) - (t2 - t1)) / 2.0, f"RTT / 2 from {path}"


def _print_measured(path: Path) -> None:
    from palanquin.latency.report import read_csv

    try:
        rows = read_csv(path)
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read: {exc}") from None
    print(f"\nmeasured ({path}):")
    print(f"{'scheme':<7} {'N':>3} {'T_s':>6} {'delay':>6} {'jitter':>6} {'loss':>6} {'step_med':>9} "
          f"{'step_p99':>9} {'model':>8} {'model_p99':>9} {'ratio':>6}")
    for r in rows:
        try:
            med, mod = float(r["step_median_ms"]), float(r["model_ms"])
        except (KeyError, ValueError):
            med = mod = math.nan
        ratio = med / mod if mod > 0 else math.nan
        print(f"{r.get('scheme', ''):<7} {r.get('robots', ''):>3} {r.get('ts_s', ''):>6} "
              f"{r.get('delay_ms', ''):>6} {r.get('jitter_ms', ''):>6} {r.get('loss', ''):>6} "
              f"{r.get('step_median_ms', ''):>9} "
              f"{r.get('step_p99_ms', ''):>9} {r.get('model_ms', ''):>8} {r.get('model_p99_ms', ''):>9} "
              f"{ratio:>6.2f}")


# -- relay -----------------------------------------------------------------------------------------
def _relay(args: argparse.Namespace) -> int:
    from palanquin.latency.relay import Impairment, TcpRelay, UdpRelay, parse_hostport

    try:
        imp = Impairment(delay_ms=args.delay_ms, jitter_ms=args.jitter_ms, loss=args.loss,
                         rto_min_ms=args.rto_min_ms, burst_len=args.burst_len)
    except ValueError as exc:
        flag = "--" + str(exc).split(":")[0].replace("_", "-")
        raise ConfigError("command line", flag, str(exc)) from None
    try:
        listen, target = parse_hostport(args.listen), parse_hostport(args.target)
    except ValueError as exc:
        raise ConfigError("command line", "--listen/--target", str(exc)) from None
    none = Impairment(rto_min_ms=args.rto_min_ms)
    up = imp if args.direction in ("both", "up") else none
    down = imp if args.direction in ("both", "down") else none
    cls = UdpRelay if args.udp else TcpRelay
    try:
        relay = cls(target, up, down, listen=listen, seed=args.seed)
    except OSError as exc:
        print(f"cannot listen on {args.listen}: {exc}", file=sys.stderr)
        return EXIT_PROBLEMS
    proto = "udp" if args.udp else "tcp"
    with relay:
        print(f"relay {relay.endpoint} -> {proto}/{target[0]}:{target[1]}: delay {imp.delay_ms:g} ms, jitter "
              f"±{imp.jitter_ms:g} ms, loss {100 * imp.loss:g} % ({args.direction})", flush=True)
        done = threading.Event()
        try:
            done.wait(args.duration)  # None: until Ctrl-C
        except KeyboardInterrupt:
            pass
        s = relay.stats
        print(f"connections {s.connections}; up {s.up.chunks} chunks {s.up.bytes} B lost {s.up.lost}; "
              f"down {s.down.chunks} chunks {s.down.bytes} B lost {s.down.lost}", flush=True)
    return EXIT_OK


# -- sweep -----------------------------------------------------------------------------------------
def _sweep(args: argparse.Namespace) -> int:
    from palanquin.latency.sweep import run_sweep

    ts, delays, jitters, losses = args.ts, args.delay_ms, args.jitter_ms, args.loss
    bursts, outages = args.burst_len, args.outage_s
    transports = [t.strip() for t in args.transport.split(",") if t.strip()]
    if not transports or any(t not in ("tcp", "udp") for t in transports):
        raise ConfigError("command line", "--transport",
                          f"must be tcp, udp or tcp,udp, got {args.transport!r}")
    conditions = None
    if args.condition:
        conditions = []
        for j, text in enumerate(args.condition):
            try:
                values = NumberList(ge=0.0, le=60_000.0)(text)
            except argparse.ArgumentTypeError as exc:
                raise ConfigError("command line", f"--condition[{j}]", str(exc)) from None
            if len(values) != 5 or values[2] >= 1.0:
                raise ConfigError("command line", f"--condition[{j}]", "must be five numbers D,J,P,L,O with "
                                  f"0 <= P < 1, got {text!r}")
            conditions.append(values)
    from palanquin.latency.relay import Impairment

    for d, j, p, b, o in conditions or [(0.0, 0.0, p, b, 0.0) for p in losses for b in bursts]:
        try:
            Impairment(delay_ms=d, jitter_ms=j, loss=p, burst_len=b, outage_s=o)
        except ValueError as exc:
            raise ConfigError("command line", "--burst-len" if "burst" in str(exc) else "--condition",
                              str(exc)) from None
    t0 = time.monotonic()
    rows = run_sweep(args.scenario, schemes=_schemes(args.scheme), ts_s=ts, delays_ms=delays,
                     jitters_ms=jitters, losses=losses, burst_lens=bursts, outages_s=outages,
                     transports=transports, conditions=conditions,
                     iterations=args.iterations, duration_s=args.duration,
                     out=args.out, direction=args.direction, seed=args.seed, warmup_s=args.warmup_s,
                     progress=lambda s: print(s, flush=True))
    from palanquin.latency.report import statements

    print(f"\n{len(rows)} runs in {time.monotonic() - t0:.0f} s; results in {args.out}/results.csv")
    for line in statements(rows):
        print(line)
    return EXIT_OK if all(r["status"] == "ok" for r in rows) else EXIT_PROBLEMS


def _rebuild(args: argparse.Namespace) -> int:
    from palanquin.latency.report import statements
    from palanquin.latency.sweep import rebuild

    if not (args.dir / "results.csv").is_file():
        raise ConfigError(str(args.dir), "results.csv", "no sweep results here")
    rows = rebuild(args.dir, warmup_s=args.warmup_s)
    print(f"{len(rows)} rows rebuilt in {args.dir}/results.csv")
    for line in statements(rows):
        print(line)
    return EXIT_OK
