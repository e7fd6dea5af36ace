"""Formation shrinking: the scale of the offsets r_i^Δ, driven by distance measurements.

Section 4.2 of the paper: when any robot measures an obstacle closer than a threshold, the
formation's relative positions r_i^Δ shrink smoothly to a minimum scale, and grow back when the
surroundings are clear. Here the offsets over the horizon are

    r_i^Δ(t+k) = s(t+k) r_i^Δ,        k = 0 .. H,   s in [s_min, 1]

with s following a rate- and acceleration-limited profile towards its target (s_min while an
obstacle is closer than ``shrink_below_m``; 1 once every measurement exceeds ``grow_above_m``
for ``hold_s``). The minimum scale must keep the plate supported
(:func:`minimum_supported_scale`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contract.config.navigation import ScalingConfig
from contract.geometry import (
    circumscribing_polygon,
    minkowski_sum_convex,
)
from contract.support import _offsets, minimum_supported_scale  # noqa: F401 (re-exported)


@dataclass(frozen=True)
class ScaleState:
    """Output of :meth:`FormationScaler.step`.

    scale : float               s(t)
    rate_per_s : float          ds/dt at t
    scales : (H+1,)             s(t+k|t), k = 0..H
    rates_per_s : (H+1,)        ds/dt(t+k|t)
    offsets_m : (H+1, N, 2)     s(t+k|t) r_i^Δ
    target : float              the scale s is heading to (s_min or 1)
    """

    scale: float
    rate_per_s: float
    scales: np.ndarray
    rates_per_s: np.ndarray
    offsets_m: np.ndarray
    target: float


class FormationScaler:
    """Rate-limited formation scale, stepped once per T_s.

    Parameters
    ----------
    offsets_m : (N, 2)
        Nominal r_i^Δ (scale 1) [m].
    ts_s : float
        Sampling time T_s [s].
    horizon : int
        H; predictions have H + 1 entries.
    config : ScalingConfig
    min_supported : float, optional
        The result of :func:`minimum_supported_scale`; ``config.min_scale`` below it is a
        ValueError.
    """

    def __init__(
        self,
        offsets_m: np.ndarray,
        ts_s: float,
        horizon: int,
        config: ScalingConfig | None = None,
        *,
        min_supported: float | None = None,
    ) -> None:
        self.offsets_m = _offsets(offsets_m).copy()
        if not ts_s > 0.0:
            raise ValueError(f"ts_s: expected > 0, got {ts_s}")
        if horizon < 1:
            raise ValueError(f"horizon: expected >= 1, got {horizon}")
        self.config = config or ScalingConfig()
        if min_supported is not None and self.config.min_scale < min_supported - 1e-12:
            raise ValueError(
                f"min_scale: {self.config.min_scale} would not keep the plate supported "
                f"(minimum {min_supported:.3f})"
            )
        self.ts_s, self.horizon = ts_s, horizon
        self.scale, self.rate_per_s = 1.0, 0.0
        self.target = 1.0
        self._clear_s = np.inf  # time since the last measurement closer than grow_above_m

    def _advance(self, s: float, w: float, target: float) -> tuple[float, float]:
        # Velocity that still stops at the target with deceleration a (discrete-time braking
        # curve w = -a T/2 + sqrt(a^2 T^2 / 4 + 2 a |e|)), limited to the rate and to a change
        # of a T per step.
        cfg, ts = self.config, self.ts_s
        e = target - s
        a = cfg.accel_per_s2
        w_brake = -0.5 * a * ts + np.sqrt(0.25 * (a * ts) ** 2 + 2.0 * a * abs(e))
        w_des = np.sign(e) * min(cfg.rate_per_s, w_brake, abs(e) / ts)
        w_new = float(np.clip(w_des, w - a * ts, w + a * ts))
        s_new = s + w_new * ts
        if (target - s_new) * e <= 0.0 or abs(target - s_new) < 1e-12:  # arrives this period
            # The braking curve makes the arrival rate |e| / T <= a T, so the next period's
            # rate 0 is within the acceleration bound.
            s_new, w_new = target, (target - s) / ts
        s_new = float(np.clip(s_new, cfg.min_scale, 1.0))
        return s_new, w_new

    def step(self, closest_m: float | np.ndarray) -> ScaleState:
        """One period: decide the target from the closest measurement, predict, advance.

        Parameters
        ----------
        closest_m : float or (R,)
            Closest distance measurement of every robot [m] (inf: nothing seen).

        Returns
        -------
        ScaleState with index 0 the scale at this step; the internal state moves to index 1.
        """
        d = np.asarray(closest_m, dtype=float)
        if d.size == 0 or np.any(np.isnan(d)):
            raise ValueError(f"closest_m: expected distances without nan, got {d}")
        closest = float(np.min(d))
        cfg = self.config
        # Hysteresis with a hold time: shrink at once, grow only after hold_s of clear view.
        if closest < cfg.grow_above_m:
            self._clear_s = 0.0
        else:
            self._clear_s += self.ts_s
        if closest < cfg.shrink_below_m:
            self.target = cfg.min_scale
        elif self._clear_s >= cfg.hold_s:
            self.target = 1.0
        scales = np.empty(self.horizon + 1)
        rates = np.empty(self.horizon + 1)
        s, w = self.scale, self.rate_per_s
        for k in range(self.horizon + 1):
            scales[k], rates[k] = s, w
            s, w = self._advance(s, w, self.target)
        state = ScaleState(
            scale=float(scales[0]),
            rate_per_s=float(rates[0]),
            scales=scales,
            rates_per_s=rates,
            offsets_m=scales[:, None, None] * self.offsets_m[None],
            target=self.target,
        )
        self.scale, self.rate_per_s = float(scales[1]), float(rates[1])
        return state


def formation_radius_m(offsets_m: np.ndarray, scale: float = 1.0) -> float:
    """Largest distance [m] of a robot centre from the centre of mass at the given scale."""
    return float(scale * np.max(np.hypot(*_offsets(offsets_m).T)))


def planning_clearance_m(
    offsets_m: np.ndarray, min_scale: float, robot_radius_m: float, margin_m: float
) -> float:
    """Expansion radius for :func:`agent.planning.plan`: the shrunken formation's extent
    (robot centres at ``min_scale``) plus the robot radius and a margin [m]."""
    return formation_radius_m(offsets_m, min_scale) + robot_radius_m + margin_m


def footprint_m(
    offsets_m: np.ndarray, scale: float, robot_radius_m: float, margin_m: float, sides: int = 8
) -> np.ndarray:
    """The formation's footprint around its centre of mass, a convex polygon (F, 2) [m].

    hull(s r_i^Δ) (+) a regular ``sides``-gon circumscribing the disc of radius
    robot_radius + margin. The robots do not rotate the formation, so the centre of mass may not
    enter obstacle (+) (-footprint): pass this as ``clearance_m`` to :func:`agent.planning.plan`.
    It is tighter than :func:`planning_clearance_m` for elongated formations.
    """
    r = _offsets(offsets_m)
    if not scale > 0.0:
        raise ValueError(f"scale: expected > 0, got {scale}")
    return minkowski_sum_convex(scale * r, circumscribing_polygon(robot_radius_m + margin_m, sides))
