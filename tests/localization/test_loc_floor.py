"""The floor geometry against independent answers: OpenCV's own projection, exact rigid moves."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from loc_scenes import camera_model, floor_from_render, renderer, true_intrinsics, wrap

from contract.config.camera import CameraConfig
from localization.floor import FloorProjector, fit_squares, square_corners
from localization.service import Localizer

CAM = camera_model("rolled")
PROJ = FloorProjector(CAM.camera_matrix, CAM.dist_coeffs, CAM.rvec, CAM.tvec, 0.45, 0.15)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.3, 3.7), st.floats(0.3, 2.7))
def test_to_plane_inverts_opencv_projection_at_marker_height(x, y):
    px = CAM.project(np.array([[x, y, 0.45]]))
    assert np.allclose(PROJ.to_plane(px), [[x, y]], atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(st.floats(-10, 10), st.floats(-10, 10), st.floats(-np.pi, np.pi), st.floats(0.01, 1.0))
def test_square_fit_recovers_an_exact_rigid_move(x, y, yaw, side):
    a = square_corners(side)
    c, s = np.cos(yaw), np.sin(yaw)
    b = a @ np.array([[c, s], [-s, c]]) + [x, y]
    fit = fit_squares(b[None], a)
    assert np.allclose(fit.xy[0], [x, y], atol=1e-9)
    assert abs(wrap(fit.yaw[0] - yaw)) < 1e-9
    assert fit.residual_m[0] < 1e-9 and fit.quality[0] > 1 - 1e-9


def test_a_shrunken_square_lowers_the_quality():
    a = square_corners(0.15)
    good, bad = fit_squares(np.stack([a, 0.9 * a]), a).quality
    assert good > 0.999 and bad < 0.2  # 11 mm corner residual on a 0.15 m marker


def test_marker_mounting_offset_is_subtracted_from_the_yaw():
    oc = renderer(CAM)
    intr = true_intrinsics(CAM)
    floor = floor_from_render(oc, intr)
    img = oc.render(np.array([[2.0, 1.5]]), np.array([1.0]), np.array([1]))
    plain = Localizer(CameraConfig(), [1], intr, floor).process(img, 0.0, 0)
    turned = Localizer(CameraConfig(marker_yaw_offset_rad=np.pi / 2), [1], intr, floor).process(img, 0.0, 0)
    assert abs(wrap(plain.yaw[0] - 1.0)) < 0.01
    assert abs(wrap(turned.yaw[0] - (1.0 - np.pi / 2))) < 0.01
