"""Trajectory timing: the COM reference r_rc(.|t) moving along the planned path.

Section 4.2 of the paper: the robots plan the velocity along the path from the MPC schemes'
own predicted formation and tracking errors, so the reference moves slower where the path is
harder to traverse. Here the reference is a point at arc length sigma on the path, with speed

    v_cap(k)  = (v_max - |ds/dt|(k) rho) f(k)                             (robots' limit)
    f(k)      = max(f_min, 1 / (1 + e_f(k)/e_f0 + e_t(k)/e_t0 + |ds/dt|(k)/w0))
    v_to(v_c, d) = -a T/2 + sqrt((v_c + a T/2)^2 + 2 a d)   (discrete braking curve: reach
                                                             speed v_c within distance d)
    v(k+1)    = min(clip(v_cap(k), v(k) - a T, v(k) + a T),
                    v_to(0, L - sigma(k)), min_{corners c ahead} v_to(v_c, sigma_c - sigma(k)))
    sigma(k+1) = sigma(k) + T v(k+1)

where e_f, e_t are the predicted formation and tracking errors, ds/dt the formation's scale
rate (robots at distance rho from the centre move |ds/dt| rho faster than it), and v_c the
speed allowed at a corner turning by theta: v_corner + (v_max - v_corner) max(cos theta, 0).
Corner and end limits take priority over the acceleration bound only through the braking
curves, which are built with the same deceleration a, so they never ask for more.

Corners are taken per cluster (``corner_cluster_m`` > 0; 0: per vertex): consecutive vertices
closer than ``corner_cluster_m`` to each other (the expansion of an obstacle by an octagon splits
one turn into several vertices) share the speed of their whole turn, theta = sum of the
cluster's turning angles (capped at pi).

Corners are rounded (``corner_reserve_m`` > 0, issue 15): each vertex of a path becomes a
circular arc that stays within the reserve of it (:func:`round_corners`), so the reference turns
on a curve the formation can follow instead of in one point, and the MPC need not cut the corner
to follow it. On an arc of radius R the speed is at most sqrt(a R) (centripetal acceleration
within a) and v_c(theta) of its corner's cluster where the corner was (its middle); the reserve
is taken from the planning margin, so the navigator checks paths for being blocked with
``margin_m - corner_reserve_m`` (its waiting rule keeps half the margin on the rounded path).

With ``replan_lead_in`` (off: a replanned path is followed from the reference's projection onto
it at the present speed, as before issue 15) a replan never makes the reference jump. The new
path is joined to the old one where the
reference can turn onto it (:meth:`TrajectoryTimer.set_path` with ``lead_in_m``: along the old
path for that arc length, then the new path); at the junction, where the direction turns by
theta in one period, the speed is at most

    v_j(theta) = min(v_c(theta), a T / (2 sin(theta / 2)))            (|Δv| = 2 v sin(theta/2) <= a T)

from one period before it (theta: the turns at it and just behind it), and over the steps that
cross it the discrete acceleration |r(k+1) - 2 r(k) + r(k-1)| / T^2 is held at or below a (the
step is shortened or lengthened within the speed bounds until it is); so it is on an arc's chords.
"""

from __future__ import annotations

import numpy as np

from agent.planning import Path
from contract.config.navigation import TimingConfig

ARC_STEP_RAD = np.pi / 12  # [rad] a rounded corner's arc is drawn in chords of at most 15 degrees
MERGE = 0.2  # fraction of the reserve: vertices closer than this to the one before them are one corner


def round_corners(points_m: np.ndarray, reserve_m: float, sharp: np.ndarray | None = None, *,
                  a_m_s2: float | None = None, ts_s: float | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The polyline with each inner vertex replaced by a circular arc that stays within
    ``reserve_m`` of it: the reference turns on a curve the formation can follow instead of in
    one point, and cuts the corner by at most the reserve, never more.

    An arc of radius R tangent to both legs of a turn theta, drawn as n chords of angle
    delta = theta / n between points on the arc, lies at most R (1 - cos(delta/2) cos(theta/2))
    from the legs (the chord nearest the corner), so with

        R = reserve / (2 - cos(theta/2) - cos(delta/2)),   tangent length t = R tan(theta/2)

    it stays within the reserve ((1 - a)(1 - b) >= 0); t is capped at half of each adjacent leg
    (R shrinks with it: the deviation only gets smaller). delta is at most 15 degrees, and with
    ``a_m_s2`` and ``ts_s`` at most T sqrt(a / R): at the arc's speed sqrt(a R) the reference
    crosses a chord per period, so the turn at a vertex, 2 v sin(delta/2) <= a T, keeps the
    discrete acceleration within a.

    Parameters
    ----------
    points_m : (K, 2)
        The polyline (zero-length legs stay sharp).
    reserve_m : float
        The largest distance of the rounded polyline from ``points_m`` [m]; 0: unchanged.
    sharp : (K,) bool, optional
        Vertices kept as they are (e.g. a replan's junction, whose turn the timer holds).
    a_m_s2, ts_s : float, optional
        The reference's acceleration bound [m/s^2] and period [s], for the chords' angle.

    Returns
    -------
    points : (M, 2) the rounded polyline (the same first and last point)
    radius : (M,) each vertex's arc radius [m] (inf: not on an arc)
    source : (M,) the index of the input vertex each output vertex comes from
    """
    p = np.asarray(points_m, dtype=float)
    k = len(p)
    keep = np.zeros(k, dtype=bool) if sharp is None else np.asarray(sharp, dtype=bool)
    if k < 3 or reserve_m <= 0.0:
        return p.copy(), np.full(k, np.inf), np.arange(k)
    # A vertex closer than MERGE of the reserve to the one before it (a planner's escape point, a
    # junction next to a corner) is dropped: one corner split into two a millimetre apart would
    # be an arc of a millimetre, taken as slowly as a turn within one period. The polyline moves
    # by less than that, and the arcs are drawn within what is left of the reserve.
    merge = MERGE * reserve_m
    kept = [0]
    for j in range(1, k - 1):
        if keep[j] or np.hypot(*(p[j] - p[kept[-1]])) >= merge:
            kept.append(j)
    kept.append(k - 1)
    index = np.array(kept)
    if len(index) < k:
        pts, radius, source = round_corners(p[index], reserve_m - merge, keep[index], a_m_s2=a_m_s2,
                                            ts_s=ts_s)
        return pts, radius, index[source]
    reserve_m -= merge
    d = np.diff(p, axis=0)
    length = np.hypot(*d.T)
    out, radius, source = [p[:1]], [[np.inf]], [[0]]
    for j in range(1, k - 1):
        l0, l1 = length[j - 1], length[j]
        theta = 0.0
        if not keep[j] and l0 > 1e-9 and l1 > 1e-9:
            u0, u1 = d[j - 1] / l0, d[j] / l1
            theta = float(np.arccos(np.clip(u0 @ u1, -1.0, 1.0)))
        if theta < 1e-6 or theta > np.pi - 1e-3:  # kept, straight on, or a turn back on the spot
            out.append(p[j:j + 1]), radius.append([np.inf]), source.append([j])
            continue
        r, delta = 0.0, ARC_STEP_RAD
        for _ in range(2):  # the chords' angle depends on R, R (weakly) on it
            n = int(np.ceil(theta / delta - 1e-9))
            r = reserve_m / (2.0 - np.cos(0.5 * theta) - np.cos(0.5 * theta / n))
            t = min(r * np.tan(0.5 * theta), 0.5 * l0, 0.5 * l1)
            r = t / np.tan(0.5 * theta)
            if a_m_s2 is not None and ts_s is not None:
                delta = min(ARC_STEP_RAD, 0.5 * ts_s * np.sqrt(a_m_s2 / r))
        n = int(np.ceil(theta / delta - 1e-9))
        left = 1.0 if u0[0] * u1[1] - u0[1] * u1[0] > 0.0 else -1.0
        centre = p[j] - t * u0 + r * left * np.array([-u0[1], u0[0]])
        phi = np.arctan2(*(p[j] - t * u0 - centre)[::-1]) + left * (theta / n) * np.arange(n + 1)
        arc = centre + r * np.c_[np.cos(phi), np.sin(phi)]
        # two arcs that share a leg meet at its middle: one point, not two a rounding error apart
        # (the direction between them would be noise, and a turn of noise a real one)
        first = 1 if np.hypot(*(arc[0] - out[-1][-1])) < 1e-9 else 0
        out.append(arc[first:])
        radius.append(np.full(n + 1 - first, r)), source.append(np.full(n + 1 - first, j))
    out.append(p[-1:]), radius.append([np.inf]), source.append([k - 1])
    return np.concatenate(out), np.concatenate(radius), np.concatenate(source).astype(int)


class TrajectoryTimer:
    """Moves the COM reference along a path, stepped once per T_s.

    Parameters
    ----------
    start_m : (2,)
        Where the reference starts (and stays while there is no path).
    ts_s : float
        T_s [s].
    horizon : int
        H; :meth:`step` returns H + 1 points.
    config : TimingConfig
    formation_radius_m : float
        rho: largest robot distance from the centre of mass at scale 1 (scale changes move the
        outer robots this much faster per unit of ds/dt).
    path : Path or (K, 2), optional
        An a-priori path (from configuration: the hardware experiment's set-up).
    """

    def __init__(
        self,
        start_m: np.ndarray,
        ts_s: float,
        horizon: int,
        config: TimingConfig | None = None,
        *,
        formation_radius_m: float = 0.0,
        path: Path | np.ndarray | None = None,
    ) -> None:
        start = np.asarray(start_m, dtype=float)
        if start.shape != (2,) or not np.all(np.isfinite(start)):
            raise ValueError(f"start_m: expected a finite (2,) array, got {start.shape}")
        if not ts_s > 0.0:
            raise ValueError(f"ts_s: expected > 0, got {ts_s}")
        if horizon < 1:
            raise ValueError(f"horizon: expected >= 1, got {horizon}")
        if formation_radius_m < 0.0:
            raise ValueError(f"formation_radius_m: expected >= 0, got {formation_radius_m}")
        self.config = config or TimingConfig()
        self.ts_s, self.horizon = ts_s, horizon
        self.rho_m = formation_radius_m
        self.path: Path = Path(start[None])
        self.sigma_m = 0.0  # arc length of the reference on the path
        self.speed_m_s = 0.0
        self._radius = np.full(2, np.inf)  # (K,) arc radius at each vertex of the path (inf: none) [m]
        self._turn = np.zeros(2)  # (K,) the turn of the corner cluster each vertex belongs to [rad]
        self._corner_s = np.zeros(0)
        self._corner_v = np.zeros(0)
        self._corner_lead = np.zeros(0)
        self._chord_v = np.full(1, np.inf)  # (K-1,) the speed cap on each chord of an arc [m/s]
        self._has_arcs = False
        self._junctions: list[float] = []  # arc lengths of replan junctions on the path
        self._prev_m = start.copy()  # r_rc one period ago (the discrete acceleration's third point)
        self.junction_violations = 0  # junction steps whose acceleration bound could not be held
        if path is not None:
            self.set_path(path)

    # -- path ------------------------------------------------------------------------------
    def set_path(self, path: Path | np.ndarray, keep_progress: bool = True, lead_in_m: float = 0.0) -> None:
        """Follow a new path; the reference continues from its projection onto it.

        Parameters
        ----------
        path : Path or (K, 2)
        keep_progress : bool
            True: start at the point of the new path closest to the current reference (a
            replanned path starts where the formation is). False: start at its beginning.
        lead_in_m : float
            > 0: the new path starts at :meth:`point_ahead` (lead_in_m) (see
            :meth:`lead_in_for`); the reference first goes on along the current path for that
            arc length, then turns onto the new one at the junction [m].
        """
        new = path if isinstance(path, Path) else Path(np.asarray(path, dtype=float))
        here = self.position_m
        # A junction of an earlier replan that is still ahead becomes an ordinary vertex of the
        # new lead-in (taken at its cluster's corner speed), unless it is being crossed now
        # (the reference has braked for it): that one stays held, with the newest.
        carried = self._carried_m(lead_in_m)
        self._junctions = []
        if lead_in_m > 0.0:
            new, radius, turn, junction = self._join(new.points_m, lead_in_m)
            self._junctions = [*carried, junction]
            keep_progress = False
        else:
            k = len(new.points_m)
            new, radius, turn = self._shape(new.points_m, np.full(k, np.inf), np.full(k, np.nan),
                                            np.zeros(k, dtype=bool))
            if self.speed_m_s > 0.0 and self.config.replan_lead_in:
                self._junctions = [0.0 if not keep_progress else new.project(here)]
        self.path, self._radius, self._turn = new, radius, turn
        self.sigma_m = new.project(here) if keep_progress else 0.0
        self._corner_s = new.cumulative_m[1:-1].copy()
        # Corner speeds: v_c = v_corner + (v_max - v_corner) max(cos theta, 0) per cluster, and on
        # a rounded corner's arc at most sqrt(a R); with replan_lead_in off no junction is held and a
        # corner asks for v_c as it is.
        self._corner_v = self._corner_speeds(new, radius, turn)
        if self.config.replan_lead_in:
            self._corner_v = np.maximum(self._corner_v, self._reachable_m_s(self._corner_s - self.sigma_m))
        self._corner_lead = np.zeros(len(self._corner_s))  # [m] reach the speed this far before the vertex
        for junction in self._junctions:
            # The junction: the direction turns in one period, so |Δv| = 2 v sin(theta/2) <= a T;
            # the step that crosses it must already be that slow, so its speed holds from one
            # period before it.
            near = np.abs(self._corner_s - junction) < 1e-9
            for j in np.flatnonzero(near):
                v_j = self.junction_speed_m_s(self._junction_turn_rad(new, junction))
                self._corner_v[j] = min(self._corner_v[j], v_j)
                self._corner_lead[j] = self._corner_v[j] * self.ts_s
        # On an arc the speed of its vertices holds all along it, not only at them (between two
        # vertices the braking curves would let it rise and fall again): each chord is capped.
        r0 = np.where(np.isfinite(radius), radius, -1.0)[:-1]
        r1 = np.where(np.isfinite(radius), radius, -2.0)[1:]  # a chord: both ends on one arc
        seg = np.diff(new.cumulative_m)
        chord = (np.abs(r0 - r1) <= 1e-9 * np.minimum(np.abs(r0), 1.0)) & (
            seg <= 2.0 * r0 * np.sin(0.5 * ARC_STEP_RAD) + 1e-9)
        v = np.concatenate([[np.inf], self._corner_v, [np.inf]])
        self._chord_v = np.where(chord, np.minimum(v[:-1], v[1:]), np.inf)
        self._has_arcs = bool(np.isfinite(self._chord_v).any())

    def _junction_turn_rad(self, path: Path, junction_m: float) -> float:
        """The turn at a junction and at every vertex closer behind it than two periods at its
        junction speed (a short leg after it, or the start of an arc, turns within the same
        steps), capped at pi [rad]."""
        theta, cum = path.turn_angles_rad(), path.cumulative_m
        at = np.abs(cum - junction_m) < 1e-9
        turn = float(theta[at].sum())
        window = 2.0 * self.ts_s * self.junction_speed_m_s(min(turn, np.pi))
        near = (cum > junction_m + 1e-9) & (cum <= junction_m + window)
        return min(turn + float(theta[near].sum()), np.pi)

    def _shape(self, points_m: np.ndarray, radius_m: np.ndarray, turn_rad: np.ndarray, sharp: np.ndarray
               ) -> tuple[Path, np.ndarray, np.ndarray]:
        """The path the reference follows: ``points_m`` (K, 2) with every vertex not ``sharp``
        rounded within ``corner_reserve_m`` (:func:`round_corners`). Returns it, each vertex's arc
        radius [m] (a sharp vertex keeps ``radius_m``'s entry) and the turn [rad] of the corner
        cluster whose speed v_c(theta) holds at it: found on ``points_m`` before rounding (the arcs
        shorten the legs between corners, which must not join corners that were apart), on an arc
        at its middle vertex only (0 elsewhere), a sharp vertex keeps ``turn_rad``'s entry unless
        it is NaN."""
        before = Path(points_m)
        turns = np.zeros(len(before.points_m))
        turns[1:-1] = self._cluster_turns_rad(before)
        turns = np.where(np.isnan(turn_rad), turns, turn_rad)
        pts, radius, source = round_corners(points_m, self.config.corner_reserve_m, sharp,
                                            a_m_s2=self.config.a_max_m_s2, ts_s=self.ts_s)
        out = turns[source]
        # an arc takes its corner's speed v_c(theta) where the corner was, at its middle vertex (or
        # its two middle ones), and is otherwise bounded by its curvature (:meth:`_corner_speeds`)
        arc = np.isfinite(radius)
        for j in np.unique(source[arc]):
            members = np.flatnonzero(arc & (source == j))
            n = len(members)
            middle = members[[(n - 1) // 2, n // 2]]
            out[np.setdiff1d(members, middle)] = 0.0
        radius = np.where(arc, radius, np.asarray(radius_m, float)[source])
        return Path(pts), radius, out

    def _join(self, new_m: np.ndarray, lead_m: float) -> tuple[Path, np.ndarray, np.ndarray, float]:
        """The current path for ``lead_m`` ahead of the reference (as it is: already shaped), then
        ``new_m`` (K, 2) from its second point, rounded except at the junction; returns the joined
        path, its vertices' arc radii and cluster turns (:meth:`_shape`) and the junction's arc
        length [m]."""
        lead, lead_radius, lead_turn = self._lead_points(lead_m)
        pts = np.vstack([lead, new_m[1:]])
        sharp = np.zeros(len(pts), dtype=bool)
        sharp[:len(lead)] = True  # the lead-in is the current path as it is, up to the junction
        radius = np.concatenate([lead_radius, np.full(len(new_m) - 1, np.inf)])
        turn = np.concatenate([lead_turn[:-1], np.full(len(new_m), np.nan)])  # the junction: found anew
        joined, radius, turn = self._shape(pts, radius, turn, sharp)
        return joined, radius, turn, float(np.hypot(*np.diff(lead, axis=0).T).sum())

    def _carried_m(self, lead_m: float) -> list[float]:
        """Arc lengths from the reference of the junctions it is crossing now (within a period
        either side, and before a lead-in of ``lead_m``): held with a new junction [m]."""
        step = (self.speed_m_s + self.config.a_max_m_s2 * self.ts_s) * self.ts_s + 1e-9
        return [j - self.sigma_m for j in self._junctions
                if -step <= j - self.sigma_m <= min(step, lead_m - 1e-9)]

    def _corner_speeds(self, path: Path, radius_m: np.ndarray, turn_rad: np.ndarray) -> np.ndarray:
        """(K-2,) the speed allowed at each inner vertex: its cluster's corner speed v_c(theta), and
        on an arc of radius R at most sqrt(a R) (centripetal acceleration within a) and
        a T / (2 sin(delta/2)) for its turn delta (the discrete acceleration within a) [m/s]."""
        v = self.corner_speed_m_s(np.asarray(turn_rad, float)[1:-1])
        r = np.asarray(radius_m, float)[1:-1]
        arc = np.isfinite(r)
        if np.any(arc):
            a, ts = self.config.a_max_m_s2, self.ts_s
            theta = path.turn_angles_rad()[1:-1]

            def turned_within_a_period(turn: np.ndarray) -> np.ndarray:  # v_j: |Δv| = 2 v sin(turn/2) <= a T
                half = np.sin(0.5 * np.minimum(turn, np.pi))
                return np.where(half > 1e-12, a * ts / (2.0 * np.maximum(half, 1e-12)), np.inf)

            # an arc's whole turn (runs of vertices with the same radius): a short arc, crossed within
            # a period, needs only that much, however small its radius
            start = np.concatenate([[True], np.abs(np.diff(np.where(arc, r, -1.0))) > 1e-12])
            group = np.cumsum(start) - 1
            whole = np.bincount(group, weights=np.where(arc, theta, 0.0))[group]
            centripetal = np.maximum(np.sqrt(a * np.where(arc, r, 0.0)), turned_within_a_period(whole))
            v[arc] = np.minimum(v[arc], np.minimum(centripetal, turned_within_a_period(theta))[arc])
        return v

    def _cluster_turns_rad(self, path: Path) -> np.ndarray:
        """(K-2,) the turn of the cluster each inner vertex belongs to (capped at pi) [rad]."""
        theta = path.turn_angles_rad()[1:-1]
        s = path.cumulative_m[1:-1]
        out = theta.copy()
        if len(theta) == 0 or self.config.corner_cluster_m <= 0.0:  # 0: each vertex its own turn
            return out
        # clusters: runs of turning vertices whose neighbours are closer than corner_cluster_m
        gap = np.diff(s) >= self.config.corner_cluster_m
        labels = np.concatenate([[0], np.cumsum(gap)])
        for c in np.unique(labels):
            members = labels == c
            out[members] = min(float(theta[members].sum()), np.pi)
        return out

    def _reachable_m_s(self, d_m: np.ndarray) -> np.ndarray:
        """The lowest speed the reference can have at arc length d ahead, braking with a from its
        present speed (the inverse of the braking curve): a corner rule asking for less (a turn
        that a replan put right ahead) is raised to it rather than braking harder than a [m/s]."""
        a, ts, v = self.config.a_max_m_s2, self.ts_s, self.speed_m_s
        rest = (v + 0.5 * a * ts) ** 2 - 2.0 * a * np.maximum(np.asarray(d_m, float) - v * ts, 0.0)
        return np.maximum(np.sqrt(np.maximum(rest, 0.0)) - 0.5 * a * ts, 0.0) * (1.0 + 1e-9)

    def corner_speed_m_s(self, theta_rad: np.ndarray | float) -> np.ndarray:
        """v_c = v_corner + (v_max - v_corner) max(cos theta, 0) for a turn theta [m/s]."""
        cfg = self.config
        return cfg.v_corner_m_s + (cfg.v_max_m_s - cfg.v_corner_m_s) * np.maximum(np.cos(theta_rad), 0.0)

    def junction_speed_m_s(self, theta_rad: float) -> float:
        """v_j = min(v_c(theta), a T / (2 sin(theta/2))): the speed at which the velocity turns by
        theta within one period without exceeding the acceleration bound [m/s]."""
        half = np.sin(0.5 * min(abs(theta_rad), np.pi))
        lim = np.inf if half < 1e-12 else self.config.a_max_m_s2 * self.ts_s / (2.0 * half)
        return float(min(float(self.corner_speed_m_s(theta_rad)), lim))

    def arc_to_slow_m(self, v_to_m_s: float) -> float:
        """Arc length the reference needs from now to be at speed v_to at a point [m]: one period
        at the present speed, then the discrete braking curve (the inverse of v_to(v_c, d))."""
        a, ts, v = self.config.a_max_m_s2, self.ts_s, self.speed_m_s
        brake = ((v + 0.5 * a * ts) ** 2 - (v_to_m_s + 0.5 * a * ts) ** 2) / (2.0 * a)
        return max(brake, 0.0) + v * ts

    def point_ahead(self, lead_m: float) -> np.ndarray:
        """(2,) the point of the current path at arc length sigma + lead_m."""
        return self.path.point_at(self.sigma_m + lead_m)

    def heading_ahead(self, lead_m: float) -> np.ndarray | None:
        """(2,) unit direction of the current path at arc length sigma + lead_m (None: at rest
        on a path of zero length)."""
        p = self.path
        s = min(self.sigma_m + lead_m, p.length_m)
        i = int(np.clip(np.searchsorted(p.cumulative_m, s, side="right") - 1, 0, len(p.points_m) - 2))
        for k in list(range(i, len(p.points_m) - 1)) + list(range(i - 1, -1, -1)):
            d = p.points_m[k + 1] - p.points_m[k]
            n = float(np.hypot(*d))
            if n > 1e-12:
                return d / n
        return None

    def lead_in_for(self, new: Path, lead_m: float) -> tuple[float, float]:
        """For a new path starting at :meth:`point_ahead` (lead_m): the turn at the junction and
        the lead-in the joined path needs (lead_m suffices if >= it): every vertex of the joined
        path, the junction at v_j(theta) and the others at their cluster's corner speed, must be
        reachable from the present speed with the deceleration a.

        Returns
        -------
        (theta [rad], needed lead-in [m])
        """
        here = self.heading_ahead(lead_m)
        pts = new.points_m
        d = np.diff(pts, axis=0)
        n = np.hypot(*d.T)
        if here is None or self.speed_m_s == 0.0 or not np.any(n > 1e-12):
            return 0.0, 0.0
        out = d[int(np.argmax(n > 1e-12))] / n[n > 1e-12][0]
        theta = float(np.arccos(np.clip(here @ out, -1.0, 1.0)))
        if lead_m <= 0.0:
            return theta, self.arc_to_slow_m(self.junction_speed_m_s(theta))
        joined, radius, turn, junction = self._join(pts, lead_m)
        s = joined.cumulative_m[1:-1]
        v = np.maximum(self._corner_speeds(joined, radius, turn), self._reachable_m_s(s))
        at = np.zeros(len(s), dtype=bool)
        for j in [*self._carried_m(lead_m), junction]:
            near = np.abs(s - j) < 1e-9
            at |= near
            v[near] = np.minimum(v[near], self.junction_speed_m_s(self._junction_turn_rad(joined, j)))
        ahead = s - np.where(at, v * self.ts_s, 0.0)  # a junction's speed holds from one period before it
        # a vertex that may be passed at the present speed or faster needs no braking (one within
        # the next period, e.g. on an arc of the old path, is passed at that speed)
        slower = v < self.speed_m_s
        deficit = max([self.arc_to_slow_m(float(vi)) - si
                       for vi, si in zip(v[slower], ahead[slower], strict=True)], default=0.0)
        return theta, lead_m + max(deficit, 0.0)

    def _lead_points(self, lead_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M, 2) the current path from the reference to arc length sigma + lead_m, and (M,) the arc
        radius [m] and cluster turn [rad] of each of these points (inf and NaN at both ends)."""
        p, s0 = self.path, self.sigma_m
        s1 = min(s0 + lead_m, p.length_m)
        inner = (p.cumulative_m > s0 + 1e-12) & (p.cumulative_m < s1 - 1e-12)
        points = np.vstack([p.point_at(s0), p.points_m[inner], p.point_at(s1)])
        return (points, np.concatenate([[np.inf], self._radius[inner], [np.inf]]),
                np.concatenate([[np.nan], self._turn[inner], [np.nan]]))

    @property
    def junction_m(self) -> float | None:
        """Arc length of the last replan's junction on the current path (None: no replan)."""
        return self._junctions[-1] if self._junctions else None

    @property
    def junctions_m(self) -> list[float]:
        """Arc lengths of the junctions held on the current path (the newest last) [m]."""
        return list(self._junctions)

    def junction_ahead_m(self) -> float:
        """Arc length from the reference to the last replan's junction if it is still ahead, else 0
        (a new replan keeps the lead-in to it: the braking towards it has begun) [m]."""
        if not self._junctions:
            return 0.0
        return max(self._junctions[-1] - self.sigma_m, 0.0)

    @property
    def position_m(self) -> np.ndarray:
        """r_rc(t|t), (2,)."""
        return self.path.point_at(self.sigma_m)

    def remaining_path(self, after_junction: bool = False) -> Path:
        """The path still ahead of the reference: from r_rc(t|t) to the end.

        ``after_junction``: from the last replan's junction on, if it is still ahead (the
        lead-in is the old path, checked with the old path's clearance when it was planned)."""
        s = self.sigma_m
        if after_junction and self._junctions:
            s = max(s, self._junctions[-1])
        k = int(np.searchsorted(self.path.cumulative_m, s, side="right"))
        return Path(np.vstack([self.path.point_at(s), self.path.points_m[k:]]))

    @property
    def done(self) -> bool:
        """True once the reference rests at the end of the path."""
        return self.sigma_m >= self.path.length_m - 1e-9 and self.speed_m_s == 0.0

    # -- speed profile ---------------------------------------------------------------------
    def _v_stop(self, d_m: np.ndarray) -> np.ndarray:
        a, ts = self.config.a_max_m_s2, self.ts_s
        return -0.5 * a * ts + np.sqrt(0.25 * (a * ts) ** 2 + 2.0 * a * np.maximum(d_m, 0.0))

    def _v_geometric(self, sigma: float) -> float:
        """Limit from the corners ahead and the end of the path."""
        v = float(self._v_stop(np.array(self.path.length_m - sigma)))
        if self._has_arcs:  # on an arc: its speed all along it
            cum = self.path.cumulative_m
            segment = min(max(int(np.searchsorted(cum, sigma, side="right")) - 1, 0), len(cum) - 2)
            v = min(v, float(self._chord_v[segment]))
        ahead = self._corner_s > sigma + 1e-9
        if np.any(ahead):
            d = self._corner_s[ahead] - sigma
            # Reach each corner at no more than its speed: v^2 <= v_c^2 + 2 a d (discrete form).
            a, ts = self.config.a_max_m_s2, self.ts_s
            vc = self._corner_v[ahead]
            d = np.maximum(d - self._corner_lead[ahead], 0.0)
            lim = -0.5 * a * ts + np.sqrt((vc + 0.5 * a * ts) ** 2 + 2.0 * a * d)
            v = min(v, float(np.min(lim)))
        return v

    def step(
        self,
        formation_error_m: float | np.ndarray = 0.0,
        tracking_error_m: float | np.ndarray = 0.0,
        scale_rate_per_s: float | np.ndarray = 0.0,
        stop_at_m: float | None = None,
    ) -> np.ndarray:
        """The reference over the horizon, then advance one period.

        Parameters
        ----------
        formation_error_m, tracking_error_m : float or (H+1,)
            The MPC's predicted formation error (e.g. max_i |q_i - q_c - r_i^Δ|) and tracking
            error (|q_c - r_rc|) at each horizon step, from its last plan [m].
        scale_rate_per_s : float or (H+1,)
            ds/dt of the formation scale over the horizon (:class:`agent.formation.ScaleState`).
        stop_at_m : float, optional
            Arc length on the current path the reference must not pass (braking curve to 0
            there): e.g. :func:`agent.planning.free_arc_length` with the footprint at the current
            scale, so the reference waits at a narrow passage until the formation has shrunk.

        Returns
        -------
        (H+1, 2) r_rc(t+k|t), k = 0..H; the internal state moves to k = 1.
        """
        h1 = self.horizon + 1
        e_f = self._per_step(formation_error_m, "formation_error_m")
        e_t = self._per_step(tracking_error_m, "tracking_error_m")
        w = np.abs(self._per_step(scale_rate_per_s, "scale_rate_per_s"))
        cfg = self.config
        f = 1.0 / (1.0 + e_f / cfg.formation_error_m + e_t / cfg.tracking_error_m + w / cfg.scale_rate_per_s)
        f = np.maximum(f, cfg.min_fraction)
        v_cap = np.maximum(cfg.v_max_m_s - w * self.rho_m, 0.0) * f
        a_dt = cfg.a_max_m_s2 * self.ts_s
        sigma = np.empty(h1)
        speed = np.empty(h1)
        s, v = self.sigma_m, self.speed_m_s
        length = self.path.length_m
        stop = length if stop_at_m is None else float(np.clip(stop_at_m, self.sigma_m, length))
        prev, here = self._prev_m, self.path.point_at(s)
        junctions = np.array(self._junctions)
        track = bool(junctions.size) or self._has_arcs
        violated = False  # a junction step of this period whose acceleration bound could not be held
        for k in range(h1):
            sigma[k], speed[k] = s, v
            v_geo = min(self._v_geometric(s), float(self._v_stop(np.array(stop - s))))
            v_new = max(min(float(np.clip(v_cap[k], v - a_dt, v + a_dt)), v_geo), 0.0)
            # On arrival the speed of the last stretch stays for one period (the braking curve
            # then gives 0), so the speed never drops by more than a T per period.
            s_new = min(s + v_new * self.ts_s, length, max(stop, s))
            at_junction = junctions.size and np.any((s - v * self.ts_s - 1e-9 <= junctions)
                                                    & (junctions <= s_new + 1e-9))
            if at_junction or (self._has_arcs and self._on_arc(s - v * self.ts_s, s_new)):
                s_new, v_new, ok = self._hold_acceleration(prev, here, s, v, v_new, min(v_geo, v + a_dt),
                                                           length, stop)
                violated |= k == 0 and at_junction and not ok
            if track:  # the last two points, for the acceleration held
                prev, here = here, self.path.point_at(s_new)
            s, v = s_new, v_new
        self.junction_violations += int(violated)
        self._prev_m = self.path.point_at(sigma[0])
        self.sigma_m, self.speed_m_s = float(sigma[1]), float(speed[1])
        return self.path.point_at(sigma)

    def _on_arc(self, s0_m: float, s1_m: float) -> bool:
        """Whether arc lengths [s0, s1] touch a chord of a rounded corner's arc."""
        cum = self.path.cumulative_m
        i0, i1 = np.clip(np.searchsorted(cum, [s0_m, s1_m], side="right") - 1, 0, len(cum) - 2)
        return bool(np.isfinite(self._chord_v[i0:i1 + 1]).any())

    def _hold_acceleration(self, prev: np.ndarray, here: np.ndarray, s: float, v: float, v_want: float,
                           v_hi: float, length: float, stop: float) -> tuple[float, float, bool]:
        """The speed closest to v_want in [v - a T, v_hi] whose step keeps
        |r(k+1) - 2 r(k) + r(k-1)| <= a T^2; the least violating one if none does."""
        a_dt, ts = self.config.a_max_m_s2 * self.ts_s, self.ts_s
        want = max(v_want, 0.0)
        s_want = min(s + want * ts, length, max(stop, s))
        if np.linalg.norm(self.path.point_at(s_want) - 2.0 * here + prev) <= a_dt * ts * (1.0 + 1e-9):
            return float(s_want), float(want), True  # the step asked for keeps it (the grid would choose it)
        for n in (41, 801):  # a coarse grid first; the feasible set can be a narrow interval
            grid = np.linspace(v - a_dt, max(v_hi, v - a_dt), n)
            cand = np.unique(np.clip(np.concatenate([[v_want], grid]), 0.0, None))
            s_new = np.minimum(np.minimum(s + cand * ts, length), max(stop, s))
            acc = np.linalg.norm(self.path.point_at(s_new) - 2.0 * here + prev, axis=1)
            ok = acc <= a_dt * ts * (1.0 + 1e-9)
            if ok.any():
                break
        if ok.any():
            j = int(np.argmin(np.abs(cand - v_want) + np.where(ok, 0.0, np.inf)))
        else:
            j = int(np.argmin(acc))
        return float(s_new[j]), float(cand[j]), bool(ok.any())

    def _per_step(self, value: float | np.ndarray, name: str) -> np.ndarray:
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            arr = np.full(self.horizon + 1, float(arr))
        if arr.shape != (self.horizon + 1,):
            raise ValueError(f"{name}: expected a scalar or shape ({self.horizon + 1},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: contains non-finite values")
        if name != "scale_rate_per_s" and np.any(arr < 0.0):
            raise ValueError(f"{name}: expected values >= 0")
        return arr


def path_from_config(section, name: str = "path") -> np.ndarray:
    """An a-priori COM path from a configuration section: a list of [x, y] points [m].

    Parameters
    ----------
    section : contract.config.loader.Section
    name : str
        The key holding the list, e.g. ``path: [[0, 0], [2, 0], [2, 3]]``.

    Returns
    -------
    (K, 2) with K >= 2, consecutive points distinct. Raises ConfigError naming the key.
    """
    items = section.items(name)
    pts = []
    for k, item in enumerate(items):
        if (
            not isinstance(item, (list, tuple))
            or len(item) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in item)
            or not all(np.isfinite(item))
        ):
            raise section.error(name, f"point {k} must be [x, y] in metres, got {item!r}")
        pts.append([float(item[0]), float(item[1])])
    if len(pts) < 2:
        raise section.error(name, f"needs at least 2 points, got {len(pts)}")
    arr = np.array(pts)
    if np.any(np.hypot(*np.diff(arr, axis=0).T) == 0.0):
        raise section.error(name, "consecutive points must differ")
    return arr
