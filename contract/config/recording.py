"""The fleet file's ``recording`` section: how ``palanquin record`` and ``palanquin view`` work.

Example (every key optional; the values shown are the defaults)::

    recording:
      compression: lz4        # MCAP chunk compression: lz4 | zstd | none
      chunk_size_bytes: 1048576   # uncompressed size of an MCAP chunk
      flush_interval_s: 2.0   # close the open chunk this often: a SIGKILL loses at most this much
      queue_depth: 65536      # the recorder's subscription queue [messages]
      poll_s: 0.1             # the recorder drains its queue this often [s]
      nice: 10                # niceness of `palanquin record` / `view` (0 = as the agents)
      view_port: 8765         # default port of `palanquin view` (Foxglove's own default)
      view_republish_s: 1.0   # `palanquin view` sends the newest map, path, reference again this often
"""

from __future__ import annotations

from dataclasses import dataclass

from contract.config.loader import Section

COMPRESSIONS = ("lz4", "zstd", "none")


@dataclass(frozen=True)
class RecordingConfig:
    # lz4: a chunk is compressed inside the log() call that fills it; zstd stalled that call for
    # 6.8 ms (1.1 ms single-threaded), lz4 for 0.12 ms (notes/foxglove-mcap.md)
    compression: str = "lz4"
    chunk_size_bytes: int = 1 << 20  # MCAP's default; a 5-robot run fills one in a few seconds
    flush_interval_s: float = 2.0  # SIGKILL or power loss costs at most the last 2 s of a run
    queue_depth: int = 1 << 16  # ~10 min of a 5-robot fleet's messages at 5 Hz if the disk stalls
    poll_s: float = 0.1  # drains in batches at 10 Hz: no wake-up per message, far below the queue's capacity
    nice: int = 10  # below the agents: on a shared host the recorder yields the CPU to the control loop
    view_port: int = 8765  # the Foxglove app's default WebSocket port
    view_republish_s: float = 1.0  # no latching on the WebSocket: a late viewer gets the map in 1 s


def parse_recording(s: Section) -> RecordingConfig:
    d = RecordingConfig()
    cfg = RecordingConfig(
        compression=s.string("compression", d.compression, choices=COMPRESSIONS),
        chunk_size_bytes=s.integer("chunk_size_bytes", d.chunk_size_bytes, ge=4096, le=1 << 30),
        flush_interval_s=s.number("flush_interval_s", d.flush_interval_s, gt=0.0, le=3600.0),
        queue_depth=s.integer("queue_depth", d.queue_depth, ge=16, le=1 << 24),
        poll_s=s.number("poll_s", d.poll_s, gt=0.0, le=1.0),
        nice=s.integer("nice", d.nice, ge=0, le=19),
        view_port=s.integer("view_port", d.view_port, ge=1, le=65535),
        view_republish_s=s.number("view_republish_s", d.view_republish_s, gt=0.0, le=3600.0),
    )
    s.done()
    return cfg
