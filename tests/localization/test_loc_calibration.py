"""Calibration: intrinsics from rendered ChArUco views, the floor pose from reference markers,
the calibration files, and the errors for bad files and too few reference markers."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml
from loc_scenes import (
    MILD,
    REFERENCES,
    SPEC,
    board_views,
    camera_model,
    floor_from_render,
    random_robots,
    renderer,
    true_intrinsics,
    visible,
    wrap,
)

from contract.config.camera import CameraConfig
from contract.config.loader import ConfigError
from localization.calibration import (
    CalibrationError,
    FloorCalibration,
    Intrinsics,
    calibrate_floor,
    calibrate_intrinsics,
    read_floor,
    read_intrinsics,
    write_floor,
    write_intrinsics,
)
from localization.detector import MarkerDetector
from localization.service import Localizer


@pytest.fixture(scope="module")
def overhead():
    cam = camera_model("overhead")
    return cam, renderer(cam)


@pytest.fixture(scope="module")
def charuco_intrinsics(overhead):
    cam, _ = overhead
    intr, views = calibrate_intrinsics(board_views(cam), SPEC)
    return intr, views


def test_charuco_views_recover_focal_length_and_principal_point(overhead, charuco_intrinsics):
    cam, _ = overhead
    intr, views = charuco_intrinsics
    assert views == 12
    k, k_true = intr.camera_matrix, cam.camera_matrix
    assert abs(k[0, 0] / k_true[0, 0] - 1) < 5e-3 and abs(k[1, 1] / k_true[1, 1] - 1) < 5e-3
    assert np.linalg.norm(k[:2, 2] - k_true[:2, 2]) < 5.0
    assert intr.rms_px < 0.5
    assert (intr.width_px, intr.height_px) == (cam.width_px, cam.height_px)


def test_poses_with_charuco_intrinsics_stay_within_5_mm(overhead, charuco_intrinsics):
    """The whole chain as in the lab: ChArUco -> intrinsics -> reference markers -> floor -> poses."""
    cam, oc = overhead
    intr, _ = charuco_intrinsics
    floor = floor_from_render(oc, intr)
    loc = Localizer(CameraConfig(), [1, 2, 3, 4, 5], intr, floor)
    rng = np.random.default_rng(11)
    for k in range(2):
        xy, yaw = random_robots(rng, 5)
        frame = loc.process(oc.render(xy, yaw, np.arange(1, 6)), 0.0, k)
        for i in range(5):
            if visible(cam, xy[i], yaw[i]):
                assert frame.seen[i]
                assert np.linalg.norm(frame.positions[i] - xy[i]) < 5e-3
                assert abs(np.rad2deg(wrap(frame.yaw[i] - yaw[i]))) < 0.5


def test_too_few_board_views_is_a_clear_error(overhead):
    cam, _ = overhead
    blank = [np.full((cam.height_px, cam.width_px), 120, np.uint8)] * 3
    with pytest.raises(CalibrationError, match=r"found with >= 6 corners in 0 of 3 images; at least 4"):
        calibrate_intrinsics(blank, SPEC)


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_calibration_files_round_trip(tmp_path, overhead, suffix):
    cam, oc = overhead
    intr = Intrinsics(cam.camera_matrix, cam.dist_coeffs, cam.width_px, cam.height_px, 0.123)
    floor = floor_from_render(oc, intr)
    write_intrinsics(tmp_path / f"i{suffix}", intr)
    write_floor(tmp_path / f"f{suffix}", floor, intr, 0.45)
    got_i = read_intrinsics(tmp_path / f"i{suffix}")
    got_f = read_floor(tmp_path / f"f{suffix}")
    assert np.array_equal(got_i.camera_matrix, intr.camera_matrix)
    assert np.array_equal(got_i.dist_coeffs, intr.dist_coeffs)
    assert got_i.rms_px == 0.123 and (got_i.width_px, got_i.height_px) == (1280, 720)
    assert np.array_equal(got_f.rvec, floor.rvec) and np.array_equal(got_f.tvec, floor.tvec)
    assert got_f.reference_ids == floor.reference_ids
    # The stored homography maps an undistorted pixel to the marker plane: check it against a
    # point projected by the camera model.
    text = (tmp_path / f"f{suffix}").read_text()
    h = np.array((json.loads(text) if suffix == ".json" else yaml.safe_load(text))["homography"])
    world = np.array([[1.3, 2.1, 0.45]])
    px = cv2.projectPoints(world, cam.rvec, cam.tvec, cam.camera_matrix, np.zeros(5))[0].reshape(2)
    q = h @ np.array([px[0], px[1], 1.0])
    assert np.allclose(q[:2] / q[2], world[0, :2], atol=2e-3)


def test_opencv_filestorage_intrinsics_are_read(tmp_path):
    k = np.array([[900.0, 0, 640], [0, 905.0, 360], [0, 0, 1]])
    d = np.array([[-0.1, 0.02, 0.001, 0.0, 0.0]])
    fs = cv2.FileStorage(str(tmp_path / "cam.yaml"), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1280)
    fs.write("image_height", 720)
    fs.write("camera_matrix", k)
    fs.write("distortion_coefficients", d)
    fs.release()
    intr = read_intrinsics(tmp_path / "cam.yaml")
    assert np.allclose(intr.camera_matrix, k) and np.allclose(intr.dist_coeffs, d.ravel())
    assert (intr.width_px, intr.height_px) == (1280, 720)


GOOD_INTRINSICS = {"kind": "palanquin-camera-intrinsics", "version": 1, "width_px": 1280, "height_px": 720,
                   "camera_matrix": [[900, 0, 640], [0, 900, 360], [0, 0, 1]], "dist_coeffs": [0, 0, 0, 0, 0]}


@pytest.mark.parametrize(
    "content, key, message",
    [
        (None, "", "cannot read calibration file"),
        (b"\xff\xfe\x00binary", "", "not a text file"),
        ("camera_matrix: [1, 2\n", "", "not valid YAML"),
        ("- just\n- a list\n", "", "top level must be a mapping"),
        ({**GOOD_INTRINSICS, "kind": "something-else"}, "kind", "must be 'palanquin-camera-intrinsics'"),
        ({**GOOD_INTRINSICS, "version": 2}, "version", "unsupported version 2"),
        ({k: v for k, v in GOOD_INTRINSICS.items() if k != "dist_coeffs"}, "dist_coeffs", "missing"),
        ({**GOOD_INTRINSICS, "camera_matrix": [[900, 0, 640], [0, 900, 360]]}, "camera_matrix", "3x3"),
        ({**GOOD_INTRINSICS, "camera_matrix": [[0, 0, 640], [0, 900, 360], [0, 0, 1]]}, "camera_matrix",
         "fx, fy > 0"),
        ({**GOOD_INTRINSICS, "dist_coeffs": [0.1, 0.2, 0.3]}, "dist_coeffs", "0, 4, 5, 8, 12 or 14"),
        ({**GOOD_INTRINSICS, "width_px": "wide"}, "width_px", "must be an integer"),
        ({**GOOD_INTRINSICS, "focal": 3}, "focal", "unknown key"),
    ],
)
def test_unreadable_intrinsics_file_names_file_key_and_problem(tmp_path, content, key, message):
    path = tmp_path / "intrinsics.yaml"
    if isinstance(content, dict):
        path.write_text(json.dumps(content))  # JSON is YAML
    elif isinstance(content, bytes):
        path.write_bytes(content)
    elif isinstance(content, str):
        path.write_text(content)
    with pytest.raises(CalibrationError, match=message) as err:
        read_intrinsics(path)
    assert err.value.file == str(path) and err.value.key == key
    assert isinstance(err.value, ConfigError)  # so the CLI exits with code 2


def test_bad_json_floor_file_and_a_camera_below_the_floor(tmp_path):
    path = tmp_path / "floor.json"
    path.write_text('{"kind": "palanquin-floor-calibration", "version": 1,')
    with pytest.raises(CalibrationError, match="not valid JSON at line 1"):
        read_floor(path)
    data = {"kind": "palanquin-floor-calibration", "version": 1, "width_px": 1280, "height_px": 720,
            "rvec": [np.pi, 0, 0], "tvec": [0, 0, -3.0]}  # looking up from 3 m below the floor
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match="below the floor"):
        read_floor(path)


def test_fewer_than_four_reference_markers_configured_is_an_error(overhead):
    cam, oc = overhead
    with pytest.raises(CalibrationError, match="at least 4 reference markers are needed.*3 configured"):
        floor_from_render(oc, true_intrinsics(cam), REFERENCES[:3])


def test_fewer_than_four_reference_markers_seen_is_an_error_naming_the_missing(overhead):
    cam, _ = overhead
    intr = true_intrinsics(cam)
    only_three = renderer(cam, MILD, REFERENCES[:3])  # the other three are not in the lab
    det = MarkerDetector("DICT_4X4_50", "edges", intr.camera_matrix, intr.dist_coeffs)
    frame = only_three.render(np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=int))
    with pytest.raises(CalibrationError, match=r"only 3 reference markers seen \(\[40, 41, 42\]\).*"
                                               r"not seen: \[43, 44, 45\]") as err:
        calibrate_floor(det.detect(frame), REFERENCES, intr, "lab.yaml")
    assert err.value.file == "lab.yaml" and err.value.key == "camera.reference_markers"


def test_floor_and_intrinsics_of_different_image_sizes_are_refused(overhead):
    cam, oc = overhead
    intr = true_intrinsics(cam)
    floor = floor_from_render(oc, intr)
    other = FloorCalibration(floor.rvec, floor.tvec, 640, 480)
    with pytest.raises(ValueError, match="640x480"):
        Localizer(CameraConfig(), [1], intr, other)
