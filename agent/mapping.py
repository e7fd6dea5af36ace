"""The mapping robot's memory: distance measurements -> convex obstacle polygons.

Section 4.2 of the paper: the front-left robot turns its (noisy, finite-accuracy) distance
measurements into obstacles memorised as convex polytopes; a non-convex obstacle is several
convex ones. Per scan, :meth:`Map.update`:

1. drops measured points lying within ``absorb_m`` of a known polygon (they add nothing, so noise
   around known obstacles cannot make the map grow without bound);
2. clusters the remaining points (connected components of 'closer than ``cluster_radius_m``');
3. cuts each cluster into convex pieces: a cluster is one piece if its points lie within
   ``line_tolerance_m`` of a segment, or, when the sensor position is given, if no ray from the
   sensor to a measured point crosses its hull (the sensor saw it from outside, e.g. the convex
   corner of a box); otherwise it is split at its corner (:func:`contract.geometry.farthest_split`)
   and the halves are cut again. Each piece is the hull of its points expanded by ``pad_m``;
4. merges each piece with known polygons within ``merge_distance_m`` when no ray of this scan
   crosses the merged hull and the hull either adds little area that neither covered
   (``merge_deficit_m2``) or covers no space ever seen free. Space seen free is remembered as a
   set of grid cells of ``free_cell_m`` crossed by rays (bounded by the explored area; only when
   the sensor position is given). So a box seen from its corners becomes one polygon with its
   four edges, while a U seen from inside stays three walls;
5. never deletes a polygon: merging replaces polygons by a hull that contains them.

A polygon may fall short of the true surface by at most ``absorb_m`` plus the noise (points that
close are absorbed); add that to the planning margin. Every polygon is convex, counter-clockwise,
with at most ``max_vertices`` vertices (reduced by enclosing, never by cutting:
:func:`contract.geometry.remove_vertex_enclosing`).
"""

from __future__ import annotations

import numpy as np

from contract.config.navigation import MappingConfig
from contract.geometry import (
    EPS_M,
    cluster_points,
    convex_distance,
    convex_hull,
    convex_intersection_area,
    distance_to_convex,
    expand_polygon,
    farthest_split,
    halfplanes,
    polygon_area,
    remove_vertex_enclosing,
    segments_enter_convex,
)


class Map:
    """Memorised convex obstacles, grown by :meth:`update` and never shrunk.

    Parameters
    ----------
    config : MappingConfig
    """

    def __init__(self, config: MappingConfig | None = None) -> None:
        # Load what cluster_points uses (scipy's tree and graph modules, ~0.4 s on this VM) now,
        # with the agent, not in the first update that sees an obstacle: that one runs in a step.
        import scipy.sparse.csgraph  # noqa: F401
        import scipy.spatial  # noqa: F401

        self.config = config or MappingConfig()
        self._polygons: list[np.ndarray] = []
        self.revision = 0  # incremented whenever the polygons change
        self.points_absorbed = 0  # measured points that added nothing (inside known polygons)
        self.points_nonfinite = 0  # rows with inf/nan (no return) that were skipped
        self._free_keys: set[int] = set()  # cells crossed by rays (space seen free)
        self._free_centres = np.zeros((0, 2))  # (F, 2) their centres, rebuilt when they change

    @property
    def polygons(self) -> list[np.ndarray]:
        """The memorised obstacles: list of read-only (K_i, 2) CCW convex polygons [m]."""
        return list(self._polygons)

    def update(self, points_world: np.ndarray, sensor_world: np.ndarray | None = None) -> bool:
        """Add one scan.

        Parameters
        ----------
        points_world : (M, 2)
            Measured obstacle points in the world frame [m]; rows with inf or nan (no return)
            are skipped.
        sensor_world : (2,), optional
            Position of the sensor during the scan. With it, free space seen along each ray
            keeps pieces and merges from covering it (concave corners split correctly).

        Returns
        -------
        bool : True if the polygons changed.
        """
        pts = np.asarray(points_world, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"points_world: expected shape (M, 2), got {pts.shape}")
        finite = np.all(np.isfinite(pts), axis=1)
        self.points_nonfinite += int(np.sum(~finite))
        pts = pts[finite]
        sensor = None
        if sensor_world is not None:
            sensor = np.asarray(sensor_world, dtype=float)
            if sensor.shape != (2,) or not np.all(np.isfinite(sensor)):
                raise ValueError(f"sensor_world: expected a finite (2,) array, got {sensor.shape}")
        if len(pts) == 0:
            return False
        rays = self._rays(sensor, pts)
        self._remember_free(rays)

        # 1. points near known polygons add nothing
        known = np.zeros(len(pts), dtype=bool)
        absorb = self.config.absorb_m
        for poly in self._polygons:
            # only points within the polygon's bounding box grown by absorb_m can be that close
            box = (pts >= poly.min(axis=0) - absorb) & (pts <= poly.max(axis=0) + absorb)
            near = ~known & np.all(box, axis=1)
            if near.any():
                known[near] = distance_to_convex(pts[near], poly) <= absorb
        self.points_absorbed += int(np.sum(known))
        pts = pts[~known]
        if len(pts) == 0:
            return False

        changed = False
        # 2. clusters, 3. convex pieces, 4. merging
        for cluster in cluster_points(pts, self.config.cluster_radius_m):
            if len(cluster) < self.config.min_points:
                continue
            for piece in self._pieces(cluster, rays, depth=0):
                self._insert(piece, rays)
                changed = True
        if changed:
            self.revision += 1
        return changed

    # -- internals -------------------------------------------------------------------------
    def _rays(self, sensor: np.ndarray | None, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Free segments of the scan: sensor -> each point, stopped short of the surface."""
        if sensor is None:
            return None
        d = pts - sensor
        r = np.hypot(*d.T)
        stop = 2.0 * self.config.pad_m + self.config.line_tolerance_m
        keep = r > stop
        end = sensor + d[keep] * ((r[keep] - stop) / r[keep])[:, None]
        return np.repeat(sensor[None], len(end), axis=0), end

    def _remember_free(self, rays: tuple[np.ndarray, np.ndarray] | None) -> None:
        """Add the cells that the rays' sample points (spacing free_cell_m / 2) fall into."""
        h = self.config.free_cell_m
        if rays is None or h == 0.0 or len(rays[0]) == 0:
            return
        a, b = rays
        length = np.hypot(*(b - a).T)
        n = int(np.ceil(length.max() / (0.5 * h))) + 1
        t = np.linspace(0.0, 1.0, n)
        samples = (a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]).reshape(-1, 2)
        cells = np.floor(samples / h).astype(np.int64)
        keys = np.unique((cells[:, 0] << 32) + (cells[:, 1] & 0xFFFFFFFF))
        before = len(self._free_keys)
        self._free_keys.update(keys.tolist())
        if len(self._free_keys) != before:
            k = np.fromiter(self._free_keys, dtype=np.int64, count=len(self._free_keys))
            ix = k >> 32
            iy = (k & 0xFFFFFFFF).astype(np.int64)
            iy = np.where(iy >= 1 << 31, iy - (1 << 32), iy)
            self._free_centres = (np.stack([ix, iy], axis=1) + 0.5) * h

    def _covers_seen_free(self, poly: np.ndarray) -> bool:
        """True if some cell seen free lies inside the polygon deeper than one cell."""
        c = self._free_centres
        if len(c) == 0:
            return False
        lo, hi = poly.min(axis=0), poly.max(axis=0)
        c = c[np.all((c > lo) & (c < hi), axis=1)]
        if len(c) == 0:
            return False
        n, off = halfplanes(poly)
        return bool(np.any(np.min(off[None, :] - c @ n.T, axis=1) > self.config.free_cell_m))

    def _crossed(self, poly: np.ndarray, rays: tuple[np.ndarray, np.ndarray] | None) -> bool:
        """True if some ray of this scan enters the polygon (it covers seen free space)."""
        if rays is None or len(rays[0]) == 0:
            return False
        n, c = halfplanes(poly)
        return bool(np.any(segments_enter_convex(rays[0], rays[1], n, c, EPS_M)))

    def _piece(self, points: np.ndarray) -> np.ndarray:
        cfg = self.config
        padded = expand_polygon(convex_hull(points), cfg.pad_m, cfg.pad_sides)
        return remove_vertex_enclosing(padded, cfg.max_vertices)

    def _pieces(self, points: np.ndarray, rays, depth: int) -> list[np.ndarray]:
        # 3: accept a straight piece, or a hull the sensor saw from outside; else split.
        first, second, deviation = farthest_split(points)
        if deviation <= self.config.line_tolerance_m or len(points) < 3 or depth > 32:
            return [self._piece(points)]
        piece = self._piece(points)
        if rays is not None and not self._crossed(piece, rays):
            return [piece]
        if len(first) == len(points) or len(second) == len(points):
            return [piece]
        return self._pieces(first, rays, depth + 1) + self._pieces(second, rays, depth + 1)

    def _insert(self, piece: np.ndarray, rays) -> None:
        # 4: merge with every close polygon whose merged hull adds little unseen area, 5: keep all.
        cfg = self.config
        merged_any = True
        while merged_any:
            merged_any = False
            lo, hi = piece.min(axis=0), piece.max(axis=0)
            for k, poly in enumerate(self._polygons):
                # the bounding boxes' distance is a lower bound of the polygons' distance
                gap = np.maximum(np.maximum(poly.min(axis=0) - hi, lo - poly.max(axis=0)), 0.0)
                merge = cfg.merge_distance_m
                if np.hypot(*gap) > merge or convex_distance(piece, poly) > merge:
                    continue
                hull = convex_hull(np.concatenate([piece, poly]))
                union = polygon_area(piece) + polygon_area(poly) - convex_intersection_area(piece, poly)
                if self._crossed(hull, rays):
                    continue
                if polygon_area(hull) - union > cfg.merge_deficit_m2 and (
                    not self._free_keys or self._covers_seen_free(hull)
                ):
                    continue
                piece = remove_vertex_enclosing(hull, cfg.max_vertices)
                del self._polygons[k]
                merged_any = True
                break
        piece = np.array(piece)
        piece.setflags(write=False)
        self._polygons.append(piece)


def pack_polygons(polygons_m: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Flatten polygons for a message: (vertices (V, 2) [m], counts (P,) int).

    ``vertices`` holds the polygons one after another; ``counts[k]`` is the number of vertices
    of polygon k. :func:`unpack_polygons` is the inverse.
    """
    polys = [np.asarray(p, dtype=float).reshape(-1, 2) for p in polygons_m]
    counts = np.array([len(p) for p in polys], dtype=np.int64)
    vertices = np.concatenate(polys) if polys else np.zeros((0, 2))
    return vertices, counts


def unpack_polygons(vertices_m: np.ndarray, counts: np.ndarray) -> list[np.ndarray]:
    """Inverse of :func:`pack_polygons`; raises ValueError on inconsistent or non-finite data
    (the caller, a service loop, drops and counts such a message)."""
    v = np.asarray(vertices_m, dtype=float)
    c = np.asarray(counts)
    if v.ndim != 2 or v.shape[1] != 2:
        raise ValueError(f"vertices_m: expected shape (V, 2), got {v.shape}")
    if c.ndim != 1 or (c.size and (not np.issubdtype(c.dtype, np.integer) or np.any(c < 3))):
        raise ValueError("counts: expected integers >= 3")
    if int(c.sum()) != len(v):
        raise ValueError(f"counts: they sum to {int(c.sum())}, but there are {len(v)} vertices")
    if not np.all(np.isfinite(v)):
        raise ValueError("vertices_m: contains non-finite values")
    return [p.copy() for p in np.split(v, np.cumsum(c)[:-1])] if c.size else []


def scan_to_world(
    angles_rad: np.ndarray,
    ranges_m: np.ndarray,
    range_max_m: float,
    pose_m_rad: np.ndarray,
    *,
    origin_offset_m: float = 0.0,
    teammates_m: np.ndarray | None = None,
    teammate_radius_m: float = 0.0,
) -> np.ndarray:
    """Obstacle points (M, 2) in the world frame from one scan (``contract.messages.Scan``).

    Rays reporting nothing (range >= range_max_m, inf or nan) are dropped, and so are points on
    the other robots (within ``teammate_radius_m`` of a teammate's centre): teammates are not
    obstacles and must not enter the map.

    Parameters
    ----------
    angles_rad, ranges_m : (B,)
        Beam directions in the robot frame and measured ranges [m].
    range_max_m : float
    pose_m_rad : (3,)
        The robot's pose [x_m, y_m, yaw_rad].
    origin_offset_m : float
        Distance of each beam's origin from the robot's centre along the beam (a rim sensor).
    teammates_m : (R, 2), optional
        Positions of the other robots [m].
    teammate_radius_m : float
        Their radius plus a margin for noise [m].
    """
    ang = np.asarray(angles_rad, dtype=float)
    r = np.asarray(ranges_m, dtype=float)
    pose = np.asarray(pose_m_rad, dtype=float)
    if ang.ndim != 1 or r.shape != ang.shape:
        raise ValueError(f"ranges_m: expected the shape of angles_rad {ang.shape}, got {r.shape}")
    if pose.shape != (3,):
        raise ValueError(f"pose_m_rad: expected shape (3,), got {pose.shape}")
    ok = np.isfinite(r) & (r < range_max_m)
    a = ang[ok] + pose[2]
    d = r[ok] + origin_offset_m
    pts = pose[None, 0:2] + d[:, None] * np.column_stack([np.cos(a), np.sin(a)])
    if teammates_m is not None and len(pts):
        mates = np.asarray(teammates_m, dtype=float).reshape(-1, 2)
        if len(mates):
            near = np.min(np.hypot(*(pts[:, None, :] - mates[None, :, :]).transpose(2, 0, 1)), axis=1)
            pts = pts[near > teammate_radius_m]
    return pts
