"""The navigation pipeline of Section 4.2, run by the mapping robot's agent once per step.

    scan of the mapping robot --> Map (convex polygons, never forgotten)
    every robot's closest range --> FormationScaler (scale s, rate-limited, shrink near obstacles)
    map + COM + goal ----------> Replanner (visibility graph; replans when the path is blocked)
    path + predicted errors ---> TrajectoryTimer (slower where the MPC expects large errors,
                                 at corners, while the formation changes size, and waiting
                                 where the formation at its present size would not fit)
    ==> Reference(k): r_rc(k..k+H|k) and s(k..k+H|k), sent to every robot

With an a-priori path (the hardware experiment, or ``map_obstacles: false``) the map and the
replanner are skipped; scaling and timing run as always. Pure numerical code: arrays in,
arrays out, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.formation import FormationScaler, footprint_m, formation_radius_m
from agent.mapping import Map, scan_to_world
from agent.planning import Replanner, free_arc_length
from agent.timing import TrajectoryTimer
from contract.config.fleet import FleetConfig
from contract.config.navigation import NavigationConfig
from contract.messages import Scan


@dataclass(frozen=True)
class NavigationStep:
    com_m: np.ndarray  # (H+1, 2) r_rc(k+j|k)
    scale: np.ndarray  # (H+1,) s(k+j|k)
    path_m: np.ndarray | None  # (M, 2) the new path when it changed this step, else None
    map_changed: bool


def closest_range_m(scan: Scan, robot_radius_m: float, laser: bool) -> float:
    """The closest obstacle seen by one scan, measured from the robot's rim [m] (inf: none).

    A laser scanner measures from the robot's centre; the Robotino's infrared sensors sit on
    the rim. A ray at range_max_m saw nothing."""
    r = np.asarray(scan.ranges_m, dtype=float)
    hits = r[r < scan.range_max_m]
    if hits.size == 0:
        return float("inf")
    return float(max(hits.min() - (robot_radius_m if laser else 0.0), 0.0))


class Navigator:
    """Map, plan, scale and time the reference for the whole formation.

    Parameters
    ----------
    fleet : FleetConfig
        Offsets, robot size, T_s, H; ``fleet`` must have a navigation section.
    start_com_m : (2,)
        Where the formation's centre of mass is at the start.
    mission_m : (M, 2)
        One waypoint: the goal, to be reached through the unknown world; more: an a-priori path.
    """

    def __init__(self, fleet: FleetConfig, start_com_m: np.ndarray, mission_m: np.ndarray) -> None:
        cfg: NavigationConfig = fleet.navigation
        self.cfg = cfg
        self.mapper = fleet.index(cfg.mapper)
        self.offsets_m = fleet.offsets_m
        self.radius_m = 0.5 * fleet.robot.diameter_m
        ts, h = fleet.controller.ts_s, fleet.controller.horizon
        self.scaler = FormationScaler(self.offsets_m, ts, h, cfg.scaling)
        self.map = Map(cfg.mapping)
        start = np.asarray(start_com_m, dtype=float)
        mission = np.asarray(mission_m, dtype=float).reshape(-1, 2)
        rho = formation_radius_m(self.offsets_m)
        self.a_priori = mission.shape[0] > 1 or not cfg.map_obstacles
        if self.a_priori:
            path = mission if np.linalg.norm(mission[0] - start) < 1e-6 else np.vstack([start, mission])
            self.timer = TrajectoryTimer(start, ts, h, cfg.timing, formation_radius_m=rho, path=path)
            self.replanner = None
            self._announce = self.timer.path.points_m.copy()  # sent once, so observers see it
        else:
            self._announce = None  # the replanner's first plan is announced like every other
            self.timer = TrajectoryTimer(start, ts, h, cfg.timing, formation_radius_m=rho)
            # the reference may round a corner by corner_reserve_m: a path is checked for being
            # blocked with what is left of the margin
            cut = cfg.margin_m - cfg.timing.corner_reserve_m
            self.replanner = Replanner(
                mission[-1],
                footprint_m(self.offsets_m, cfg.scaling.min_scale, self.radius_m, cfg.margin_m),
                nominal_clearance_m=footprint_m(self.offsets_m, 1.0, self.radius_m, cfg.margin_m),
                check_clearances_m=(footprint_m(self.offsets_m, cfg.scaling.min_scale, self.radius_m, cut),
                                    footprint_m(self.offsets_m, 1.0, self.radius_m, cut)),
            )
        self.goal_m = mission[-1]
        self.no_path = False  # the last plan found no path to the goal (unreachable as mapped)
        self.lead_in_misses = 0  # replans that had no room to brake before the new path turns
        self.held_replans = 0  # replans forced because the waiting rule would hold the reference for ever
        self._held_steps = 0  # consecutive steps the reference has been held at rest by the waiting rule
        self._held_limit = max(int(round(cfg.held_s / ts)), 1)

    @property
    def planner_failures(self) -> int:
        """Plans that found no path (each step the blocked path could not be replaced)."""
        return 0 if self.replanner is None else self.replanner.failures

    def _follow_new_path(self, start_m: np.ndarray, polygons: list) -> bool:
        """Plan from ``start_m`` and, if a path is found, let the timer follow it from its start."""
        new, clearance = self.replanner.candidate(start_m, polygons)
        self.no_path = new is None
        if new is None:
            return False
        self.replanner.accept(new, clearance)
        self.timer.set_path(new)
        return True

    def _replan(self, com_m: np.ndarray, polygons: list) -> bool:
        """Plan the first path, or replace a blocked one (True: the timer follows a new path).

        With ``timing.replan_lead_in`` off, a blocked path is replaced by one planned from the
        reference's position. On (the built-in fleets), without a jump in the reference: a new path starts
        where the reference can turn onto it: the reference goes on along the old path (the
        lead-in, free at the old clearance) until it has slowed to the junction speed v_j(theta)
        of the new path's turn (:meth:`TrajectoryTimer.lead_in_for`); a few rounds of planning
        from farther ahead find that point. With no room for it (the old path is blocked closer
        than the braking distance), the longest free lead-in is taken and the miss counted."""
        rp, timer = self.replanner, self.timer
        if not timer.config.replan_lead_in:
            # Off: a new path starts where the reference is (not at the measured
            # COM), and the reference continues from its own position at its speed, without a step.
            if rp.path is not None and not self._held() and not rp.blocked(timer.remaining_path(), polygons):
                return False
            return self._follow_new_path(timer.position_m if rp.path is not None else com_m, polygons)
        if rp.path is None:  # the first path starts at the measured COM, the reference at rest
            return self._follow_new_path(com_m, polygons)
        if not self._held() and not rp.blocked(timer.remaining_path(after_junction=True), polygons):
            return False
        free = free_arc_length(timer.path, timer.sigma_m, polygons, rp.check_clearance_m,
                               sides=rp.sides) - timer.sigma_m
        free = max(free - 1e-3, 0.0)
        # a lead-in still ahead is kept up to its junction: the braking towards it has begun
        lead, found = min(timer.junction_ahead_m(), free), None
        for _ in range(4):
            new, clearance = rp.candidate(timer.point_ahead(lead), polygons)
            if new is None:
                break
            _, need = timer.lead_in_for(new, lead)
            found = (new, clearance, lead)
            if need <= lead + 1e-6 or lead >= free:
                break
            lead = min(need, free)
        else:
            # not converged: brake to the slowest junction speed, which suffices for any turn
            lead = min(timer.arc_to_slow_m(timer.junction_speed_m_s(np.pi)), free)
            new, clearance = rp.candidate(timer.point_ahead(lead), polygons)
            if new is not None:
                found = (new, clearance, lead)
        self.no_path = found is None
        if found is None:
            return False
        new, clearance, lead = found
        if timer.lead_in_for(new, lead)[1] > lead + 1e-6:
            self.lead_in_misses += 1
        rp.accept(new, clearance)
        timer.set_path(new, lead_in_m=lead)
        return True

    def _held(self) -> bool:
        """True (once, then the count restarts) when the waiting rule has held the reference at
        rest for ``navigation.held_s`` with the formation already at its smallest: it would never let
        go (a map that grew into the lead-in, which the replanner does not check, or a path the
        measured formation does not fit), so the path counts as blocked."""
        if self._held_steps < self._held_limit:
            return False
        self._held_steps = 0
        self.held_replans += 1
        return True

    def measured_scale(self, positions_m: np.ndarray) -> float:
        """The formation's present size: the largest ratio of a robot's distance from the
        centroid to its nominal offset's length."""
        rel = np.linalg.norm(positions_m - positions_m.mean(axis=0), axis=1)
        nominal = np.linalg.norm(self.offsets_m, axis=1)
        used = nominal > 1e-9
        return float(np.max(rel[used] / nominal[used])) if used.any() else 1.0

    @property
    def replans(self) -> int:
        return 0 if self.replanner is None else self.replanner.replans

    def step(
        self,
        com_m: np.ndarray,
        positions_m: np.ndarray,
        closest_m: np.ndarray,
        mapper_scan: Scan | None,
        formation_error_m: np.ndarray | float = 0.0,
        tracking_error_m: np.ndarray | float = 0.0,
    ) -> NavigationStep:
        """One period.

        Parameters
        ----------
        com_m : (2,) the formation's measured centre of mass
        positions_m : (N, 2) robot positions (the mapper's pose; teammates are not obstacles)
        closest_m : (N,) each robot's closest measured obstacle from its rim (inf: none)
        mapper_scan : the mapping robot's laser scan of this step (None: none arrived)
        formation_error_m, tracking_error_m : (H+1,) or scalar, the MPC's predicted errors
        """
        map_changed = False
        mapper = self.mapper
        if mapper_scan is not None and self.replanner is not None:
            others = np.delete(positions_m, mapper, axis=0)
            pose = np.array([positions_m[mapper, 0], positions_m[mapper, 1], 0.0])
            s = mapper_scan
            pts = scan_to_world(s.angles_rad, s.ranges_m, s.range_max_m, pose, teammates_m=others,
                                teammate_radius_m=self.radius_m + self.cfg.teammate_margin_m)
            if len(pts):
                map_changed = self.map.update(pts, positions_m[mapper])
        state = self.scaler.step(np.where(np.isfinite(closest_m), closest_m, np.inf))
        new_path, self._announce = self._announce, None
        polygons = self.map.polygons
        if self.replanner is not None and self._replan(np.asarray(com_m, float), polygons):
            new_path = self.timer.path.points_m.copy()
        stop = None
        if polygons:
            # The reference waits where the formation, at the larger of its planned and its
            # measured size, would not fit: robots that lag behind a shrink are not sent on.
            # (the scale rounded up to a hundredth: at most 5 mm larger, and the expanded map is
            # computed once per hundredth instead of every step)
            scale = np.ceil(max(state.scale, self.measured_scale(positions_m)) * 100.0 - 1e-9) / 100.0
            here = footprint_m(self.offsets_m, scale, self.radius_m, 0.5 * self.cfg.margin_m)
            stop = free_arc_length(self.timer.path, self.timer.sigma_m, polygons, here)
            smallest = scale <= self.cfg.scaling.min_scale + 0.01 + 1e-9
            at_rest = self.timer.speed_m_s == 0.0 and stop <= self.timer.sigma_m + 1e-6
            held = smallest and at_rest and not self.timer.done
            self._held_steps = self._held_steps + 1 if held else 0
        com = self.timer.step(formation_error_m, tracking_error_m, scale_rate_per_s=state.rates_per_s,
                              stop_at_m=stop)
        return NavigationStep(com, np.clip(state.scales, 1e-6, 1.0), new_path, map_changed)
