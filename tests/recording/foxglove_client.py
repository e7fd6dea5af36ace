"""A minimal Foxglove WebSocket client (protocol foxglove.sdk.v1) for tests: no viewer needed.

Frames (notes/foxglove-mcap.md): text ``serverInfo``, ``advertise`` {channels: [{id, topic,
encoding, schemaName, schemaEncoding, schema}]}; the client sends ``subscribe``
{subscriptions: [{id, channelId}]}; data arrive as binary frames: byte 0 = 0x01, u32 LE
subscription id, u64 LE log time [ns], payload.
"""

from __future__ import annotations

import asyncio
import json
import struct
import threading

import websockets

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


async def receive(url: str, topics: list[str], want: int, timeout_s: float,
                  subscribed: threading.Event | None = None, stop: threading.Event | None = None) -> dict:
    """Connect, subscribe to ``topics`` when advertised, collect up to ``want`` messages of each.

    ``subscribed`` is set once every topic is subscribed; ``stop`` ends the collection early.
    Returns ``{"server": serverInfo, "channels": {topic: channel}, "messages": {topic: [(log_time_ns,
    payload)]}}`` after ``want`` messages of every topic arrived or ``timeout_s`` passed.
    """
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    out: dict = {"server": None, "channels": {}, "messages": {t: [] for t in topics}}
    sub_topic: dict[int, str] = {}
    # close_timeout: the server does not always answer the close handshake; do not wait 10 s for it
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL], open_timeout=timeout_s,
                                  close_timeout=0.5) as ws:
        while loop.time() < deadline:
            if all(len(v) >= want for v in out["messages"].values()) or (stop is not None and stop.is_set()):
                break
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=min(0.2, max(0.01, deadline - loop.time())))
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, bytes):
                if frame[0] == MESSAGE_DATA:
                    sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                    topic = sub_topic.get(sub_id)
                    if topic is not None and len(out["messages"][topic]) < want:
                        out["messages"][topic].append((log_time, frame[13:]))
                continue
            msg = json.loads(frame)
            if msg.get("op") == "serverInfo":
                out["server"] = msg
            elif msg.get("op") == "advertise":
                subs = []
                for ch in msg["channels"]:
                    if ch["topic"] in out["messages"] and ch["topic"] not in out["channels"]:
                        out["channels"][ch["topic"]] = ch
                        sub_id = len(sub_topic) + 1
                        sub_topic[sub_id] = ch["topic"]
                        subs.append({"id": sub_id, "channelId": ch["id"]})
                if subs:
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                if subscribed is not None and len(out["channels"]) == len(topics):
                    subscribed.set()
    return out


def receive_sync(url: str, topics: list[str], want: int, timeout_s: float, **kw) -> dict:
    return asyncio.run(receive(url, topics, want, timeout_s, **kw))
