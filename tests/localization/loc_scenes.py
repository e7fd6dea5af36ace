"""Rendered lab scenes shared by the localization tests: a 4 m x 3 m floor, reference markers
near its edges, and overhead cameras at several poses (1280x720, mild blur and noise)."""

from __future__ import annotations

import cv2
import numpy as np

from contract.config.camera import CameraConfig, ReferenceMarker
from localization.calibration import CharucoSpec, FloorCalibration, Intrinsics, calibrate_floor
from localization.detector import MarkerDetector
from sim.camera import CameraModel, OverheadCamera, Patch, RenderSettings, intrinsics_for_fov, look_at

W, H = 1280, 720
FLOOR_X_M, FLOOR_Y_M = 4.0, 3.0
MARKER_SIZE_M = CameraConfig().marker_size_m  # the default fleet's marker size
MARKER_HEIGHT_M = CameraConfig().marker_height_m
MILD = RenderSettings(supersample=3, blur_sigma_px=0.8, noise_sigma=2.0, gradient=(0.08, -0.06),
                      vignette=0.15, seed=7)

REFERENCES = tuple(
    ReferenceMarker(40 + i, np.array(p, dtype=float), yaw, 0.2)
    for i, (p, yaw) in enumerate([
        ((0.25, 0.25), 0.0), ((3.75, 0.25), 0.5), ((3.75, 2.75), 1.0),
        ((0.25, 2.75), 1.5), ((2.0, 0.25), 2.0), ((2.0, 2.75), 2.5),
    ])
)

# name -> (position, target, roll [rad], horizontal FOV [deg], distortion (k1, k2, p1, p2, k3))
CAMERA_POSES = {
    "overhead": ((2.0, 1.5, 3.6), (2.0, 1.5, 0.0), 0.0, 80.0, (-0.10, 0.02, 0.0, 0.0, 0.0)),
    "oblique": ((2.0, 0.2, 3.7), (2.0, 1.55, 0.0), 0.0, 84.0, (-0.06, 0.01, 0.0005, -0.0004, 0.0)),
    "rolled": ((1.7, 1.3, 3.9), (2.05, 1.6, 0.0), 0.25, 84.0, (-0.14, 0.04, -0.0006, 0.0003, -0.005)),
}


def camera_model(name: str) -> CameraModel:
    pos, target, roll, hfov, dist = CAMERA_POSES[name]
    rvec, tvec = look_at(np.array(pos), np.array(target), roll)
    return CameraModel(W, H, intrinsics_for_fov(W, H, hfov), np.array(dist), rvec, tvec)


def renderer(cam: CameraModel, settings: RenderSettings = MILD, references=REFERENCES) -> OverheadCamera:
    refs = tuple((r.id, *r.position_m, r.yaw_rad, r.size_m, r.z_m) for r in references)
    return OverheadCamera(cam, "DICT_4X4_50", MARKER_SIZE_M, MARKER_HEIGHT_M, 0.37, refs, settings)


def true_intrinsics(cam: CameraModel) -> Intrinsics:
    return Intrinsics(cam.camera_matrix, cam.dist_coeffs, cam.width_px, cam.height_px)


def floor_from_render(oc: OverheadCamera, intr: Intrinsics, references=REFERENCES) -> FloorCalibration:
    """The floor calibration from one rendered frame without robots (as `calibrate floor` does)."""
    det = MarkerDetector("DICT_4X4_50", "edges", intr.camera_matrix, intr.dist_coeffs)
    frame = oc.render(np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=int))
    return calibrate_floor(det.detect(frame), references, intr)


def visible(cam: CameraModel, xy: np.ndarray, yaw: float, margin_px: float = 8.0) -> bool:
    """Whether the whole marker (with its quiet zone) of a robot at xy lies inside the image."""
    half = 0.5 * MARKER_SIZE_M * 8 / 6
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([[-half, half], [half, half], [half, -half], [-half, -half]])
    pts = local @ np.array([[c, s], [-s, c]]) + xy
    px = cam.project(np.column_stack([pts, np.full(4, MARKER_HEIGHT_M)]))
    return bool(np.all((px >= margin_px) & (px <= np.array([W - 1, H - 1]) - margin_px)))


def random_robots(rng: np.random.Generator, n: int, min_gap_m: float = 0.45) -> tuple[np.ndarray, np.ndarray]:
    """n robot poses on the floor (0.3 m from its edges), at least ``min_gap_m`` apart."""
    xy: list[np.ndarray] = []
    while len(xy) < n:
        p = rng.uniform([0.3, 0.3], [FLOOR_X_M - 0.3, FLOOR_Y_M - 0.3])
        if all(np.linalg.norm(p - q) >= min_gap_m for q in xy):
            xy.append(p)
    return np.array(xy), rng.uniform(-np.pi, np.pi, n)


def wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


SPEC = CharucoSpec(9, 6, 0.08, 0.06)


def board_views(cam: CameraModel, n: int = 12, seed: int = 0) -> list[np.ndarray]:
    """n views of the ChArUco board held 0.6-1.0 m in front of a camera with cam's intrinsics,
    tilted up to 35 degrees, spread over the image."""
    at_origin = CameraModel(cam.width_px, cam.height_px, cam.camera_matrix, cam.dist_coeffs, np.zeros(3),
                            np.zeros(3))
    oc = OverheadCamera(at_origin, settings=RenderSettings(supersample=2, blur_sigma_px=0.7, noise_sigma=2.0,
                                                           floor_gray=110, seed=seed))
    tex = SPEC.board().generateImage((SPEC.squares_x * 60, SPEC.squares_y * 60), marginSize=0)
    size = (SPEC.squares_x * SPEC.square_m, SPEC.squares_y * SPEC.square_m)
    rng = np.random.default_rng(seed)
    views = []
    for _ in range(n):
        tilt = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-0.3, 0.3)])
        r, _ = cv2.Rodrigues(tilt)
        aim = np.array([rng.uniform(250, cam.width_px - 250), rng.uniform(180, cam.height_px - 180), 1.0])
        centre = np.linalg.solve(cam.camera_matrix, aim) * rng.uniform(0.75, 1.0)
        views.append(oc.render_patches([Patch(centre, r[:, 0], r[:, 1], size, tex)]))
    return views
