"""``palanquin localize``: camera frames -> robot poses, published on Zenoh or written to a file.

    palanquin localize --config FLEET.yaml --source camera:0            # publish on Zenoh
    palanquin localize --config FLEET.yaml --source zenoh               # frames from Zenoh too
    palanquin localize --config FLEET.yaml --source images:DIR --out poses.jsonl   # offline

With ``--out`` the pose frames go to a JSON-lines file (one line per frame: k, capture time,
each robot's pose or ``seen: false``) and the command ends with its source; otherwise each
pose frame is published on ``palanquin/<fleet>/pose`` until SIGINT/SIGTERM. ``--source
zenoh`` takes the frames from ``palanquin/<fleet>/camera/*/image`` (the simulator's rendered
camera), newest first: a frame that arrives while one is processed replaces the waiting one.

Under systemd (``Type=notify``, deploy/palanquin-localization.service) it says ``READY=1`` once
the source and the bus are open, pings the watchdog with every processed frame (with
``--source zenoh`` also while it waits for frames: waiting for the simulator is not a hang) and
says ``STOPPING=1`` at the end. Without ``NOTIFY_SOCKET`` these are no-ops.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np

from palanquin.commands._common import (
    Endpoints,
    Number,
    existing_file,
    output_path,
    session_source,
    zenoh_errors,
)

log = logging.getLogger("palanquin.localize")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("localize", help="overhead camera -> robot poses (Zenoh or a JSON-lines file)")
    p.add_argument("--config", required=True, type=existing_file,
                   help="fleet file (marker ids, camera section)")
    p.add_argument("--source", required=True, help="camera:IDX | video:PATH | images:DIR | zenoh")
    p.add_argument("--out", type=output_path,
                   help="offline mode: write one JSON line per frame here and exit")
    p.add_argument("--intrinsics", help="intrinsics file (default: camera.intrinsics_file)")
    p.add_argument("--floor",
                   help="floor calibration file (default: camera.floor_file)")
    p.add_argument("--max-frames", type=Number(ge=1, le=10**9, integer=True),
                   help="stop after this many frames")
    p.add_argument("--listen", action=Endpoints, help="Zenoh listen endpoint (repeatable)")
    p.add_argument("--connect", action=Endpoints, help="Zenoh connect endpoint (repeatable)")
    p.add_argument("--zenoh-config", type=existing_file, metavar="FILE",
                   help="a Zenoh configuration file (json5) instead of the fleet's network section (the "
                        "secure set-up: TLS certificate, user and password; docs/deploy.md section 9)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from contract.config.fleet import load_fleet
    from contract.sdnotify import Notifier
    from localization.service import JsonLinesWriter, load_localizer, run
    from localization.sources import open_source

    fleet = load_fleet(args.config)
    localizer = load_localizer(fleet, args.intrinsics, args.floor)
    cam = fleet.camera
    stop = threading.Event()
    _on_signals(stop.set)
    notifier = Notifier()
    try:
        if args.source == "zenoh":
            if args.out is not None:
                with JsonLinesWriter(args.out, fleet.ids) as writer:
                    n = _zenoh_loop(fleet, localizer, writer, args, stop, notifier, publish_poses=False)
            else:
                n = _zenoh_loop(fleet, localizer, None, args, stop, notifier, publish_poses=True)
            log.info("localize: %d frames", n)
            return 0

        source = open_source(args.source, cam.width_px, cam.height_px, cam.fps_hz)
        with source:
            if args.out is not None:
                with JsonLinesWriter(args.out, fleet.ids) as writer:
                    notifier.ready(f"localizing {args.source} -> {args.out}")
                    stats = run(source, localizer, _pinging(writer, notifier), max_frames=args.max_frames,
                                stop=stop)
            else:
                bus = _open_bus(fleet, args)
                try:
                    key = _pose_key(fleet)
                    token = _alive(bus, fleet)
                    notifier.ready(f"localizing {args.source} -> {key}")
                    stats = run(source, localizer, _pinging(lambda pose: bus.publish(key, pose), notifier),
                                max_frames=args.max_frames, stop=stop)
                    token.undeclare()
                finally:
                    bus.close()
        _report(stats.frames, stats.process_s, stats.seen_counts, fleet.n, args.out)
        return 0
    finally:
        notifier.stopping()
        notifier.close()


def _pinging(publish: Callable, notifier) -> Callable:
    """``publish`` followed by a watchdog ping (rate-limited by the Notifier)."""

    def go(pose) -> None:
        publish(pose)
        notifier.watchdog()

    return go


def _report(frames: int, process_s: list[float], seen: list[int], n: int, out: Path | None) -> None:
    if frames == 0:
        print("localize: no frames")
        return
    ms = 1e3 * np.asarray(process_s)
    print(f"localize: {frames} frames, processing median {np.median(ms):.1f} ms (max {ms.max():.1f} ms), "
          f"robots seen per frame: mean {np.mean(seen):.2f} of {n}" + (f"; poses in {out}" if out else ""))


def _on_signals(handler: Callable[[], None]) -> None:
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: handler())


def _pose_key(fleet) -> str:
    from contract import keys

    return keys.pose(fleet.name)


def _open_bus(fleet, args: argparse.Namespace):
    from contract.wire import Decoder
    from contract.zenoh_bus import ZenohBus

    if getattr(args, "zenoh_config", None) is not None:
        from palanquin.commands._common import open_bus

        return open_bus(fleet, args)

    with zenoh_errors(*session_source(fleet, args)):
        return ZenohBus.open(fleet.network, Decoder(fleet.name, fleet.n, fleet.controller.horizon),
                             listen=args.listen, connect=args.connect)


def _alive(bus, fleet):
    from contract import keys

    return bus.declare_token(keys.alive(fleet.name, "localization", "cam0"))


def _zenoh_loop(fleet, localizer, writer, args: argparse.Namespace, stop: threading.Event, notifier,
                publish_poses: bool) -> int:
    """Frames from ``palanquin/<fleet>/camera/*/image`` -> poses (published and/or written)."""
    from contract import keys
    from contract.messages import CameraImage
    from localization.sources import decode_camera_image

    bus = _open_bus(fleet, args)
    frames = 0
    try:
        sub = bus.subscribe(f"{keys.fleet_root(fleet.name)}/camera/*/image", latest_only=True)
        token = _alive(bus, fleet)
        key = _pose_key(fleet)
        notifier.ready(f"localizing frames from {fleet.name}'s camera images -> {key}")
        while not stop.is_set():
            notifier.watchdog()
            if not bus.wait([sub], bus.now_s() + 0.5):
                continue
            got = sub.latest()
            if got is None or not isinstance(got.msg, CameraImage):
                continue
            image = decode_camera_image(got.msg)
            if image is None:
                log.warning("camera image k=%d could not be decoded; dropped", got.msg.k)
                continue
            try:
                pose = localizer.process(image, got.msg.capture_time_s, got.msg.k)
            except ValueError as exc:  # e.g. a frame of the wrong size: drop it, keep running
                log.warning("camera image k=%d dropped: %s", got.msg.k, exc)
                continue
            if publish_poses:
                bus.publish(key, pose)
            if writer is not None:
                writer(pose)
            frames += 1
            if args.max_frames is not None and frames >= args.max_frames:
                break
        token.undeclare()
    finally:
        bus.close()
    return frames
