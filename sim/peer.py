"""The simulator as a peer on the bus: it speaks exactly the keyspace the real robots speak.

Per step k the :class:`SimNode` publishes the pose frame k (ground truth
as a perfect camera and odometry would report it) and, with a plate, the plate's ground
truth; it collects every robot's command of step k from ``robot/<id>/cmd`` and advances
the physics by one T_s. A robot whose command did not arrive keeps its previous one until the
drive watchdog of the real Robotino would stop it (``robot.drive_watchdog_s``, 200 ms after
the last command: at T_s = 0.2 s the very next step), then it is driven to zero velocity; both
are counted. A command is taken only from its own robot's key, for this step and within the
robot's limits; anything else is dropped and counted by reason (:meth:`Bus.reject`).

The scenario's mission goes the way the operator's does (``palanquin operator mission``): one
latched :class:`~contract.messages.Mission` on ``palanquin/<fleet>/operator/mission`` at the first
frame, held by the node's latch so that an agent that (re)starts asks for it and gets it at once.
A mission of the operator with a higher revision replaces it (and the record follows it).

The same node runs in the in-process runner (on the lockstep MemoryBus) and in
``palanquin sim`` (on Zenoh), lockstep or in real time.

Two ways to put more of the lab in the loop (docs/swarm.md):

- **localization**: with ``render`` the node publishes, instead of the truth frame, the overhead
  camera's rendered image of it (a :class:`~contract.messages.CameraImage` on
  ``palanquin/<fleet>/camera/cam0/image``, with k and the capture time); ``palanquin localize
  --source zenoh`` turns it into the pose frame the agents use. In process, ``measure`` stands
  for camera and localizer at once (truth frame -> measured frame).
- **drivers**: with ``links`` (one :class:`sim.rest.SimulatedRobotLink` per robot, each behind a
  :class:`sim.rest.RestEmulation`), a robot is driven by the velocity that arrived over its REST
  API (robot frame, with the emulation's 200 ms watchdog) instead of its Command message.

Either way the recorder keeps the simulator's truth: the evidence is never the measurement.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from contract import keys
from contract.bus import Bus, Received
from contract.config.fleet import RobotModelConfig
from contract.config.scenario import ScenarioConfig
from contract.messages import (
    Command,
    CommandMode,
    Map,
    Mission,
    PlateTruth,
    PoseFrame,
    Reference,
    Scan,
    Telemetry,
)
from contract.messages import Path as PathMsg
from contract.wire import Reason
from sim.record import Recorder, RunResult
from sim.simulator import Simulator

if TYPE_CHECKING:
    from sim.rest import RestEmulation, SimulatedRobotLink

log = logging.getLogger("palanquin.sim")

SCENARIO_REVISION = 1  # the scenario's mission; any operator's (revision = its clock in ns) wins

CAMERA = "cam0"  # the simulator's one overhead camera (CameraImage.camera = 0)
Measure = Callable[[PoseFrame], PoseFrame]  # truth frame -> the frame a camera + localizer give
Render = Callable[[PoseFrame], np.ndarray]  # truth frame -> (H, W) or (H, W, 3) uint8 image


def pose_frame(sim: Simulator) -> PoseFrame:
    """The simulator's ground truth as the frame a perfect camera + odometry would give."""
    n = sim.n
    return PoseFrame(
        k=sim.k,
        capture_time_s=sim.t_s,
        positions=sim.positions,
        yaw=np.zeros(n),
        velocities=sim.velocities,
        quality=np.ones(n),
        seen=np.ones(n, dtype=bool),
    )


class SimNode:
    """The simulated world on a bus.

    Parameters
    ----------
    scenario : ScenarioConfig
        World, fleet and mission.
    bus : Bus
        Where frames go and commands come from.
    clock_offset_s : float
        Added to the simulation time to stamp frames (real time: the wall clock at t = 0, so
        agents can check pose ages; lockstep: 0).
    measure : callable, optional
        Truth frame -> published frame (e.g. :meth:`palanquin.inloop.RenderedLocalization.measure`).
    render : callable, optional
        Truth frame -> camera image; published as a CameraImage *instead of* a pose frame.
    links : dict {robot index: SimulatedRobotLink}, optional
        Robots driven over their REST emulation: their velocity is the link's, not the Command's.
    realtime : bool
        The drive watchdog runs on the bus's wall clock (a late command still drives the robot
        until drive_watchdog_s after it arrived); in lockstep on the simulated clock.
    publish_mission : bool
        Publish the scenario's mission (False: a "world" that stands in for the room only; the
        operator gives the mission, ``palanquin rehearse``).
    jpeg_quality : int, optional
        Send rendered images as JPEG of this quality (1-100) instead of raw pixels.
    """

    def __init__(
        self, scenario: ScenarioConfig, bus: Bus, *, clock_offset_s: float = 0.0,
        measure: Measure | None = None, render: Render | None = None,
        links: dict[int, SimulatedRobotLink] | None = None, realtime: bool = False,
        publish_mission: bool = True, jpeg_quality: int | None = None,
    ) -> None:
        self.jpeg_quality = jpeg_quality
        if measure is not None and render is not None:
            raise ValueError("measure, render: give at most one (in-process or rendered localization)")
        self.scenario, self.bus = scenario, bus
        self.measure, self.render = measure, render
        self.links = dict(links or {})
        self.fleet = fleet = scenario.fleet
        self.n = fleet.n
        self.sim = Simulator.from_scenario(scenario)
        self.clock_offset_s = clock_offset_s
        name = fleet.name
        self.commands = bus.subscribe(keys.cmd(name, "*"), depth=16 * self.n)
        self.telemetry = bus.subscribe(keys.robot(name, "*", "telemetry"), depth=16 * self.n)
        self.references = bus.subscribe(keys.reference(name), depth=16)
        self._refs_ahead: dict[int, Reference] = {}  # references of this step and later, by k
        self.paths = bus.subscribe(keys.path(name), depth=16)
        self.maps = bus.subscribe(keys.map_(name), depth=16)
        self.sensor_keys = [(i, "scanner", keys.laser(name, rid)) for i, rid in enumerate(fleet.ids)
                            if i in self.sim.scanners]
        self.sensor_keys += [(i, "infrared", keys.scan(name, rid)) for i, rid in enumerate(fleet.ids)
                             if i in self.sim.infrared]
        self.token = bus.declare_token(keys.alive(name, "sim", "sim"))
        self.key_pose, self.key_path, self.key_plate = keys.pose(name), keys.path(name), keys.plate(name)
        self.key_image = keys.camera_image(name, CAMERA)
        self.key_mission = keys.mission(name)
        self.mission = np.asarray(scenario.reference.mission_m, dtype=float)
        self.mission_revision = SCENARIO_REVISION
        # Holds the operator's state for (re)starting agents, unless it is only the world
        self.operator_latch = bus.latch(keys.operator_all(name)) if publish_mission else None
        self.missions = bus.subscribe(self.key_mission, depth=16)
        self._mission_sent = not publish_mission
        self.pending: dict[int, Command] = {}
        self.held = [Command(i, -1, CommandMode.VELOCITY, np.zeros(2), np.zeros(2)) for i in range(self.n)]
        self._robot_of_key = {keys.cmd(name, rid): i for i, rid in enumerate(fleet.ids)}
        self.realtime = realtime
        # In real time with the navigation made ahead (navigation.reference_ahead), nobody uses
        # frame k's scans before command k is out: the frame goes first, at its instant, and the
        # scans after it (computing and sending them took ~1.2 ms per frame, five 180-beam
        # scanners). Otherwise (and in lockstep, whose runs must not depend on arrival order)
        # the scans go first: the navigation of frame k uses them at once.
        nav = fleet.navigation
        self.scans_after_frame = realtime and nav is not None and nav.reference_ahead
        self.last_rx: list[tuple[Command, float] | None] = [None] * self.n  # newest command, its arrival [s]
        self.watchdog_stops = 0  # robot-steps stopped by the drive watchdog (no command for too long)
        self.recorder = Recorder(scenario, self.sim.positions, self.sim.velocities)
        if any(not 0 <= i < self.n for i in self.links):
            raise ValueError(f"links: robot indices must be in [0, {self.n}), got {sorted(self.links)}")
        self._update_links()

    @property
    def k(self) -> int:
        return self.sim.k

    def publish_frame(self) -> PoseFrame:
        """Publish the mission, pose frame k and the plate's ground truth."""
        k = self.sim.k
        if not self._mission_sent:  # once: latched (held by our latch, asked for by (re)starters)
            self.bus.publish(self.key_mission, Mission(self.mission_revision, self.mission))
            self._mission_sent = True
        for r in self.missions.take():  # the operator's newer mission replaces the scenario's
            if isinstance(r.msg, Mission) and r.msg.revision > self.mission_revision:
                self.mission, self.mission_revision = np.array(r.msg.waypoints_m), r.msg.revision
        if not self.scans_after_frame:  # scans first: the navigation of this frame waits for them
            self._publish_scans(k)
        frame = pose_frame(self.sim)
        if self.clock_offset_s:
            frame = dataclasses.replace(frame, capture_time_s=frame.capture_time_s + self.clock_offset_s)
        if self.render is not None:  # the camera's picture of the truth; the localizer makes the frame
            from sim.camera import to_camera_image

            self.bus.publish(self.key_image, to_camera_image(self.render(frame), 0, k, frame.capture_time_s,
                                                             self.jpeg_quality))
        else:
            self.bus.publish(self.key_pose, frame if self.measure is None else self.measure(frame))
        self.recorder.reference(self.mission[-1], self.fleet.offsets_m)
        plate = self.sim.plate_state
        if plate is not None:
            pose6 = np.array([plate.pose[0], plate.pose[1], 0.0, 0.0, 0.0, plate.pose[2]])
            twist6 = np.array([plate.velocity[0], plate.velocity[1], 0.0, 0.0, 0.0, plate.velocity[2]])
            self.bus.publish(self.key_plate, PlateTruth(
                k, frame.capture_time_s, pose6, twist6, plate.normal_force_n,
                np.zeros((self.n, 2)), plate.active,
            ))
        if self.scans_after_frame:
            self._publish_scans(k)
        return frame

    def _publish_scans(self, k: int) -> None:
        """Every sensor's scan of the current state, stamped with step k."""
        for i, kind, key in self.sensor_keys:
            sensor = (self.sim.scanners if kind == "scanner" else self.sim.infrared)[i]
            ranges = self.sim.scan(i, kind)
            ranges = np.where(np.isfinite(ranges), np.minimum(ranges, sensor.max_range_m), sensor.max_range_m)
            self.bus.publish(key, Scan(i, k, self.sim.t_s + self.clock_offset_s, sensor.max_range_m,
                                       sensor.angles_rad, ranges))

    def commands_in(self) -> bool:
        """Take arrived commands of this step; True once every robot's is there."""
        for r in self.commands.take():
            cmd = self._admit_command(r)
            if cmd is None:
                continue
            if cmd.k == self.sim.k:
                self.pending[cmd.robot] = cmd
            held = self.last_rx[cmd.robot]
            if held is None or cmd.k >= held[0].k:  # the newest a robot has got, late or not
                self.last_rx[cmd.robot] = (cmd, r.recv_time_s if self.realtime else self.sim.t_s)
        for r in self.telemetry.take():
            if isinstance(r.msg, Telemetry):
                self.recorder.telemetry_in(r.msg)
        return len(self.pending) == self.n

    def _admit_command(self, r: Received) -> Command | None:
        """The command if it may drive a robot this step; else None, counted by reason.

        From robot i's key only a Command naming robot i (BAD_HEADER otherwise), within the
        robot's force and velocity limits (OUT_OF_RANGE: an agent's QP never exceeds them, so
        such a command is not an agent's), and for this step or one of the ``step_window``
        before it (OUT_OF_WINDOW otherwise). A late command is what the robot has until its
        drive watchdog stops it.
        """
        cmd = r.msg
        i = self._robot_of_key.get(r.key)
        if not isinstance(cmd, Command) or i is None or cmd.robot != i:
            self.bus.reject(Reason.BAD_HEADER)
            return None
        if not within_limits(cmd, self.fleet.robot):
            self.bus.reject(Reason.OUT_OF_RANGE)
            return None
        if not self.sim.k - self.fleet.network.step_window <= cmd.k <= self.sim.k:
            self.bus.reject(Reason.OUT_OF_WINDOW)
            return None
        return cmd

    def _navigation_in(self) -> None:
        """Record what the navigator sent: this step's reference, new paths and maps."""
        for r in self.references.take():  # Reference(k+1) may come during step k (made ahead)
            if isinstance(r.msg, Reference) and r.msg.k >= self.sim.k:
                self._refs_ahead[r.msg.k] = r.msg
        ref = self._refs_ahead.pop(self.sim.k, None)
        self._refs_ahead = {k: m for k, m in self._refs_ahead.items() if k > self.sim.k}
        if ref is not None:
            self.recorder.navigated(ref.com_m[0], ref.scale[0] * self.fleet.offsets_m, ref.scale[0])
        for r in self.paths.take():
            if isinstance(r.msg, PathMsg) and r.msg.robot >= 0:
                self.recorder.paths.append((r.msg.k, np.array(r.msg.waypoints_m)))
        for r in self.maps.take():
            if isinstance(r.msg, Map):
                self.recorder.maps.append((r.msg.k, [np.array(p) for p in r.msg.polygons]))

    def advance(self) -> None:
        """Apply this step's commands (a missing one: the robot's previous) for one T_s."""
        self.commands_in()
        self._navigation_in()
        cmds = []
        for i in range(self.n):
            link = self.links.get(i)
            if link is not None:  # driven over REST: the velocity the driver POSTed (world frame)
                cmds.append(Command(i, self.sim.k, CommandMode.VELOCITY, np.zeros(2), link.command_world()))
                continue
            cmd = self.pending.get(i)
            if cmd is None:
                self.recorder.late_commands += 1
                cmd = self._watchdog(i)
            self.held[i] = cmd
            cmds.append(cmd)
        if len({c.mode for c in cmds}) > 1:
            # Some robots are held (velocity 0) while others run SDMPC (force): drive all by
            # velocity this step; the force commands carry the velocity their plan implies.
            cmds = [dataclasses.replace(c, mode=CommandMode.VELOCITY) for c in cmds]
        record = self.sim.advance(cmds)
        self.recorder.step(cmds, record, self.sim.positions, self.sim.velocities)
        self.pending.clear()
        self._update_links()

    def _watchdog(self, i: int) -> Command:
        """Robot i's command when none came for this step: the newest it got, as long as the
        Robotino's drive watchdog would still apply it at the start of the step (it arrived
        less than ``drive_watchdog_s`` before), else velocity 0 (the drive stops)."""
        now = self.clock_offset_s + self.sim.t_s if self.realtime else self.sim.t_s
        rx = self.last_rx[i]
        if rx is not None and now - rx[1] < self.fleet.robot.drive_watchdog_s - 1e-9:
            return rx[0]
        last = self.held[i]
        if last.mode != CommandMode.VELOCITY or np.any(last.velocity != 0.0):
            self.watchdog_stops += 1
        return Command(i, self.sim.k, CommandMode.VELOCITY, np.zeros(2), np.zeros(2))

    def _update_links(self) -> None:
        """Report the robots' state to their REST emulations (odometry)."""
        pos, vel = self.sim.positions, self.sim.velocities
        for i, link in self.links.items():
            link.update(pos[i], vel[i])

    def result(self, wall_time_s: float) -> RunResult:
        self.commands_in()  # the last step's telemetry
        self.recorder.watchdog_stops = self.watchdog_stops
        self.recorder.rejected = {r.name: c for r, c in sorted(self.bus.stats.rejected.items())}
        return self.recorder.result(wall_time_s)

    def close(self) -> None:
        self.token.undeclare()
        if self.operator_latch is not None:
            self.operator_latch.close()
        for sub in (self.commands, self.telemetry, self.references, self.paths, self.maps, self.missions):
            sub.close()


def within_limits(cmd: Command, robot: RobotModelConfig, rel_tol: float = 0.1) -> bool:
    """Whether a command's force and velocity are inside the robot's |u|_inf <= u_max and
    |v|_inf <= v_max, give or take ``rel_tol`` (agents saturate their commands at the limits;
    one well beyond them is nobody's agent's)."""
    return bool(np.abs(cmd.force).max() <= robot.u_max_n * (1.0 + rel_tol)
                and np.abs(cmd.velocity).max() <= robot.v_max_m_s * (1.0 + rel_tol))


# -- the emulated Robotino REST APIs in front of the simulated robots ------------------------
def start_rest(
    scenario: ScenarioConfig, hosts: list[str] | None = None, port: int = 0,
) -> tuple[dict[int, SimulatedRobotLink], dict[str, RestEmulation]]:
    """One REST emulation per robot in front of its link: on 127.0.0.1 with a free port each, or
    robot i on ``hosts[i]`` and ``port`` (one address per robot, as in a lab)."""
    from sim.rest import RestEmulation, SimulatedRobotLink

    links: dict[int, SimulatedRobotLink] = {}
    apis: dict[str, RestEmulation] = {}
    try:
        for i, rid in enumerate(scenario.fleet.ids):
            links[i] = SimulatedRobotLink(np.asarray(scenario.start_m[i], dtype=float))
            apis[rid] = (RestEmulation(links[i]) if hosts is None
                         else RestEmulation(links[i], port, host=hosts[i]))
            apis[rid].start()
    except OSError:
        for api in apis.values():
            api.close()
        raise
    return links, apis


def rest_figures(apis: dict[str, RestEmulation]) -> dict:
    """Per robot: URL, POSTs taken, bad POSTs, connections and the watchdog's trips and stops."""
    return {rid: {"url": api.url, "posts": api.stats.posts, "bad_posts": api.stats.bad_posts,
                  "connections": api.stats.connections, "watchdog_trips": api.stats.watchdog_trips,
                  "watchdog_stops": api.stats.watchdog_stops} for rid, api in apis.items()}
