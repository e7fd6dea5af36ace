"""``palanquin record``: every message of a fleet, as it travelled, into an MCAP file.

A :class:`Recording` is one MCAP file written with foxglove-sdk:

- **raw channels**, one per key (and per message type and wire version, should a key ever carry
  two): topic = the Zenoh key, message encoding ``palanquin-wire-v<version>``, schema
  ``palanquin.<Type>`` whose data is a UTF-8 pointer to the layout in docs/keyspace.md (UTF-8, so
  a WebSocket sink can advertise it too). Each message's bytes are written exactly as received;
  its log time is the header's send time (the publisher's clock) when it decodes, else the
  recorder's receive time. Everything about types and versions comes from the bytes and
  :mod:`contract.wire` (``MsgType``, the decoder), nothing from a list kept here.
- **liveliness** on ``/palanquin/liveliness`` (JSON): a token appearing or going.
- **derived channels** with Foxglove's own schemas (:mod:`palanquin.recording.derive`).
- at the end, metadata ``palanquin.recording``: fleet, counts per key, rejected messages by
  reason, queue overflows.

:func:`record` is the loop of the ``palanquin record`` process: a Zenoh subscriber to
``palanquin/<fleet>/**`` that only queues bytes on Zenoh's thread (``Subscription``), and a loop
that drains the queue every ``recording.poll_s``, writes, and closes the open chunk every
``recording.flush_interval_s`` so that a SIGKILL loses at most that much (``StreamReader``
still reads what was flushed). SIGTERM and SIGINT end the loop and close the file completely.
Lz4 chunk compression (the default) never stalls a ``log()`` call for long; the recorder is its
own process anyway, so nothing it does can delay a control loop.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from contract import keys, wire
from contract.bus import Bus
from contract.config.fleet import FleetConfig
from contract.config.recording import RecordingConfig
from contract.wire import Decoder, Envelope, MsgType
from palanquin.recording.derive import PREFIX, Deriver, to_ns

log = logging.getLogger("palanquin.record")

RAW_ENCODING = "palanquin-wire-v{version}"
LIVELINESS_TOPIC = f"{PREFIX}/liveliness"
METADATA_NAME = "palanquin.recording"
RECORDER_ID = "recorder"


def type_name(mtype: int) -> str:
    """``MsgType.POSE_FRAME`` -> ``PoseFrame`` (the class name); unknown numbers -> ``Type<n>``."""
    try:
        return "".join(part.capitalize() for part in MsgType(mtype).name.split("_"))
    except ValueError:
        return f"Type{mtype}"


def raw_header(data: bytes) -> tuple[int, int]:
    """(wire version, message type) from the first bytes of a message; (0, 0) if it has no magic."""
    if len(data) < 6 or data[:4] != wire.MAGIC:
        return 0, 0
    return data[4], data[5]


def schema_text(name: str, version: int) -> str:
    return (f"palanquin.{name}, palanquin wire format version {version}: an 80-byte header followed by "
            "the payload, little-endian; layout in docs/keyspace.md, decoder contract.wire.Decoder.")


def write_options(cfg: RecordingConfig) -> MCAPWriteOptions:
    if cfg.compression == "zstd":  # single-threaded: no multi-ms stall inside log() (notes)
        return MCAPWriteOptions(compression=MCAPCompression.Zstd, compression_threads=0,
                                chunk_size=cfg.chunk_size_bytes)
    return MCAPWriteOptions(compression=MCAPCompression.Lz4 if cfg.compression == "lz4" else None,
                            chunk_size=cfg.chunk_size_bytes)


class Recording:
    """One MCAP file: raw channels per key, liveliness, derived channels, summary metadata.

    Parameters
    ----------
    path : Path
        The file (an existing one is replaced).
    fleet : FleetConfig
        Decoder (name, N, H), the derived channels' robots, the ``recording`` section.
    plate_size_m, plate_thickness_m : optional
        The plate's size for its box (the scenario's, when known).
    derive : bool
        Also write the derived channels.
    """

    def __init__(self, path: Path, fleet: FleetConfig, *, plate_size_m: Sequence[float] | None = None,
                 plate_thickness_m: float | None = None, derive: bool = True) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fleet = fleet
        self.decoder = Decoder.for_fleet(fleet)
        self.context = foxglove.Context()
        self.writer = foxglove.open_mcap(str(self.path), allow_overwrite=True, context=self.context,
                                         writer_options=write_options(fleet.recording))
        self.raw_channels: dict[tuple[str, int, int], foxglove.Channel] = {}
        self.counts: Counter = Counter()  # key -> messages written
        self.rejected: Counter = Counter()  # reason name -> messages that did not decode
        self.overflow = 0
        kw = {} if plate_thickness_m is None else {"plate_thickness_m": plate_thickness_m}
        self.deriver = Deriver(fleet, self.context, plate_size_m, **kw) if derive else None
        self.liveliness = foxglove.Channel(LIVELINESS_TOPIC, context=self.context, schema={
            "type": "object", "title": "palanquin.Liveliness",
            "properties": {"key": {"type": "string"}, "alive": {"type": "boolean"}},
            "required": ["key", "alive"]})
        self._alive: frozenset[str] = frozenset()
        self.slowest_add_s = 0.0  # the longest add() call (decode, derive, write; a chunk's compression)
        self._closed = False
        self.started_s = time.time()
        self.started_cpu_s = time.process_time()  # CPU share while recording, not the imports'
        self.writer.write_metadata("palanquin.fleet", {
            "fleet": fleet.name, "robots": ",".join(fleet.ids), "n": str(fleet.n),
            "horizon": str(fleet.controller.horizon), "ts_s": repr(fleet.controller.ts_s),
            "scheme": fleet.controller.scheme, "wire_version": str(wire.VERSION), "source": fleet.source})

    def _channel(self, key: str, version: int, mtype: int, env: Envelope | None) -> foxglove.Channel:
        ident = (key, version, mtype)
        ch = self.raw_channels.get(ident)
        if ch is None:
            # The message class's name where the bytes decode, else the wire type's (PLATE_TRUTH ->
            # PlateTruth): either way from contract.wire, no list of types kept here.
            name = type(env.msg).__name__ if env is not None else type_name(mtype)
            enc = RAW_ENCODING.format(version=version)
            ch = foxglove.Channel(
                key, message_encoding=enc, context=self.context,
                schema=foxglove.Schema(name=f"palanquin.{name}", encoding=enc,
                                       data=schema_text(name, version).encode()),
                metadata={"palanquin.key": key, "palanquin.type": name,
                          "palanquin.wire_version": str(version)})
            self.raw_channels[ident] = ch
        return ch

    def add(self, key: str, data: bytes, recv_time_s: float) -> Envelope | None:
        """Write one message as it travelled (and what derives from it); returns it decoded."""
        t_call = time.perf_counter()
        version, mtype = raw_header(data)
        got = self.decoder.decode(data)
        env = got if isinstance(got, Envelope) else None
        if env is None:
            self.rejected[got.reason.name] += 1
        t_s = env.send_time_s if env is not None else recv_time_s
        self._channel(key, version, mtype, env).log(data, log_time=to_ns(t_s))
        self.counts[key] += 1
        if env is not None and self.deriver is not None:
            self.deriver.on(env.msg, env.send_time_s)
        self.slowest_add_s = max(self.slowest_add_s, time.perf_counter() - t_call)
        return env

    def alive(self, present: frozenset[str], t_s: float) -> None:
        """The set of liveliness tokens now: each one that appeared or went is written."""
        for key in sorted(present - self._alive):
            self.liveliness.log({"key": key, "alive": True}, log_time=to_ns(t_s))
        for key in sorted(self._alive - present):
            self.liveliness.log({"key": key, "alive": False}, log_time=to_ns(t_s))
        self._alive = present

    def flush(self) -> None:
        """Close the open chunk: everything so far survives a SIGKILL (StreamReader reads it)."""
        self.writer.flush()

    def summary(self) -> dict:
        return {"fleet": self.fleet.name, "messages": sum(self.counts.values()), "keys": dict(self.counts),
                "rejected": dict(self.rejected), "overflow": self.overflow,
                "derived": self.deriver.derived if self.deriver is not None else 0,
                "derived_topics": self.deriver.topics() if self.deriver is not None else [],
                "wall_time_s": time.time() - self.started_s,
                "cpu_time_s": time.process_time() - self.started_cpu_s,
                "slowest_add_ms": 1e3 * self.slowest_add_s}

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        s = self.summary()
        self.writer.write_metadata(METADATA_NAME, {
            "messages": str(s["messages"]), "keys": json.dumps(s["keys"]),
            "rejected": json.dumps(s["rejected"]), "overflow": str(s["overflow"]),
            "derived": str(s["derived"])})
        self.writer.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Tap:
    """A subscription to every key of a fleet and its liveliness tokens, drained into a Recording.

    Works on any :class:`contract.bus.Bus`: the recorder's Zenoh session or a participant of the
    in-process runner's ``MemoryHub``.
    """

    def __init__(self, bus: Bus, fleet: FleetConfig, recording: Recording) -> None:
        self.bus = bus
        self.recording = recording
        self.sub = bus.subscribe(keys.everything(fleet.name), depth=fleet.recording.queue_depth)
        self.alive = bus.watch_alive(keys.alive_all(fleet.name))

    def drain(self) -> int:
        """Write what arrived since the last call; returns the number of messages."""
        if self.alive.pending():
            self.recording.alive(self.alive.alive(), self.bus.wall_s())
        raw = self.sub.take_raw()
        for key, data, t_s in raw:
            self.recording.add(key, data, t_s)
        self.recording.overflow = self.bus.stats.overflow
        return len(raw)

    def close(self) -> None:
        self.sub.close()
        self.alive.close()


def record(bus: Bus, fleet: FleetConfig, out: Path, stop: threading.Event, *,
           plate_size_m: Sequence[float] | None = None, plate_thickness_m: float | None = None,
           on_ready: Callable[[], None] = lambda: None) -> dict:
    """Record the fleet on ``bus`` into ``out`` until ``stop`` is set; returns the summary.

    The recorder declares the liveliness token ``alive/tool/recorder`` once it is subscribed,
    so whoever starts it (``palanquin swarm --record``) can wait until nothing will be missed.
    """
    cfg = fleet.recording
    with Recording(out, fleet, plate_size_m=plate_size_m, plate_thickness_m=plate_thickness_m) as rec:
        tap = Tap(bus, fleet, rec)
        token = bus.declare_token(keys.alive(fleet.name, "tool", RECORDER_ID))
        on_ready()
        log.info("recording fleet %s (palanquin/%s/**) to %s", fleet.name, fleet.name, out)
        next_flush = time.monotonic() + cfg.flush_interval_s
        try:
            # In batches: waking on every sample would put the recorder on the CPU exactly while
            # the agents' plans go round, i.e. on the control loop's critical path.
            while not stop.wait(cfg.poll_s):
                tap.drain()
                if time.monotonic() >= next_flush:
                    rec.flush()
                    next_flush = time.monotonic() + cfg.flush_interval_s
            tap.drain()
        finally:
            token.undeclare()
            tap.close()
        summary = rec.summary()
    log.info("recorded %d messages on %d keys (%d rejected, %d lost in the queue) to %s",
             summary["messages"], len(summary["keys"]), sum(summary["rejected"].values()),
             summary["overflow"], out)
    return summary
