"""A rendered overhead camera: the robots' ArUco markers as a real camera would see them.

Pure numerical code (no files, no clocks). The camera is a pinhole with OpenCV's lens
distortion model; the scene is a floor, reference markers lying on it, each robot as a
grey disc at its marker height with its marker on top, and optional occluders above.

Every flat object is a textured rectangle (or disc) in 3-D, a *patch*. A patch is drawn by
ray casting, which is exact under lens distortion: its 3-D outline is projected through the
full camera model (``cv2.projectPoints``) to find the pixels it can cover; for each of those
pixels, at ``supersample`` x ``supersample`` sub-pixel positions, the ray through the
undistorted sub-pixel
    X_w(λ) = C + λ R^T (x', y', 1)^T,   C = -R^T t                                      (C1)
meets the patch plane n . (X_w - o) = 0 at
    λ = n . (o - C) / n . (R^T (x', y', 1)^T)                                            (C2)
whose in-plane coordinates (a, b) look up the generated marker image (bilinear). The
sub-pixel values and coverage are box-averaged to pixels and blended over the image (C3).
Then lighting (gain, gradient, vignetting), Gaussian blur (optics) and seeded Gaussian noise
(sensor; a random window of a noise field drawn once) are applied, and the result is
quantised to uint8.

Conventions: OpenCV pixel centres are at integer coordinates; the floor frame is x right,
y up (seen from above), z up; a marker's corner 0 -> 1 edge points along the robot's yaw.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from contract.messages import CameraImage, ImageEncoding

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 40, 1e-7)
_NOISE_PAD = 128  # the noise bank is this much larger than the image in each direction


# -- the camera -------------------------------------------------------------------------------
@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera with lens distortion at a pose over the floor.

    camera_matrix (3, 3), dist_coeffs (n,) in OpenCV's order (k1, k2, p1, p2, k3, ...),
    rvec (3,), tvec (3,): the pose ``X_c = R(rvec) X_w + tvec`` [m]; width_px x height_px.
    """

    width_px: int
    height_px: int
    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    rvec: np.ndarray
    tvec: np.ndarray

    def __post_init__(self) -> None:
        k = np.asarray(self.camera_matrix, dtype=np.float64)
        if k.shape != (3, 3):
            raise ValueError(f"camera_matrix: expected shape (3, 3), got {k.shape}")
        for name in ("rvec", "tvec"):
            v = np.asarray(getattr(self, name), dtype=np.float64).reshape(-1)
            if v.shape != (3,):
                raise ValueError(f"{name}: expected shape (3,), got {v.shape}")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "camera_matrix", k)
        object.__setattr__(self, "dist_coeffs", np.asarray(self.dist_coeffs, dtype=np.float64).reshape(-1))

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) R, world -> camera."""
        return cv2.Rodrigues(self.rvec.reshape(3, 1))[0]

    @property
    def center_m(self) -> np.ndarray:
        """(3,) camera centre C = -R^T t in the world frame [m]."""
        return -self.rotation.T @ self.tvec

    def project(self, points_m: np.ndarray) -> np.ndarray:
        """World points (M, 3) -> distorted pixels (M, 2)."""
        pts = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        px, _ = cv2.projectPoints(pts, self.rvec, self.tvec, self.camera_matrix, self.dist_coeffs)
        return px.reshape(-1, 2)


def intrinsics_for_fov(width_px: int, height_px: int, hfov_deg: float) -> np.ndarray:
    """(3, 3) camera matrix with square pixels, centred principal point and this horizontal FOV."""
    f = 0.5 * width_px / np.tan(0.5 * np.deg2rad(hfov_deg))
    return np.array([[f, 0.0, 0.5 * (width_px - 1)], [0.0, f, 0.5 * (height_px - 1)], [0.0, 0.0, 1.0]])


def look_at(position_m: np.ndarray, target_m: np.ndarray,
            roll_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(rvec, tvec) of a camera at ``position_m`` looking at ``target_m``.

    With roll 0 the image's top edge faces the floor's +y (image right = floor +x for a camera
    looking straight down); ``roll_rad`` turns the image about the optical axis.
    """
    p = np.asarray(position_m, dtype=np.float64).reshape(3)
    z = np.asarray(target_m, dtype=np.float64).reshape(3) - p
    z /= np.linalg.norm(z)
    up = np.array([-np.sin(roll_rad), np.cos(roll_rad), 0.0])
    y = -(up - (up @ z) * z)
    if np.linalg.norm(y) < 1e-9:
        raise ValueError("look_at: the optical axis is parallel to the floor's y axis")
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    r = np.vstack([x, y, z])
    rvec, _ = cv2.Rodrigues(r)
    return rvec.reshape(3), -r @ p


# -- the scene ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Patch:
    """A flat textured rectangle (or disc) in 3-D.

    center_m (3,); u_axis, v_axis (3,) orthonormal: the texture's column and row directions;
    size_m (width along u, height along v) [m]; texture (h, w) uint8 covering the whole patch;
    disc: draw only the inscribed ellipse.
    """

    center_m: np.ndarray
    u_axis: np.ndarray
    v_axis: np.ndarray
    size_m: tuple[float, float]
    texture: np.ndarray
    disc: bool = False


def horizontal_patch(x_m: float, y_m: float, z_m: float, yaw_rad: float, size_m: tuple[float, float],
                     texture: np.ndarray, disc: bool = False) -> Patch:
    """A patch lying flat at height z, its texture's top edge along direction ``yaw_rad``."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return Patch(np.array([x_m, y_m, z_m]), np.array([c, s, 0.0]), np.array([s, -c, 0.0]),
                 size_m, np.ascontiguousarray(texture, dtype=np.uint8), disc)


def marker_texture(dictionary: cv2.aruco.Dictionary, marker_id: int, px_per_bit: int = 16,
                   quiet_bits: int = 1) -> np.ndarray:
    """The marker's image with a white quiet zone of ``quiet_bits`` cells around its black border."""
    bits = dictionary.markerSize + 2
    img = cv2.aruco.generateImageMarker(dictionary, int(marker_id), bits * px_per_bit, borderBits=1)
    pad = quiet_bits * px_per_bit
    return cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)


def marker_patch(dictionary: cv2.aruco.Dictionary, marker_id: int, x_m: float, y_m: float, z_m: float,
                 yaw_rad: float, size_m: float, quiet_bits: int = 1) -> Patch:
    """Patch of an ArUco marker whose black square has side ``size_m``, centred at (x, y, z)."""
    bits = dictionary.markerSize + 2
    tex = marker_texture(dictionary, marker_id, quiet_bits=quiet_bits)
    side = size_m * (bits + 2 * quiet_bits) / bits
    return horizontal_patch(x_m, y_m, z_m, yaw_rad, (side, side), tex)


@dataclass(frozen=True)
class Occluder:
    """An opaque horizontal rectangle above the floor (a hand, a cable, the plate's edge)."""

    x_m: float
    y_m: float
    z_m: float
    size_m: tuple[float, float]
    yaw_rad: float = 0.0
    gray: int = 90


@dataclass(frozen=True)
class RenderSettings:
    """Image formation: supersampling, lighting, blur and noise.

    floor_gray: floor brightness 0-255; gain: overall illumination factor; gradient (2,):
    relative brightness change from the image centre to its right and bottom edges;
    vignette: relative darkening at the image corners; blur_sigma_px: Gaussian optics blur;
    noise_sigma: Gaussian sensor noise [grey levels]; seed: noise generator seed.
    """

    supersample: int = 4
    floor_gray: float = 150.0
    gain: float = 1.0
    gradient: tuple[float, float] = (0.0, 0.0)
    vignette: float = 0.0
    blur_sigma_px: float = 0.0
    noise_sigma: float = 0.0
    seed: int = 0
    robot_gray: float = 60.0  # the robots' top discs
    background_patches: tuple[Patch, ...] = field(default_factory=tuple)


class OverheadCamera:
    """Renders overhead frames of robots carrying ArUco markers.

    Constant work is done here: the static layer (floor and reference markers), the lighting
    map and the robots' marker and disc textures. :meth:`render` then draws the robots.

    Parameters
    ----------
    camera : CameraModel
    dictionary : str
        ArUco dictionary name, e.g. ``"DICT_4X4_50"``.
    marker_size_m : float
        Side of each robot's black square [m].
    marker_height_m : float
        Height of the robots' markers [m].
    robot_diameter_m : float
        Diameter of the grey disc drawn under each marker [m] (0: none).
    references : sequence of (id, x_m, y_m, yaw_rad, size_m, z_m)
        Reference markers fixed in the lab (floor calibration).
    settings : RenderSettings
    """

    def __init__(self, camera: CameraModel, dictionary: str = "DICT_4X4_50", marker_size_m: float = 0.15,
                 marker_height_m: float = 0.45, robot_diameter_m: float = 0.37,
                 references: tuple = (), settings: RenderSettings | None = None) -> None:
        self.camera = camera
        self.settings = settings or RenderSettings()
        if self.settings.supersample < 1:
            raise ValueError(f"supersample: must be >= 1, got {self.settings.supersample}")
        self.dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
        self.marker_size_m = float(marker_size_m)
        self.marker_height_m = float(marker_height_m)
        self.robot_diameter_m = float(robot_diameter_m)
        self._r = camera.rotation
        self._c = camera.center_m
        self._textures: dict[int, np.ndarray] = {}
        self._disc_tex = np.full((4, 4), int(self.settings.robot_gray), np.uint8)
        self._rng = np.random.default_rng(self.settings.seed)
        bank = (camera.height_px + _NOISE_PAD, camera.width_px + _NOISE_PAD)
        self._noise = (self._rng.standard_normal(bank, dtype=np.float32)
                       if self.settings.noise_sigma > 0 else None)
        h, w = camera.height_px, camera.width_px
        # Largest normalised radius seen by the sensor: points beyond it are outside the image
        # (and the distortion polynomial can fold them back in, so they are not projected).
        border = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1], [0.5 * w, 0], [0, 0.5 * h],
                           [w - 1, 0.5 * h], [0.5 * w, h - 1]], dtype=np.float64)
        norm = cv2.undistortPoints(border.reshape(-1, 1, 2), camera.camera_matrix, camera.dist_coeffs,
                                   criteria=_UNDISTORT_CRITERIA).reshape(-1, 2)
        self._r_max = 1.3 * float(np.max(np.linalg.norm(norm, axis=1)))
        # Undistortion of every pixel centre (with a one-pixel border), stored as the correction
        # delta = m(u, v) - K^-1 (u, v, 1) to the pinhole part. Sub-pixel rays are the exact
        # pinhole part plus delta interpolated by cv2.remap; delta is smooth and small, so the
        # interpolation (1/32 px steps) costs < 0.002 px, instead of undistorting every sub-pixel.
        grid = np.stack(np.meshgrid(np.arange(-1.0, w + 1.0), np.arange(-1.0, h + 1.0)), axis=-1)
        norm = cv2.undistortPoints(grid.reshape(-1, 1, 2), camera.camera_matrix, camera.dist_coeffs,
                                   criteria=_UNDISTORT_CRITERIA).reshape(h + 2, w + 2, 2)
        self._k_inv = np.linalg.inv(camera.camera_matrix)
        self._delta = (norm - self._pinhole(grid[..., 0], grid[..., 1])).astype(np.float32)
        # Lighting map: gain x (1 + gradient . offset) x (1 - vignette r^2).
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
        ox, oy = (xx - 0.5 * (w - 1)) / (0.5 * w), (yy - 0.5 * (h - 1)) / (0.5 * h)
        s = self.settings
        uniform = s.gain == 1.0 and s.gradient == (0.0, 0.0) and s.vignette == 0.0
        self._light = None if uniform else (s.gain * (1.0 + s.gradient[0] * ox + s.gradient[1] * oy)
                                            * (1.0 - s.vignette * 0.5 * (ox**2 + oy**2))).astype(np.float32)
        static = np.full((h, w), s.floor_gray, np.float32)
        patches = list(s.background_patches)
        for ref in references:
            rid, x, y, yaw, size, z = ref
            patches.append(marker_patch(self.dictionary, rid, x, y, z, yaw, size))
        for p in patches:
            self._draw(static, p)
        self._static = static

    # -- public -------------------------------------------------------------------------------
    def render(self, positions_m: np.ndarray, yaw_rad: np.ndarray, marker_ids: np.ndarray,
               occluders: tuple[Occluder, ...] = (), heights_m: np.ndarray | None = None) -> np.ndarray:
        """One grayscale frame (H, W) uint8 of robots at positions (N, 2) [m] and yaw (N,) [rad]
        carrying markers ``marker_ids`` (N,) at ``heights_m`` (N,) (default: marker_height_m)."""
        positions_m = np.asarray(positions_m, dtype=np.float64)
        n = len(positions_m)
        if positions_m.shape != (n, 2):
            raise ValueError(f"positions_m: expected shape (N, 2), got {positions_m.shape}")
        yaw_rad = np.asarray(yaw_rad, dtype=np.float64).reshape(-1)
        marker_ids = np.asarray(marker_ids).reshape(-1)
        if yaw_rad.shape != (n,) or marker_ids.shape != (n,):
            raise ValueError(f"yaw_rad, marker_ids: expected shape ({n},), got {yaw_rad.shape}, "
                             f"{marker_ids.shape}")
        heights = (np.full(n, self.marker_height_m) if heights_m is None
                   else np.asarray(heights_m, dtype=np.float64).reshape(-1))
        if heights.shape != (n,):
            raise ValueError(f"heights_m: expected shape ({n},), got {heights.shape}")
        img = self._static.copy()
        for i in range(n):
            x, y = positions_m[i]
            if self.robot_diameter_m > 0:
                d = self.robot_diameter_m
                disc = horizontal_patch(x, y, heights[i], yaw_rad[i], (d, d), self._disc_tex, disc=True)
                self._draw(img, disc, supersample=2)
            mid = int(marker_ids[i])
            if mid not in self._textures:
                self._textures[mid] = marker_texture(self.dictionary, mid)
            bits = self.dictionary.markerSize + 2
            side = self.marker_size_m * (bits + 2) / bits
            self._draw(img, horizontal_patch(x, y, heights[i], yaw_rad[i], (side, side), self._textures[mid]))
        for o in occluders:
            tex = np.full((4, 4), o.gray, np.uint8)
            self._draw(img, horizontal_patch(o.x_m, o.y_m, o.z_m, o.yaw_rad, o.size_m, tex), supersample=2)
        return self._finish(img)

    def render_patches(self, patches: tuple[Patch, ...] | list[Patch]) -> np.ndarray:
        """A frame of the static layer with arbitrary patches drawn over it (e.g. a ChArUco board)."""
        img = self._static.copy()
        for p in patches:
            self._draw(img, p)
        return self._finish(img)

    # -- drawing ------------------------------------------------------------------------------
    def _finish(self, img: np.ndarray) -> np.ndarray:
        s = self.settings
        out = img if self._light is None else img * self._light
        if s.blur_sigma_px > 0:
            out = cv2.GaussianBlur(out, (0, 0), s.blur_sigma_px)
        if s.noise_sigma > 0:
            # A window of the noise bank at a seeded random offset, with a random sign: 2 x 128^2
            # different fields, drawn in microseconds instead of generating 1e6 normals per frame.
            h, w = out.shape
            dy, dx = self._rng.integers(0, _NOISE_PAD, 2)
            sign = float(s.noise_sigma) * (1.0 if self._rng.random() < 0.5 else -1.0)
            out = cv2.scaleAdd(self._noise[dy:dy + h, dx:dx + w], sign, out)
        # Quantise: clip below at 0, then round and saturate at 255 (convertScaleAbs).
        return cv2.convertScaleAbs(cv2.max(out, 0.0))

    def _roi(self, p: Patch) -> tuple[int, int, int, int] | None:
        """Pixel box (x0, y0, x1, y1), exclusive end, that the patch can cover; None if none."""
        cam = self.camera
        hw, hh = 0.5 * p.size_m[0], 0.5 * p.size_m[1]
        t = np.linspace(-1.0, 1.0, 9)
        edge = np.concatenate([np.column_stack([t, np.full(9, s)]) for s in (-1.0, 1.0)]
                              + [np.column_stack([np.full(9, s), t]) for s in (-1.0, 1.0)])
        pts = p.center_m + (edge[:, :1] * hw) * p.u_axis + (edge[:, 1:] * hh) * p.v_axis
        xc = pts @ self._r.T + cam.tvec
        if np.all(xc[:, 2] <= 1e-6):
            return None
        in_view = xc[:, 2] > 1e-6
        in_view[in_view] = np.linalg.norm(xc[in_view, :2] / xc[in_view, 2:3], axis=1) <= self._r_max
        if not np.any(in_view):
            return None
        if not np.all(in_view):
            # Part of the outline lies where the distortion model is not valid (far outside the
            # image or behind the camera): its projection cannot bound the patch, so cast rays
            # through the whole image (rare: a patch reaching from the view far out of it).
            return 0, 0, cam.width_px, cam.height_px
        px = cam.project(pts)
        x0, y0 = np.floor(px.min(axis=0)).astype(int) - 2
        x1, y1 = np.ceil(px.max(axis=0)).astype(int) + 3
        x0, y0 = max(int(x0), 0), max(int(y0), 0)
        x1, y1 = min(int(x1), cam.width_px), min(int(y1), cam.height_px)
        if x1 <= x0 or y1 <= y0:
            return None
        return x0, y0, x1, y1

    def _pinhole(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """K^-1 (u, v, 1): normalised coordinates of pixels without distortion, (..., 2)."""
        ki = self._k_inv
        return np.stack([ki[0, 0] * u + ki[0, 1] * v + ki[0, 2], ki[1, 1] * v + ki[1, 2]], axis=-1)

    def _undistort_grid(self, us: np.ndarray, vs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised coordinates x', y' (len(vs), len(us)) float32 of the sub-pixel grid us x vs."""
        ki = self._k_inv
        u = us.astype(np.float32)[None, :]
        v = vs.astype(np.float32)[:, None]
        uu, vv = np.broadcast_to(u + 1.0, (len(vs), len(us))), np.broadcast_to(v + 1.0, (len(vs), len(us)))
        delta = cv2.remap(self._delta, np.ascontiguousarray(uu), np.ascontiguousarray(vv),
                          cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        mx = np.float32(ki[0, 0]) * u + np.float32(ki[0, 1]) * v + np.float32(ki[0, 2]) + delta[..., 0]
        my = np.float32(ki[1, 1]) * v + np.float32(ki[1, 2]) + delta[..., 1]
        return mx, my

    def _draw(self, img: np.ndarray, p: Patch, supersample: int | None = None) -> None:
        roi = self._roi(p)
        if roi is None:
            return
        x0, y0, x1, y1 = roi
        ss = supersample or self.settings.supersample
        w, h = x1 - x0, y1 - y0
        # Sub-pixel centres: pixel u covers [u - 1/2, u + 1/2).
        us = x0 - 0.5 + (np.arange(w * ss) + 0.5) / ss
        vs = y0 - 0.5 + (np.arange(h * ss) + 0.5) / ss
        mx, my = self._undistort_grid(us, vs)
        # (C1)-(C2) as one homography: X_w = o + a' u + b' v on the patch gives
        # X_c = a' R u + b' R v + (R o + t), so (a', b', 1) ~ G^-1 (x', y', 1) with
        # G = [R u, R v, R o + t]; the third component is 1/z_c, > 0 in front of the camera.
        g = np.column_stack([self._r @ p.u_axis, self._r @ p.v_axis, self._r @ p.center_m + self.camera.tvec])
        gi = np.linalg.inv(g)
        gi[0] /= p.size_m[0]  # a, b in units of the patch size: [-1/2, 1/2] on the patch
        gi[1] /= p.size_m[1]
        gi = gi.astype(np.float32)
        wz = gi[2, 0] * mx + gi[2, 1] * my + gi[2, 2]
        inside = wz > 1e-9
        wz = np.where(inside, wz, np.float32(1.0))
        a = (gi[0, 0] * mx + gi[0, 1] * my + gi[0, 2]) / wz
        b = (gi[1, 0] * mx + gi[1, 1] * my + gi[1, 2]) / wz
        if p.disc:
            inside &= a**2 + b**2 <= 0.25
        else:
            inside &= (np.abs(a) <= 0.5) & (np.abs(b) <= 0.5)
        if not np.any(inside):
            return
        th, tw = p.texture.shape
        col = np.clip((a + 0.5) * tw - 0.5, -1.0, tw).astype(np.float32)
        row = np.clip((b + 0.5) * th - 0.5, -1.0, th).astype(np.float32)
        value = cv2.remap(p.texture, col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        value = value.astype(np.float32)
        cover = inside.astype(np.float32)
        # (C3): box-average sub-pixels to pixels, blend by coverage.
        if ss > 1:
            value = cv2.resize(value * cover, (w, h), interpolation=cv2.INTER_AREA)
            cover = cv2.resize(cover, (w, h), interpolation=cv2.INTER_AREA)
        else:
            value = value * cover
        patch_img = img[y0:y1, x0:x1]
        patch_img *= 1.0 - cover
        patch_img += value


def to_camera_image(image: np.ndarray, camera: int, k: int, capture_time_s: float,
                    jpeg_quality: int | None = None) -> CameraImage:
    """A rendered frame as the :class:`CameraImage` message the simulator publishes on
    ``palanquin/<fleet>/camera/<cam>/image``: raw GRAY8/BGR8, or JPEG at ``jpeg_quality``."""
    image = np.ascontiguousarray(image)
    if image.dtype != np.uint8 or not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise ValueError(f"image: expected (H, W) or (H, W, 3) uint8, got {image.shape} {image.dtype}")
    h, w = image.shape[:2]
    if jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise ValueError("image: JPEG encoding failed")
        return CameraImage(camera, k, capture_time_s, w, h, ImageEncoding.JPEG, buf.tobytes())
    enc = ImageEncoding.GRAY8 if image.ndim == 2 else ImageEncoding.BGR8
    return CameraImage(camera, k, capture_time_s, w, h, enc, image.tobytes())
