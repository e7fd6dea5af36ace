"""Derived channels of the message types a short swarm run does not send (IDMPC iterates, maps,
camera images, a stopped robot, an unseen one), checked against independent answers; the
recording section of the fleet file."""

from __future__ import annotations

import base64
import math
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from contract import keys
from contract.config.fleet import load_fleet
from contract.config.loader import ConfigError, builtin_dir
from contract.config.scenario import load_scenario
from contract.messages import CameraImage, ImageEncoding, Iterate, Map, PoseFrame, Telemetry
from contract.wire import encode
from palanquin.recording.recorder import Recording
from palanquin.recording.view import View

sys.path.insert(0, str(Path(__file__).parent))
from foxglove_client import receive_sync  # noqa: E402
from protodecode import decode  # noqa: E402


@pytest.fixture(scope="module")
def derived(tmp_path_factory):
    fleet = load_scenario("formation_acquisition").fleet
    n, h = fleet.n, fleet.controller.horizon
    rng = np.random.default_rng(7)
    frame = PoseFrame(k=3, capture_time_s=100.0, positions=rng.normal(size=(n, 2)), yaw=rng.normal(size=n),
                      velocities=np.zeros((n, 2)), quality=np.ones(n), seen=np.arange(n) != n - 1)
    it = Iterate(robot=1, k=3, iteration=0, du=rng.normal(scale=0.01, size=(h, 2)),
                 v_prev=np.array([0.1, -0.2]))
    polys = (np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]), np.array([[2.0, 2.0], [3.0, 2.0], [3.0, 3.0],
                                                                      [2.0, 3.0]]))
    gray = (np.arange(12 * 16) % 251).astype(np.uint8).reshape(12, 16)
    ok, jpeg = cv2.imencode(".jpg", gray)
    assert ok
    msgs = [
        (keys.pose(fleet.name), frame),
        (keys.iterate(fleet.name, fleet.ids[1]), it),
        (keys.map_(fleet.name), Map(robot=0, k=3, polygons=polys)),
        (keys.camera_image(fleet.name, "cam0"), CameraImage(0, 3, 100.0, 16, 12, ImageEncoding.GRAY8,
                                                            gray.tobytes())),
        (keys.camera_image(fleet.name, "cam1"), CameraImage(1, 3, 100.0, 16, 12, ImageEncoding.JPEG,
                                                            jpeg.tobytes())),
        (keys.telemetry(fleet.name, fleet.ids[2]), Telemetry(robot=2, k=3, stopped=True)),
    ]
    path = tmp_path_factory.mktemp("derive") / "d.mcap"
    with Recording(path, fleet) as rec:
        for seq, (key, msg) in enumerate(msgs):
            rec.add(key, encode(msg, fleet=fleet.name, seq=seq, send_time_s=100.0 + 0.01 * seq), 0.0)
    out: dict = {}
    with path.open("rb") as fh:
        for schema, channel, m in make_reader(fh).iter_messages():
            if channel.message_encoding == "protobuf":
                out.setdefault(channel.topic, []).append(decode(schema.name, schema.data, m.data))
    return {"fleet": fleet, "frame": frame, "iterate": it, "polys": polys, "gray": gray,
            "jpeg": jpeg.tobytes(), "out": out}


def test_an_iterate_is_drawn_as_the_single_integrator_prediction_from_the_frame(derived):
    fleet, frame, it = derived["fleet"], derived["frame"], derived["iterate"]
    ts = fleet.controller.ts_s
    (update,) = derived["out"]["/palanquin/plans"]
    pts = np.array([[p.x, p.y] for p in update.entities[0].lines[0].points])
    # x(t+j+1) = x(t+j) + T_s v(t+j), v(t+j) = v(t-1) + sum_{l<=j} du(t+l), written as a loop
    x, v, want = frame.positions[1].copy(), it.v_prev.copy(), [frame.positions[1].copy()]
    for j in range(len(it.du)):
        v = v + it.du[j]
        x = x + ts * v
        want.append(x.copy())
    np.testing.assert_allclose(pts, np.array(want), atol=1e-12)
    assert update.entities[0].id == f"plan/{fleet.ids[1]}"


def test_an_unseen_robot_is_cleared_not_drawn_at_a_placeholder(derived):
    fleet, frame = derived["fleet"], derived["frame"]
    (robots,) = derived["out"]["/palanquin/robots"]
    by_id = {e.id: e for e in robots.entities}
    last = by_id[f"robot/{fleet.ids[-1]}"]
    assert not last.cylinders and not last.texts
    first = by_id[f"robot/{fleet.ids[0]}"]
    cyl = first.cylinders[0]
    assert cyl.bottom_scale == cyl.top_scale == 1.0 and cyl.color.a > 0  # a cylinder, visible
    assert math.isclose(cyl.size.x, fleet.robot.diameter_m)
    (poses,) = derived["out"]["/palanquin/poses"]
    assert len(poses.poses) == fleet.n - 1
    (tf,) = derived["out"]["/tf"]
    assert [t.child_frame_id for t in tf.transforms] == list(fleet.ids[:-1])
    np.testing.assert_array_equal([[t.translation.x, t.translation.y] for t in tf.transforms],
                                  frame.positions[:-1])


def test_map_polygons_are_closed_loops_of_their_vertices(derived):
    (update,) = derived["out"]["/palanquin/map"]
    lines = update.entities[0].lines
    assert len(lines) == 2
    for line, poly in zip(lines, derived["polys"], strict=True):
        assert line.type == 1  # LINE_LOOP
        np.testing.assert_array_equal([[p.x, p.y] for p in line.points], poly)


def test_camera_images_raw_and_jpeg(derived):
    (raw,) = derived["out"]["/palanquin/camera/cam0"]
    assert (raw.width, raw.height, raw.encoding, raw.step) == (16, 12, "mono8", 16)
    assert raw.data == derived["gray"].tobytes()
    (jpg,) = derived["out"]["/palanquin/camera/cam1"]
    assert jpg.format == "jpeg" and jpg.data == derived["jpeg"]
    assert jpg.timestamp.seconds == 100 and jpg.timestamp.nanos == 0  # capture time, not send time


def test_a_stopped_robot_is_an_error_log(derived):
    (entry,) = derived["out"]["/palanquin/log"]
    assert entry.level == 4 and "held at zero velocity" in entry.message  # LogLevel.Error
    assert entry.name == derived["fleet"].ids[2]


def test_the_recording_section_is_checked_on_load(tmp_path):
    f = tmp_path / "fleet.yaml"
    f.write_text("extends: four_rectangle\nrecording:\n  compression: gzip\n")
    with pytest.raises(ConfigError, match="recording.compression.*lz4, zstd, none"):
        load_fleet(f)
    f.write_text("extends: four_rectangle\nrecording:\n  flush_interval_s: 0\n")
    with pytest.raises(ConfigError, match="recording.flush_interval_s"):
        load_fleet(f)
    assert load_fleet(builtin_dir("fleets") / "four_rectangle.yaml").recording.compression == "lz4"


def test_the_layout_file_in_the_repository_is_the_one_the_code_builds():
    from palanquin.recording.derive import PREFIX
    from palanquin.recording.layout import LAYOUT_FILE, SCENE_TOPICS, layout_json

    assert LAYOUT_FILE.read_text() == layout_json()  # regenerate: python -m palanquin.recording.layout
    text = LAYOUT_FILE.read_text()
    for topic in [*(f"{PREFIX}/{t}" for t in SCENE_TOPICS), f"{PREFIX}/log", f"{PREFIX}/camera/cam0"]:
        assert f'"{topic}' in text


def test_a_viewer_that_subscribes_late_still_gets_the_map():
    """Nothing is latched on the Foxglove WebSocket: the view re-sends the newest map."""
    fleet = load_scenario("formation_acquisition").fleet
    view = View(fleet, port=0)
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    view.on(Map(robot=0, k=0, polygons=(square,)), 100.0)  # before anyone is connected
    got: dict = {}
    client = threading.Thread(target=lambda: got.update(receive_sync(
        f"ws://127.0.0.1:{view.port}", ["/palanquin/map"], 1, 30.0)))
    client.start()
    deadline = time.monotonic() + 30.0
    try:
        while client.is_alive() and time.monotonic() < deadline:
            view.tick()  # what the view's loop does between messages
            client.join(0.05)
    finally:
        view.close()
    ((_t, payload),) = got["messages"]["/palanquin/map"]
    schema = base64.b64decode(got["channels"]["/palanquin/map"]["schema"])
    update = decode("foxglove.SceneUpdate", schema, payload)
    np.testing.assert_array_equal([[p.x, p.y] for p in update.entities[0].lines[0].points], square)
