"""What a simulated run produced, recorded step by step by the simulator's side.

The simulator peer (and so the in-process runner, which drives the same peer code) records
the ground truth it integrates and the commands and telemetry it receives; the evidence
writer turns a :class:`RunResult` into summary.json, trace.csv and pictures.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from contract.config.fleet import FleetConfig
from contract.config.scenario import ScenarioConfig
from contract.messages import Command, Telemetry
from sim.simulator import PlateStats, PlateTrace, StepRecord


@dataclass
class RunResult:
    """Everything a run produced, as arrays (K steps, N robots)."""

    scenario: ScenarioConfig
    fleet: FleetConfig
    positions: np.ndarray  # (K+1, N, 2) at the sampling instants [m]
    velocities: np.ndarray  # (K+1, N, 2) [m/s]
    forces: np.ndarray  # (K, n_sub, N, 2) forces held in each sub-period [N]
    sub_velocities: np.ndarray  # (K, n_sub+1, N, 2) velocities at sub-period boundaries [m/s]
    commands_v: np.ndarray  # (K, N, 2) commanded velocities [m/s]
    com_ref: np.ndarray  # (K+1, 2) the COM reference r_rc(k|k) [m]
    offsets_ref: np.ndarray  # (K+1, N, 2) r_i^Δ(k) [m]
    solve_time_s: np.ndarray  # (K, N) every robot's QP time in each step (NaN: no telemetry)
    fallback: np.ndarray  # (K, N) bool: the step's last solve failed and the candidate was used
    late_commands: int = 0  # robot-steps whose command did not arrive in time (previous one held)
    watchdog_stops: int = 0  # ... of which the drive watchdog stopped a still-moving command
    rejected: dict[str, int] = field(default_factory=dict)  # the simulator's dropped inputs by reason
    plate_traces: list[PlateTrace] = field(default_factory=list)
    events: list = field(default_factory=list)
    plate: dict | None = None  # PlateStats.summary(...) when the scenario has a plate
    telemetry: dict[int, Telemetry] = field(default_factory=dict)  # last Telemetry per robot
    paths: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (k, (M, 2)) as planned
    maps: list[tuple[int, list[np.ndarray]]] = field(default_factory=list)  # (k, polygons) as mapped
    scales: np.ndarray | None = None  # (K+1,) formation scale per step (navigation runs)
    wall_time_s: float = 0.0
    navigation: dict | None = None  # the navigator's own report (in-process runs): planner failures, ...

    @property
    def steps(self) -> int:
        return self.forces.shape[0]


def plate_slip_m(traces: list[PlateTrace], size_m: tuple[float, float]) -> float:
    """How far the plate slipped on its formation: the largest displacement of any plate
    corner relative to where the robots carry it [m].

    The carrying frame is the robots' centroid with the plate's initial offset and yaw. This
    leaves out the sliding that changing the formation's size requires (the contacts move
    under the plate by design while it shrinks; that is reported as max_contact_sliding_m).
    """
    pose = np.vstack([tr.pose for tr in traces])  # (n, 3)
    com = np.vstack([tr.robots_m.mean(axis=1) for tr in traces])  # (n, 2)
    offset = pose[:, 0:2] - com
    drift = np.linalg.norm(offset - offset[0], axis=1)
    half_diagonal = 0.5 * float(np.hypot(*size_m))
    return float(np.max(drift + np.abs(pose[:, 2] - pose[0, 2]) * half_diagonal))


class Recorder:
    """Collects one run's arrays as the simulator advances."""

    def __init__(self, scenario: ScenarioConfig, positions: np.ndarray, velocities: np.ndarray) -> None:
        self.scenario = scenario
        self.fleet = scenario.fleet
        self.positions = [positions]
        self.velocities = [velocities]
        self.forces: list[np.ndarray] = []
        self.sub_velocities: list[np.ndarray] = []
        self.commands_v: list[np.ndarray] = []
        self.com_ref: list[np.ndarray] = []
        self.offsets_ref: list[np.ndarray] = []
        self.solve_time: dict[tuple[int, int], float] = {}
        self.fallback: set[tuple[int, int]] = set()
        self.telemetry: dict[int, Telemetry] = {}
        self.late_commands = 0
        self.watchdog_stops = 0
        self.rejected: dict[str, int] = {}
        self.on_step: Callable[[int], None] | None = None  # called after each step with its k
        self.plate_traces: list[PlateTrace] = []
        self.events: list = []
        self.plate_stats = PlateStats()
        self.paths: list[tuple[int, np.ndarray]] = []
        self.maps: list[tuple[int, list[np.ndarray]]] = []
        self.scales: list[float] = []

    def reference(self, com_m: np.ndarray, offsets_m: np.ndarray) -> None:
        """The reference in force at the current sampling instant."""
        self.com_ref.append(np.asarray(com_m, dtype=float))
        self.offsets_ref.append(np.asarray(offsets_m, dtype=float))

    def navigated(self, com_m: np.ndarray, offsets_m: np.ndarray, scale: float) -> None:
        """The navigator's reference for the current sampling instant replaces the mission's."""
        self.com_ref[-1] = np.asarray(com_m, dtype=float)
        self.offsets_ref[-1] = np.asarray(offsets_m, dtype=float)
        self.scales += [1.0] * (len(self.com_ref) - 1 - len(self.scales)) + [float(scale)]

    def telemetry_in(self, tel: Telemetry) -> None:
        if 0 <= tel.robot < self.fleet.n:
            self.solve_time[(tel.k, tel.robot)] = tel.solve_time_s
            if tel.solver_status < 0:
                self.fallback.add((tel.k, tel.robot))
            self.telemetry[tel.robot] = tel

    def step(self, commands: list[Command], record: StepRecord, positions, velocities) -> None:
        # A force-held step has one force and its two end velocities; a velocity-loop step one
        # per sub-period. Steps of both kinds (a robot held at zero velocity while the others
        # run SDMPC) are brought to the sub-period grid: the held force repeats, and the end
        # velocity stands for the sub-period boundaries (under a held force the velocity moves
        # monotonically between the ends, so the largest |v| is unchanged).
        n_sub = round(self.fleet.controller.ts_s * self.fleet.controller.pi.rate_hz)
        forces, vels = record.forces, record.velocities
        if forces.shape[0] == 1 and n_sub > 1:
            forces = np.repeat(forces, n_sub, axis=0)
            vels = np.concatenate([vels[:1], np.repeat(vels[-1:], n_sub, axis=0)])
        self.forces.append(forces)
        self.sub_velocities.append(vels)
        self.commands_v.append(np.array([c.velocity for c in commands]))
        self.positions.append(positions)
        self.velocities.append(velocities)
        if record.plate is not None:
            self.plate_traces.append(record.plate)
            self.plate_stats.update(record.plate)
        self.events.extend(record.events)
        if self.on_step is not None:
            self.on_step(len(self.forces) - 1)

    def result(self, wall_time_s: float) -> RunResult:
        k_steps, n = len(self.forces), self.fleet.n
        solve = np.full((k_steps, n), np.nan)
        fallback = np.zeros((k_steps, n), dtype=bool)
        for (k, i), t in self.solve_time.items():
            if 0 <= k < k_steps:
                solve[k, i] = t
        for k, i in self.fallback:
            if 0 <= k < k_steps:
                fallback[k, i] = True
        com_ref = self.com_ref + self.com_ref[-1:] * (k_steps + 1 - len(self.com_ref))
        off_ref = self.offsets_ref + self.offsets_ref[-1:] * (k_steps + 1 - len(self.offsets_ref))
        plate = None
        if self.plate_traces:
            plate = self.plate_stats.summary(self.scenario.reference.com_m)
            plate["max_contact_sliding_m"] = plate["max_slip_m"]
            plate["max_slip_m"] = plate_slip_m(self.plate_traces, self.scenario.plate.size_m)
        return RunResult(
            scenario=self.scenario,
            fleet=self.fleet,
            positions=np.array(self.positions),
            velocities=np.array(self.velocities),
            forces=np.stack(self.forces) if self.forces else np.zeros((0, 1, n, 2)),
            sub_velocities=np.stack(self.sub_velocities) if self.sub_velocities else np.zeros((0, 2, n, 2)),
            commands_v=np.array(self.commands_v).reshape(k_steps, n, 2),
            com_ref=np.array(com_ref[: k_steps + 1]),
            offsets_ref=np.array(off_ref[: k_steps + 1]),
            solve_time_s=solve,
            fallback=fallback,
            late_commands=self.late_commands,
            watchdog_stops=self.watchdog_stops,
            rejected=dict(self.rejected),
            plate_traces=self.plate_traces,
            events=self.events,
            plate=plate,
            telemetry=dict(self.telemetry),
            paths=list(self.paths),
            maps=list(self.maps),
            scales=np.array(self.scales) if self.scales else None,
            wall_time_s=wall_time_s,
        )
