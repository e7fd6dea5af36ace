"""Frame sources: opening errors, capture times, latest-wins delivery, Zenoh image decoding."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest

from contract.config.loader import ConfigError
from contract.messages import CameraImage, ImageEncoding
from localization.sources import (
    CAPTURE_TIMES_FILE,
    ImageFolderSource,
    PushSource,
    SourceError,
    VideoSource,
    decode_camera_image,
    open_source,
)
from sim.camera import to_camera_image


def _unused_video_index() -> int:
    import os

    return next(i for i in range(90, 200) if not os.path.exists(f"/dev/video{i}"))


def test_a_camera_that_cannot_be_opened_is_a_clear_error():
    idx = _unused_video_index()
    with pytest.raises(SourceError, match=rf"cannot open V4L2 device /dev/video{idx}") as err:
        open_source(f"camera:{idx}")
    assert isinstance(err.value, ConfigError) and err.value.key == f"camera:{idx}"


@pytest.mark.parametrize("spec, message", [
    ("camera:front", "needs a device index"),
    ("webcam", "must be camera:IDX, video:PATH, images:DIR or zenoh"),
    ("images:", "must be camera:IDX"),
    ("video:/nonexistent/clip.avi", "no such video file"),
    ("images:/nonexistent/folder", "no such directory"),
])
def test_bad_source_specs_name_the_problem(spec, message):
    with pytest.raises(SourceError, match=message):
        open_source(spec)


def test_image_folder_in_name_order_with_capture_times_and_unreadable_files_skipped(tmp_path):
    for i in (2, 0, 1):
        cv2.imwrite(str(tmp_path / f"frame_{i:03d}.png"), np.full((8, 10), 10 * i, np.uint8))
    (tmp_path / "frame_003.png").write_bytes(b"not a png")
    (tmp_path / "notes.txt").write_text("ignored")
    (tmp_path / CAPTURE_TIMES_FILE).write_text("10.0\n10.5\n11.0\n11.5\n")
    src = ImageFolderSource(str(tmp_path))
    frames = list(src)
    assert [f.index for f in frames] == [0, 1, 2]
    assert [f.capture_time_s for f in frames] == [10.0, 10.5, 11.0]
    assert [int(f.image[0, 0]) for f in frames] == [0, 10, 20]
    assert src.skipped == 1


def test_image_folder_errors(tmp_path):
    with pytest.raises(SourceError, match="no images"):
        ImageFolderSource(str(tmp_path))
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((4, 4), np.uint8))
    (tmp_path / CAPTURE_TIMES_FILE).write_text("1.0\n2.0\n")
    with pytest.raises(SourceError, match="has 2 times for 1 images"):
        ImageFolderSource(str(tmp_path))
    (tmp_path / CAPTURE_TIMES_FILE).write_text("soon\n")
    with pytest.raises(SourceError, match="not a list of numbers"):
        ImageFolderSource(str(tmp_path))
    # Without a times file, frames are 1/fps apart.
    (tmp_path / CAPTURE_TIMES_FILE).unlink()
    cv2.imwrite(str(tmp_path / "b.png"), np.zeros((4, 4), np.uint8))
    assert [f.capture_time_s for f in ImageFolderSource(str(tmp_path), fps_hz=20.0)] == [0.0, 0.05]


def test_video_file_frames_are_timed_by_their_position(tmp_path):
    path = str(tmp_path / "clip.avi")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (64, 48))
    if not writer.isOpened():
        pytest.skip("this OpenCV build has no MJPG writer")
    for i in range(5):
        writer.write(np.full((48, 64, 3), 40 * i, np.uint8))
    writer.release()
    with VideoSource(path) as src:
        frames = list(src)
    assert len(frames) == 5
    assert [f.capture_time_s for f in frames] == pytest.approx([0.0, 0.04, 0.08, 0.12, 0.16])
    assert abs(int(frames[3].image.mean()) - 120) <= 3


def test_push_source_delivers_the_newest_frame_and_counts_the_dropped():
    src = PushSource("zenoh")
    for k in (7, 8, 9):  # three frames arrive before the consumer looks
        src.push(np.full((2, 2), k, np.uint8), 0.1 * k, k=k)
    got = []
    consumer = threading.Thread(target=lambda: got.extend(src))
    consumer.start()
    deadline = time.monotonic() + 5.0
    while not got and time.monotonic() < deadline:
        consumer.join(0.01)
    src.push(np.full((2, 2), 10, np.uint8), 1.0, k=10)
    src.close()
    consumer.join(5.0)
    assert not consumer.is_alive()
    assert [f.index for f in got] == [9, 10]  # a pending frame is still delivered after close()
    assert got[0].capture_time_s == pytest.approx(0.9) and int(got[0].image[0, 0]) == 9
    assert src.dropped == 2


@pytest.mark.parametrize("shape, jpeg", [((48, 64), None), ((48, 64, 3), None), ((48, 64), 95)])
def test_camera_images_round_trip_through_the_message(shape, jpeg):
    rng = np.random.default_rng(0)
    image = cv2.GaussianBlur(rng.integers(0, 255, shape, dtype=np.uint8), (5, 5), 2)
    msg = to_camera_image(image, camera=0, k=12, capture_time_s=3.25, jpeg_quality=jpeg)
    assert (msg.k, msg.capture_time_s, msg.width, msg.height) == (12, 3.25, 64, 48)
    out = decode_camera_image(msg)
    assert out.shape == shape
    if jpeg is None:
        assert np.array_equal(out, image)
    else:
        assert np.abs(out.astype(int) - image).mean() < 3


def test_undecodable_camera_images_give_none():
    assert decode_camera_image(CameraImage(0, 1, 0.0, 64, 48, ImageEncoding.JPEG, b"\xff\xd8garbage")) is None
    assert decode_camera_image(CameraImage(0, 1, 0.0, 64, 48, ImageEncoding.GRAY8, b"\x00" * 10)) is None
    ok = to_camera_image(np.zeros((48, 64), np.uint8), 0, 1, 0.0, jpeg_quality=80)
    wrong_size = CameraImage(0, 1, 0.0, 32, 48, ImageEncoding.JPEG, ok.data)
    assert decode_camera_image(wrong_size) is None
