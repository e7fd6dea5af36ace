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
        if path is not None:
            self.set_path(path)

    # -- path ------------------------------------------------------------------------------
    def set_path(self, path: Path | np.ndarray, keep_progress: bool = True) -> None:
        """Follow a new path; the reference continues from its projection onto it.

        Parameters
        ----------
        path : Path or (K, 2)
        keep_progress : bool
            True: start at the point of the new path closest to the current reference (a
            replanned path starts where the formation is). False: start at its beginning.
        """
        new = path if isinstance(path, Path) else Path(np.asarray(path, dtype=float))
        here = self.position_m
        self.path = new
        self.sigma_m = new.project(here) if keep_progress else 0.0
        # Corner speeds: v_c = v_corner + (v_max - v_corner) max(cos theta, 0).
        cfg = self.config
        theta = new.turn_angles_rad()[1:-1]
        self._corner_s = new.cumulative_m[1:-1].copy()
        spread = cfg.v_max_m_s - cfg.v_corner_m_s
        self._corner_v = cfg.v_corner_m_s + spread * np.maximum(np.cos(theta), 0.0)

    @property
    def position_m(self) -> np.ndarray:
        """r_rc(t|t), (2,)."""
        return self.path.point_at(self.sigma_m)

    def remaining_path(self) -> Path:
        """The path still ahead of the reference: from r_rc(t|t) to the end."""
        k = int(np.searchsorted(self.path.cumulative_m, self.sigma_m, side="right"))
        return Path(np.vstack([self.position_m, self.path.points_m[k:]]))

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
        for k in range(h1):
            sigma[k], speed[k] = s, v
            v_geo = min(self._v_geometric(s), float(self._v_stop(np.array(stop - s))))
            v = min(float(np.clip(v_cap[k], v - a_dt, v + a_dt)), v_geo)
            v = max(v, 0.0)
            # On arrival the speed of the last stretch stays for one period (the braking curve
            # then gives 0), so the speed never drops by more than a T per period.
            s = min(s + v * self.ts_s, length, max(stop, s))
        self.sigma_m, self.speed_m_s = float(sigma[1]), float(speed[1])
        return self.path.point_at(sigma)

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
