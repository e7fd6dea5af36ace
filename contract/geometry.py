"""Planar polygon primitives for mapping and planning.

Conventions
-----------
- A point is an array (2,), a set of points (M, 2), world frame, metres.
- A polygon is an array (K, 2) of vertices in counter-clockwise order, not closed (the last
  vertex is not repeated). *Convex* polygons carry no collinear or repeated vertices.
- Half-plane form of a convex polygon: ``normals (K, 2)`` (unit, outward) and ``offsets (K,)``
  with interior = {p : normals @ p < offsets}; ``depth(p) = min_j (offsets_j - n_j . p)`` is the
  distance inside the nearest edge line (positive inside, <= 0 outside; outside it is a lower
  bound of minus the Euclidean distance).

Tolerance policy (one length, ``EPS_M``, everywhere)
---------------------------------------------------
Every predicate is decided against a length tolerance in metres, never against raw floating
point signs. *Inside* means deeper than ``eps`` (``depth > eps``); a point on an edge, on an edge
extended by rounding, or at a vertex is *not* inside. A segment *enters* a convex polygon when
some stretch of it lies deeper than ``eps``: segments that touch a vertex, run along an edge or
graze it within ``eps`` do not enter. The planner builds paths only from segments that do not
enter, and path checks use a larger tolerance than planning, so a freshly planned path is never
reported blocked by its own tangency (pyvisgraph issues 42, 44, 48, 51 are the failure modes of
deciding these cases by sign).
"""

from __future__ import annotations

import math

import numpy as np

EPS_M = 1e-9  # [m] geometric tolerance; coordinates are O(100 m), doubles resolve ~1e-14 m


def _points(a: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name}: expected shape (M, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains non-finite values")
    return arr


def _point(a: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.shape != (2,):
        raise ValueError(f"{name}: expected shape (2,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains non-finite values")
    return arr


def cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z-component of the cross product of (..., 2) arrays."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


# --------------------------------------------------------------------------------------------
# Convex hull, area, half-planes
# --------------------------------------------------------------------------------------------
def convex_hull(points_m: np.ndarray, eps: float = EPS_M) -> np.ndarray:
    """Convex hull by Andrew's monotone chain.

    Parameters
    ----------
    points_m : (M, 2)
    eps : float
        Vertices within ``eps`` of the line through their neighbours are dropped (collinear).

    Returns
    -------
    (K, 2) counter-clockwise hull vertices; K = 1 or 2 for degenerate input (a point, a segment).
    """
    p = _points(points_m, "points_m")
    if len(p) == 0:
        raise ValueError("points_m: at least one point needed")
    p = p[np.lexsort((p[:, 1], p[:, 0]))]  # sorted by x, then y (np.unique(axis=0) is 10x slower)
    p = p[np.concatenate([[True], np.any(p[1:] != p[:-1], axis=1)])]  # exact duplicates out
    if len(p) <= 2:
        return p

    def chain(pts: list[tuple[float, float]]) -> list[tuple[float, float]]:
        # On Python floats: the same IEEE operations as on arrays, without numpy's per-call cost.
        out: list[tuple[float, float]] = []
        for qx, qy in pts:
            # Pop while the turn out[-2] -> out[-1] -> q is not a left turn by more than eps
            # (cross / |edge| is the distance of q from the line).
            while len(out) >= 2:
                (ax, ay), (bx, by) = out[-2], out[-1]
                ex, ey = bx - ax, by - ay
                if ex * (qy - ay) - ey * (qx - ax) > eps * max(math.hypot(ex, ey), 1e-300):
                    break
                out.pop()
            out.append((qx, qy))
        return out

    pts = [tuple(q) for q in p.tolist()]
    lower = chain(pts)
    upper = chain(pts[::-1])
    hull = np.array(lower[:-1] + upper[:-1], dtype=float)
    if len(hull) < 3:  # all collinear (within eps): the two extreme points along the line
        far = p[int(np.argmax(np.hypot(*(p - p[0]).T)))]
        other = p[int(np.argmax(np.hypot(*(p - far).T)))]
        return np.array(sorted([far.tolist(), other.tolist()]))
    return hull


def polygon_area(poly_m: np.ndarray) -> float:
    """Signed area by the shoelace formula (positive for counter-clockwise), [m^2]."""
    p = _points(poly_m, "poly_m")
    if len(p) < 3:
        return 0.0
    return 0.5 * float(np.sum(cross2(p, np.roll(p, -1, axis=0))))


def is_convex_ccw(poly_m: np.ndarray, eps: float = EPS_M) -> bool:
    """True if the polygon is convex, counter-clockwise, with every turn left by more than eps."""
    p = _points(poly_m, "poly_m")
    if len(p) < 3:
        return False
    e = np.roll(p, -1, axis=0) - p
    turn = cross2(e, np.roll(e, -1, axis=0))
    return bool(np.all(turn > eps * np.hypot(e[:, 0], e[:, 1]) * np.hypot(*np.roll(e, -1, axis=0).T)))


def halfplanes(poly_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Half-plane form of a convex CCW polygon.

    Returns
    -------
    normals : (K, 2) unit outward edge normals.
    offsets : (K,) with interior = {p : normals @ p < offsets}.
    """
    p = _points(poly_m, "poly_m")
    if len(p) < 3:
        raise ValueError(f"poly_m: a convex polygon needs >= 3 vertices, got {len(p)}")
    e = np.roll(p, -1, axis=0) - p
    length = np.hypot(e[:, 0], e[:, 1])
    if np.any(length <= 0.0):
        raise ValueError("poly_m: repeated vertices")
    n = np.stack([e[:, 1], -e[:, 0]], axis=1) / length[:, None]  # right of a CCW edge = outward
    return n, np.einsum("ij,ij->i", n, p)


# --------------------------------------------------------------------------------------------
# Point in polygon
# --------------------------------------------------------------------------------------------
def depth_in_convex(points_m: np.ndarray, poly_m: np.ndarray) -> np.ndarray:
    """depth(p) = min_j (offset_j - n_j . p) for points (M, 2); positive inside, [m], (M,)."""
    p = _points(points_m, "points_m")
    n, c = halfplanes(poly_m)
    return np.min(c[None, :] - p @ n.T, axis=1)


def points_in_convex(points_m: np.ndarray, poly_m: np.ndarray, eps: float = EPS_M) -> np.ndarray:
    """(M,) bool: strictly inside the convex polygon, deeper than eps (boundary is outside)."""
    return depth_in_convex(points_m, poly_m) > eps


def points_in_polygon(points_m: np.ndarray, poly_m: np.ndarray, eps: float = EPS_M) -> np.ndarray:
    """(M,) bool: strictly inside a simple (possibly non-convex) polygon.

    Crossing-number test; points within ``eps`` of an edge count as outside (boundary rule of
    the module).
    """
    p = _points(points_m, "points_m")
    v = _points(poly_m, "poly_m")
    a = v[None, :, :]
    b = np.roll(v, -1, axis=0)[None, :, :]
    q = p[:, None, :]
    # Ray to +x: an edge counts if it straddles the ray's y (half-open rule) and crosses right of q.
    straddle = (a[..., 1] > q[..., 1]) != (b[..., 1] > q[..., 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[..., 0] + (q[..., 1] - a[..., 1]) * (b[..., 0] - a[..., 0]) / (b[..., 1] - a[..., 1])
    inside = (np.sum(straddle & (x_cross > q[..., 0]), axis=1) % 2) == 1
    return inside & (point_segment_distance(p, v, np.roll(v, -1, axis=0)).min(axis=1) > eps)


def point_segment_distance(points_m: np.ndarray, a_m: np.ndarray, b_m: np.ndarray) -> np.ndarray:
    """Euclidean distances (M, S) from points (M, 2) to segments a (S, 2) -> b (S, 2)."""
    p = np.asarray(points_m, dtype=float)[:, None, :]
    a = np.asarray(a_m, dtype=float)[None, :, :]
    d = np.asarray(b_m, dtype=float)[None, :, :] - a
    dd = np.sum(d * d, axis=-1)
    t = np.where(dd > 0, np.sum((p - a) * d, axis=-1) / np.where(dd > 0, dd, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    return np.hypot(*(a + t[..., None] * d - p).transpose(2, 0, 1))


def distance_to_convex(points_m: np.ndarray, poly_m: np.ndarray) -> np.ndarray:
    """(M,) Euclidean distance from points to a convex polygon (0 inside), [m]."""
    p = _points(points_m, "points_m")
    v = _points(poly_m, "poly_m")
    d = point_segment_distance(p, v, np.roll(v, -1, axis=0)).min(axis=1)
    if len(v) >= 3:
        d = np.where(depth_in_convex(p, v) > 0.0, 0.0, d)
    return d


# --------------------------------------------------------------------------------------------
# Segment intersection
# --------------------------------------------------------------------------------------------
def segments_intersect(
    a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray, eps: float = EPS_M
) -> tuple[bool, bool]:
    """Intersection of segments a0-a1 and b0-b1, each point (2,).

    Returns
    -------
    touch : bool
        The segments share a point, within ``eps`` (crossing, touching an end, or overlapping).
    proper : bool
        They cross at a single point interior to both, each one's endpoints more than ``eps``
        away from the other's line on opposite sides.
    """
    a0, a1, b0, b1 = (_point(x, n) for x, n in ((a0, "a0"), (a1, "a1"), (b0, "b0"), (b1, "b1")))

    def side(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> int:
        # Signed distance of r from the line p-q, classified with eps.
        e = q - p
        length = float(np.hypot(*e))
        if length <= eps:
            return 0
        s = float(cross2(e, r - p)) / length
        return 0 if abs(s) <= eps else (1 if s > 0 else -1)

    s1, s2 = side(a0, a1, b0), side(a0, a1, b1)
    s3, s4 = side(b0, b1, a0), side(b0, b1, a1)
    proper = s1 * s2 < 0 and s3 * s4 < 0
    if proper:
        return True, True
    # Touching or collinear overlap: some endpoint lies within eps of the other segment.
    ends = np.array([a0, a1, b0, b1])
    d_ab = point_segment_distance(ends[2:], a0[None], a1[None]).ravel()
    d_ba = point_segment_distance(ends[:2], b0[None], b1[None]).ravel()
    touch = bool(np.any(d_ab <= eps) or np.any(d_ba <= eps))
    return touch, False


def segments_clip_convex(
    a_m: np.ndarray, b_m: np.ndarray, normals: np.ndarray, offsets: np.ndarray, eps: float = EPS_M
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stretch of segments a (S, 2) -> b (S, 2) deeper than eps inside a convex polygon.

    Cyrus-Beck clipping against the polygon shrunk by eps: with p(t) = a + t (b - a),
    t in [0, 1], the stretch inside is {t : d_j t < s_j for all j} where
    d_j = n_j . (b - a), s_j = offset_j - eps - n_j . a. It is non-empty iff
    lo = max(0, max_{d_j<0} s_j/d_j) < hi = min(1, min_{d_j>0} s_j/d_j) and no parallel edge
    (d_j = 0) has s_j <= 0.

    Parameters
    ----------
    a_m, b_m : (S, 2) segment end points.
    normals, offsets : (K, 2), (K,) from :func:`halfplanes`.

    Returns
    -------
    lo, hi : (S,) the stretch [lo, hi] of t inside (meaningful where ``enters``).
    enters : (S,) bool.
    """
    a = np.asarray(a_m, dtype=float)
    b = np.asarray(b_m, dtype=float)
    d = (b - a) @ normals.T  # (S, K)
    s = (offsets - eps)[None, :] - a @ normals.T
    parallel = np.abs(d) <= 1e-15
    with np.errstate(divide="ignore", invalid="ignore"):
        t = s / np.where(parallel, 1.0, d)
    lo = np.max(np.where((d < 0) & ~parallel, t, 0.0), axis=1, initial=0.0)
    hi = np.min(np.where((d > 0) & ~parallel, t, 1.0), axis=1, initial=1.0)
    blocked_parallel = np.any(parallel & (s <= 0.0), axis=1)
    return lo, hi, (lo < hi) & ~blocked_parallel


def segments_enter_convex(
    a_m: np.ndarray, b_m: np.ndarray, normals: np.ndarray, offsets: np.ndarray, eps: float = EPS_M
) -> np.ndarray:
    """(S,) bool: segments a (S, 2) -> b (S, 2) reach deeper than eps into a convex polygon
    (:func:`segments_clip_convex`)."""
    return segments_clip_convex(a_m, b_m, normals, offsets, eps)[2]


def segment_enters_polygon(a_m: np.ndarray, b_m: np.ndarray, poly_m: np.ndarray, eps: float = EPS_M) -> bool:
    """True if segment a (2,) -> b (2,) reaches deeper than eps into convex polygon (K, 2)."""
    a, b = _point(a_m, "a_m"), _point(b_m, "b_m")
    n, c = halfplanes(poly_m)
    return bool(segments_enter_convex(a[None], b[None], n, c, eps)[0])


# --------------------------------------------------------------------------------------------
# Offsetting (Minkowski sum with a circumscribing regular polygon)
# --------------------------------------------------------------------------------------------
def circumscribing_polygon(radius_m: float, sides: int = 8) -> np.ndarray:
    """Regular polygon (sides, 2) whose inscribed circle has radius ``radius_m``.

    Edge normals lie at angles 2 pi j / sides (so for sides divisible by 4 an axis-aligned edge
    is offset by exactly the radius); vertices at (2 j + 1) pi / sides, distance
    radius / cos(pi / sides) from the centre.
    """
    if sides < 3:
        raise ValueError(f"sides: expected >= 3, got {sides}")
    ang = (2.0 * np.arange(sides) + 1.0) * np.pi / sides
    return (radius_m / np.cos(np.pi / sides)) * np.stack([np.cos(ang), np.sin(ang)], axis=1)


def minkowski_sum_convex(p_m: np.ndarray, q_m: np.ndarray, eps: float = EPS_M) -> np.ndarray:
    """Minkowski sum of two convex point sets, (K, 2) CCW.

    For two convex CCW polygons (as :func:`convex_hull` returns them) the edges of the sum are
    the edges of both, merged by angle, starting from the sum of their lowest vertices
    (O(n + m)); collinear vertices (turn within eps) are dropped. Anything else (points,
    segments, unordered sets) falls back to the hull of all pairwise sums.
    """
    p = _points(p_m, "p_m")
    q = _points(q_m, "q_m")
    if len(p) < 3 or len(q) < 3 or not (is_convex_ccw(p) and is_convex_ccw(q)):
        return convex_hull((p[:, None, :] + q[None, :, :]).reshape(-1, 2))

    def edges_from_lowest(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = int(np.lexsort((v[:, 0], v[:, 1]))[0])  # lowest, then leftmost
        v = np.concatenate([v[i:], v[:i]])
        return v[0], np.concatenate([v[1:], v[:1]]) - v

    p0, ep = edges_from_lowest(p)
    q0, eq = edges_from_lowest(q)
    e = np.concatenate([ep, eq])
    ang = np.mod(np.arctan2(e[:, 1], e[:, 0]), 2.0 * np.pi)
    e = e[np.argsort(ang, kind="stable")]
    verts = p0 + q0 + np.concatenate([np.zeros((1, 2)), np.cumsum(e[:-1], axis=0)])
    # drop vertices where the boundary does not turn left by more than eps
    e_out = np.concatenate([verts[1:], verts[:1]]) - verts
    e_in = np.concatenate([e_out[-1:], e_out[:-1]])
    n_in, n_out = np.hypot(*e_in.T), np.hypot(*e_out.T)
    keep = (n_out > eps) & (cross2(e_in, e_out) > eps * np.maximum(n_in, 1e-300))
    return verts[keep]


def expand_polygon(poly_m: np.ndarray, radius_m: float, sides: int = 8) -> np.ndarray:
    """Offset a convex polygon (or point, segment) outward by at least ``radius_m``.

    The result is the Minkowski sum with :func:`circumscribing_polygon`, so it contains the true
    offset {p : dist(p, poly) <= radius} and exceeds it by at most
    radius (1 / cos(pi / sides) - 1) (8 % for 8 sides, 2 % for 16). radius 0 returns the hull.
    """
    if radius_m < 0.0 or not np.isfinite(radius_m):
        raise ValueError(f"radius_m: expected a finite value >= 0, got {radius_m}")
    if radius_m == 0.0:
        return convex_hull(poly_m)
    return minkowski_sum_convex(poly_m, circumscribing_polygon(radius_m, sides))


# --------------------------------------------------------------------------------------------
# Convex decomposition helpers
# --------------------------------------------------------------------------------------------
def remove_vertex_enclosing(poly_m: np.ndarray, max_vertices: int) -> np.ndarray:
    """Reduce a convex CCW polygon to at most ``max_vertices`` vertices, still containing it.

    Repeatedly removes the edge v_i v_{i+1} whose removal adds the least area: the neighbouring
    edges are extended to their intersection x, which replaces v_i and v_{i+1}. Only edges whose
    neighbours turn by less than pi in total qualify (the extensions meet on the outer side).
    """
    if max_vertices < 3:
        raise ValueError(f"max_vertices: expected >= 3, got {max_vertices}")
    p = [np.asarray(v, dtype=float) for v in _points(poly_m, "poly_m")]
    while len(p) > max_vertices:
        k = len(p)
        best, best_area, best_x = -1, np.inf, None
        for i in range(k):
            a0, a1 = p[(i - 1) % k], p[i]  # edge before: a0 -> a1 (= v_i)
            b0, b1 = p[(i + 1) % k], p[(i + 2) % k]  # edge after: b0 (= v_{i+1}) -> b1
            da, db = a1 - a0, b1 - b0
            den = float(cross2(da, db))
            if den <= 1e-15 * np.hypot(*da) * np.hypot(*db):
                continue  # the extensions do not meet ahead (turn >= pi)
            t = float(cross2(b0 - a0, db)) / den
            x = a0 + t * da
            if t < 1.0:
                continue
            area = 0.5 * abs(float(cross2(x - a1, b0 - a1)))
            if area < best_area:
                best, best_area, best_x = i, area, x
        if best < 0:
            break
        i = best
        j = (i + 1) % k
        newp = []
        for m in range(k):
            if m == i:
                newp.append(best_x)
            elif m != j:
                newp.append(p[m])
        p = newp
    return convex_hull(np.array(p))


def farthest_split(points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Split an unordered point cluster at its 'corner' (Douglas-Peucker without an order).

    The chord joins the two extreme points along the principal axis; the corner c is the point
    farthest from the chord. Points go to the nearer of the segments e1-c and c-e2 (c to both).

    Returns
    -------
    first, second : (M1, 2), (M2, 2)
    deviation_m : float
        Distance of c from the chord (how far the cluster is from a straight segment).
    """
    p = _points(points_m, "points_m")
    if len(p) < 3:
        return p, p[:0], 0.0
    centre = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - centre, full_matrices=False)
    proj = (p - centre) @ vt[0]
    e1, e2 = p[int(np.argmin(proj))], p[int(np.argmax(proj))]
    dev = point_segment_distance(p, e1[None], e2[None]).ravel()
    ic = int(np.argmax(dev))
    c = p[ic]
    d1 = point_segment_distance(p, e1[None], c[None]).ravel()
    d2 = point_segment_distance(p, c[None], e2[None]).ravel()
    first = d1 <= d2
    second = ~first
    first[ic] = second[ic] = True
    return p[first], p[second], float(dev[ic])


def cluster_points(points_m: np.ndarray, radius_m: float) -> list[np.ndarray]:
    """Connected components of the graph 'closer than radius_m'; list of (M_c, 2) arrays."""
    # scipy's graph and tree modules load here, not with the module: every configuration
    # loader imports this module (through the navigation settings), most never cluster.
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    p = _points(points_m, "points_m")
    if len(p) == 0:
        return []
    pairs = cKDTree(p).query_pairs(radius_m, output_type="ndarray")
    adj = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(p), len(p)))
    n, labels = connected_components(adj, directed=False)
    return [p[labels == k] for k in range(n)]


def clip_convex(poly_m: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: the part of convex polygon (K, 2) with normals @ p <= offsets.

    Returns (K', 2), possibly with K' < 3 (empty or degenerate intersection).
    """
    out = _points(poly_m, "poly_m")
    for n, c in zip(normals, offsets, strict=True):
        if len(out) == 0:
            break
        s = c - out @ n  # >= 0: kept side
        nxt = np.roll(out, -1, axis=0)
        s_nxt = np.roll(s, -1)
        pts = []
        for p, q, sp, sq in zip(out, nxt, s, s_nxt, strict=True):
            if sp >= 0.0:
                pts.append(p)
            if (sp >= 0.0) != (sq >= 0.0):
                pts.append(p + (sp / (sp - sq)) * (q - p))
        out = np.array(pts).reshape(-1, 2)
    return out


def convex_intersection_area(p_m: np.ndarray, q_m: np.ndarray) -> float:
    """Area [m^2] of the intersection of two convex CCW polygons."""
    n, c = halfplanes(q_m)
    return max(polygon_area(clip_convex(p_m, n, c)), 0.0)


def convex_distance(p_m: np.ndarray, q_m: np.ndarray) -> float:
    """Euclidean distance [m] between two convex polygons (0 if they overlap or touch)."""
    p = _points(p_m, "p_m")
    q = _points(q_m, "q_m")
    d = min(
        float(distance_to_convex(p, q).min()),
        float(distance_to_convex(q, p).min()),
    )
    if d > 0.0 and len(p) >= 3 and len(q) >= 3 and convex_intersection_area(p, q) > 0.0:
        return 0.0  # crossing without a vertex inside the other (a plus sign)
    return d


def convex_decomposition(poly_m: np.ndarray, eps: float = EPS_M) -> list[np.ndarray]:
    """Split a simple polygon (K, 2) into convex CCW pieces (Hertel-Mehlhorn).

    Ear clipping triangulates the polygon (O(K^2)); then diagonals are removed greedily while
    the two pieces they separate merge into a convex polygon. The result has at most 4x the
    minimum number of convex pieces; their areas sum to the polygon's area.
    """
    p = _points(poly_m, "poly_m")
    if polygon_area(p) < 0.0:
        p = p[::-1]
    idx = list(range(len(p)))
    # drop repeated and collinear vertices
    changed = True
    while changed and len(idx) > 3:
        changed = False
        for m in range(len(idx)):
            a, b, c = p[idx[m - 1]], p[idx[m]], p[idx[(m + 1) % len(idx)]]
            flat = abs(float(cross2(b - a, c - b))) <= eps * max(np.hypot(*(c - a)), eps)
            if flat and float(np.dot(b - a, c - b)) >= 0.0:  # on the way from a to c, not a spike
                del idx[m]
                changed = True
                break
    if len(idx) < 3:
        raise ValueError("poly_m: degenerate polygon (fewer than 3 non-collinear vertices)")
    if _self_intersects(p[idx], eps):
        raise ValueError("poly_m: not a simple polygon (edges cross)")
    if is_convex_ccw(p[idx]):
        return [p[idx]]
    # 1. ear clipping: an ear is a convex vertex whose triangle holds no other vertex
    triangles: list[list[int]] = []
    ring = idx[:]
    guard = 0
    while len(ring) > 3 and guard < 10 * len(p) ** 2:
        guard += 1
        for m in range(len(ring)):
            i0, i1, i2 = ring[m - 1], ring[m], ring[(m + 1) % len(ring)]
            a, b, c = p[i0], p[i1], p[i2]
            if cross2(b - a, c - b) <= eps * np.hypot(*(b - a)) * np.hypot(*(c - b)):
                continue  # reflex or flat (the same turn test as is_convex_ccw)
            others = [k for k in ring if k not in (i0, i1, i2)]
            if others:
                tri_n, tri_c = halfplanes(np.array([a, b, c]))
                if np.any(np.min(tri_c[None, :] - p[others] @ tri_n.T, axis=1) >= -eps):
                    continue  # another vertex inside or on the triangle
            triangles.append([i0, i1, i2])
            del ring[m]
            break
        else:
            raise ValueError("poly_m: not a simple polygon (no ear found)")
    triangles.append(ring[:])
    # 2. Hertel-Mehlhorn: merge pieces across shared diagonals while the union stays convex
    pieces = [t[:] for t in triangles]
    merged = True
    while merged:
        merged = False
        for u in range(len(pieces)):
            for v in range(u + 1, len(pieces)):
                joined = _join_along_shared_edge(pieces[u], pieces[v])
                if joined is not None and is_convex_ccw(p[joined], eps):
                    pieces[u] = joined
                    del pieces[v]
                    merged = True
                    break
            if merged:
                break
    return [p[piece] for piece in pieces]


def _self_intersects(poly: np.ndarray, eps: float) -> bool:
    """True if two non-adjacent edges of the closed polygon cross or touch (within eps)."""
    k = len(poly)
    nxt = np.roll(poly, -1, axis=0)
    for i in range(k):
        for j in range(i + 2, k):
            if i == 0 and j == k - 1:
                continue  # adjacent through the closing edge
            if segments_intersect(poly[i], nxt[i], poly[j], nxt[j], eps)[0]:
                return True
    return False


def _join_along_shared_edge(a: list[int], b: list[int]) -> list[int] | None:
    """Vertex-index rings a and b (both CCW) sharing an edge (i, j) in a and (j, i) in b:
    the ring of their union, or None if they share no edge."""
    for m in range(len(a)):
        i, j = a[m], a[(m + 1) % len(a)]
        for n in range(len(b)):
            if b[n] == j and b[(n + 1) % len(b)] == i:
                # a: ... i, j ... ; b: ... j, i ... -> walk a from j to i, then b from i to j
                ring_a = a[(m + 1) % len(a):] + a[: (m + 1) % len(a)]  # starts at j, ends at i
                ring_b = b[(n + 1) % len(b):] + b[: (n + 1) % len(b)]  # starts at i, ends at j
                return ring_a + ring_b[1:-1]
    return None
