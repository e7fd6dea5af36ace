"""The commands, in-process: calibrate intrinsics and floor from rendered images, then localize
a folder of rendered frames offline into JSON lines; bad input exits with code 2."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from loc_scenes import (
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

from contract.config.loader import builtin_dir
from localization.calibration import write_floor, write_intrinsics
from localization.sources import CAPTURE_TIMES_FILE
from palanquin.cli import main

FLEETS = builtin_dir("fleets")


def _write_fleet(path: Path, references=REFERENCES, **camera) -> Path:
    data = yaml.safe_load((FLEETS / "five_plate.yaml").read_text())
    data["camera"] = {
        "reference_markers": {"size_m": 0.2, "markers": [
            {"id": r.id, "position": r.position_m.tolist(), "yaw_deg": float(np.rad2deg(r.yaw_rad))}
            for r in references]},
        **camera,
    }
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A lab folder: board images, an empty-floor image, 4 frames of 5 robots and their truth."""
    root = tmp_path_factory.mktemp("lab")
    cam = camera_model("overhead")
    oc = renderer(cam)
    for d in ("board", "empty", "frames"):
        (root / d).mkdir()
    for i, img in enumerate(board_views(cam, n=10, seed=4)):
        cv2.imwrite(str(root / "board" / f"view_{i:02d}.png"), img)
    cv2.imwrite(str(root / "empty" / "floor.png"), oc.render(np.zeros((0, 2)), np.zeros(0), np.zeros(0, int)))
    rng = np.random.default_rng(21)
    truth = []
    for k in range(4):
        xy, yaw = random_robots(rng, 5)
        cv2.imwrite(str(root / "frames" / f"f{k:04d}.png"), oc.render(xy, yaw, np.arange(1, 6)))
        truth.append((xy, yaw))
    write_intrinsics(root / "true_intrinsics.yaml", true_intrinsics(cam))
    (root / "frames" / CAPTURE_TIMES_FILE).write_text("".join(f"{100.0 + 0.2 * k}\n" for k in range(4)))
    return root, cam, truth


def test_calibrate_then_localize_offline_writes_one_accurate_line_per_frame(lab, capsys):
    root, cam, truth = lab
    calib = root / "calib"
    fleet = _write_fleet(root / "fleet.yaml", intrinsics_file="calib/intrinsics.yaml",
                         floor_file="calib/floor.yaml")
    assert main(["calibrate", "intrinsics", "--images", str(root / "board"), "--board", "9x6",
                 "--square-m", str(SPEC.square_m), "--marker-m", str(SPEC.marker_m),
                 "--out", str(calib / "intrinsics.yaml")]) == 0
    assert main(["calibrate", "floor", "--config", str(fleet), "--source", f"images:{root / 'empty'}"]) == 0
    assert "floor from 6 reference markers in 1 frames" in capsys.readouterr().out
    out = root / "poses.jsonl"
    assert main(["localize", "--config", str(fleet), "--source", f"images:{root / 'frames'}",
                 "--out", str(out)]) == 0
    assert "localize: 4 frames" in capsys.readouterr().out
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert [line["k"] for line in lines] == [0, 1, 2, 3]
    assert [line["capture_time_s"] for line in lines] == pytest.approx([100.0, 100.2, 100.4, 100.6])
    for line, (xy, yaw) in zip(lines, truth, strict=True):
        assert [p["id"] for p in line["poses"]] == ["r1", "r2", "r3", "r4", "r5"]
        for i, p in enumerate(line["poses"]):
            if not visible(cam, xy[i], yaw[i]):
                continue
            assert p["seen"] and p["quality"] > 0.5
            assert np.hypot(p["x_m"] - xy[i, 0], p["y_m"] - xy[i, 1]) < 5e-3
            assert abs(np.rad2deg(wrap(p["yaw_rad"] - yaw[i]))) < 0.5


def test_an_unreadable_calibration_file_exits_2_naming_it(lab, tmp_path, capsys):
    root, _, _ = lab
    bad = tmp_path / "intrinsics.yaml"
    bad.write_text("camera_matrix: [[1, 0\n")
    fleet = _write_fleet(tmp_path / "fleet.yaml", intrinsics_file=str(bad), floor_file="floor.yaml")
    assert main(["localize", "--config", str(fleet), "--source", f"images:{root / 'frames'}",
                 "--out", str(tmp_path / "p.jsonl")]) == 2
    assert f"palanquin: {bad}: not valid YAML at line" in capsys.readouterr().err


def test_missing_calibration_settings_exit_2(lab, tmp_path, capsys):
    root, _, _ = lab
    fleet = _write_fleet(tmp_path / "fleet.yaml")
    assert main(["localize", "--config", str(fleet), "--source", f"images:{root / 'frames'}"]) == 2
    assert "camera.intrinsics_file: not set" in capsys.readouterr().err


def test_a_camera_that_cannot_be_opened_exits_2(lab, tmp_path, capsys):
    import os

    root, _, _ = lab
    fleet = _write_fleet(tmp_path / "fleet.yaml", intrinsics_file=str(root / "true_intrinsics.yaml"))
    idx = next(i for i in range(90, 200) if not os.path.exists(f"/dev/video{i}"))
    assert main(["calibrate", "floor", "--config", str(fleet), "--source", f"camera:{idx}",
                 "--out", str(tmp_path / "floor.yaml")]) == 2
    assert f"--source: camera:{idx}: cannot open V4L2 device /dev/video{idx}" in capsys.readouterr().err


def test_floor_calibration_from_three_reference_markers_exits_2(lab, tmp_path, capsys):
    root, _, _ = lab
    fleet = _write_fleet(tmp_path / "fleet.yaml", REFERENCES[:3],
                         intrinsics_file=str(root / "true_intrinsics.yaml"))
    assert main(["calibrate", "floor", "--config", str(fleet), "--source", f"images:{root / 'empty'}",
                 "--out", str(tmp_path / "floor.yaml")]) == 2
    err = capsys.readouterr().err
    assert "camera.reference_markers: at least 4 reference markers are needed" in err
    assert not (tmp_path / "floor.yaml").exists()


def test_calibrate_board_draws_a_detectable_board(tmp_path):
    out = tmp_path / "board.png"
    assert main(["calibrate", "board", "--board", "5x4", "--square-m", "0.05", "--marker-m", "0.035",
                 "--px-per-square", "80", "--out", str(out)]) == 0
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    board = cv2.aruco.CharucoBoard((5, 4), 0.05, 0.035, dictionary)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(img)
    assert ids is not None and len(ids) == 4 * 3  # every inner corner


def test_frames_of_another_size_than_the_calibration_exit_2(lab, tmp_path, capsys):
    root, cam, _ = lab
    write_floor(tmp_path / "floor.yaml", floor_from_render(renderer(cam), true_intrinsics(cam)),
                true_intrinsics(cam), 0.45)
    fleet = _write_fleet(tmp_path / "fleet.yaml", intrinsics_file=str(root / "true_intrinsics.yaml"),
                         floor_file=str(tmp_path / "floor.yaml"))
    small = tmp_path / "small"
    small.mkdir()
    cv2.imwrite(str(small / "a.png"), np.zeros((480, 640), np.uint8))
    assert main(["localize", "--config", str(fleet), "--source", f"images:{small}",
                 "--out", str(tmp_path / "p.jsonl")]) == 2
    err = capsys.readouterr().err
    assert "frame 0: image: expected 1280x720 (the calibration's size), got 640x480" in err


def test_under_systemd_it_says_ready_pings_per_frame_and_says_stopping(lab, tmp_path, monkeypatch):
    import socket

    root, cam, _ = lab
    write_floor(tmp_path / "floor.yaml", floor_from_render(renderer(cam), true_intrinsics(cam)),
                true_intrinsics(cam), 0.45)
    fleet = _write_fleet(tmp_path / "fleet.yaml", intrinsics_file=str(root / "true_intrinsics.yaml"),
                         floor_file=str(tmp_path / "floor.yaml"))
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as manager:
        manager.bind(str(tmp_path / "notify"))
        monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "notify"))
        monkeypatch.setenv("WATCHDOG_USEC", "4000")  # pings may go every 1 ms: a frame takes longer
        monkeypatch.delenv("WATCHDOG_PID", raising=False)
        assert main(["localize", "--config", str(fleet), "--source", f"images:{root / 'frames'}",
                     "--out", str(tmp_path / "p.jsonl")]) == 0
        manager.setblocking(False)
        said = []
        while True:
            try:
                said.append(manager.recv(4096).decode())
            except BlockingIOError:
                break
    assert said[0].startswith("READY=1")
    assert any(m.startswith("WATCHDOG=1") for m in said[1:-1])
    assert said[-1].startswith("STOPPING=1")
