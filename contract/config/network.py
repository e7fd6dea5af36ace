"""The fleet file's ``network`` section: Zenoh session settings and the real-time deadlines.

Every deadline has a defined fallback (design principle 3): data that misses it is replaced
by the shifted previous plan, the candidate that Algorithms 1 and 2 already use.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from contract.config.loader import Section

MODES = ("peer", "client", "router")
RELIABILITIES = ("best_effort", "reliable")
ENDPOINTS_MAX = 64  # listen or connect endpoints of one session
_NAMESPACE = re.compile(r"^[A-Za-z0-9_-]{1,32}(/[A-Za-z0-9_-]{1,32})*$")
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")
_HOST = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9]([A-Za-z0-9.-]{0,251}[A-Za-z0-9])?)$")


def endpoint_problem(text: object) -> str | None:
    """What is wrong with a Zenoh endpoint ``PROTO/HOST:PORT[?metadata][#config]``, or None.

    Checked before a session opens, so a typo is a configuration error and not a Zenoh
    exception: the protocol, a host name or an IPv4/[IPv6] address, a port 0-65535
    (``unixsock-stream/PATH`` takes a path instead).
    """
    example = "like tcp/127.0.0.1:7447"
    if not isinstance(text, str) or not _ENDPOINT.match(text) or len(text) > 1024:
        return f"must be a Zenoh endpoint {example}, got {text!r:.80}"
    proto, address = text.split("/", 1)
    address = re.split(r"[?#]", address, maxsplit=1)[0]
    if proto == "unixsock-stream":
        return None if address else f"needs a socket path, got {text!r}"
    host, sep, port = address.rpartition(":")
    if not sep or not host:
        return f"must be PROTO/HOST:PORT {example}, got {text!r}"
    if not _HOST.match(host):
        return f"has no valid host ({host!r}), {example}"
    if not port.isdigit() or int(port) > 65535:
        return f"port must be a number 0-65535, got {port!r} in {text!r}"
    return None


# Zenoh's mixed-reliability link (eclipse-zenoh >= 1.9, checked with 1.10.2): one QUIC connection
# over UDP carrying reliable messages on a stream and best-effort ones as datagrams. Appended to a
# udp/ endpoint it is unsecured QUIC; on quic/ (TLS certificates needed) the secure variant.
MIXED_RELIABILITY = "?rel=1;mixed_rel=1"


@dataclass(frozen=True)
class NetworkConfig:
    mode: str = "peer"  # robots talk peer-to-peer; a router is optional (deploy/zenoh)
    listen: tuple[str, ...] = ()  # Zenoh endpoints this service listens on
    connect: tuple[str, ...] = ()  # Zenoh endpoints this service connects to
    multicast_scouting: bool = False  # off: Wi-Fi multicast is unreliable, endpoints are explicit
    pose_max_age_s: float = 0.5  # stop when the newest pose is older (2.5 T_s at 0.2 s)
    neighbour_silence_s: float = 1.0  # [s] hold the formation when a present robot's agent has sent
    #   no command for this long (> T_s): its robot is stopped by its drive watchdog and its last plan
    #   no longer says where it goes; a stalled agent's liveliness token lasts the link lease (lease_s,
    #   3 s), a slow one's commands come back within a round trip (0.6 s over a 250 ms relay)
    slot_fraction: float = 0.8  # share of T_s the whole step may use before its deadline
    lockstep_timeout_s: float = 5.0  # lockstep: give up waiting for a message after this
    namespace: str = ""  # Zenoh namespace prefixed to every key of the session ('' = none)
    lease_s: float = 3.0  # link lease: a silent peer's liveliness tokens vanish after this
    queue_depth: int = 64  # per-subscription queue; the oldest sample is dropped when full
    drop_wait_s: float = 0.01  # a full Zenoh tx queue waits this long before dropping (DROP
    #   control): Zenoh's 1 ms default lost bursts of a step's messages on a busy 2-core host
    tx_queue_batches: int = 16  # Zenoh tx queue size per priority (its default 2, maximum 16)
    step_window: int = 10  # [steps] accept neighbours' data only this close to our own step k;
    #   a pose frame k further from where the clock says it should be starts a new source epoch
    #   only once the next frame confirms it (agent/inputs.py)
    hot_reliability: str = "best_effort"  # hot keys (frames, plans, iterates, references, commands):
    #   best-effort goes on a UDP link when the session has one (one lost datagram costs one message;
    #   docs/results.md "Lossy links"), else on TCP as before; "reliable" keeps them on TCP always
    max_links: int = 2  # links per peer pair (Zenoh's default 1): 2 lets a tcp and a udp link coexist,
    #   reliable keys on tcp, best-effort on udp; BOTH ends need >= 2 or one link is kept at random
    connect_timeout_s: float = 10.0  # a client keeps trying udp/ and quic/ endpoints this long at start:
    #   a lossy link can lose their handshake (TCP retransmits its own); Zenoh's client default tries once
    shared_memory: bool = False  # Zenoh's same-host shared memory: off, the robots are separate hosts and
    #   on one host it would carry big messages around the links (and relays) under test


def parse_network(s: Section) -> NetworkConfig:
    d = NetworkConfig()
    cfg = NetworkConfig(
        mode=s.string("mode", d.mode, choices=MODES),
        listen=tuple(s.items("listen", [], max_len=ENDPOINTS_MAX)),
        connect=tuple(s.items("connect", [], max_len=ENDPOINTS_MAX)),
        multicast_scouting=s.boolean("multicast_scouting", d.multicast_scouting),
        pose_max_age_s=s.number("pose_max_age_s", d.pose_max_age_s, gt=0.0, le=60.0),  # a minute-old pose
        neighbour_silence_s=s.number("neighbour_silence_s", d.neighbour_silence_s, gt=0.0, le=60.0),
        slot_fraction=s.number("slot_fraction", d.slot_fraction, gt=0.0, le=1.0),
        lockstep_timeout_s=s.number("lockstep_timeout_s", d.lockstep_timeout_s, gt=0.0, le=3600.0),
        namespace=s.string("namespace") if s.has("namespace") else d.namespace,
        lease_s=s.number("lease_s", d.lease_s, ge=0.5, le=600.0),
        queue_depth=s.integer("queue_depth", d.queue_depth, ge=1, le=65536),
        drop_wait_s=s.number("drop_wait_s", d.drop_wait_s, ge=0.0, le=0.1),
        tx_queue_batches=s.integer("tx_queue_batches", d.tx_queue_batches, ge=1, le=16),
        step_window=s.integer("step_window", d.step_window, ge=1, le=10000),
        hot_reliability=s.string("hot_reliability", d.hot_reliability, choices=RELIABILITIES),
        max_links=s.integer("max_links", d.max_links, ge=1, le=8),
        connect_timeout_s=s.number("connect_timeout_s", d.connect_timeout_s, ge=0.0, le=600.0),
        shared_memory=s.boolean("shared_memory", d.shared_memory),
    )
    if cfg.namespace and not _NAMESPACE.match(cfg.namespace):
        raise s.error("namespace", "must be '/'-separated chunks of 1-32 letters, digits, '_' or '-'")
    for name, endpoints in (("listen", cfg.listen), ("connect", cfg.connect)):
        for j, e in enumerate(endpoints):
            problem = endpoint_problem(e)
            if problem:
                raise s.error(f"{name}[{j}]", problem)
    if cfg.mode == "client" and not cfg.connect:
        raise s.error("connect", "a client must connect to at least one endpoint (a router or peer)")
    s.done()
    return cfg
