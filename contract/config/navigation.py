"""The fleet file's ``navigation`` section: mapping, planning, timing and formation scaling.

Without this section the fleet tracks its mission's setpoint directly (formation
acquisition). With it, one robot (``mapper``, the front-left one in the paper) turns its
distance measurements into a map, plans the COM path, times the reference along it, scales
the formation and sends the result to everyone as a Reference message every step.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from contract.config.loader import Section
from contract.support import minimum_supported_scale


@dataclass(frozen=True)
class MappingConfig:
    """Parameters of :class:`agent.mapping.Map` (lengths in metres)."""

    cluster_radius_m: float = 0.25  # neighbouring scan points of one surface are closer than this
    line_tolerance_m: float = 0.04  # a straight piece deviates at most this from its chord
    pad_m: float = 0.03  # thickness added around measured points (>= sensor noise, 3 sigma)
    absorb_m: float = 0.03  # points this close to a known polygon add nothing (>= noise)
    merge_distance_m: float = 0.25  # pieces this close to a known polygon may merge with it
    merge_deficit_m2: float = 0.02  # area a merge may add that neither polygon covered
    min_points: int = 2  # clusters with fewer points are outliers
    max_vertices: int = 12  # vertex budget per polygon (keeps the visibility graph small)
    pad_sides: int = 8  # sides of the padding polygon
    free_cell_m: float = 0.1  # cell of the seen-free memory; 0 disables it

    def __post_init__(self) -> None:
        for name in ("cluster_radius_m", "line_tolerance_m", "merge_distance_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)}")
        for name in ("pad_m", "absorb_m", "merge_deficit_m2", "free_cell_m"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)}")
        if self.pad_m <= 0.0:
            raise ValueError("pad_m: expected > 0 (pieces need an interior)")
        if 0.0 < self.free_cell_m < 0.01:
            raise ValueError(f"free_cell_m: expected 0 (off) or >= 0.01, got {self.free_cell_m}")
        if self.min_points < 1:
            raise ValueError(f"min_points: expected >= 1, got {self.min_points}")
        if self.max_vertices < 4:
            raise ValueError(f"max_vertices: expected >= 4, got {self.max_vertices}")


@dataclass(frozen=True)
class TimingConfig:
    """Parameters of :class:`agent.timing.TrajectoryTimer` (SI units)."""

    v_max_m_s: float = 0.25  # COM reference speed cap, well inside the robots' 0.5 m/s
    a_max_m_s2: float = 0.05  # reference acceleration; a tenth of u_max/M keeps plans smooth
    v_corner_m_s: float = 0.05  # speed allowed at a right-angle (or sharper) corner
    formation_error_m: float = 0.05  # e_f0: predicted formation error that halves the speed
    tracking_error_m: float = 0.15  # e_t0: predicted tracking error that halves the speed
    scale_rate_per_s: float = 0.05  # w0: scale rate that halves the speed
    min_fraction: float = 0.1  # f_min: the reference never stalls on the error factor alone
    # [m] vertices closer than this share the speed of their whole turn (octagon edges ~0.24 m, so
    # 0.5 m joins one obstacle's split corner into one turn); 0: each vertex its own speed
    corner_cluster_m: float = 0.5
    # replans brake along the old path into a junction the reference can turn at within a_max
    # (issue 15); False: a new path is followed from the reference at its present speed
    replan_lead_in: bool = True
    # [m] the reference turns on arcs that stay this close to the path's corners (inside the
    # planning margin, which must be at least twice as large): a curve the MPC can follow; 0: sharp
    corner_reserve_m: float = 0.03

    def __post_init__(self) -> None:
        for name in (
            "v_max_m_s",
            "a_max_m_s2",
            "formation_error_m",
            "tracking_error_m",
            "scale_rate_per_s",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)}")
        if not 0.0 <= self.corner_reserve_m <= 1.0:
            raise ValueError(f"corner_reserve_m: expected in [0, 1] m, got {self.corner_reserve_m}")
        if not 0.0 <= self.corner_cluster_m <= 10.0:
            raise ValueError(f"corner_cluster_m: expected in [0, 10] m, got {self.corner_cluster_m}")
        if not 0.0 <= self.v_corner_m_s <= self.v_max_m_s:
            raise ValueError(f"v_corner_m_s: expected in [0, v_max_m_s], got {self.v_corner_m_s}")
        if not 0.0 < self.min_fraction <= 1.0:
            raise ValueError(f"min_fraction: expected in (0, 1], got {self.min_fraction}")


@dataclass(frozen=True)
class ScalingConfig:
    """Parameters of :class:`agent.formation.FormationScaler`."""

    min_scale: float = 0.6  # smallest scale of r_i^Δ (checked against plate support)
    rate_per_s: float = 0.05  # max |ds/dt|: 1 -> 0.6 in 8 s, slow enough for friction
    accel_per_s2: float = 0.05  # max |d2s/dt2|: the shrinking starts and stops smoothly
    shrink_below_m: float = 0.5  # a measurement closer than this shrinks the formation
    grow_above_m: float = 0.8  # all measurements farther than this (hysteresis) ...
    hold_s: float = 2.0  # ... for this long let it grow back

    def __post_init__(self) -> None:
        if not 0.0 < self.min_scale <= 1.0:
            raise ValueError(f"min_scale: expected in (0, 1], got {self.min_scale}")
        for name in ("rate_per_s", "accel_per_s2", "shrink_below_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)}")
        if self.grow_above_m < self.shrink_below_m:
            raise ValueError(f"grow_above_m: expected >= shrink_below_m, got {self.grow_above_m}")
        if self.hold_s < 0.0:
            raise ValueError(f"hold_s: expected >= 0, got {self.hold_s}")


@dataclass(frozen=True)
class NavigationConfig:
    mapper: str  # robot id whose scanner builds the map (front left, as in the paper)
    map_obstacles: bool = True  # False: follow the mission path as given (no mapping)
    margin_m: float = 0.08  # clearance around the robots' footprint (>= map absorb + noise)
    plate_size_m: tuple[float, float] | None = None  # for the support check of the smallest scale
    support_margin_m: float = 0.1  # the plate's centre stays this deep inside the contacts' hull
    max_overhang_m: float = 0.7  # no plate corner farther than this from the contacts' hull
    teammate_margin_m: float = 0.1  # scan points this close to a teammate's rim are the teammate
    # True: Reference(k+1) is computed from frame k after command k is out, off the critical
    # path (the sensing is one T_s older); False: from frame k+1 while every robot waits for it
    reference_ahead: bool = True
    stuck_s: float = 30.0  # a formation short of its goal that has not moved 0.1 m for this long is stuck
    # [s] the waiting rule may hold the reference of a formation at its smallest scale at rest this
    # long; then it would never let go (the map grew into the path) and the path counts as blocked
    held_s: float = 1.0
    mapping: MappingConfig = field(default_factory=MappingConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    scaling: ScalingConfig = field(default_factory=ScalingConfig)


# Upper bounds of the helpers' fields; a field not listed here is a length, rate or time, at most
# LENGTH_MAX (a number) or COUNT_MAX (an integer).
LENGTH_MAX = 1.0e3  # [m], [m/s], [s], ...: larger than any arena the robots map
COUNT_MAX = 10_000
_UPPER = {
    "max_vertices": 64,  # the visibility graph grows with the square of all vertices
    "pad_sides": 64,  # sides of one padding polygon
    "min_points": 1000,  # points of one cluster
    "min_scale": 1.0,
    "min_fraction": 1.0,
}
_LOWER = {"pad_sides": 3}  # a polygon


def _sub(s: Section, name: str, cls: type) -> object:
    """A helper's dataclass from a sub-section: every field optional, unknown keys rejected."""
    sub = s.section(name, {})
    defaults = cls()
    values = {}
    for f in fields(cls):
        default = getattr(defaults, f.name)
        if isinstance(default, bool):
            values[f.name] = sub.boolean(f.name, default)
        elif isinstance(default, int):
            values[f.name] = sub.integer(f.name, default, ge=_LOWER.get(f.name, 0),
                                         le=int(_UPPER.get(f.name, COUNT_MAX)))
        else:
            values[f.name] = sub.number(f.name, default, ge=0.0, le=_UPPER.get(f.name, LENGTH_MAX))
    sub.done()
    try:
        return cls(**values)
    except ValueError as exc:  # the helper's own consistency checks, e.g. grow >= shrink
        name_of = str(exc).split(":", 1)[0]
        raise sub.error(name_of, str(exc).split(":", 1)[-1].strip()) from None


def parse_navigation(s: Section, robot_ids: tuple[str, ...], offsets_m: np.ndarray,
                     robot_radius_m: float) -> NavigationConfig:
    mapper = s.string("mapper")
    if mapper not in robot_ids:
        raise s.error("mapper", f"no robot {mapper!r} in this fleet ({', '.join(robot_ids)})")
    d = NavigationConfig(mapper)
    plate = s.vector("plate_size_m", length=2, limit=100.0) if s.has("plate_size_m") else None
    cfg = NavigationConfig(
        mapper=mapper,
        map_obstacles=s.boolean("map_obstacles", d.map_obstacles),
        # Margins [m] are robot-sized: at most 10 m.
        margin_m=s.number("margin_m", d.margin_m, ge=0.0, le=10.0),
        plate_size_m=None if plate is None else (float(plate[0]), float(plate[1])),
        support_margin_m=s.number("support_margin_m", d.support_margin_m, ge=0.0, le=10.0),
        max_overhang_m=s.number("max_overhang_m", d.max_overhang_m, gt=0.0, le=10.0),
        teammate_margin_m=s.number("teammate_margin_m", d.teammate_margin_m, ge=0.0, le=10.0),
        reference_ahead=s.boolean("reference_ahead", d.reference_ahead),
        stuck_s=s.number("stuck_s", d.stuck_s, gt=0.0, le=3600.0),
        held_s=s.number("held_s", d.held_s, gt=0.0, le=60.0),
        mapping=_sub(s, "mapping", MappingConfig),
        timing=_sub(s, "timing", TimingConfig),
        scaling=_sub(s, "scaling", ScalingConfig),
    )
    s.done()
    if cfg.timing.corner_reserve_m > 0.5 * cfg.margin_m + 1e-12:
        # the waiting rule lets the reference go where the formation keeps half the margin, less
        # the reserve: that must not be negative
        raise s.error("timing.corner_reserve_m", f"{cfg.timing.corner_reserve_m} m is more than half of "
                      f"margin_m ({cfg.margin_m} m): the rounded corners would cut into the waiting "
                      "rule's half")
    if cfg.plate_size_m is not None:
        if np.any(np.asarray(cfg.plate_size_m) <= 0):
            raise s.error("plate_size_m", "both sides must be > 0")
        try:
            smallest = minimum_supported_scale(
                offsets_m, 0.5 * np.asarray(cfg.plate_size_m), contact_radius_m=0.0,
                support_margin_m=cfg.support_margin_m, max_overhang_m=cfg.max_overhang_m,
            )
        except ValueError as exc:
            raise s.error("plate_size_m", str(exc)) from None
        if cfg.scaling.min_scale < smallest - 1e-12:
            raise s.error("scaling.min_scale", f"{cfg.scaling.min_scale} would not keep the plate "
                          f"supported (smallest safe scale {smallest:.3f})")
    return cfg
