"""The simulated robots, eq. (1), and when a scenario has one, the plate they carry.

Pure numerical code: :meth:`Simulator.advance` takes one command per robot and integrates
one controller period T_s. Force commands are held for T_s (zero-order hold, exactly the
controller's model (4)); velocity commands go through the robots' low-level velocity loop
(:class:`contract.model.VelocityPI`), which holds its force for each of its own periods.

Without a plate the robots are integrated exactly (matrix exponential over T_s or over each
velocity-loop period): the in-process runner and the Zenoh simulator peer agree to 1e-9.

With a plate, robots and plate are integrated together at the physics step dt (the forces
held as above). Per physics step:

    normal forces lambda_i      from the plate FEM on unilateral supports (sim.plate), re-solved
                                when a contact point moved more than ``contact_update_m``
    slip  s_i = v_i - V - omega perp(r_i),   r_i = p_i - P,  perp(r) = [-r_y, r_x]
    friction F_i = F_F(s_i, lambda_i)                                                  (2)
    robots   M v_i' + D v_i = u_i + f_i - F_i             (1) with reaction; f_i: physics.external_force_n
    plate    m_p V' = sum F_i,   I_p omega' = sum r_i x F_i                (3) in the plane

The velocities [v_1..v_N, V, omega] advance linearly implicitly (friction and damping
linearised at the start of the step, so the stiff small-slip regime F ~ gamma1 gamma2 F_N s
is stable at any dt), the positions with the new velocities.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from contract.config.fleet import FleetConfig
from contract.config.world import PhysicsConfig, PlateConfig, SensorsConfig, WorldConfig
from contract.messages import Command, CommandMode
from contract.model import RobotModel, VelocityPI, zoh
from contract.support import aligned, supports_hold
from sim.fem import PlateMaterial
from sim.plate import FlexiblePlate
from sim.sensors import RangeSensor, planar_scanner, robotino_infrared
from sim.world import CollisionEvent, CollisionMonitor, Obstacles


@dataclass(frozen=True)
class PlateEvent:
    t_s: float
    kind: str  # "lift_off", "touch_down" or "dropped"
    robot: int  # fleet index of the support concerned; -1 when none in particular
    detail: str


@dataclass
class PlateTrace:
    """The plate during one controller period, one row per physics step (state at its end).

    Attributes
    ----------
    t_s : (n,) time at the end of each physics step [s]
    pose : (n, 3) plate centre [x, y] [m] and yaw [rad], world frame
    velocity : (n, 3) [vx, vy] [m/s] and yaw rate [rad/s]
    normal_force_n : (n, N) per robot's support [N]
    slip_m_s : (n, N, 2) slip velocity robot tip minus plate, world frame [m/s]
    slip_distance_m : (n, N) accumulated slip distance since the start [m]
    active : (n, N) bool, support carries load
    robots_m : (n, N, 2) robot positions (the beam tips), world frame [m]
    dropped : (n,) bool
    contacts_m : (n, N, 2) property: contact points in the plate frame [m]
    """

    t_s: np.ndarray
    pose: np.ndarray
    velocity: np.ndarray
    normal_force_n: np.ndarray
    slip_m_s: np.ndarray
    slip_distance_m: np.ndarray
    active: np.ndarray
    robots_m: np.ndarray
    dropped: np.ndarray

    @property
    def contacts_m(self) -> np.ndarray:
        c, s = np.cos(self.pose[:, 2]), np.sin(self.pose[:, 2])
        r = self.robots_m - self.pose[:, None, 0:2]
        return np.stack([c[:, None] * r[..., 0] + s[:, None] * r[..., 1],
                         -s[:, None] * r[..., 0] + c[:, None] * r[..., 1]], axis=-1)


@dataclass
class StepRecord:
    """What happened during one controller period."""

    forces: np.ndarray  # (n_sub, N, 2) force held during each sub-period [N]
    velocities: np.ndarray  # (n_sub + 1, N, 2) velocities at the sub-period boundaries [m/s]
    plate: PlateTrace | None = None  # per physics step, when the scenario has a plate
    events: list[PlateEvent | CollisionEvent] = field(default_factory=list)


@dataclass(frozen=True)
class PlateState:
    """A snapshot of the plate (see :class:`PlateTrace` for the fields' meaning)."""

    pose: np.ndarray  # (3,)
    velocity: np.ndarray  # (3,)
    normal_force_n: np.ndarray  # (N,)
    slip_m_s: np.ndarray  # (N, 2)
    slip_distance_m: np.ndarray  # (N,)
    active: np.ndarray  # (N,)
    contacts_m: np.ndarray  # (N, 2)
    dropped: bool
    drop_reason: str


class PlateStats:
    """Run-level figures of the plate, accumulated from each step's :class:`PlateTrace`.

    Feed every :attr:`StepRecord.plate` to :meth:`update`; :meth:`summary` gives the values the
    run's summary.json reports under ``plate``.
    """

    def __init__(self) -> None:
        self.max_slip_m = 0.0
        self.min_active_contacts: int | None = None
        self.max_normal_force_n = 0.0
        self.dropped = False
        self.drop_time_s: float | None = None
        self.last_pose = np.full(3, np.nan)

    def update(self, trace: PlateTrace) -> None:
        self.max_slip_m = max(self.max_slip_m, float(trace.slip_distance_m[-1].max(initial=0.0)))
        held = ~trace.dropped
        if held.any():
            n_active = int(trace.active[held].sum(axis=1).min())
            self.min_active_contacts = n_active if self.min_active_contacts is None else min(
                self.min_active_contacts, n_active)
        self.max_normal_force_n = max(self.max_normal_force_n, float(trace.normal_force_n.max(initial=0.0)))
        if trace.dropped.any() and not self.dropped:
            self.dropped = True
            self.drop_time_s = float(trace.t_s[np.argmax(trace.dropped)])
        self.last_pose = trace.pose[-1].copy()

    def summary(self, goal_com_m: np.ndarray, delivered_tol_m: float = 0.05) -> dict:
        """``{delivered, dropped, goal_error_m, max_slip_m, min_active_contacts, max_normal_force_n}``;
        delivered: not dropped and the plate's centre within ``delivered_tol_m`` of the goal."""
        err = float(np.linalg.norm(self.last_pose[0:2] - np.asarray(goal_com_m, dtype=float)))
        return {
            "delivered": bool(not self.dropped and err <= delivered_tol_m),
            "dropped": self.dropped,
            "goal_error_m": err,
            "max_slip_m": self.max_slip_m,
            "min_active_contacts": self.min_active_contacts if self.min_active_contacts is not None else 0,
            "max_normal_force_n": self.max_normal_force_n,
        }


class Simulator:
    """N robots of model (1) on the floor, optionally carrying a plate among obstacles.

    Parameters
    ----------
    fleet : FleetConfig
        Robot model, limits and the velocity loop's gains.
    positions : (N, 2) array
        Initial positions [m]; the robots start at rest.
    plate : PlateConfig, optional
        The plate on the robots' beam tips; None: robots only (exact integration).
    world : WorldConfig, optional
        Obstacles (collisions are counted, not resolved).
    sensors : SensorsConfig, optional
        Which robots carry a scanner and infrared sensors.
    physics : PhysicsConfig, optional
        The physics step and contact update tolerance of the plate path.

    All constant work (discretisations, the plate's condensed compliance) is done here.
    """

    def __init__(
        self,
        fleet: FleetConfig,
        positions: np.ndarray,
        *,
        plate: PlateConfig | None = None,
        world: WorldConfig | None = None,
        sensors: SensorsConfig | None = None,
        physics: PhysicsConfig | None = None,
    ) -> None:
        positions = np.asarray(positions, dtype=float)
        if positions.shape != (fleet.n, 2):
            raise ValueError(f"positions: expected shape ({fleet.n}, 2), got {positions.shape}")
        rc, ctrl = fleet.robot, fleet.controller
        self.fleet = fleet
        self.n = fleet.n
        self.ts_s = ctrl.ts_s
        self.model = RobotModel(rc.mass_kg, rc.damping_ns_per_m)
        self.n_sub = round(ctrl.ts_s * ctrl.pi.rate_hz)
        a, b = self.model.continuous()
        # Per-axis blocks of the 4-state model: x = [px, py, vx, vy].
        self._a_ts, self._b_ts = zoh(a, b, ctrl.ts_s)
        self._a_sub, self._b_sub = zoh(a, b, ctrl.ts_s / self.n_sub)
        # Intermediate states inside a force-held T_s, for collision checks only.
        self._a_frac = [zoh(a, b, ctrl.ts_s * j / self.n_sub) for j in range(1, self.n_sub)]
        self.pi = VelocityPI(
            self.model,
            fleet.n,
            kp=ctrl.pi.kp_ns_per_m,
            ki=ctrl.pi.ki_n_per_m,
            rate_hz=ctrl.pi.rate_hz,
            u_max=rc.u_max_n,
            du_max_per_ts=rc.du_max_n,
            ts_s=ctrl.ts_s,
            v_max=rc.v_max_m_s,
        )
        self.x = np.zeros((fleet.n, 4))
        self.x[:, 0:2] = positions
        self.k = 0
        self.t_s = 0.0

        world = world or WorldConfig()
        self.obstacles = Obstacles([o.polygon_m for o in world.obstacles], [o.name for o in world.obstacles])
        self.collisions = CollisionMonitor(self.obstacles, rc.diameter_m, fleet.n)
        self.initial_collisions = self.collisions.check(positions, 0.0)
        self._init_sensors(sensors or SensorsConfig(), rc.diameter_m)
        self.physics = physics or PhysicsConfig()
        # physics.external_force_n: a constant force per robot added to its propulsion (1) [N],
        # the named hook for disturbance tests; zero unless a scenario sets it.
        self.external_force_n = np.zeros((fleet.n, 2))
        for rid, f in self.physics.external_force_n.items():
            self.external_force_n[fleet.ids.index(rid)] = f
        self.plate_config = plate
        self.plate: FlexiblePlate | None = None
        if plate is not None:
            self._init_plate(plate)

    # -- construction helpers ----------------------------------------------------------------
    @classmethod
    def from_scenario(cls, scenario) -> Simulator:
        """A simulator for a loaded :class:`contract.config.scenario.ScenarioConfig`."""
        return cls(
            scenario.fleet,
            scenario.start_m,
            plate=getattr(scenario, "plate", None),
            world=getattr(scenario, "world", None),
            sensors=getattr(scenario, "sensors", None),
            physics=getattr(scenario, "physics", None),
        )

    def _init_sensors(self, cfg: SensorsConfig, diameter_m: float) -> None:
        ids = self.fleet.ids
        self.scanners: dict[int, RangeSensor] = {}
        self.infrared: dict[int, RangeSensor] = {}
        sc, ir = cfg.scanner, cfg.infrared
        for rid in sc.robots:
            i = ids.index(rid)
            rng = np.random.default_rng([cfg.seed, i, 0])
            self.scanners[i] = planar_scanner(
                sc.fov_deg, sc.beams, sc.max_range_m, sc.noise_std_m, sc.dropout, rng
            )
        for rid in ir.robots:
            i = ids.index(rid)
            rng = np.random.default_rng([cfg.seed, i, 1])
            self.infrared[i] = robotino_infrared(diameter_m, ir.max_range_m, ir.noise_std_m, ir.dropout, rng)

    def _init_plate(self, cfg: PlateConfig) -> None:
        dt = self.physics.dt_s
        per_ts = self.ts_s / dt
        per_sub = per_ts / self.n_sub
        if abs(per_sub - round(per_sub)) > 1e-6 or round(per_sub) < 1:
            raise ValueError(
                f"physics.dt_s: must divide the velocity-loop period {self.ts_s / self.n_sub:g} s, got {dt:g}"
            )
        self.n_phys_sub = round(per_sub)  # physics steps per velocity-loop period
        self.n_phys_ts = self.n_phys_sub * self.n_sub  # physics steps per T_s
        self.dt_s = self.ts_s / self.n_phys_ts
        material = PlateMaterial(cfg.youngs_modulus_pa, cfg.poisson_ratio, cfg.thickness_m)
        self.plate = FlexiblePlate(cfg.size_m, cfg.mass_kg, material, cfg.mesh,
                                   gravity_m_s2=self.physics.gravity_m_s2)
        self._gamma1 = cfg.friction.gamma1
        self._gamma2 = cfg.friction.gamma2_s_per_m
        n = self.n
        pose = cfg.pose if cfg.pose is not None else np.r_[self.x[:, 0:2].mean(axis=0), 0.0]
        self._plate_pos = np.array(pose[0:2], dtype=float)
        self._plate_yaw = float(pose[2])
        self._plate_vel = np.zeros(3)
        self._fn = np.zeros(n)
        self._active = np.ones(n, bool)
        self._slip = np.zeros((n, 2))
        self._slip_dist = np.zeros(n)
        self._cp_solved = np.full((n, 2), np.inf)
        self._dropped = False
        self._drop_reason = ""
        self.contact_solves = 0  # contact problems solved (the rest reused the previous forces)
        self._a_dt, self._b_dt = zoh(*self.model.continuous(), self.dt_s)
        # Constants of the implicit velocity step (see implicit_velocity_step).
        self._alpha = self.model.mass_kg / self.dt_s + self.model.damping_ns_per_m
        self._plate_inertia_dt = (self.plate.mass_kg / self.dt_s, self.plate.yaw_inertia_kg_m2 / self.dt_s)
        self.collision_every = max(1, round(0.01 / self.dt_s))  # check overlaps every ~10 ms
        self._events: list[PlateEvent | CollisionEvent] = []
        self._half_size = 0.5 * np.array([self.plate.a_m, self.plate.b_m])
        self._update_contacts(self._contacts_plate_frame(), force=True)
        self.initial_events = self._events  # lift-offs (or a drop) of the starting configuration

    # -- state -------------------------------------------------------------------------------
    @property
    def positions(self) -> np.ndarray:
        return self.x[:, 0:2].copy()

    @property
    def velocities(self) -> np.ndarray:
        return self.x[:, 2:4].copy()

    @property
    def plate_state(self) -> PlateState | None:
        """The plate now (None without a plate)."""
        if self.plate is None:
            return None
        return PlateState(
            np.r_[self._plate_pos, self._plate_yaw], self._plate_vel.copy(), self._fn.copy(),
            self._slip.copy(), self._slip_dist.copy(), self._active.copy(), self._contacts_plate_frame(),
            self._dropped, self._drop_reason,
        )

    def set_velocities(self, robots_m_s: np.ndarray, plate: np.ndarray | None = None) -> None:
        """Set the robots' velocities (N, 2) [m/s] and, with a plate, its [vx, vy, yaw rate] (3,)."""
        v = np.asarray(robots_m_s, dtype=float)
        if v.shape != (self.n, 2):
            raise ValueError(f"robots_m_s: expected shape ({self.n}, 2), got {v.shape}")
        self.x[:, 2:4] = v
        if plate is not None:
            if self.plate is None:
                raise ValueError("plate: this simulator has no plate")
            p = np.asarray(plate, dtype=float)
            if p.shape != (3,):
                raise ValueError(f"plate: expected shape (3,), got {p.shape}")
            self._plate_vel = p.copy()

    # -- sensors -----------------------------------------------------------------------------
    def scan(
        self, robot: int, kind: str = "scanner", yaw_rad: float = 0.0, see_robots: bool = False
    ) -> np.ndarray:
        """Ranges (B,) [m] of robot ``robot``'s ``"scanner"`` or ``"infrared"`` at the current state.

        Call after :meth:`advance`: the scan belongs to the state it returns (no lag). Beams see
        the obstacles, and with ``see_robots`` also the other robots (discs of diameter d).
        Readings: range [m], inf when nothing is in range, nan for a dropped beam.
        """
        sensors = self.scanners if kind == "scanner" else self.infrared
        if robot not in sensors:
            raise ValueError(f"robot: robot {robot} carries no {kind}")
        discs = np.delete(self.x[:, 0:2], robot, axis=0) if see_robots else None
        return sensors[robot].measure(self.obstacles, self.x[robot, 0:2], yaw_rad, discs,
                                      0.5 * self.fleet.robot.diameter_m)

    # -- stepping ----------------------------------------------------------------------------
    def advance(self, commands: list[Command]) -> StepRecord:
        """Integrate one controller period with one command per robot (in fleet order)."""
        if len(commands) != self.n:
            raise ValueError(f"commands: expected {self.n}, got {len(commands)}")
        modes = {c.mode for c in commands}
        if len(modes) != 1:
            raise ValueError("commands: all robots must use the same command mode in one step")
        if self.plate is not None:
            return self._advance_with_plate(commands, modes == {CommandMode.FORCE})
        events: list[PlateEvent | CollisionEvent] = []
        if modes == {CommandMode.FORCE}:
            u = np.array([c.force for c in commands])
            f = u + self.external_force_n
            v0 = self.velocities
            for j, (a_j, b_j) in enumerate(self._a_frac, start=1):  # side computation, state untouched
                x_j = self.x @ a_j.T + f @ b_j.T
                events += self.collisions.check(x_j[:, 0:2], self.t_s + j * self.ts_s / self.n_sub)
            self.x = self.x @ self._a_ts.T + f @ self._b_ts.T
            record = StepRecord(u[None], np.stack([v0, self.velocities]))
            events += self.collisions.check(self.x[:, 0:2], self.t_s + self.ts_s)
        else:
            v_des = np.array([c.velocity for c in commands])
            forces = np.zeros((self.n_sub, self.n, 2))
            vels = np.zeros((self.n_sub + 1, self.n, 2))
            vels[0] = self.velocities
            for s in range(self.n_sub):
                forces[s] = self.pi.force(v_des, self.x[:, 2:4])
                self.x = self.x @ self._a_sub.T + (forces[s] + self.external_force_n) @ self._b_sub.T
                vels[s + 1] = self.velocities
                events += self.collisions.check(self.x[:, 0:2], self.t_s + (s + 1) * self.ts_s / self.n_sub)
            record = StepRecord(forces, vels)
        record.events = events
        self.k += 1
        self.t_s = self.k * self.ts_s
        return record

    def _advance_with_plate(self, commands: list[Command], force_mode: bool) -> StepRecord:
        n, steps = self.n, self.n_phys_ts
        trace = PlateTrace(
            np.zeros(steps), np.zeros((steps, 3)), np.zeros((steps, 3)), np.zeros((steps, n)),
            np.zeros((steps, n, 2)), np.zeros((steps, n)), np.zeros((steps, n), bool),
            np.zeros((steps, n, 2)), np.zeros(steps, bool),
        )
        self._events = []
        t0 = self.t_s
        if force_mode:
            u = np.array([c.force for c in commands])
            v0 = self.velocities
            f = u + self.external_force_n
            for j in range(steps):
                self._physics_step(f, t0 + (j + 1) * self.dt_s, j, trace)
            record = StepRecord(u[None], np.stack([v0, self.velocities]), trace)
        else:
            v_des = np.array([c.velocity for c in commands])
            forces = np.zeros((self.n_sub, n, 2))
            vels = np.zeros((self.n_sub + 1, n, 2))
            vels[0] = self.velocities
            j = 0
            for s in range(self.n_sub):
                forces[s] = self.pi.force(v_des, self.x[:, 2:4])
                f = forces[s] + self.external_force_n
                for _ in range(self.n_phys_sub):
                    self._physics_step(f, t0 + (j + 1) * self.dt_s, j, trace)
                    j += 1
                vels[s + 1] = self.velocities
            record = StepRecord(forces, vels, trace)
        record.events = self._events
        self.k += 1
        self.t_s = self.k * self.ts_s
        return record

    def _contacts_plate_frame(self) -> np.ndarray:
        """(N, 2) beam tips (at the robots' centres) in the plate frame [m]."""
        c, s = math.cos(self._plate_yaw), math.sin(self._plate_yaw)
        return (self.x[:, 0:2] - self._plate_pos) @ np.array([[c, -s], [s, c]])

    def _drop(self, t_s: float, reason: str, robot: int = -1) -> None:
        self._dropped = True
        self._drop_reason = reason
        self._fn[:] = 0.0
        self._active[:] = False
        self._plate_vel[:] = 0.0
        self._slip[:] = 0.0
        self._events.append(PlateEvent(t_s, "dropped", robot, reason))

    def _update_contacts(self, cp: np.ndarray, t_s: float = 0.0, force: bool = False) -> None:
        """Re-solve the normal forces when a contact moved far enough; detect drops and lift-offs."""
        plate = self.plate
        if not (np.abs(cp) <= self._half_size).all():
            i = int(np.flatnonzero(~plate.contains(cp))[0])
            self._drop(t_s, f"contact of {self.fleet.ids[i]} left the plate's footprint", i)
            return
        if not force and np.abs(cp - self._cp_solved).max() <= self.physics.contact_update_m:
            return
        # A solved LCP has lambda >= 0 with sum lambda p = 0: the COM lies in the hull of the
        # active supports; what remains to check is that they are >= 3 and not aligned.
        sol = plate.normal_forces(cp, guess_active=self._active)
        self.contact_solves += 1
        if not sol.solved:
            ok, reason = supports_hold(cp, np.zeros(2))
            if ok:  # the COM is on the polygon's edge: balanced on a line, the solver gives up
                reason = f"fewer than three non-aligned active supports (contact solve {sol.status})"
            self._drop(t_s, reason)
            return
        if sol.active.sum() < 3 or aligned(cp[sol.active]):
            self._drop(t_s, "fewer than three non-aligned active supports")
            return
        for i in np.flatnonzero(sol.active != self._active):
            kind = "touch_down" if sol.active[i] else "lift_off"
            self._events.append(PlateEvent(t_s, kind, int(i), f"support of {self.fleet.ids[i]}"))
        self._fn = sol.force_n
        self._active = sol.active
        self._cp_solved = cp

    def _physics_step(self, u: np.ndarray, t_end_s: float, j: int, trace: PlateTrace) -> None:
        """One physics step dt with forces u (N, 2) held; writes row j of ``trace``."""
        dt = self.dt_s
        if not self._dropped:
            r = self.x[:, 0:2] - self._plate_pos  # (N, 2) lever arms, world frame
            c, sn = math.cos(self._plate_yaw), math.sin(self._plate_yaw)
            self._update_contacts(r @ np.array([[c, -sn], [sn, c]]), t_end_s - dt)
        if self._dropped:  # the plate lies on the floor: robots alone, exactly
            self.x = self.x @ self._a_dt.T + u @ self._b_dt.T
        else:
            v_new, plate_vel, slip = implicit_velocity_step(
                self.x[:, 2:4].tolist(), self._plate_vel.tolist(), r.tolist(), self._fn.tolist(), u.tolist(),
                self._alpha, self.model.damping_ns_per_m, self._plate_inertia_dt, self._gamma1, self._gamma2,
            )
            self.x[:, 2:4] = v_new
            self.x[:, 0:2] += dt * self.x[:, 2:4]
            self._plate_vel = np.array(plate_vel)
            self._plate_pos = self._plate_pos + dt * self._plate_vel[0:2]
            self._plate_yaw += dt * plate_vel[2]
            self._slip = np.array(slip)
            self._slip_dist += dt * np.sqrt(np.einsum("ij,ij->i", self._slip, self._slip))
        if j % self.collision_every == self.collision_every - 1 or j == self.n_phys_ts - 1:
            self._events += self.collisions.check(self.x[:, 0:2], t_end_s)
        trace.t_s[j] = t_end_s
        trace.pose[j, 0:2] = self._plate_pos
        trace.pose[j, 2] = self._plate_yaw
        trace.velocity[j] = self._plate_vel
        trace.normal_force_n[j] = self._fn
        trace.slip_m_s[j] = self._slip
        trace.slip_distance_m[j] = self._slip_dist
        trace.active[j] = self._active
        trace.robots_m[j] = self.x[:, 0:2]
        trace.dropped[j] = self._dropped


def implicit_velocity_step(
    v: list,
    plate_vel: list,
    r: list,
    normal_n: list,
    u: list,
    alpha: float,
    damping: float,
    plate_inertia_dt: tuple[float, float],
    gamma1: float,
    gamma2: float,
) -> tuple[list, list, list]:
    """One linearly implicit Euler step of robots and plate coupled by friction (2).

    Unknowns: robot velocity changes dv_i (2) and the plate's q = [dV_x, dV_y, d omega]. The
    slip of contact i changes by dv_i + T_i q with T_i = [-I, c_i], c_i = [r_y, -r_x]; with the
    friction Jacobian J_i and A_i = alpha I + J_i (alpha = M/dt + D):

        robot i:  A_i dv_i + J_i T_i q = b_i,     b_i = u_i - D v_i - F_i             (1)
        plate:    (M_p/dt) q = -sum_i T_i' (F_i + J_i (dv_i + T_i q))                 (3)

    Eliminating dv_i (J_i and A_i commute, so J_i - J_i A_i^-1 J_i = alpha J_i A_i^-1 =: K_i):

        (M_p/dt + sum T_i' K_i T_i) q = -sum T_i' (F_i + J_i A_i^-1 b_i),
        dv_i = A_i^-1 (b_i - J_i T_i q).

    Scalar Python: for the handful of robots of a formation this beats numpy's per-call
    overhead several times. Inputs are nested lists: v, r, u (N x 2), plate_vel (3),
    normal_n (N); returns new robot velocities (N x 2), plate velocity (3), slip (N x 2).
    """
    vx_p, vy_p, w_p = plate_vel
    m_dt, i_dt = plate_inertia_dt
    h00 = h11 = m_dt
    h01 = h02 = h12 = 0.0
    h22 = i_dt
    g0 = g1 = g2 = 0.0
    per_robot = []
    for (vx, vy), (rx, ry), fn, (ux, uy) in zip(v, r, normal_n, u, strict=True):
        sx = vx - vx_p + ry * w_p
        sy = vy - vy_p - rx * w_p
        speed = max(math.sqrt(sx * sx + sy * sy), 1e-12)
        th = math.tanh(gamma2 * speed)
        gn = gamma1 * fn
        a = gn * th / speed  # F = a s                                           (2)
        k = (gn * gamma2 * (1.0 - th * th) - a) / (speed * speed)  # J = a I + k s s'
        fx, fy = a * sx, a * sy
        j11, j12, j22 = a + k * sx * sx, k * sx * sy, a + k * sy * sy
        a11, a22 = alpha + j11, alpha + j22
        det = a11 * a22 - j12 * j12
        i11, i12, i22 = a22 / det, -j12 / det, a11 / det  # A^-1
        p11, p12, p22 = j11 * i11 + j12 * i12, j11 * i12 + j12 * i22, j12 * i12 + j22 * i22  # J A^-1
        bx, by = ux - damping * vx - fx, uy - damping * vy - fy
        wx, wy = fx + p11 * bx + p12 * by, fy + p12 * bx + p22 * by
        g0 += wx
        g1 += wy
        g2 -= ry * wx - rx * wy
        k11, k12, k22 = alpha * p11, alpha * p12, alpha * p22
        kc1, kc2 = k11 * ry - k12 * rx, k12 * ry - k22 * rx
        h00 += k11
        h01 += k12
        h11 += k22
        h02 -= kc1
        h12 -= kc2
        h22 += ry * kc1 - rx * kc2
        per_robot.append((vx, vy, rx, ry, bx, by, j11, j12, j22, i11, i12, i22))
    # 3x3 symmetric solve by cofactors
    c00, c01, c02 = h11 * h22 - h12 * h12, h02 * h12 - h01 * h22, h01 * h12 - h02 * h11
    det = h00 * c00 + h01 * c01 + h02 * c02
    c11, c12, c22 = h00 * h22 - h02 * h02, h01 * h02 - h00 * h12, h00 * h11 - h01 * h01
    q0 = (c00 * g0 + c01 * g1 + c02 * g2) / det
    q1 = (c01 * g0 + c11 * g1 + c12 * g2) / det
    q2 = (c02 * g0 + c12 * g1 + c22 * g2) / det
    pvx, pvy, pw = vx_p + q0, vy_p + q1, w_p + q2
    v_new, slip = [], []
    for vx, vy, rx, ry, bx, by, j11, j12, j22, i11, i12, i22 in per_robot:
        tx, ty = -q0 + ry * q2, -q1 - rx * q2  # T_i q
        ex, ey = bx - j11 * tx - j12 * ty, by - j12 * tx - j22 * ty
        nvx, nvy = vx + i11 * ex + i12 * ey, vy + i12 * ex + i22 * ey
        v_new.append((nvx, nvy))
        slip.append((nvx - pvx + ry * pw, nvy - pvy - rx * pw))
    return v_new, [pvx, pvy, pw], slip
