"""The fleet file's camera section."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from contract.config.camera import CameraConfig
from contract.config.fleet import load_fleet
from contract.config.loader import ConfigError, builtin_dir

FLEETS = builtin_dir("fleets")


def _fleet_with_camera(tmp_path: Path, camera: dict) -> Path:
    data = yaml.safe_load((FLEETS / "five_plate.yaml").read_text())
    data["camera"] = camera
    path = tmp_path / "sub" / "fleet.yaml"
    path.parent.mkdir(parents=True)
    path.write_text(yaml.safe_dump(data))
    return path


def test_default_fleets_parse_with_the_default_camera():
    for name in ("five_plate.yaml", "four_rectangle.yaml"):
        fleet = load_fleet(FLEETS / name)
        assert fleet.camera == CameraConfig()
        assert [r.marker for r in fleet.robots] == list(range(1, fleet.n + 1))


def test_camera_section_with_files_and_reference_markers(tmp_path):
    path = _fleet_with_camera(tmp_path, {
        "marker_size_m": 0.12, "marker_height_m": 0.5, "dictionary": "DICT_5X5_50",
        "intrinsics_file": "calib/intrinsics.yaml", "floor_file": "/abs/floor.json",
        "reference_markers": {"size_m": 0.25, "markers": [
            {"id": 40, "position": [0.2, 0.3]},
            {"id": 41, "position": [3.8, 0.3], "yaw_deg": 90, "size_m": 0.3},
        ]},
    })
    cam = load_fleet(path).camera
    assert (cam.marker_size_m, cam.marker_height_m, cam.dictionary) == (0.12, 0.5, "DICT_5X5_50")
    assert cam.intrinsics_file == str(path.parent / "calib" / "intrinsics.yaml")  # relative to the file
    assert cam.floor_file == "/abs/floor.json"
    r0, r1 = cam.reference_markers
    assert r0.size_m == 0.25 and r1.size_m == 0.3 and r1.yaw_rad == pytest.approx(np.pi / 2)
    # Corners in ArUco order: top-left, top-right, bottom-right, bottom-left of the printed marker;
    # turned by 90 degrees, the top edge points along +y.
    c = r1.corners_m()
    assert np.allclose(c[1, :2] - c[0, :2], [0.0, 0.3]) and np.allclose(c[:, 2], 0.0)
    assert np.allclose(c.mean(axis=0)[:2], [3.8, 0.3])


@pytest.mark.parametrize("camera, key, message", [
    ({"marker_size": 0.15}, "camera.marker_size", "unknown key"),
    ({"marker_size_m": 0}, "camera.marker_size_m", "must be > 0"),
    ({"dictionary": "DICT_9X9_9"}, "camera.dictionary", "must be one of"),
    ({"corner_refinement": "magic"}, "camera.corner_refinement", "must be one of"),
    ({"min_quality": 1.5}, "camera.min_quality", "must be <= 1"),
    ({"reference_markers": {"markers": [{"id": 1, "position": [0, 0]}, {"id": 1, "position": [1, 0]}]}},
     "camera.reference_markers.markers[1].id", "duplicate reference marker id 1"),
    ({"reference_markers": {"markers": [{"id": 1, "position": [0]}]}},
     "camera.reference_markers.markers[0].position", "must have 2 numbers"),
])
def test_bad_camera_values_name_file_and_key(tmp_path, camera, key, message):
    path = _fleet_with_camera(tmp_path, camera)
    with pytest.raises(ConfigError, match=message) as err:
        load_fleet(path)
    assert err.value.file == str(path) and err.value.key == key


def test_simulated_camera_section(tmp_path):
    path = _fleet_with_camera(tmp_path, {"simulated": {
        "position": [3.5, 3.5, 5.0], "target": [3.5, 3.6, 0.0], "hfov_deg": 80, "noise_sigma": 0,
        "dist_coeffs": [-0.1, 0.02, 0, 0], "width_px": 1280, "height_px": 960}})
    sim = load_fleet(path).camera.simulated
    assert sim.position_m == (3.5, 3.5, 5.0) and sim.target_m == (3.5, 3.6, 0.0)
    assert sim.dist_coeffs == (-0.1, 0.02, 0.0, 0.0) and (sim.width_px, sim.height_px) == (1280, 960)
    with pytest.raises(ConfigError, match="position and target go together") as err:
        load_fleet(_fleet_with_camera(tmp_path / "b", {"simulated": {"position": [1, 2, 3]}}))
    assert err.value.key == "camera.simulated.target"
    with pytest.raises(ConfigError, match="0, 4, 5, 8, 12 or 14 numbers"):
        load_fleet(_fleet_with_camera(tmp_path / "c", {"simulated": {"dist_coeffs": [0.1, 0.2, 0.3]}}))
