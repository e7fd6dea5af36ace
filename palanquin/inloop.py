"""Localization in the loop, in one process: the simulator's truth -> rendered frame -> poses.

:class:`RenderedLocalization` stands where a real camera and ``palanquin localize`` stand in
the lab: it renders the robots at their true positions with :class:`sim.camera.OverheadCamera`
and measures them with :class:`localization.service.Localizer`, so controllers see what the
camera sees (noise, missing robots) rather than the truth. Pure numerical code.

Use it where the simulator's truth frame is made: ``frame = loop.measure(truth_frame)``::

    loop = RenderedLocalization.from_config(fleet, area_m=((0, 0), (7, 7)))  # camera.simulated
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from contract.config.camera import ReferenceMarker
from contract.config.fleet import FleetConfig
from contract.messages import PoseFrame
from localization.calibration import Intrinsics, calibrate_floor
from localization.detector import MarkerDetector
from localization.service import Localizer
from sim.camera import CameraModel, OverheadCamera, RenderSettings, look_at


class RenderedLocalization:
    """Measures pose frames through a rendered camera.

    The floor calibration is done here, once, from a rendered frame of the reference markers
    (as ``palanquin calibrate floor`` does in the lab); the intrinsics are the camera's own
    (as a ChArUco calibration would give them).

    Parameters
    ----------
    fleet : FleetConfig
        Marker ids (robots), marker size and height (camera section), robot diameter.
    camera : CameraModel
    references : sequence of ReferenceMarker, at least 4
    settings : RenderSettings
    velocities : {"camera", "truth"}
        "camera": the Localizer's finite differences; "truth": pass the truth frame's velocities
        through (as odometry would give them).
    """

    def __init__(self, fleet: FleetConfig, camera: CameraModel, references: tuple[ReferenceMarker, ...],
                 settings: RenderSettings | None = None, velocities: str = "camera") -> None:
        if velocities not in ("camera", "truth"):
            raise ValueError(f"velocities: must be 'camera' or 'truth', got {velocities!r}")
        cam_cfg = replace(fleet.camera, reference_markers=tuple(references))
        self.velocities = velocities
        self.marker_ids = np.array([r.marker for r in fleet.robots])
        refs = tuple((r.id, *r.position_m, r.yaw_rad, r.size_m, r.z_m) for r in references)
        self.renderer = OverheadCamera(camera, cam_cfg.dictionary, cam_cfg.marker_size_m,
                                       cam_cfg.marker_height_m, fleet.robot.diameter_m, refs, settings)
        intr = Intrinsics(camera.camera_matrix, camera.dist_coeffs, camera.width_px, camera.height_px)
        det = MarkerDetector(cam_cfg.dictionary, cam_cfg.corner_refinement, intr.camera_matrix,
                             intr.dist_coeffs)
        empty = self.renderer.render(np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=int))
        self.floor = calibrate_floor(det.detect(empty), references, intr, fleet.source)
        self.localizer = Localizer(cam_cfg, self.marker_ids, intr, self.floor)
        self.frames = 0
        self.missing = 0  # robot-frames reported not seen

    @classmethod
    def from_config(cls, fleet: FleetConfig, area_m: tuple[tuple[float, float], tuple[float, float]],
                    margin_m: float = 0.3, velocities: str = "camera") -> RenderedLocalization:
        """The camera of the fleet's ``camera.simulated`` section over ``area_m`` = ((x0, y0),
        (x1, y1)) [m], the arena the robots move in.

        Without a configured position and target the camera looks straight down on the area's
        centre from just high enough that the area plus ``margin_m`` fills the image at the
        markers' height. The fleet's reference markers are used if it lists at least four;
        otherwise four are placed just inside the area's corners.
        """
        sc = fleet.camera.simulated
        w, h = sc.width_px, sc.height_px
        f_px = 0.5 * w / np.tan(0.5 * np.deg2rad(sc.hfov_deg))
        (x0, y0), (x1, y1) = area_m
        if sc.position_m is None or sc.target_m is None:
            # Pinhole: at distance d a pixel covers d / f metres; fit the area in both directions.
            span = max((x1 - x0 + 2 * margin_m) / w, (y1 - y0 + 2 * margin_m) / h)  # [m/px]
            centre = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)])
            position = np.array([*centre, fleet.camera.marker_height_m + span * f_px])
            target = np.array([*centre, 0.0])
        else:
            position, target = np.array(sc.position_m), np.array(sc.target_m)
        rvec, tvec = look_at(position, target, np.deg2rad(sc.roll_deg))
        k = np.array([[f_px, 0, 0.5 * (w - 1)], [0, f_px, 0.5 * (h - 1)], [0, 0, 1.0]])
        cam = CameraModel(w, h, k, np.array(sc.dist_coeffs), rvec, tvec)
        refs = fleet.camera.reference_markers
        if len(refs) < 4:
            used = {int(r.marker) for r in fleet.robots}
            ids = [i for i in range(40, 250) if i not in used][:4]
            size = 0.2
            inset = 0.5 * size + 0.05
            corners = [(x0 + inset, y0 + inset), (x1 - inset, y0 + inset), (x1 - inset, y1 - inset),
                       (x0 + inset, y1 - inset)]
            refs = tuple(ReferenceMarker(i, np.array(p), 0.0, size)
                         for i, p in zip(ids, corners, strict=True))
        settings = RenderSettings(supersample=sc.supersample, gain=sc.gain, gradient=sc.gradient,
                                  vignette=sc.vignette, blur_sigma_px=sc.blur_sigma_px,
                                  noise_sigma=sc.noise_sigma, seed=sc.seed)
        return cls(fleet, cam, refs, settings, velocities)

    @classmethod
    def overhead(cls, fleet: FleetConfig, area_m: tuple[tuple[float, float], tuple[float, float]],
                 width_px: int = 1600, height_px: int = 1600,
                 velocities: str = "camera") -> RenderedLocalization:
        """:meth:`from_config` with the default simulated camera at this resolution."""
        sim = replace(fleet.camera.simulated, width_px=width_px, height_px=height_px, position_m=None,
                      target_m=None)
        return cls.from_config(replace(fleet, camera=replace(fleet.camera, simulated=sim)), area_m,
                               velocities=velocities)

    def measure(self, truth: PoseFrame) -> PoseFrame:
        """The camera's pose frame of the scene ``truth`` describes (same k and capture time)."""
        image = self.renderer.render(truth.positions, truth.yaw, self.marker_ids)
        frame = self.localizer.process(image, truth.capture_time_s, truth.k)
        self.frames += 1
        self.missing += int(np.count_nonzero(~frame.seen))
        if self.velocities == "truth":
            frame = replace(frame, velocities=np.where(frame.seen[:, None], truth.velocities, 0.0))
        return frame

    def deliver(self, msg: object) -> object:
        """A message hook: pose frames are measured, everything else passes unchanged."""
        return self.measure(msg) if isinstance(msg, PoseFrame) else msg
