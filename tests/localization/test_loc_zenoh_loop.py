"""`palanquin localize --source zenoh` over real Zenoh sessions on 127.0.0.1 (multicast off, a
free port): rendered frames in on camera/<cam>/image, pose frames out on pose, stamped with the
frames' own step index and capture time."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import yaml
from loc_scenes import camera_model, floor_from_render, random_robots, renderer, true_intrinsics, visible

from contract import keys
from contract.config.loader import builtin_dir
from contract.config.network import NetworkConfig
from contract.messages import PoseFrame
from contract.wire import Decoder
from contract.zenoh_bus import ZenohBus
from localization.calibration import write_floor, write_intrinsics
from palanquin.cli import main
from sim.camera import to_camera_image

FLEETS = builtin_dir("fleets")
TIMEOUT_S = 20.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_frames_from_zenoh_become_pose_frames_on_zenoh(tmp_path):
    cam = camera_model("overhead")
    oc = renderer(cam)
    intr = true_intrinsics(cam)
    write_intrinsics(tmp_path / "intrinsics.yaml", intr)
    write_floor(tmp_path / "floor.yaml", floor_from_render(oc, intr), intr, 0.45)
    data = yaml.safe_load((FLEETS / "five_plate.yaml").read_text())
    data["camera"] = {"intrinsics_file": "intrinsics.yaml", "floor_file": "floor.yaml"}
    (tmp_path / "fleet.yaml").write_text(yaml.safe_dump(data))
    rng = np.random.default_rng(2)
    scenes = [random_robots(rng, 5) for _ in range(3)]
    images = [oc.render(xy, yaw, np.arange(1, 6)) for xy, yaw in scenes]

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    fleet = data["fleet"]
    with ZenohBus.open(NetworkConfig(), Decoder(fleet, 5, 20), listen=[endpoint]) as sim:
        poses = sim.subscribe(keys.pose(fleet), depth=16)
        result: list[int] = []
        service = threading.Thread(target=lambda: result.append(main([
            "localize", "--config", str(tmp_path / "fleet.yaml"), "--source", "zenoh",
            "--max-frames", "3", "--connect", endpoint])), daemon=True)  # daemon: a failure cannot hang
        service.start()
        got: list[PoseFrame] = []
        k = 0
        deadline = time.monotonic() + TIMEOUT_S
        while len(got) < 3 and time.monotonic() < deadline:
            # Links come up asynchronously: publish until three pose frames came back.
            sim.publish(keys.camera_image(fleet, "cam0"), to_camera_image(images[k % 3], 0, k, 1000.0 + k))
            k += 1
            if sim.wait([poses], time.monotonic() + 0.3):
                got.extend(r.msg for r in poses.take())
        service.join(TIMEOUT_S)
    assert not service.is_alive() and result == [0]
    assert len(got) == 3
    for frame in got:
        assert frame.capture_time_s == 1000.0 + frame.k  # the frame's capture time, not the publish time
        xy, yaw = scenes[frame.k % 3]
        for i in range(5):
            if visible(cam, xy[i], yaw[i]):
                assert frame.seen[i] and np.linalg.norm(frame.positions[i] - xy[i]) < 5e-3
