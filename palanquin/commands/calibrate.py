"""``palanquin calibrate``: the camera's intrinsics and its pose over the floor.

    palanquin calibrate intrinsics --images DIR --board 7x5 --square-m 0.04 --marker-m 0.03 \\
        --out calib/intrinsics.yaml
    palanquin calibrate floor --config FLEET.yaml --source images:DIR --out calib/floor.yaml
    palanquin calibrate board --board 7x5 --square-m 0.04 --marker-m 0.03 --out board.png

``intrinsics`` detects a ChArUco board in every image (15-30 views, tilted, covering the
whole image) and writes camera matrix and distortion. ``floor`` detects the fleet's reference
markers (``camera.reference_markers``; at least four, spread over the floor) in up to
``--frames`` frames, averages their corners, solves the camera pose and writes it with the
homography at the robots' marker height. ``board`` draws a board to print.
"""

from __future__ import annotations

import argparse
import itertools
import re
from pathlib import Path

from contract.config.loader import ConfigError
from palanquin.commands._common import Number, existing_dir, existing_file, output_path

SIDE_M = Number(gt=0.0, le=1.0)  # a printed square or marker [m]
IMAGE_SIDE_MAX_PX = 20_000  # a printed board image


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("calibrate", help="camera calibration: intrinsics (ChArUco) and floor pose")
    sub = p.add_subparsers(dest="what", metavar="WHAT", required=True)

    i = sub.add_parser("intrinsics", help="camera matrix and distortion from ChArUco board images")
    i.add_argument("--images", required=True, type=existing_dir, help="folder of board images")
    _board_args(i)
    i.add_argument("--out", required=True, type=output_path, help="intrinsics file to write (.yaml or .json)")
    i.set_defaults(func=intrinsics_main)

    f = sub.add_parser("floor", help="camera pose over the floor from reference markers")
    f.add_argument("--config", required=True, type=existing_file,
                   help="fleet file (camera.reference_markers)")
    f.add_argument("--source", required=True, help="camera:IDX | video:PATH | images:DIR")
    f.add_argument("--intrinsics", help="intrinsics file (default: camera.intrinsics_file)")
    f.add_argument("--frames", type=Number(ge=1, le=10_000, integer=True), default=10,
                   help="frames to average (default 10)")
    f.add_argument("--out", type=output_path, help="floor file to write (default: camera.floor_file)")
    f.set_defaults(func=floor_main)

    b = sub.add_parser("board", help="draw a ChArUco board image to print")
    _board_args(b)
    b.add_argument("--px-per-square", type=Number(ge=10, le=2000, integer=True), default=200)
    b.add_argument("--out", required=True, type=output_path, help="image file to write (.png)")
    b.set_defaults(func=board_main)


def _board_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--board", required=True, help="squares as XxY, e.g. 7x5")
    p.add_argument("--square-m", required=True, type=SIDE_M, help="square side [m]")
    p.add_argument("--marker-m", required=True, type=SIDE_M, help="marker side [m]")
    p.add_argument("--dictionary", default="DICT_4X4_50", help="ArUco dictionary (default DICT_4X4_50)")
    p.add_argument("--legacy", action="store_true", help="board printed by OpenCV < 4.6")


def _spec(args: argparse.Namespace):
    from contract.config.camera import DICTIONARIES
    from localization.calibration import CharucoSpec

    m = re.fullmatch(r"(\d{1,3})x(\d{1,3})", args.board)
    if not m or not (2 <= int(m[1]) <= 100 and 2 <= int(m[2]) <= 100):
        raise ConfigError("command line", "--board", f"must be XxY squares, 2-100 each, e.g. 7x5, "
                          f"got {args.board[:40]!r}")
    if args.dictionary not in DICTIONARIES:
        raise ConfigError("command line", "--dictionary", f"unknown ArUco dictionary {args.dictionary!r}")
    spec = CharucoSpec(int(m[1]), int(m[2]), args.square_m, args.marker_m, args.dictionary, args.legacy)
    try:
        spec.board()
    except ValueError as exc:
        raise ConfigError("command line", "--board", str(exc)) from None
    return spec


def intrinsics_main(args: argparse.Namespace) -> int:
    from localization.calibration import calibrate_intrinsics, write_intrinsics
    from localization.sources import ImageFolderSource

    spec = _spec(args)
    source = ImageFolderSource(str(args.images))
    intr, views = calibrate_intrinsics((f.image for f in source), spec)
    write_intrinsics(args.out, intr)
    k = intr.camera_matrix
    print(f"intrinsics from {views} of {len(source.paths)} images: fx {k[0, 0]:.1f} fy {k[1, 1]:.1f} "
          f"cx {k[0, 2]:.1f} cy {k[1, 2]:.1f} px, rms {intr.rms_px:.3f} px -> {args.out}")
    return 0


def floor_main(args: argparse.Namespace) -> int:
    from contract.config.fleet import load_fleet
    from localization.calibration import calibrate_floor, read_intrinsics, write_floor
    from localization.detector import MarkerDetector
    from localization.sources import open_source

    fleet = load_fleet(args.config)
    cam = fleet.camera
    ipath = args.intrinsics or cam.intrinsics_file
    if ipath is None:
        raise ConfigError(fleet.source, "camera.intrinsics_file", "not set (pass --intrinsics)")
    out = args.out or (Path(cam.floor_file) if cam.floor_file else None)
    if out is None:
        raise ConfigError(fleet.source, "camera.floor_file", "not set (pass --out)")
    intr = read_intrinsics(ipath)
    detector = MarkerDetector(cam.dictionary, cam.corner_refinement, intr.camera_matrix, intr.dist_coeffs)
    with open_source(args.source, cam.width_px, cam.height_px, cam.fps_hz) as source:
        detections = []
        for frame in itertools.islice(source, args.frames):
            h, w = frame.image.shape[:2]
            if (w, h) != (intr.width_px, intr.height_px):
                raise ConfigError("--source", args.source, f"frames are {w}x{h}, the intrinsics are for "
                                  f"{intr.width_px}x{intr.height_px}")
            detections.append(detector.detect(frame.image))
    if not detections:
        raise ConfigError("--source", args.source, "delivered no frames")
    floor = calibrate_floor(detections, cam.reference_markers, intr, fleet.source)
    write_floor(out, floor, intr, cam.marker_height_m)
    x, y, z = floor.camera_position_m
    print(f"floor from {len(floor.reference_ids)} reference markers in {len(detections)} frames: camera at "
          f"({x:.3f}, {y:.3f}, {z:.3f}) m, rms {floor.rms_px:.3f} px -> {out}")
    return 0


def board_main(args: argparse.Namespace) -> int:
    import cv2

    spec = _spec(args)
    px = args.px_per_square
    if max(spec.squares_x, spec.squares_y) * px > IMAGE_SIDE_MAX_PX:
        raise ConfigError("command line", "--px-per-square", f"the image would be wider than "
                          f"{IMAGE_SIDE_MAX_PX} px ({max(spec.squares_x, spec.squares_y)} squares x {px} px)")
    img = spec.board().generateImage((spec.squares_x * px, spec.squares_y * px), marginSize=px // 2)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(args.out), img):
        raise ConfigError("command line", "--out", f"cannot write image {args.out}")
    print(f"board {spec.squares_x}x{spec.squares_y} -> {args.out}")
    return 0
