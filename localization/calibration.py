"""Camera calibration: intrinsics from ChArUco images, the camera's pose over the floor from
reference markers, and the files that hold both.

Two files, YAML (``.yaml``/``.yml``) or JSON (``.json``) by suffix:

intrinsics (``palanquin calibrate intrinsics``)::

    kind: palanquin-camera-intrinsics
    version: 1
    width_px: 1280
    height_px: 720
    camera_matrix: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    dist_coeffs: [k1, k2, p1, p2, k3]     # OpenCV's order
    rms_px: 0.21                          # reprojection error of the calibration

floor (``palanquin calibrate floor``)::

    kind: palanquin-floor-calibration
    version: 1
    width_px: 1280
    height_px: 720
    rvec: [..]  tvec: [..]                # X_c = R(rvec) X_w + tvec [m], floor frame x, y, z up
    camera_position_m: [x, y, z]          # informative: -R^T t
    rms_px: 0.05                          # reprojection error of the reference corners
    reference_ids: [40, 41, 42, 43]
    marker_height_m: 0.45                 # the plane of the homography below
    homography: [[..], [..], [..]]        # undistorted pixel -> floor (x, y) at that height

An OpenCV FileStorage intrinsics file (``%YAML`` header, ``!!opencv-matrix`` values ``camera_matrix`` and
``distortion_coefficients``, as OpenCV's calibration sample writes) is read as well.

Reading errors are :class:`CalibrationError` (a :class:`ConfigError`: file, key, what is wrong).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from contract.config.camera import ReferenceMarker
from contract.config.loader import ConfigError, Section, as_vector
from localization.detector import Detections, get_dictionary, to_gray
from localization.floor import FloorProjector, camera_pose_from_points, check_intrinsics, plane_homography

INTRINSICS_KIND = "palanquin-camera-intrinsics"
FLOOR_KIND = "palanquin-floor-calibration"
MIN_REFERENCE_MARKERS = 4


class CalibrationError(ConfigError):
    """A calibration file or a calibration input is unusable; ``str()`` is ``file: key: message``."""


# -- what the files hold ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Intrinsics:
    """camera_matrix (3, 3), dist_coeffs (n,), the image size they hold for, and the rms [px]."""

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    width_px: int
    height_px: int
    rms_px: float = float("nan")


@dataclass(frozen=True)
class FloorCalibration:
    """The camera's pose over the floor: ``X_c = R(rvec) X_w + tvec`` with rvec, tvec (3,) [m]."""

    rvec: np.ndarray
    tvec: np.ndarray
    width_px: int
    height_px: int
    rms_px: float = float("nan")
    reference_ids: tuple[int, ...] = ()

    @property
    def camera_position_m(self) -> np.ndarray:
        """(3,) camera centre in the floor frame [m]."""
        r, _ = cv2.Rodrigues(self.rvec.reshape(3, 1))
        return -r.T @ self.tvec

    def homography(self, intrinsics: Intrinsics, height_m: float) -> np.ndarray:
        """(3, 3) undistorted pixel -> floor (x, y) on the plane z = height_m."""
        g = intrinsics.camera_matrix @ plane_homography(self.rvec, self.tvec, height_m)
        h = np.linalg.inv(g)
        return h / h[2, 2]

    def projector(self, intrinsics: Intrinsics, marker_height_m: float,
                  marker_size_m: float) -> FloorProjector:
        """The :class:`FloorProjector` of markers of this size at this height."""
        if (intrinsics.width_px, intrinsics.height_px) != (self.width_px, self.height_px):
            raise ValueError(f"floor calibration is for {self.width_px}x{self.height_px} images, the "
                             f"intrinsics for {intrinsics.width_px}x{intrinsics.height_px}")
        return FloorProjector(intrinsics.camera_matrix, intrinsics.dist_coeffs, self.rvec, self.tvec,
                              marker_height_m, marker_size_m)


# -- calibration from images (numerical) --------------------------------------------------------------
@dataclass(frozen=True)
class CharucoSpec:
    """A ChArUco board: squares_x x squares_y squares of square_m, markers of marker_m [m]."""

    squares_x: int
    squares_y: int
    square_m: float
    marker_m: float
    dictionary: str = "DICT_4X4_50"
    legacy: bool = False  # boards printed by OpenCV < 4.6

    def board(self) -> cv2.aruco.CharucoBoard:
        if self.squares_x < 2 or self.squares_y < 2:
            raise ValueError(f"board: needs at least 2x2 squares, got {self.squares_x}x{self.squares_y}")
        if not 0 < self.marker_m < self.square_m:
            raise ValueError(f"board: marker_m must be in (0, square_m), got {self.marker_m}")
        b = cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m,
                                   get_dictionary(self.dictionary))
        if self.legacy:
            b.setLegacyPattern(True)
        return b


def calibrate_intrinsics(images: Iterable[np.ndarray], spec: CharucoSpec, min_corners: int = 6,
                         min_views: int = 4) -> tuple[Intrinsics, int]:
    """Camera matrix and distortion (k1, k2, p1, p2, k3) from ChArUco board views.

    Each view's ChArUco corners are matched to the board's 3-D points and all views go to
    ``cv2.calibrateCamera`` (Zhang's method + Levenberg-Marquardt on the reprojection error).

    Returns
    -------
    (Intrinsics, number of views used)

    Raises
    ------
    CalibrationError
        If images differ in size or fewer than ``min_views`` views show ``min_corners`` corners.
    """
    board = spec.board()
    detector = cv2.aruco.CharucoDetector(board)
    obj_pts: list[np.ndarray] = []
    img_pts: list[np.ndarray] = []
    size: tuple[int, int] | None = None
    n_images = 0
    for image in images:
        gray = to_gray(image)
        n_images += 1
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        elif size != (gray.shape[1], gray.shape[0]):
            raise CalibrationError("images", f"image {n_images}",
                                   f"is {gray.shape[1]}x{gray.shape[0]}, the first was {size[0]}x{size[1]}")
        ch_corners, ch_ids, _mc, _mi = detector.detectBoard(gray)
        if ch_ids is None or len(ch_ids) < min_corners:
            continue
        obj, img = board.matchImagePoints(ch_corners, ch_ids)
        if obj is None or len(obj) < min_corners:
            continue
        obj_pts.append(obj.reshape(-1, 1, 3).astype(np.float32))
        img_pts.append(img.reshape(-1, 1, 2).astype(np.float32))
    if size is None:
        raise CalibrationError("images", "", "no images given")
    if len(obj_pts) < min_views:
        raise CalibrationError("images", "", f"the board ({spec.squares_x}x{spec.squares_y} squares, "
                               f"{spec.dictionary}) was found with >= {min_corners} corners in "
                               f"{len(obj_pts)} of {n_images} images; at least {min_views} are needed")
    rms, k, dist, _rv, _tv = cv2.calibrateCamera(obj_pts, img_pts, size, None, None)
    return Intrinsics(k, np.asarray(dist).reshape(-1), size[0], size[1], float(rms)), len(obj_pts)


def calibrate_floor(detections: Detections | Sequence[Detections], references: Sequence[ReferenceMarker],
                    intrinsics: Intrinsics, config_file: str = "<config>") -> FloorCalibration:
    """The camera's pose over the floor from reference markers at known floor poses.

    The corners of every reference marker found (averaged over the given frames) are matched to
    their known world corners and the pose is solved by PnP (:func:`camera_pose_from_points`).

    Raises
    ------
    CalibrationError
        (naming ``config_file`` and ``camera.reference_markers``) if fewer than four reference
        markers are configured or found: a homography has eight degrees of freedom,
        and four markers spread over the floor are what make it well conditioned.
    """
    frames = [detections] if isinstance(detections, Detections) else list(detections)
    if len(references) < MIN_REFERENCE_MARKERS:
        raise CalibrationError(config_file, "camera.reference_markers",
                               f"at least {MIN_REFERENCE_MARKERS} reference markers are needed for the "
                               f"floor homography, {len(references)} configured")
    sums: dict[int, np.ndarray] = {}
    counts: dict[int, int] = {}
    wanted = {r.id for r in references}
    for det in frames:
        for mid, c in zip(det.ids.tolist(), det.corners, strict=True):
            if mid in wanted:
                sums[mid] = sums.get(mid, 0.0) + c
                counts[mid] = counts.get(mid, 0) + 1
    found = [r for r in references if r.id in sums]
    if len(found) < MIN_REFERENCE_MARKERS:
        missing = sorted(wanted - set(sums))
        raise CalibrationError(config_file, "camera.reference_markers",
                               f"only {len(found)} reference markers seen ({sorted(sums) or 'none'}); at "
                               f"least {MIN_REFERENCE_MARKERS} are needed for the floor homography "
                               f"(not seen: {missing})")
    world = np.concatenate([r.corners_m() for r in found])
    pixels = np.concatenate([sums[r.id] / counts[r.id] for r in found])
    rvec, tvec, rms = camera_pose_from_points(world, pixels, intrinsics.camera_matrix, intrinsics.dist_coeffs)
    return FloorCalibration(rvec, tvec, intrinsics.width_px, intrinsics.height_px, rms,
                            tuple(r.id for r in found))


# -- files ----------------------------------------------------------------------------------------
def write_intrinsics(path: str | Path, intr: Intrinsics) -> None:
    _write(path, {
        "kind": INTRINSICS_KIND,
        "version": 1,
        "width_px": int(intr.width_px),
        "height_px": int(intr.height_px),
        "camera_matrix": np.asarray(intr.camera_matrix, dtype=float).tolist(),
        "dist_coeffs": np.asarray(intr.dist_coeffs, dtype=float).reshape(-1).tolist(),
        "rms_px": _num(intr.rms_px),
    })


def write_floor(path: str | Path, floor: FloorCalibration, intrinsics: Intrinsics | None = None,
                marker_height_m: float | None = None) -> None:
    data: dict[str, Any] = {
        "kind": FLOOR_KIND,
        "version": 1,
        "width_px": int(floor.width_px),
        "height_px": int(floor.height_px),
        "rvec": np.asarray(floor.rvec, dtype=float).tolist(),
        "tvec": np.asarray(floor.tvec, dtype=float).tolist(),
        "camera_position_m": floor.camera_position_m.tolist(),
        "rms_px": _num(floor.rms_px),
        "reference_ids": [int(i) for i in floor.reference_ids],
    }
    if intrinsics is not None and marker_height_m is not None:
        data["marker_height_m"] = float(marker_height_m)
        data["homography"] = floor.homography(intrinsics, marker_height_m).tolist()
    _write(path, data)


def read_intrinsics(path: str | Path) -> Intrinsics:
    """Read an intrinsics file (ours, YAML or JSON, or OpenCV's FileStorage YAML)."""
    path = Path(path)
    text = _read_text(path)
    if text.lstrip().startswith("%YAML") or "!!opencv-matrix" in text:
        return _read_opencv_intrinsics(path)
    s = _section(path, text, INTRINSICS_KIND)
    k = _matrix(s, "camera_matrix", 3, 3)
    dist = s.vector("dist_coeffs")
    intr = Intrinsics(k, dist, s.integer("width_px", ge=1), s.integer("height_px", ge=1),
                      _optional_number(s, "rms_px"))
    s.done()
    try:
        check_intrinsics(intr.camera_matrix, intr.dist_coeffs)
    except ValueError as exc:
        key, _, msg = str(exc).partition(": ")
        raise CalibrationError(str(path), key, msg) from None
    return intr


def read_floor(path: str | Path) -> FloorCalibration:
    """Read a floor calibration file (YAML or JSON)."""
    path = Path(path)
    s = _section(path, _read_text(path), FLOOR_KIND)
    floor = FloorCalibration(
        rvec=s.vector("rvec", length=3),
        tvec=s.vector("tvec", length=3),
        width_px=s.integer("width_px", ge=1),
        height_px=s.integer("height_px", ge=1),
        rms_px=_optional_number(s, "rms_px"),
        reference_ids=tuple(int(i) for i in s.items("reference_ids", [])),
    )
    for informative in ("camera_position_m", "marker_height_m", "homography"):
        s.raw(informative, None)
    s.done()
    if floor.camera_position_m[2] <= 0:
        raise CalibrationError(str(path), "tvec", "puts the camera below the floor (z <= 0)")
    return floor


def _write(path: str | Path, data: dict) -> None:
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".json":
        text = json.dumps(data, indent=2) + "\n"
    elif suffix in (".yaml", ".yml"):
        text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100)
    else:
        raise CalibrationError(str(path), "", "calibration files must end in .yaml, .yml or .json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise CalibrationError(str(path), "", f"cannot read calibration file ({reason})") from None
    except UnicodeDecodeError:
        raise CalibrationError(str(path), "", "not a text file (expected YAML or JSON)") from None


def _section(path: Path, text: str, kind: str) -> Section:
    is_json = path.suffix.lower() == ".json"
    try:
        data = json.loads(text) if is_json else yaml.safe_load(text)
    except json.JSONDecodeError as exc:
        raise CalibrationError(str(path), "", f"not valid JSON at line {exc.lineno}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise CalibrationError(str(path), "", f"not valid YAML{where}") from None
    if not isinstance(data, dict):
        raise CalibrationError(str(path), "", "top level must be a mapping")
    got = data.get("kind")
    if got != kind:
        raise CalibrationError(str(path), "kind", f"must be {kind!r}, got {got!r}")
    s = _CalibSection(data, str(path))
    version = s.integer("version")
    if version != 1:
        raise s.error("version", f"unsupported version {version} (this reader knows 1)")
    return s


class _CalibSection(Section):
    """A Section whose errors are CalibrationError."""

    def __init__(self, data: Any, file: str, path: str = "") -> None:
        super().__init__(data, file, path)
        self._used.update({"kind", "version"})

    def error(self, name: str, message: str) -> ConfigError:
        return CalibrationError(self.file, self.key(name), message)

    def vector(self, name: str, default: Any = None, *, length: int | None = None) -> np.ndarray:
        try:
            return super().vector(name, *(() if default is None else (default,)), length=length)
        except CalibrationError:
            raise
        except ConfigError as exc:
            raise CalibrationError(exc.file, exc.key, exc.message) from None


def _matrix(s: Section, name: str, rows: int, cols: int) -> np.ndarray:
    value = s.raw(name)
    if not isinstance(value, list) or len(value) != rows:
        raise CalibrationError(s.file, s.key(name), f"must be a {rows}x{cols} list of lists of numbers")
    try:
        return np.array([as_vector(r, s.file, s.key(name), cols) for r in value])
    except ConfigError as exc:
        raise CalibrationError(exc.file, exc.key, f"must be a {rows}x{cols} list of lists of numbers "
                               f"({exc.message})") from None


def _optional_number(s: Section, name: str) -> float:
    value = s.raw(name, None)
    return float("nan") if value is None else s.number(name)


def _num(x: float) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def _read_opencv_intrinsics(path: Path) -> Intrinsics:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        if not fs.isOpened():
            raise CalibrationError(str(path), "", "OpenCV FileStorage cannot parse this file")
        k = fs.getNode("camera_matrix").mat()
        dist = fs.getNode("distortion_coefficients").mat()
        w, h = fs.getNode("image_width").real(), fs.getNode("image_height").real()
    finally:
        fs.release()
    if k is None or k.shape != (3, 3):
        raise CalibrationError(str(path), "camera_matrix", "missing or not a 3x3 matrix")
    if dist is None:
        raise CalibrationError(str(path), "distortion_coefficients", "missing")
    if not (w > 0 and h > 0):
        raise CalibrationError(str(path), "image_width", "image_width and image_height must be given")
    try:
        k, dist = check_intrinsics(k, dist)
    except ValueError as exc:
        raise CalibrationError(str(path), "camera_matrix", str(exc)) from None
    return Intrinsics(k, dist, int(w), int(h))
