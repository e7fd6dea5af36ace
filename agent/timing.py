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

Corners may be taken per cluster (``corner_cluster_m`` > 0; 0, the default, is per vertex):
consecutive vertices closer than ``corner_cluster_m`` to each other (the expansion of an obstacle
by an octagon splits one turn into several vertices) share the speed of their whole turn,
theta = sum of the cluster's turning angles (capped at pi).

With ``replan_lead_in`` (opt-in; off, a replanned path is followed from the reference's
projection onto it at the present speed, as before issue 15) a replan never makes the
reference jump. The new path is joined to the old one where the
reference can turn onto it (:meth:`TrajectoryTimer.set_path` with ``lead_in_m``: along the old
path for that arc length, then the new path); at the junction, where the direction turns by
theta in one period, the speed is at most

    v_j(theta) = min(v_c(theta), a T / (2 sin(theta / 2)))            (|Δv| = 2 v sin(theta/2) <= a T)

and over the steps that cross it the discrete acceleration |r(k+1) - 2 r(k) + r(k-1)| / T^2 is
held at or below a (the step is shortened or lengthened within the speed bounds until it is).
"""

from __future__ import annotations

import numpy as np

from agent.planning import Path
from contract.config.navigation import TimingConfig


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
        self._corner_s = np.zeros(0)
        self._corner_v = np.zeros(0)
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
        # new lead-in (taken at its cluster's corner speed), unless it is being crossed now (the
        # reference has braked for it): that one stays held, with the newest.
        step = (self.speed_m_s + self.config.a_max_m_s2 * self.ts_s) * self.ts_s + 1e-9
        carried = [j - self.sigma_m for j in self._junctions
                   if -step <= j - self.sigma_m <= min(step, lead_in_m - 1e-9)]
        self._junctions = []
        if lead_in_m > 0.0:
            lead = self._lead_points(lead_in_m)
            new = Path(np.vstack([lead, new.points_m[1:]]))
            self._junctions = [*carried, float(np.hypot(*np.diff(lead, axis=0).T).sum())]
            keep_progress = False
        elif self.speed_m_s > 0.0 and self.config.replan_lead_in:
            self._junctions = [0.0 if not keep_progress else new.project(here)]
        self.path = new
        self.sigma_m = new.project(here) if keep_progress else 0.0
        self._corner_s = new.cumulative_m[1:-1].copy()
        # Corner speeds: v_c = v_corner + (v_max - v_corner) max(cos theta, 0) per cluster; with
        # replan_lead_in off (the default) no junction is held and a corner asks for v_c as it is.
        self._corner_v = self.corner_speed_m_s(self._cluster_turns_rad(new))
        if self.config.replan_lead_in:
            self._corner_v = np.maximum(self._corner_v, self._reachable_m_s(self._corner_s - self.sigma_m))
        theta = new.turn_angles_rad()[1:-1]
        for junction in self._junctions:
            # The junction: the direction turns in one period, so |Δv| = 2 v sin(theta/2) <= a T.
            near = np.abs(self._corner_s - junction) < 1e-9
            for j in np.flatnonzero(near):
                self._corner_v[j] = min(self._corner_v[j], self.junction_speed_m_s(float(theta[j])))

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
        lead = self._lead_points(lead_m)
        joined = Path(np.vstack([lead, pts[1:]]))
        s = joined.cumulative_m[1:-1]
        v = np.maximum(self.corner_speed_m_s(self._cluster_turns_rad(joined)), self._reachable_m_s(s))
        turns = joined.turn_angles_rad()[1:-1]
        junction = float(np.hypot(*np.diff(lead, axis=0).T).sum())
        at = np.abs(s - junction) < 1e-9
        v[at] = [min(float(vi), self.junction_speed_m_s(float(t)))
                 for vi, t in zip(v[at], turns[at], strict=True)]
        deficit = max([self.arc_to_slow_m(float(vi)) - si for vi, si in zip(v, s, strict=True)], default=0.0)
        return theta, lead_m + max(deficit, 0.0)

    def _lead_points(self, lead_m: float) -> np.ndarray:
        """(M, 2) the current path from the reference to arc length sigma + lead_m."""
        p, s0 = self.path, self.sigma_m
        s1 = min(s0 + lead_m, p.length_m)
        inner = (p.cumulative_m > s0 + 1e-12) & (p.cumulative_m < s1 - 1e-12)
        return np.vstack([p.point_at(s0), p.points_m[inner], p.point_at(s1)])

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
        ahead = self._corner_s > sigma + 1e-9
        if np.any(ahead):
            d = self._corner_s[ahead] - sigma
            # Reach each corner at no more than its speed: v^2 <= v_c^2 + 2 a d (discrete form).
            a, ts = self.config.a_max_m_s2, self.ts_s
            vc = self._corner_v[ahead]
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
        violated = False
        for k in range(h1):
            sigma[k], speed[k] = s, v
            v_geo = min(self._v_geometric(s), float(self._v_stop(np.array(stop - s))))
            v_new = max(min(float(np.clip(v_cap[k], v - a_dt, v + a_dt)), v_geo), 0.0)
            # On arrival the speed of the last stretch stays for one period (the braking curve
            # then gives 0), so the speed never drops by more than a T per period.
            s_new = min(s + v_new * self.ts_s, length, max(stop, s))
            if np.any((s - v * self.ts_s - 1e-9 <= junctions) & (junctions <= s_new + 1e-9)):
                s_new, v_new, ok = self._hold_acceleration(prev, here, s, v, v_new, min(v_geo, v + a_dt),
                                                           length, stop)
                violated |= k == 0 and not ok
            if junctions.size:  # the last two points, for the acceleration held at a junction
                prev, here = here, self.path.point_at(s_new)
            s, v = s_new, v_new
        self.junction_violations += int(violated)
        self._prev_m = self.path.point_at(sigma[0])
        self.sigma_m, self.speed_m_s = float(sigma[1]), float(speed[1])
        return self.path.point_at(sigma)

    def _hold_acceleration(self, prev: np.ndarray, here: np.ndarray, s: float, v: float, v_want: float,
                           v_hi: float, length: float, stop: float) -> tuple[float, float, bool]:
        """The speed closest to v_want in [v - a T, v_hi] whose step keeps
        |r(k+1) - 2 r(k) + r(k-1)| <= a T^2; the least violating one if none does."""
        a_dt, ts = self.config.a_max_m_s2 * self.ts_s, self.ts_s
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
