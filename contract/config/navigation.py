"""The fleet file's ``navigation`` section: mapping, planning, timing and formation scaling.

Without this section the fleet tracks its mission's setpoint directly (formation
acquisition). With it, one robot (``mapper``, the front-left one in the paper) turns its
distance measurements into a map, plans the COM path, times the reference along it, scales
the formation and sends the result to everyone as a Reference message every step.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from agent.formation import ScalingConfig
from agent.mapping import MappingConfig
from agent.timing import TimingConfig
from palanquin.config.loader import Section


@dataclass(frozen=True)
class NavigationConfig:
    mapper: str  # robot id whose scanner builds the map (front left, as in the paper)
    map_obstacles: bool = True  # False: follow the mission path as given (no mapping)
    margin_m: float = 0.08  # clearance around the robots' footprint (>= map absorb + noise)
    plate_size_m: tuple[float, float] | None = None  # for the support check of the smallest scale
    support_margin_m: float = 0.1  # the plate's centre stays this deep inside the contacts' hull
    max_overhang_m: float = 0.7  # no plate corner farther than this from the contacts' hull
    teammate_margin_m: float = 0.1  # scan points this close to a teammate's rim are the teammate
    mapping: MappingConfig = field(default_factory=MappingConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    scaling: ScalingConfig = field(default_factory=ScalingConfig)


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
            values[f.name] = sub.integer(f.name, default, ge=0)
        else:
            values[f.name] = sub.number(f.name, default, ge=0.0)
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
    plate = s.vector("plate_size_m", length=2) if s.has("plate_size_m") else None
    cfg = NavigationConfig(
        mapper=mapper,
        map_obstacles=s.boolean("map_obstacles", d.map_obstacles),
        margin_m=s.number("margin_m", d.margin_m, ge=0.0),
        plate_size_m=None if plate is None else (float(plate[0]), float(plate[1])),
        support_margin_m=s.number("support_margin_m", d.support_margin_m, ge=0.0),
        max_overhang_m=s.number("max_overhang_m", d.max_overhang_m, gt=0.0),
        teammate_margin_m=s.number("teammate_margin_m", d.teammate_margin_m, ge=0.0),
        mapping=_sub(s, "mapping", MappingConfig),
        timing=_sub(s, "timing", TimingConfig),
        scaling=_sub(s, "scaling", ScalingConfig),
    )
    s.done()
    if cfg.plate_size_m is not None:
        from agent.formation import minimum_supported_scale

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
