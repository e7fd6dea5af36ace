"""The fleet file's ``camera`` section: the overhead camera, its markers and calibration files.

(Owned by the localization work.) Every key is optional; the defaults describe the lab setup
the tests render. Example::

    camera:
      dictionary: DICT_4X4_50      # ArUco dictionary of every marker (robots and references)
      marker_size_m: 0.15          # printed black square of each robot's marker [m]
      marker_height_m: 0.45        # its height above the floor (parallax) [m]
      intrinsics_file: calib/intrinsics.yaml   # relative to the fleet file
      floor_file: calib/floor.yaml
      width_px: 1280
      height_px: 720
      fps_hz: 30
      min_quality: 0.05            # detections below this are reported as not seen
      marker_yaw_offset_deg: 0     # marker mounted turned by this from the robot's x axis
      simulated:                   # the simulator's rendered camera (all optional)
        position: [3.5, 3.5, 5.2]  # without position/target: straight down over the arena
        target: [3.5, 3.5, 0.0]
        hfov_deg: 86
        noise_sigma: 1.5
      reference_markers:           # for `palanquin calibrate floor`
        size_m: 0.20
        markers:
          - {id: 40, position: [0.2, 0.2]}
          - {id: 41, position: [3.8, 0.2], yaw_deg: 90}
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from contract.config.loader import Section

# Dictionaries accepted by name; all are predefined in cv2.aruco 4.7+ and 5.x.
DICTIONARIES = (
    "DICT_4X4_50", "DICT_4X4_100", "DICT_4X4_250", "DICT_4X4_1000",
    "DICT_5X5_50", "DICT_5X5_100", "DICT_5X5_250", "DICT_5X5_1000",
    "DICT_6X6_50", "DICT_6X6_100", "DICT_6X6_250", "DICT_6X6_1000",
    "DICT_7X7_50", "DICT_7X7_100", "DICT_7X7_250", "DICT_7X7_1000",
    "DICT_ARUCO_ORIGINAL", "DICT_APRILTAG_16h5", "DICT_APRILTAG_25h9",
    "DICT_APRILTAG_36h10", "DICT_APRILTAG_36h11",
)
CORNER_REFINEMENT = ("edges", "subpix", "contour", "none")
PIXELS_MAX = 16384  # image side [px]: beyond 8K (7680 px) by a factor of two
RENDER_PIXELS_MAX = 64_000_000  # (width s) (height s) rendered per simulated frame (~0.5 GB as float64)
ANGLE_MAX_DEG = 360.0


@dataclass(frozen=True)
class ReferenceMarker:
    """A marker fixed in the lab at a known pose, for the floor calibration.

    position_m (2,) is the centre of its black square in the floor frame (x right, y up when
    seen from above) [m]; yaw_rad the direction of its top edge (corner 0 -> corner 1).
    """

    id: int
    position_m: np.ndarray
    yaw_rad: float = 0.0
    size_m: float = 0.2
    z_m: float = 0.0  # height of the marker above the floor [m]

    def corners_m(self) -> np.ndarray:
        """(4, 3) world coordinates of the corners in ArUco order (TL, TR, BR, BL)."""
        half = 0.5 * self.size_m
        local = np.array([[-half, half], [half, half], [half, -half], [-half, -half]])
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        xy = local @ np.array([[c, s], [-s, c]]) + self.position_m
        return np.column_stack([xy, np.full(4, self.z_m)])


@dataclass(frozen=True)
class SimulatedCameraConfig:
    """The simulator's rendered camera (``camera.simulated``); unset pose values mean: look
    straight down on the scenario's area from high enough to see all of it."""

    width_px: int = 1600  # a square image covers a square arena best
    height_px: int = 1600
    hfov_deg: float = 86.0  # a common wide-angle USB camera
    position_m: tuple[float, float, float] | None = None  # camera centre [m]
    target_m: tuple[float, float, float] | None = None  # the point it looks at [m]
    roll_deg: float = 0.0
    dist_coeffs: tuple[float, ...] = (-0.05, 0.01, 0.0, 0.0, 0.0)  # mild barrel distortion
    blur_sigma_px: float = 0.6  # a slightly soft lens
    noise_sigma: float = 1.5  # grey levels, a good sensor in a lit lab
    gain: float = 1.0
    gradient: tuple[float, float] = (0.0, 0.0)
    vignette: float = 0.0
    supersample: int = 2
    seed: int = 0


@dataclass(frozen=True)
class CameraConfig:
    dictionary: str = "DICT_4X4_50"  # small ids, large bits: robust at 5-8 px per bit
    marker_size_m: float = 0.15  # printed ArUco side length on each robot [m]
    marker_height_m: float = 0.45  # marker height above the floor, for parallax [m]
    intrinsics_file: str | None = None  # camera matrix + distortion (calibrate intrinsics)
    floor_file: str | None = None  # camera pose over the floor (calibrate floor)
    width_px: int = 1280  # capture resolution asked of the camera
    height_px: int = 720
    fps_hz: float = 30.0  # capture rate asked of the camera; also the time step of image folders
    min_quality: float = 0.05  # quality below this: reported as not seen
    marker_yaw_offset_rad: float = 0.0  # robot yaw = marker top-edge direction - this (mounting)
    corner_refinement: str = "edges"  # line fits to the border: ~0.02 px instead of ~0.25 px
    reference_markers: tuple[ReferenceMarker, ...] = field(default_factory=tuple)
    simulated: SimulatedCameraConfig = field(default_factory=SimulatedCameraConfig)


def parse_camera(s: Section) -> CameraConfig:
    d = CameraConfig()
    base = Path(s.file).parent if s.file and not s.file.startswith("<") else Path(".")

    def path_or_none(name: str) -> str | None:
        value = s.raw(name, None)
        if value is None:
            return None
        value = s.string(name)
        if "\0" in value:
            raise s.error(name, "must not contain a NUL character")
        try:
            p = Path(value).expanduser()
        except RuntimeError as exc:  # ~user that does not exist
            raise s.error(name, f"cannot expand {value!r:.60}: {exc}") from None
        return str(p if p.is_absolute() else base / p)

    cfg = CameraConfig(
        dictionary=s.string("dictionary", d.dictionary, choices=DICTIONARIES),
        marker_size_m=s.number("marker_size_m", d.marker_size_m, gt=0.0, le=2.0),
        marker_height_m=s.number("marker_height_m", d.marker_height_m, ge=0.0, le=10.0),  # below the camera
        intrinsics_file=path_or_none("intrinsics_file"),
        floor_file=path_or_none("floor_file"),
        width_px=s.integer("width_px", d.width_px, ge=16, le=PIXELS_MAX),
        height_px=s.integer("height_px", d.height_px, ge=16, le=PIXELS_MAX),
        fps_hz=s.number("fps_hz", d.fps_hz, gt=0.0, le=1000.0),
        min_quality=s.number("min_quality", d.min_quality, ge=0.0, le=1.0),
        marker_yaw_offset_rad=float(np.deg2rad(s.number("marker_yaw_offset_deg", 0.0, ge=-ANGLE_MAX_DEG,
                                                         le=ANGLE_MAX_DEG))),
        corner_refinement=s.string("corner_refinement", d.corner_refinement, choices=CORNER_REFINEMENT),
        reference_markers=_parse_references(s),
        simulated=_parse_simulated(s.section("simulated", {})),
    )
    s.done()
    return cfg


def _parse_simulated(s: Section) -> SimulatedCameraConfig:
    d = SimulatedCameraConfig()

    def point(name: str) -> tuple[float, float, float] | None:
        if s.raw(name, None) is None:
            return None
        return tuple(float(v) for v in s.vector(name, length=3, limit=1.0e4))  # type: ignore[return-value]

    dist = tuple(float(v) for v in s.vector("dist_coeffs", list(d.dist_coeffs), limit=1.0e3))
    if len(dist) not in (0, 4, 5, 8, 12, 14):
        raise s.error("dist_coeffs", f"must have 0, 4, 5, 8, 12 or 14 numbers, got {len(dist)}")
    cfg = SimulatedCameraConfig(
        width_px=s.integer("width_px", d.width_px, ge=16, le=PIXELS_MAX),
        height_px=s.integer("height_px", d.height_px, ge=16, le=PIXELS_MAX),
        hfov_deg=s.number("hfov_deg", d.hfov_deg, gt=0.0, lt=170.0),
        position_m=point("position"),
        target_m=point("target"),
        roll_deg=s.number("roll_deg", d.roll_deg, ge=-ANGLE_MAX_DEG, le=ANGLE_MAX_DEG),
        dist_coeffs=dist,
        blur_sigma_px=s.number("blur_sigma_px", d.blur_sigma_px, ge=0.0, le=50.0),
        noise_sigma=s.number("noise_sigma", d.noise_sigma, ge=0.0, le=255.0),  # grey levels
        gain=s.number("gain", d.gain, gt=0.0, le=100.0),
        gradient=tuple(float(v) for v in s.vector("gradient", list(d.gradient), length=2,  # type: ignore[arg-type]
                                                  limit=1.0e3)),
        vignette=s.number("vignette", d.vignette, ge=0.0, lt=1.0),
        supersample=s.integer("supersample", d.supersample, ge=1, le=8),
        seed=s.integer("seed", d.seed, ge=0, le=2**32 - 1),
    )
    rendered = cfg.width_px * cfg.height_px * cfg.supersample**2
    if rendered > RENDER_PIXELS_MAX:
        raise s.error("supersample", f"width_px x height_px x supersample^2 must be <= {RENDER_PIXELS_MAX}, "
                      f"got {rendered}")
    if (cfg.position_m is None) != (cfg.target_m is None):
        raise s.error("position" if cfg.position_m is None else "target",
                      "position and target go together (or neither: the camera is placed over the area)")
    s.done()
    return cfg


def _parse_references(s: Section) -> tuple[ReferenceMarker, ...]:
    if not s.has("reference_markers"):
        s.raw("reference_markers", None)
        return ()
    r = s.section("reference_markers")
    size = r.number("size_m", 0.2, gt=0.0, le=2.0)
    z = r.number("z_m", 0.0, ge=0.0, le=10.0)
    out: list[ReferenceMarker] = []
    for m in r.sections("markers", [], max_len=1000):
        ref = ReferenceMarker(
            id=m.integer("id", ge=0, le=999),  # the largest predefined dictionaries hold 1000 ids
            position_m=m.vector("position", length=2, limit=1.0e4),
            yaw_rad=float(np.deg2rad(m.number("yaw_deg", 0.0, ge=-ANGLE_MAX_DEG, le=ANGLE_MAX_DEG))),
            size_m=m.number("size_m", size, gt=0.0, le=2.0),
            z_m=m.number("z_m", z, ge=0.0, le=10.0),
        )
        m.done()
        if any(o.id == ref.id for o in out):
            raise m.error("id", f"duplicate reference marker id {ref.id}")
        out.append(ref)
    r.done()
    return tuple(out)
