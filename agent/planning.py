"""Shortest paths for the formation's centre of mass through the memorised map.

Section 4.2 of the paper: every memorised convex obstacle is expanded by the clearance the
centre of mass needs (the shrunken formation's extent plus a margin) and the shortest path is
searched on the visibility graph of the expanded polygons' vertices, the start and the goal.
Unknown space counts as free, so with an empty map the path is the straight line to the goal;
:func:`path_blocked` tells the caller when the map has grown into the current path.

Correctness rests on two facts and one rule:
- Among convex polygonal obstacles, a shortest path is a polyline whose inner vertices are
  obstacle vertices (it bends only around convex corners), so the visibility graph contains it.
- A segment is an edge of the graph iff it does not enter any expanded polygon deeper than
  ``eps`` (:func:`contract.geometry.segments_enter_convex`). Grazing a vertex or running along an
  edge is allowed; vertices lying inside another expanded polygon are not nodes.
- :func:`path_blocked` uses a larger tolerance (``PATH_CHECK_EPS_M``) than planning, so a path is
  never reported blocked by the same map it was planned on.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from contract.geometry import (
    EPS_M,
    convex_hull,
    cross2,
    expand_polygon,
    halfplanes,
    minkowski_sum_convex,
    segments_clip_convex,
    segments_enter_convex,
)

PATH_CHECK_EPS_M = 1e-6  # [m] tolerance of path_blocked: >> EPS_M, << any clearance
ESCAPE_MARGIN_M = 1e-6  # [m] how far outside an expanded polygon an escape point is placed


@dataclass(frozen=True)
class Path:
    """A polyline for the centre of mass.

    Attributes
    ----------
    points_m : (K, 2)
        Vertices from start to goal, K >= 2 (a path of zero length repeats the start).
    cumulative_m : (K,)
        Arc length at each vertex; ``cumulative_m[-1]`` is the length.
    """

    points_m: np.ndarray
    cumulative_m: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        p = np.array(self.points_m, dtype=float)
        if p.ndim != 2 or p.shape[1] != 2 or len(p) < 1:
            raise ValueError(f"points_m: expected shape (K, 2) with K >= 1, got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("points_m: contains non-finite values")
        if len(p) == 1:
            p = np.vstack([p, p])
        p.setflags(write=False)
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
        cum.setflags(write=False)
        object.__setattr__(self, "points_m", p)
        object.__setattr__(self, "cumulative_m", cum)

    @property
    def length_m(self) -> float:
        return float(self.cumulative_m[-1])

    def point_at(self, s_m: np.ndarray | float) -> np.ndarray:
        """Points at arc lengths s (clipped to [0, length]); shape (..., 2) for s of shape (...)."""
        s = np.clip(np.asarray(s_m, dtype=float), 0.0, self.length_m)
        i = np.clip(np.searchsorted(self.cumulative_m, s, side="right") - 1, 0, len(self.points_m) - 2)
        seg = self.cumulative_m[i + 1] - self.cumulative_m[i]
        t = np.where(seg > 0.0, (s - self.cumulative_m[i]) / np.where(seg > 0.0, seg, 1.0), 0.0)
        p0, p1 = self.points_m[i], self.points_m[i + 1]
        return p0 + t[..., None] * (p1 - p0)

    def project(self, point_m: np.ndarray) -> float:
        """Arc length of the point of the path closest to ``point_m`` (2,)."""
        q = np.asarray(point_m, dtype=float)
        a, b = self.points_m[:-1], self.points_m[1:]
        d = b - a
        dd = np.sum(d * d, axis=1)
        t = np.clip(np.sum((q - a) * d, axis=1) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
        dist = np.hypot(*(a + t[:, None] * d - q).T)
        i = int(np.argmin(dist))
        return float(self.cumulative_m[i] + t[i] * np.sqrt(dd[i]))

    def turn_angles_rad(self) -> np.ndarray:
        """(K,) turning angle at each vertex in [0, pi]; 0 at both ends and on straight runs."""
        p = self.points_m
        ang = np.zeros(len(p))
        if len(p) < 3:
            return ang
        d0 = p[1:-1] - p[:-2]
        d1 = p[2:] - p[1:-1]
        n0, n1 = np.hypot(*d0.T), np.hypot(*d1.T)
        ok = (n0 > 0) & (n1 > 0)
        cos = np.sum(d0 * d1, axis=1) / np.where(ok, n0 * n1, 1.0)
        ang[1:-1] = np.where(ok, np.arccos(np.clip(cos, -1.0, 1.0)), 0.0)
        return ang


def expand_all(
    polygons_m: list[np.ndarray], clearance_m: float | np.ndarray, sides: int = 8
) -> list[np.ndarray]:
    """Each polygon (K_i, 2) grown into the region the centre of mass must not enter.

    Parameters
    ----------
    polygons_m : list of (K_i, 2)
    clearance_m : float or (F, 2)
        A radius [m]: the polygon is offset by it (:func:`contract.geometry.expand_polygon`, with a
        circumscribing ``sides``-gon). Or the footprint of the formation relative to its centre
        of mass, a convex point set (F, 2) [m] (:func:`agent.formation.footprint_m`): the
        polygon becomes the Minkowski sum polygon (+) (-footprint), exactly the centres of mass
        at which the (non-rotating) footprint would overlap it.

    Degenerate results (clearance 0 on a point or segment) are dropped: they have no interior.
    """
    shape = None
    if np.ndim(clearance_m) != 0:
        shape = np.asarray(clearance_m, dtype=float)
        if shape.ndim != 2 or shape.shape[1] != 2 or not np.all(np.isfinite(shape)):
            raise ValueError(f"clearance_m: expected a radius or a finite (F, 2) footprint, got {shape}")
    out = []
    neg_hull = None  # the reflected footprint's hull: the same for every polygon of the call
    for k, poly in enumerate(polygons_m):
        p = np.asarray(poly, dtype=float)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"polygons_m[{k}]: expected shape (K, 2), got {p.shape}")
        key = (p.tobytes(), shape.tobytes() if shape is not None else float(clearance_m), sides)
        e = _EXPANDED.get(key)
        if e is None:
            if shape is not None:
                if neg_hull is None:
                    neg_hull = convex_hull(-shape)
                e = minkowski_sum_convex(convex_hull(p), neg_hull)
            else:
                e = expand_polygon(p, float(clearance_m), sides)
            e.setflags(write=False)
            _EXPANDED[key] = e
            if len(_EXPANDED) > _EXPANDED_MAX:
                _EXPANDED.popitem(last=False)
        else:
            _EXPANDED.move_to_end(key)
        if len(e) >= 3:
            out.append(e)
    return out


# Memo of expansions: the map's polygons and the clearances change rarely, while the path is
# checked every step. A pure cache (same input, same output), bounded in size.
_EXPANDED: OrderedDict[tuple, np.ndarray] = OrderedDict()
_EXPANDED_MAX = 4096
_HALFPLANES: OrderedDict[bytes, tuple[np.ndarray, np.ndarray]] = OrderedDict()


def _halfplanes_memo(poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    key = poly.tobytes()
    hp = _HALFPLANES.get(key)
    if hp is None:
        hp = halfplanes(poly)
        _HALFPLANES[key] = hp
        if len(_HALFPLANES) > _EXPANDED_MAX:
            _HALFPLANES.popitem(last=False)
    else:
        _HALFPLANES.move_to_end(key)
    return hp


class _Obstacles:
    """Expanded polygons in half-plane form with bounding boxes (built once per query)."""

    def __init__(self, expanded: list[np.ndarray]) -> None:
        self.polys = expanded
        self.hp = [_halfplanes_memo(p) for p in expanded]
        self.lo = np.array([p.min(axis=0) for p in expanded]).reshape(-1, 2)
        self.hi = np.array([p.max(axis=0) for p in expanded]).reshape(-1, 2)

    def depth(self, points_m: np.ndarray) -> np.ndarray:
        """(M, P) depth of each point in each polygon."""
        if not self.polys:
            return np.zeros((len(points_m), 0))
        # depth_in_convex with the half-planes built once (the same numbers, without rebuilding them)
        p = np.asarray(points_m, dtype=float)
        return np.stack([np.min(c[None, :] - p @ n.T, axis=1) for n, c in self.hp], axis=1)

    def blocked(self, a_m: np.ndarray, b_m: np.ndarray, eps: float) -> np.ndarray:
        """(S,) bool: segment a -> b enters some polygon deeper than eps."""
        out = np.zeros(len(a_m), dtype=bool)
        seg_lo, seg_hi = np.minimum(a_m, b_m), np.maximum(a_m, b_m)
        for k, (n, c) in enumerate(self.hp):
            overlap = np.all(seg_hi > self.lo[k] + eps, axis=1) & np.all(seg_lo < self.hi[k] - eps, axis=1)
            cand = ~out & overlap
            idx = np.flatnonzero(cand)
            if len(idx):
                out[idx] = segments_enter_convex(a_m[idx], b_m[idx], n, c, eps)
        return out


def _escape_point(start: np.ndarray, obs: _Obstacles, eps: float) -> np.ndarray | None:
    """Nearest point just outside every expanded polygon containing ``start``, reachable by a
    straight segment that enters no other polygon and goes no deeper into a containing one than
    ``start`` is; None if there is none."""
    depth = obs.depth(start[None])[0]
    containing = np.flatnonzero(depth > eps)
    cands = []
    for k in containing:
        n, c = obs.hp[k]
        # Leave polygon k through edge j: q = start + (c_j - n_j.start + margin) n_j.
        cands.append(start[None] + (c - n @ start + ESCAPE_MARGIN_M)[:, None] * n)
    q = np.concatenate(cands)
    free = np.all(obs.depth(q) <= eps, axis=1)
    # never deeper on the way out: leaving one polygon through a far edge line can cross the
    # interior of a containing polygon (the waiting rule, free_arc_length, would never let the
    # reference follow it)
    start_q = np.repeat(start[None], len(q), axis=0)
    for k in containing:
        n, c = obs.hp[k]
        free &= ~segments_clip_convex(start_q, q, n, c, float(depth[k]) + eps)[2]
    others = [k for k in range(len(obs.polys)) if k not in set(containing.tolist())]
    sub = _Obstacles([obs.polys[k] for k in others])
    free &= ~sub.blocked(start_q, q, eps)
    if not np.any(free):
        return None
    q = q[free]
    return q[int(np.argmin(np.hypot(*(q - start).T)))]


def plan(
    start_m: np.ndarray,
    goal_m: np.ndarray,
    polygons_m: list[np.ndarray],
    clearance_m: float | np.ndarray,
    *,
    sides: int = 8,
    eps: float = EPS_M,
) -> Path | None:
    """Shortest path for the centre of mass around the expanded polygons.

    Parameters
    ----------
    start_m, goal_m : (2,)
        If the start lies inside expanded polygons (the map grew around the formation), the path
        first leaves them: straight out through the nearest edge line of a containing polygon,
        to a point ``ESCAPE_MARGIN_M`` outside all of them, reachable without entering any other
        polygon; then it continues as usual. None if no such exit exists.
    polygons_m : list of (K_i, 2)
        Memorised convex obstacles (CCW or any order; they are hulled).
    clearance_m : float or (F, 2)
        Expansion radius (the centre of mass keeps at least this distance from every polygon)
        or the formation's footprint around its centre of mass (see :func:`expand_all`).
    sides : int
        Sides of the circumscribing regular polygon used for the expansion.
    eps : float
        Length tolerance of every predicate [m].

    Returns
    -------
    Path, or None when the goal lies inside an expanded polygon or is unreachable.
    """
    start = np.asarray(start_m, dtype=float)
    goal = np.asarray(goal_m, dtype=float)
    if start.shape != (2,) or not np.all(np.isfinite(start)):
        raise ValueError(f"start_m: expected a finite (2,) array, got {start.shape}")
    if goal.shape != (2,) or not np.all(np.isfinite(goal)):
        raise ValueError(f"goal_m: expected a finite (2,) array, got {goal.shape}")
    obs = _Obstacles(expand_all(polygons_m, clearance_m, sides))
    if np.any(obs.depth(goal[None]) > eps):
        return None
    prefix: list[np.ndarray] = []
    if np.any(obs.depth(start[None]) > eps):
        exit_point = _escape_point(start, obs, eps)
        if exit_point is None:
            return None
        prefix, start = [start], exit_point
    if not obs.blocked(start[None], goal[None], eps)[0]:
        return Path(np.array([*prefix, start, goal]))

    # Nodes: start, goal and every expanded vertex not inside another expanded polygon, with
    # each vertex's neighbours on its polygon (start and goal have none: NaN).
    verts = np.concatenate(obs.polys) if obs.polys else np.zeros((0, 2))
    prev = np.concatenate([np.roll(p, 1, axis=0) for p in obs.polys]) if obs.polys else verts
    nxt = np.concatenate([np.roll(p, -1, axis=0) for p in obs.polys]) if obs.polys else verts
    ok = np.all(obs.depth(verts) <= eps, axis=1)
    both_ends = np.full((2, 2), np.nan)
    nodes = np.concatenate([start[None], goal[None], verts[ok]])
    prev = np.concatenate([both_ends, prev[ok]])
    nxt = np.concatenate([both_ends, nxt[ok]])
    n = len(nodes)
    # Visibility graph over all pairs i < j (segments that enter no polygon deeper than eps).
    i, j = np.triu_indices(n, k=1)
    d = nodes[j] - nodes[i]
    length = np.hypot(*d.T)
    keep = length > eps
    i, j, d, length = i[keep], j[keep], d[keep], length[keep]
    # Tangent-graph pruning: an edge of a shortest path leaves each polygon vertex it touches
    # along a supporting line of that polygon, i.e. both polygon neighbours of the vertex lie on
    # one side of the edge's line (within eps). A necessary condition, so pruning by it keeps
    # every shortest path; it removes most pairs before the expensive blocking test.
    unit = d / length[:, None]
    tangent = np.ones(len(i), dtype=bool)
    for end in (i, j):
        sp = cross2(unit, prev[end] - nodes[end])
        sn = cross2(unit, nxt[end] - nodes[end])
        polygon_vertex = np.isfinite(sp)
        one_side = (np.minimum(sp, sn) >= -eps) | (np.maximum(sp, sn) <= eps)
        tangent &= ~polygon_vertex | one_side
    i, j, length = i[tangent], j[tangent], length[tangent]
    visible = ~obs.blocked(nodes[i], nodes[j], eps)
    i, j, length = i[visible], j[visible], length[visible]
    from scipy.sparse import coo_matrix  # loaded on the first plan, not with every configuration
    from scipy.sparse.csgraph import dijkstra

    graph = coo_matrix((length, (i, j)), shape=(n, n)).tocsr()
    dist, pred = dijkstra(graph, directed=False, indices=0, return_predecessors=True)
    if not np.isfinite(dist[1]):
        return None
    order = [1]
    while order[-1] != 0:
        order.append(int(pred[order[-1]]))
    return Path(np.array([*prefix, *nodes[order[::-1]]]))


def path_blocked(
    path: Path | np.ndarray,
    polygons_m: list[np.ndarray],
    clearance_m: float | np.ndarray,
    *,
    sides: int = 8,
    eps: float = PATH_CHECK_EPS_M,
) -> bool:
    """True if some segment of the path enters an expanded polygon deeper than ``eps``.

    Parameters
    ----------
    path : Path or (K, 2)
        The path still to be travelled (its first point is usually the current reference).
        Polygons that contain the first point do not block the first segment (the formation is
        already inside; :func:`plan` leaves by the shortest exit).
    polygons_m, clearance_m, sides
        As for :func:`plan`.
    eps : float
        Default ``PATH_CHECK_EPS_M`` (> the planner's), so a path is not blocked by the map it
        was planned on.
    """
    pts = path.points_m if isinstance(path, Path) else np.asarray(path, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"path: expected shape (K, 2), got {pts.shape}")
    obs = _Obstacles(expand_all(polygons_m, clearance_m, sides))
    if len(pts) < 2 or not obs.polys:
        return False
    a, b = pts[:-1], pts[1:]
    moving = np.hypot(*(b - a).T) > 0
    if np.any(obs.blocked(a[1:][moving[1:]], b[1:][moving[1:]], eps)):
        return True
    # First segment: a polygon that already contains the first point at depth d0 (the planner's
    # escape segment, or a map that grew around the formation) blocks it only if it leads deeper
    # than d0 + eps; the same rule as free_arc_length's, so a path that the waiting rule would
    # never let the reference follow is replanned rather than waited on for ever.
    if not moving[0]:
        return False
    depth0 = obs.depth(pts[:1])[0]
    lo, hi = np.minimum(a[0], b[0]), np.maximum(a[0], b[0])
    near = np.all(hi > obs.lo + eps, axis=1) & np.all(lo < obs.hi - eps, axis=1)  # bounding boxes
    for k in np.flatnonzero(near):
        n, c = obs.hp[k]
        d0 = float(depth0[k])
        if segments_clip_convex(a[:1], b[:1], n, c, eps if d0 <= eps else d0 + eps)[2][0]:
            return True
    return False


def free_arc_length(
    path: Path,
    sigma_m: float,
    polygons_m: list[np.ndarray],
    clearance_m: float | np.ndarray,
    *,
    sides: int = 8,
    eps: float = PATH_CHECK_EPS_M,
) -> float:
    """How far along the path the centre of mass may go with the given clearance.

    The first arc length after ``sigma_m`` at which the path enters an expanded polygon deeper
    than ``eps``; ``path.length_m`` if it never does. For a polygon that already contains the
    point at ``sigma_m`` at depth d0 (the formation is too large for where it is), the limit is
    where the path would go deeper than d0 + eps: it may move out or along, never further in
    (the set {depth > d0} is the polygon shrunk by d0, clipped like any other). With the
    footprint at the formation's *current* scale (:func:`agent.formation.footprint_m`) this is
    where the reference must stop until the formation has shrunk
    (``TrajectoryTimer.step(stop_at_m=...)``).
    """
    here = path.point_at(sigma_m)
    k = int(np.searchsorted(path.cumulative_m, sigma_m, side="right"))
    pts = np.vstack([here, path.points_m[k:]])
    base = np.concatenate([[float(np.clip(sigma_m, 0.0, path.length_m))], path.cumulative_m[k:]])
    obs = _Obstacles(expand_all(polygons_m, clearance_m, sides))
    if len(pts) < 2 or not obs.polys:
        return path.length_m
    depth_here = obs.depth(here[None])[0]
    a, b = pts[:-1], pts[1:]
    seg_len = np.diff(base)
    first = path.length_m
    # Only polygons whose bounding box (grown by -eps if eps < 0: tol >= eps below) some segment's
    # box touches can be entered deeper than tol; the others are skipped, the rest clipped as before.
    margin = max(0.0, -eps)
    seg_lo, seg_hi = np.minimum(a, b), np.maximum(a, b)
    near = np.any(np.all(seg_hi[:, None] >= obs.lo[None] - margin, axis=2)
                  & np.all(seg_lo[:, None] <= obs.hi[None] + margin, axis=2), axis=0)
    for k_poly, (n, c) in enumerate(obs.hp):
        if not near[k_poly]:
            continue
        tol = eps if depth_here[k_poly] <= eps else float(depth_here[k_poly]) + eps
        lo, _, enters = segments_clip_convex(a, b, n, c, tol)
        if np.any(enters):
            j = int(np.flatnonzero(enters)[0])
            first = min(first, float(base[j] + lo[j] * seg_len[j]))
    return first


class Replanner:
    """Keeps the current path for the centre of mass and replans when the map blocks it.

    Section 4.2: unknown space is free, so the first path is the straight line; whenever the
    remaining path enters the expanded map, a new shortest path is planned from the current
    position. Two clearances are tried: the nominal formation's (so it keeps its size where the
    detour is short) and the shrunken formation's (through passages only it fits); the nominal
    path is taken if it is at most ``detour_factor`` times longer.

    Parameters
    ----------
    goal_m : (2,)
    clearance_m : float or (F, 2)
        Clearance of the shrunken formation: a radius (:func:`agent.formation.planning_clearance_m`)
        or its footprint (:func:`agent.formation.footprint_m`), see :func:`expand_all`.
    nominal_clearance_m : float or (F, 2), optional
        Clearance of the full-size formation; None plans with ``clearance_m`` only.
    detour_factor : float
        Accept the nominal-clearance path if length <= detour_factor * shrunken path length.
    sides : int
        Sides of the expansion polygon.
    check_clearances_m : (tight, nominal), optional
        The clearances :meth:`blocked` checks a path planned with ``clearance_m`` (resp.
        ``nominal_clearance_m``) against: smaller by what the follower may cut from it (the
        reference's rounded corners, ``timing.corner_reserve_m``), so a path is not reported
        blocked by the map it was planned on. None: the planning clearances.
    """

    def __init__(
        self,
        goal_m: np.ndarray,
        clearance_m: float | np.ndarray,
        *,
        nominal_clearance_m: float | np.ndarray | None = None,
        detour_factor: float = 1.2,
        sides: int = 8,
        check_clearances_m: tuple[float | np.ndarray, float | np.ndarray | None] | None = None,
    ) -> None:
        goal = np.asarray(goal_m, dtype=float)
        if goal.shape != (2,) or not np.all(np.isfinite(goal)):
            raise ValueError(f"goal_m: expected a finite (2,) array, got {goal.shape}")
        if np.ndim(clearance_m) == 0 and not clearance_m >= 0.0:
            raise ValueError(f"clearance_m: expected >= 0, got {clearance_m}")
        if not detour_factor >= 1.0:
            raise ValueError(f"detour_factor: expected >= 1, got {detour_factor}")
        self.goal_m = goal
        self.clearance_m = clearance_m
        self.nominal_clearance_m = nominal_clearance_m
        self.detour_factor = detour_factor
        self.sides = sides
        self.path: Path | None = None
        self.path_clearance_m = clearance_m  # the clearance the current path was planned with
        self._checks = check_clearances_m
        self.check_clearance_m = self._check_for(clearance_m)  # ... and the one it is checked with
        self.replans = 0  # plans after the first
        self.failures = 0  # plans that found no path (the old path, if any, is kept)

    def update(self, position_m: np.ndarray, remaining: Path | np.ndarray | None, polygons_m: list) -> bool:
        """Replan if there is no path yet or the remaining path is blocked.

        Parameters
        ----------
        position_m : (2,)
            Where a new path starts (the formation's centre of mass).
        remaining : Path or (K, 2) or None
            The part of the current path still to be travelled (e.g.
            :meth:`agent.timing.TrajectoryTimer.remaining_path`); None: the whole current path.
        polygons_m : list of (K_i, 2)
            The memorised map.

        Returns
        -------
        bool : True if ``self.path`` is new.
        """
        if self.path is not None and not self.blocked(remaining, polygons_m):
            return False
        new, clearance = self.candidate(np.asarray(position_m, dtype=float), polygons_m)
        if new is None:
            return False
        self.accept(new, clearance)
        return True

    def blocked(self, remaining: Path | np.ndarray | None, polygons_m: list) -> bool:
        """Whether the remaining path (None: the whole current path) enters the expanded map."""
        rest = self.path if remaining is None else remaining
        return rest is None or path_blocked(rest, polygons_m, self.check_clearance_m, sides=self.sides)

    def _check_for(self, clearance_m: float | np.ndarray) -> float | np.ndarray:
        if self._checks is None:
            return clearance_m
        return self._checks[1] if clearance_m is self.nominal_clearance_m else self._checks[0]

    def candidate(self, start_m: np.ndarray, polygons_m: list) -> tuple[Path | None, float | np.ndarray]:
        """A new path from ``start_m`` and the clearance it was planned with, without adopting
        it; a plan that finds no path counts in ``failures`` (the old path, if any, is kept)."""
        new, clearance = self._plan(np.asarray(start_m, dtype=float), polygons_m)
        if new is None:
            self.failures += 1
        return new, clearance

    def accept(self, path: Path, clearance_m: float | np.ndarray) -> None:
        """Adopt ``path`` (planned with ``clearance_m``) as the current path."""
        if self.path is not None:
            self.replans += 1
        self.path, self.path_clearance_m = path, clearance_m
        self.check_clearance_m = self._check_for(clearance_m)

    def _plan(self, start: np.ndarray, polygons_m: list) -> tuple[Path | None, float]:
        tight = plan(start, self.goal_m, polygons_m, self.clearance_m, sides=self.sides)
        if self.nominal_clearance_m is None or tight is None:
            return tight, self.clearance_m
        wide = plan(start, self.goal_m, polygons_m, self.nominal_clearance_m, sides=self.sides)
        if wide is not None and wide.length_m <= self.detour_factor * tight.length_m + 1e-9:
            return wide, self.nominal_clearance_m
        return tight, self.clearance_m
