"""Poses from rendered frames against the renderer's ground truth (several camera poses over a
4 m x 3 m floor, 1280x720, mild blur and noise, lens distortion, uneven lighting)."""

from __future__ import annotations

import numpy as np
import pytest
from loc_scenes import (
    CAMERA_POSES,
    MARKER_HEIGHT_M,
    camera_model,
    floor_from_render,
    random_robots,
    renderer,
    true_intrinsics,
    visible,
    wrap,
)

from contract.config.camera import CameraConfig
from localization.floor import FloorProjector
from localization.service import Localizer
from sim.camera import Occluder

MARKERS = [1, 2, 3, 4, 5]


@pytest.fixture(scope="module", params=sorted(CAMERA_POSES))
def lab(request):
    cam = camera_model(request.param)
    oc = renderer(cam)
    intr = true_intrinsics(cam)
    floor = floor_from_render(oc, intr)
    return request.param, cam, oc, intr, floor


def test_floor_calibration_recovers_the_camera_pose(lab):
    _name, cam, _oc, _intr, floor = lab
    assert len(floor.reference_ids) == 6
    assert np.linalg.norm(floor.camera_position_m - cam.center_m) < 2e-3
    assert floor.rms_px < 0.2


def test_five_robots_within_5_mm_and_half_a_degree(lab):
    name, cam, oc, intr, floor = lab
    loc = Localizer(CameraConfig(), MARKERS, intr, floor)
    rng = np.random.default_rng(sorted(CAMERA_POSES).index(name))
    checked = 0
    for k in range(3):
        xy, yaw = random_robots(rng, 5)
        frame = loc.process(oc.render(xy, yaw, np.array(MARKERS)), 0.1 * k, k)
        assert frame.k == k and frame.capture_time_s == pytest.approx(0.1 * k)
        for i in range(5):
            if not visible(cam, xy[i], yaw[i]):
                continue
            checked += 1
            assert frame.seen[i], f"{name}: robot {i} at {xy[i]} is in view but not seen"
            assert np.linalg.norm(frame.positions[i] - xy[i]) < 5e-3
            assert abs(np.rad2deg(wrap(frame.yaw[i] - yaw[i]))) < 0.5
            assert 0.5 < frame.quality[i] <= 1.0
    assert checked >= 14  # the cameras see (nearly) the whole floor: the test is not vacuous


def test_parallax_a_floor_homography_misplaces_raised_markers_by_h_over_H(lab):
    """The same detections mapped on the floor plane (h = 0) instead of the marker plane land
    where the camera ray meets the floor: farther out by h / (H - h) of the offset from the
    camera's foot point (similar triangles) -- decimetres, so the height must be right."""
    _name, cam, oc, intr, floor = lab
    xy = np.array([[0.8, 0.7], [3.2, 2.3]])
    img = oc.render(xy, np.zeros(2), np.array([1, 2]))
    loc = Localizer(CameraConfig(), [1, 2], intr, floor)
    det = loc.detector.detect(img, np.array([1, 2]))
    wrong = FloorProjector(intr.camera_matrix, intr.dist_coeffs, floor.rvec, floor.tvec, 0.0, 0.15)
    got = wrong.poses(det.corners[np.argsort(det.ids)]).xy
    c = cam.center_m
    expected = c[:2] + (xy - c[:2]) * c[2] / (c[2] - MARKER_HEIGHT_M)
    assert np.allclose(got, expected, atol=5e-3)
    assert np.all(np.linalg.norm(got - xy, axis=1) > 0.05)


def test_partly_occluded_marker_reports_that_robot_missing(lab):
    _name, cam, oc, intr, floor = lab
    loc = Localizer(CameraConfig(), [1, 2], intr, floor)
    xy = np.array([[1.2, 1.0], [2.8, 2.0]])
    yaw = np.array([0.3, -1.0])
    # A sheet 0.1 m above robot 1's marker covering about a third of it.
    cover = Occluder(1.2 - 0.05, 1.0, MARKER_HEIGHT_M + 0.1, (0.07, 0.3))
    assert loc.process(oc.render(xy, yaw, np.array([1, 2])), 0.0, 0).seen.all()
    frame = loc.process(oc.render(xy, yaw, np.array([1, 2]), occluders=(cover,)), 0.1, 1)
    assert not frame.seen[0]
    assert frame.seen[1]
    assert np.linalg.norm(frame.positions[1] - xy[1]) < 5e-3


def test_out_of_view_and_cut_by_the_border_are_missing_and_not_stale(lab):
    _name, cam, oc, intr, floor = lab
    loc = Localizer(CameraConfig(), [1, 2], intr, floor)
    xy = np.array([[1.5, 1.5], [2.5, 1.2]])
    first = loc.process(oc.render(xy, np.zeros(2), np.array([1, 2])), 0.0, 0)
    assert first.seen.all()
    # Robot 1 leaves the field of view; robot 2 half out across the image's left edge.
    far = np.array([[-3.0, 1.5], [0.0, 0.0]])
    far[1] = _floor_point_at_pixel(cam, np.array([0.0, 360.0]), MARKER_HEIGHT_M)  # left edge
    second = loc.process(oc.render(far, np.zeros(2), np.array([1, 2])), 0.1, 1)
    assert not second.seen.any()
    assert np.all(second.positions == 0.0) and np.all(second.quality == 0.0)
    assert np.all(second.velocities == 0.0)


def _floor_point_at_pixel(cam, px: np.ndarray, height_m: float) -> np.ndarray:
    import cv2

    m = cv2.undistortPoints(px.reshape(1, 1, 2).astype(float), cam.camera_matrix, cam.dist_coeffs).reshape(2)
    d = cam.rotation.T @ np.array([m[0], m[1], 1.0])
    c = cam.center_m
    lam = (height_m - c[2]) / d[2]
    return (c + lam * d)[:2]
