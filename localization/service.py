"""The localization service: frames -> marker detection -> floor poses -> one PoseFrame each.

:class:`Localizer` is the numerical core (no clocks, no files): ``process(image,
capture_time_s, k)`` returns the :class:`contract.messages.PoseFrame` of that frame. A robot
whose marker is not found (out of view, occluded, too close to the image border, or below
the configured quality) has ``seen=False`` and zero placeholders, never a previous value.

:func:`run` is the thin loop around it: read frames from a source, process, hand each pose
frame to ``publish(pose_frame)`` (a Zenoh publisher, or :class:`JsonLinesWriter` offline).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np

from contract.config.camera import CameraConfig
from contract.config.fleet import FleetConfig
from contract.config.loader import ConfigError
from contract.messages import PoseFrame
from localization.calibration import FloorCalibration, Intrinsics, read_floor, read_intrinsics
from localization.detector import MarkerDetector, to_gray
from localization.sources import FrameSource, SourceError

log = logging.getLogger(__name__)
Publish = Callable[[PoseFrame], None]
BORDER_MARGIN_PX = 3.0  # a marker with a corner this close to the image edge has no full quiet zone


class Localizer:
    """Poses of the robots' markers in one camera frame.

    Constant work (detector, plane homography at the markers' height) is done here.

    Parameters
    ----------
    camera : CameraConfig
        Dictionary, marker size and height, minimum quality, corner refinement.
    marker_ids : sequence of int, length N
        The marker id of each robot, in fleet order.
    intrinsics : Intrinsics
    floor : FloorCalibration
    """

    def __init__(self, camera: CameraConfig, marker_ids: Sequence[int], intrinsics: Intrinsics,
                 floor: FloorCalibration) -> None:
        ids = [int(m) for m in marker_ids]
        if len(set(ids)) != len(ids):
            raise ValueError(f"marker_ids: duplicate marker ids in {ids}")
        refs = {r.id for r in camera.reference_markers}
        if refs & set(ids):
            raise ValueError(f"marker_ids: {sorted(refs & set(ids))} are also reference markers")
        self.n = len(ids)
        self.marker_ids = np.array(ids, dtype=np.int64)
        self._slot = {m: i for i, m in enumerate(ids)}
        self.min_quality = camera.min_quality
        self.yaw_offset_rad = camera.marker_yaw_offset_rad
        self.size_px = (intrinsics.width_px, intrinsics.height_px)
        self.detector = MarkerDetector(camera.dictionary, camera.corner_refinement,
                                       intrinsics.camera_matrix, intrinsics.dist_coeffs)
        self.projector = floor.projector(intrinsics, camera.marker_height_m, camera.marker_size_m)
        self._prev_xy = np.zeros((self.n, 2))
        self._prev_seen = np.zeros(self.n, dtype=bool)
        self._prev_t = float("nan")

    def process(self, image: np.ndarray, capture_time_s: float, k: int) -> PoseFrame:
        """The PoseFrame of one image (H, W) or (H, W, 3) uint8 captured at ``capture_time_s``.

        Velocities are the finite difference to the previous frame for robots seen in both,
        (p_k - p_{k-1}) / (t_k - t_{k-1}), and zero otherwise.
        """
        gray = to_gray(image)
        if (gray.shape[1], gray.shape[0]) != self.size_px:
            raise ValueError(f"image: expected {self.size_px[0]}x{self.size_px[1]} (the calibration's "
                             f"size), got {gray.shape[1]}x{gray.shape[0]}")
        det = self.detector.detect(gray, self.marker_ids)
        xy = np.zeros((self.n, 2))
        yaw = np.zeros(self.n)
        quality = np.zeros(self.n)
        seen = np.zeros(self.n, dtype=bool)
        slots = np.array([self._slot.get(int(m), -1) for m in det.ids], dtype=np.int64)
        keep = slots >= 0
        if np.any(keep):
            corners = det.corners[keep]
            slots = slots[keep]
            h, w = gray.shape
            m = BORDER_MARGIN_PX
            inside = np.all((corners[..., 0] >= m) & (corners[..., 0] <= w - 1 - m)
                            & (corners[..., 1] >= m) & (corners[..., 1] <= h - 1 - m), axis=1)
            poses = self.projector.poses(corners)
            for j in np.flatnonzero(inside & (poses.quality >= self.min_quality)):
                i = slots[j]
                if seen[i] and quality[i] >= poses.quality[j]:
                    continue  # the same id twice: keep the better one
                xy[i], quality[i], seen[i] = poses.xy[j], poses.quality[j], True
                yaw[i] = np.angle(np.exp(1j * (poses.yaw[j] - self.yaw_offset_rad)))  # wrapped to (-pi, pi]
        velocities = np.zeros((self.n, 2))
        dt = capture_time_s - self._prev_t
        both = seen & self._prev_seen
        if np.isfinite(dt) and dt > 0 and np.any(both):
            velocities[both] = (xy[both] - self._prev_xy[both]) / dt
        self._prev_xy, self._prev_seen, self._prev_t = xy, seen, float(capture_time_s)
        return PoseFrame(int(k), float(capture_time_s), xy, yaw, velocities, quality, seen)


def load_localizer(fleet: FleetConfig, intrinsics_file: str | None = None,
                   floor_file: str | None = None) -> Localizer:
    """A Localizer for this fleet, its calibration read from the given files or the camera section's."""
    cam = fleet.camera
    ipath = intrinsics_file or cam.intrinsics_file
    fpath = floor_file or cam.floor_file
    if ipath is None:
        raise ConfigError(fleet.source, "camera.intrinsics_file",
                          "not set (run `palanquin calibrate intrinsics`, then set it or pass --intrinsics)")
    if fpath is None:
        raise ConfigError(fleet.source, "camera.floor_file",
                          "not set (run `palanquin calibrate floor`, then set it or pass --floor)")
    intr, floor = read_intrinsics(ipath), read_floor(fpath)
    try:
        return Localizer(cam, [r.marker for r in fleet.robots], intr, floor)
    except ValueError as exc:
        raise ConfigError(fleet.source, "camera", str(exc)) from None


# -- offline output ---------------------------------------------------------------------------------
def pose_frame_to_dict(frame: PoseFrame, robot_ids: Sequence[str]) -> dict:
    """The JSON record of one frame: k, capture_time_s and one entry per robot (null when not seen)."""
    poses = []
    for i, rid in enumerate(robot_ids):
        seen = bool(frame.seen[i])
        poses.append({
            "id": rid,
            "seen": seen,
            "x_m": float(frame.positions[i, 0]) if seen else None,
            "y_m": float(frame.positions[i, 1]) if seen else None,
            "yaw_rad": float(frame.yaw[i]) if seen else None,
            "quality": float(frame.quality[i]) if seen else 0.0,
            "vx_m_s": float(frame.velocities[i, 0]) if seen else None,
            "vy_m_s": float(frame.velocities[i, 1]) if seen else None,
        })
    return {"k": int(frame.k), "capture_time_s": float(frame.capture_time_s), "poses": poses}


class JsonLinesWriter:
    """A ``publish`` target writing one JSON line per pose frame."""

    def __init__(self, path: str | Path, robot_ids: Sequence[str]) -> None:
        self.path = Path(path)
        self.robot_ids = tuple(robot_ids)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[str] = self.path.open("w", encoding="utf-8", buffering=1)  # a line per frame, live

    def __call__(self, frame: PoseFrame) -> None:
        self._f.write(json.dumps(pose_frame_to_dict(frame, self.robot_ids)) + "\n")

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> JsonLinesWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- the loop -----------------------------------------------------------------------------------------
@dataclass
class RunStats:
    """What a run did: frames processed, per-frame processing time and capture-to-publish latency [s]."""

    frames: int = 0
    process_s: list[float] = field(default_factory=list)
    latency_s: list[float] = field(default_factory=list)
    seen_counts: list[int] = field(default_factory=list)


def run(source: FrameSource, localizer: Localizer, publish: Publish, *, max_frames: int | None = None,
        stop: threading.Event | None = None, clock: Callable[[], float] = time.time) -> RunStats:
    """Process every frame of ``source`` and publish its pose frame (k = the frame's index in
    its source), until the source ends, ``max_frames`` frames are done, or ``stop`` is set.

    A frame the localizer refuses (wrong size for the calibration) ends the run with a
    :class:`SourceError`. ``clock`` must be the source's clock for the latency figures to mean
    anything (for files they do not).
    """
    stats = RunStats()
    for frame in source:
        if stop is not None and stop.is_set():
            break
        t0 = time.perf_counter()
        try:
            pose = localizer.process(frame.image, frame.capture_time_s, frame.index)
        except ValueError as exc:  # a frame this calibration cannot take (size, depth)
            raise SourceError(source.spec, f"frame {frame.index}: {exc}") from None
        t1 = time.perf_counter()
        publish(pose)
        stats.latency_s.append(clock() - frame.capture_time_s)
        stats.process_s.append(t1 - t0)
        stats.seen_counts.append(int(np.count_nonzero(pose.seen)))
        stats.frames += 1
        if max_frames is not None and stats.frames >= max_frames:
            break
    if source.skipped or source.dropped:
        log.info("%s: %d frames skipped (unreadable), %d dropped (a newer one arrived first)",
                 source.spec, source.skipped, source.dropped)
    return stats
