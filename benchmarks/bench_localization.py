"""Localization speed: frames per second at 1280x720 with five robots on one core, and the
capture-to-publish latency through the service loop and a real Zenoh publisher.

    .venv/bin/python benchmarks/bench_localization.py [--frames 300] [--json out.json]

1. Throughput: ``Localizer.process`` on pre-rendered frames (five robots at random poses,
   mild blur and noise, the "overhead" lab camera), OpenCV limited to one thread and the
   process pinned to one core. Also the split: ArUco detection, edge refinement, floor fit.
2. Latency: a producer thread pushes frames at ``--rate-hz`` into a PushSource, stamping each
   with the monotonic clock at "capture"; the service loop (:func:`localization.service.run`)
   processes it and publishes the PoseFrame on a ZenohBus (tcp on 127.0.0.1); latency is the
   clock after ``publish`` returns minus the capture stamp. Not pinned: Zenoh's threads and the
   producer run beside the service loop, as on the lab host (OpenCV still on one thread).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "localization"))

from loc_scenes import camera_model, floor_from_render, random_robots, renderer, true_intrinsics  # noqa: E402

from contract.config.camera import CameraConfig  # noqa: E402
from localization.detector import refine_corners_by_edges, to_gray  # noqa: E402
from localization.service import Localizer, run  # noqa: E402
from localization.sources import PushSource  # noqa: E402

MARKERS = np.arange(1, 6)


def _percentiles(x_s: list[float]) -> dict:
    ms = 1e3 * np.asarray(x_s)
    return {"median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()), "n": int(ms.size)}


def throughput(loc: Localizer, images: list[np.ndarray], frames: int) -> dict:
    for i in range(10):  # warm-up
        loc.process(images[i % len(images)], 0.0, i)
    times = []
    for i in range(frames):
        t0 = time.perf_counter()
        loc.process(images[i % len(images)], i / 60.0, i)
        times.append(time.perf_counter() - t0)
    # Split of one frame's work.
    det, ref, fit = [], [], []
    aruco = loc.detector._detector
    for i in range(min(frames, 100)):
        gray = to_gray(images[i % len(images)])
        t0 = time.perf_counter()
        corners, ids, _ = aruco.detectMarkers(gray)
        t1 = time.perf_counter()
        c = np.array([np.asarray(x).reshape(4, 2) for x in corners], dtype=float)
        for _ in range(2):
            c = refine_corners_by_edges(gray, c, loc.detector.camera_matrix, loc.detector.dist_coeffs)
        t2 = time.perf_counter()
        loc.projector.poses(c)
        t3 = time.perf_counter()
        det.append(t1 - t0)
        ref.append(t2 - t1)
        fit.append(t3 - t2)
    out = _percentiles(times)
    out["fps_from_mean"] = float(1.0 / np.mean(times))
    out["split_median_ms"] = {"aruco_detect": 1e3 * float(np.median(det)),
                              "edge_refine_2_passes": 1e3 * float(np.median(ref)),
                              "floor_fit": 1e3 * float(np.median(fit))}
    return out


def latency(loc: Localizer, images: list[np.ndarray], frames: int, rate_hz: float) -> dict:
    from contract import keys
    from contract.config.network import NetworkConfig
    from contract.wire import Decoder
    from contract.zenoh_bus import ZenohBus

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    src = PushSource("bench")
    with ZenohBus.open(NetworkConfig(), Decoder("bench", 5, 20), listen=[f"tcp/127.0.0.1:{port}"]) as bus:
        key = keys.pose("bench")

        def produce() -> None:
            period = 1.0 / rate_hz
            t_next = time.monotonic()
            for k in range(frames):
                t_next += period
                while time.monotonic() < t_next:
                    time.sleep(max(0.0, t_next - time.monotonic()))  # pacing the producer only
                src.push(images[k % len(images)], time.monotonic(), k)
            src.close()

        producer = threading.Thread(target=produce, daemon=True)
        producer.start()
        stats = run(src, loc, lambda pose: bus.publish(key, pose), clock=time.monotonic)
        producer.join()
    out = _percentiles(stats.latency_s)
    out["rate_hz"] = rate_hz
    out["frames_dropped_by_latest_wins"] = src.dropped
    out["process"] = _percentiles(stats.process_s)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--rate-hz", type=float, default=30.0)
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)

    cv2.setNumThreads(1)
    all_cores = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    cam = camera_model("overhead")
    oc = renderer(cam)
    intr = true_intrinsics(cam)
    loc = Localizer(CameraConfig(), MARKERS, intr, floor_from_render(oc, intr))
    rng = np.random.default_rng(0)
    images = [oc.render(*random_robots(rng, 5), MARKERS) for _ in range(20)]
    assert all(loc.process(img, 0.0, 0).seen.sum() >= 4 for img in images)

    if all_cores is not None:
        os.sched_setaffinity(0, {min(all_cores)})  # throughput: one core
    one_core = throughput(loc, images, args.frames)
    if all_cores is not None:
        os.sched_setaffinity(0, all_cores)  # latency: the service with Zenoh's threads beside it
    result = {
        "machine": f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores".strip(),
        "python": platform.python_version(),
        "opencv": cv2.__version__,
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "image": "1280x720 gray, 5 robots + 6 reference markers, blur 0.8 px, noise 2",
        "load_average_1min": os.getloadavg()[0],
        "throughput_one_core": one_core,
        "latency_capture_to_publish": latency(loc, images, args.frames, args.rate_hz),
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
