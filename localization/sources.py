"""Where frames come from: a V4L2 camera, a video file, a folder of images, or pushed frames.

Every source yields :class:`Frame` records (image, capture time, index). The capture time is
taken when the frame was grabbed, never when it is processed or published:

- ``camera:IDX``: a grabber thread calls ``VideoCapture.grab()`` continuously and stamps each
  frame with the clock right after ``grab()`` returns; the consumer always gets the newest
  frame (older ones are dropped and counted), so a slow consumer never sees stale frames.
- ``video:PATH``: the frame's position in the video, index / fps [s].
- ``images:DIR``: the images in name order; times from ``DIR/capture_times.txt`` (one number
  per image, in seconds) if present, else index / fps.
- ``zenoh``: a :class:`PushSource`; the code that receives frames (e.g. the simulator's rendered
  frames on ``palanquin/<fleet>/camera/<cam>/image``) calls :meth:`PushSource.push`.

Errors opening a source are :class:`SourceError` (a ConfigError: ``--source: SPEC: what``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from contract.config.loader import ConfigError
from contract.messages import CameraImage, ImageEncoding

log = logging.getLogger(__name__)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")
CAPTURE_TIMES_FILE = "capture_times.txt"


class SourceError(ConfigError):
    """A frame source cannot be opened or stopped delivering; ``str()`` is ``--source: SPEC: what``."""

    def __init__(self, spec: str, message: str) -> None:
        super().__init__("--source", spec, message)


@dataclass(frozen=True)
class Frame:
    """One image (H, W) or (H, W, 3) uint8, its capture time [s] and its index in the source."""

    image: np.ndarray
    capture_time_s: float
    index: int


class FrameSource:
    """Base of all sources: iterate for frames; ``close()`` (or ``with``) releases the device."""

    spec: str = ""
    dropped: int = 0  # frames grabbed but never delivered (a newer one replaced them)
    skipped: int = 0  # frames that could not be read (unreadable files)

    def __iter__(self) -> Iterator[Frame]:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_source(spec: str, width_px: int = 1280, height_px: int = 720, fps_hz: float = 30.0,
                clock: Callable[[], float] = time.time) -> FrameSource:
    """Open ``camera:IDX``, ``video:PATH``, ``images:DIR`` or ``zenoh`` (a :class:`PushSource`)."""
    kind, _, arg = spec.partition(":")
    if kind == "camera":
        try:
            index = int(arg)
        except ValueError:
            raise SourceError(spec, "camera:IDX needs a device index, e.g. camera:0") from None
        return CameraSource(index, width_px, height_px, fps_hz, clock=clock)
    if kind == "video" and arg:
        return VideoSource(arg, fps_hz)
    if kind == "images" and arg:
        return ImageFolderSource(arg, fps_hz)
    if kind == "zenoh" and not arg:
        return PushSource(spec)
    raise SourceError(spec, "must be camera:IDX, video:PATH, images:DIR or zenoh")


class CameraSource(FrameSource):
    """A V4L2 camera read by a grabber thread (latest frame wins).

    Parameters
    ----------
    index : int
        V4L2 device index (/dev/videoIDX).
    width_px, height_px, fps_hz : requested format (MJPG, so 1280x720 reaches 30-60 fps on USB 2).
    clock : callable
        Time source for capture stamps (default: wall clock, comparable across hosts via NTP).
    first_frame_timeout_s : float
        How long to wait for the first frame before giving up.
    """

    def __init__(self, index: int, width_px: int = 1280, height_px: int = 720, fps_hz: float = 30.0,
                 clock: Callable[[], float] = time.time, first_frame_timeout_s: float = 5.0) -> None:
        self.spec = f"camera:{index}"
        self._clock = clock
        self._timeout_s = first_frame_timeout_s
        cap = cv2.VideoCapture(index, cv2.CAP_V4L2)
        if not cap.isOpened():
            cap.release()
            raise SourceError(self.spec, f"cannot open V4L2 device /dev/video{index} (does it exist, is it "
                              "in use, is the user in the 'video' group?)")
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*"MJPG"))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, width_px)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height_px)
        cap.set(cv2.CAP_PROP_FPS, fps_hz)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        self._cap = cap
        self._cond = threading.Condition()
        self._latest: tuple[np.ndarray, float, int] | None = None
        self._seq = 0
        self._error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._grab_loop, name=f"grab-{self.spec}", daemon=True)
        self._thread.start()

    def _grab_loop(self) -> None:
        failures = 0
        while not self._stop.is_set():
            ok = self._cap.grab()
            t = self._clock()
            if ok:
                ok, image = self._cap.retrieve()
            if not ok:
                failures += 1
                if failures >= 50:
                    with self._cond:
                        self._error = "the camera stopped delivering frames"
                        self._cond.notify_all()
                    return
                continue
            failures = 0
            with self._cond:
                if self._latest is not None:
                    self.dropped += 1
                self._seq += 1
                self._latest = (image, t, self._seq)
                self._cond.notify_all()

    def __iter__(self) -> Iterator[Frame]:
        index = 0
        timeout = self._timeout_s
        while not self._stop.is_set():
            with self._cond:
                ok = self._cond.wait_for(lambda: self._latest is not None or self._error is not None
                                         or self._stop.is_set(), timeout=timeout)
                if self._error is not None:
                    raise SourceError(self.spec, self._error)
                if self._stop.is_set():
                    return
                if not ok:
                    raise SourceError(self.spec, f"no frame within {timeout:g} s")
                image, t, _seq = self._latest
                self._latest = None
            yield Frame(image, t, index)
            index += 1
            timeout = max(self._timeout_s, 2.0)

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        self._thread.join(timeout=2.0)
        self._cap.release()


class VideoSource(FrameSource):
    """Frames of a video file; capture time = index / fps of the file (or ``fps_hz``)."""

    def __init__(self, path: str, fps_hz: float = 30.0) -> None:
        self.spec = f"video:{path}"
        if not Path(path).is_file():
            raise SourceError(self.spec, "no such video file")
        self._cap = cv2.VideoCapture(path)
        if not self._cap.isOpened():
            self._cap.release()
            raise SourceError(self.spec, "OpenCV cannot open this video (unknown format or codec)")
        fps = self._cap.get(cv2.CAP_PROP_FPS)
        self.fps_hz = float(fps) if fps and np.isfinite(fps) and fps > 0 else fps_hz

    def __iter__(self) -> Iterator[Frame]:
        index = 0
        while True:
            ok, image = self._cap.read()
            if not ok:
                return
            yield Frame(image, index / self.fps_hz, index)
            index += 1

    def close(self) -> None:
        self._cap.release()


class ImageFolderSource(FrameSource):
    """The images of a folder in name order (unreadable files are skipped and counted)."""

    def __init__(self, directory: str, fps_hz: float = 30.0) -> None:
        self.spec = f"images:{directory}"
        d = Path(directory)
        if not d.is_dir():
            raise SourceError(self.spec, "no such directory")
        self.paths = sorted(p for p in d.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.paths:
            raise SourceError(self.spec, f"no images ({', '.join(IMAGE_SUFFIXES)}) in this directory")
        times_file = d / CAPTURE_TIMES_FILE
        if times_file.exists():
            try:
                times = [float(x) for x in times_file.read_text(encoding="utf-8").split()]
            except (OSError, ValueError) as exc:
                raise SourceError(self.spec, f"{CAPTURE_TIMES_FILE}: not a list of numbers ({exc})") from None
            if len(times) != len(self.paths):
                raise SourceError(self.spec, f"{CAPTURE_TIMES_FILE} has {len(times)} times for "
                                  f"{len(self.paths)} images")
            self.times_s = times
        else:
            self.times_s = [i / fps_hz for i in range(len(self.paths))]

    def __iter__(self) -> Iterator[Frame]:
        for index, (path, t) in enumerate(zip(self.paths, self.times_s, strict=True)):
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if image is None or image.dtype != np.uint8 or image.ndim not in (2, 3):
                self.skipped += 1
                log.warning("%s: cannot read %s as an 8-bit image; skipped", self.spec, path.name)
                continue
            if image.ndim == 3 and image.shape[2] == 4:
                image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
            yield Frame(image, t, index)


class PushSource(FrameSource):
    """Frames handed in by another thread (e.g. a Zenoh subscriber): latest wins.

    ``push(image, capture_time_s, k)`` from any thread (k: the sender's step index, default a
    running count); iterate to consume; ``close()`` ends the iteration. A frame not consumed
    before the next one arrives is dropped and counted.
    """

    def __init__(self, spec: str = "push") -> None:
        self.spec = spec
        self._cond = threading.Condition()
        self._latest: tuple[np.ndarray, float, int] | None = None
        self._closed = False
        self._count = 0

    def push(self, image: np.ndarray, capture_time_s: float, k: int | None = None) -> None:
        with self._cond:
            if self._latest is not None:
                self.dropped += 1
            self._latest = (image, float(capture_time_s), self._count if k is None else int(k))
            self._count += 1
            self._cond.notify_all()

    def __iter__(self) -> Iterator[Frame]:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._latest is not None or self._closed)
                if self._latest is None:
                    return
                image, t, k = self._latest
                self._latest = None
            yield Frame(image, t, k)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()


def decode_camera_image(msg: CameraImage) -> np.ndarray | None:
    """The image of a :class:`contract.messages.CameraImage` as (H, W) or (H, W, 3) uint8, or
    None if it cannot be decoded (a corrupt JPEG, a size that does not match)."""
    if msg.encoding == ImageEncoding.JPEG:
        image = cv2.imdecode(np.frombuffer(msg.data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None or image.shape[:2] != (msg.height, msg.width):
            return None
        return image
    channels = 1 if msg.encoding == ImageEncoding.GRAY8 else 3
    if len(msg.data) != msg.width * msg.height * channels:
        return None
    image = np.frombuffer(msg.data, dtype=np.uint8)
    return image.reshape(msg.height, msg.width) if channels == 1 else image.reshape(msg.height, msg.width, 3)
