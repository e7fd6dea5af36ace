"""The `palanquin record` process: SIGTERM leaves a complete file, SIGKILL a file readable up to
its last flush (mcap's StreamReader), malformed messages are kept and counted, never fatal."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from contract import keys
from contract.config.fleet import load_fleet
from contract.messages import Telemetry
from contract.wire import Decoder, Envelope
from contract.zenoh_bus import ZenohBus
from palanquin.swarm import PALANQUIN, free_port

sys.path.insert(0, str(Path(__file__).parent))
from protodecode import decode  # noqa: E402

_TICK = threading.Event()
FLUSH_S = 0.1


def wait_until(cond, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while not (value := cond()):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        _TICK.wait(0.02)
    return value


def stream_messages(path: Path) -> list[tuple[str, bytes]]:
    """(topic, data) of every message record StreamReader can read, up to a truncated end."""
    channels, out = {}, []
    with path.open("rb") as fh:
        try:
            for record in StreamReader(fh, skip_magic=False).records:
                kind = type(record).__name__
                if kind == "Channel":
                    channels[record.id] = record.topic
                elif kind == "Message":
                    out.append((channels[record.channel_id], bytes(record.data)))
        except Exception:  # a record cut off by the kill: everything before it was read
            pass
    return out


@pytest.fixture()
def recorder(tmp_path):
    fleet_file = tmp_path / "fleet.yaml"
    fleet_file.write_text(f"extends: four_rectangle\nrecording:\n  flush_interval_s: {FLUSH_S}\n")
    fleet = load_fleet(fleet_file)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "rec.mcap"
    err = (tmp_path / "rec.err").open("wb")
    proc = subprocess.Popen([*PALANQUIN, "record", "--config", str(fleet_file), "--listen", endpoint,
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=err)
    bus = ZenohBus.open(fleet.network, Decoder.for_fleet(fleet), listen=["tcp/127.0.0.1:0"],
                        connect=[endpoint])
    try:
        watch = bus.watch_alive(keys.alive(fleet.name, "tool", "recorder"))
        wait_until(lambda: watch.alive() or proc.poll() is not None, 60.0, "the recorder's token")
        assert proc.poll() is None, (tmp_path / "rec.err").read_text()
        yield fleet, bus, proc, out
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        bus.close()
        err.close()


def telemetry(k: int) -> Telemetry:
    return Telemetry(robot=0, k=k, solve_time_s=1e-3 * k, deadline_misses=k // 10)


def publish(bus, fleet, ks) -> str:
    key = keys.telemetry(fleet.name, fleet.ids[0])
    for k in ks:
        bus.publish(key, telemetry(k))
    return key


def test_sigkill_leaves_a_file_readable_up_to_its_last_flush(recorder):
    fleet, bus, proc, out = recorder
    key = publish(bus, fleet, range(50))
    # The recorder flushes every FLUSH_S: wait until a reader of the unfinished file sees all 50.
    wait_until(lambda: sum(t == key for t, _ in stream_messages(out)) >= 50, 30.0, "the first flush")
    publish(bus, fleet, range(50, 100))  # in the open chunk, or flushed: either is fine
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(10.0) == -signal.SIGKILL
    with pytest.raises(Exception):  # noqa: B017 - no summary, no footer: the indexed reader gives up
        with out.open("rb") as fh:
            list(make_reader(fh).iter_messages())
    got = [d for t, d in stream_messages(out) if t == key]
    assert 50 <= len(got) <= 100
    decoder = Decoder.for_fleet(fleet)
    msgs = [decoder.decode(d) for d in got]
    assert all(isinstance(m, Envelope) for m in msgs)
    assert [m.msg.k for m in msgs] == list(range(len(got)))  # a prefix of what was sent, intact
    assert [m.seq for m in msgs] == list(range(len(got)))


def test_sigterm_closes_a_complete_file_and_malformed_messages_are_kept(recorder):
    fleet, bus, proc, out = recorder
    key = publish(bus, fleet, range(30))
    bad_key = keys.plan(fleet.name, fleet.ids[1])
    bus.publish_raw(bad_key, b"PLQN\x01\x02 not a plan")  # too short: rejected by the decoder
    bus.publish_raw(bad_key, b"\x00" * 200)  # no magic at all
    wait_until(lambda: len(stream_messages(out)) >= 32, 30.0, "the messages in the file")
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(20.0) == 0
    printed = json.loads(proc.stdout.read().decode().strip().splitlines()[-1])
    assert printed["messages"] == 32 and printed["rejected"] == {"TOO_SHORT": 1, "BAD_MAGIC": 1}
    with out.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary.statistics.message_count >= 32
        raw = [(c.topic, s.name, bytes(m.data)) for s, c, m in reader.iter_messages()
               if c.message_encoding.startswith("palanquin-wire")]
        logs = [decode(s.name, s.data, m.data) for s, c, m in reader.iter_messages(topics=["/palanquin/log"])]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert sum(t == key for t, _n, _d in raw) == 30
    bad = sorted((n, d) for t, n, d in raw if t == bad_key)
    assert bad == sorted([("palanquin.Plan", b"PLQN\x01\x02 not a plan"), ("palanquin.Type0", b"\x00" * 200)])
    assert json.loads(meta["palanquin.recording"]["rejected"]) == {"TOO_SHORT": 1, "BAD_MAGIC": 1}
    # Telemetry's counters became Log messages: deadline misses went up at k = 10 and 20.
    assert [(m.line, m.level) for m in logs] == [(10, 3), (20, 3)]  # LogLevel.Warning
    assert all("deadline miss" in m.message and m.name == fleet.ids[0] for m in logs)
