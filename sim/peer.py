"""The simulator as a peer on the bus: it speaks exactly the keyspace the real robots speak.

Per step k the :class:`SimNode` publishes the mission path, the pose frame k (ground truth
as a perfect camera and odometry would report it) and, with a plate, the plate's ground
truth; it collects every robot's command of step k from ``robot/<id>/cmd`` and advances
the physics by one T_s. A robot whose command did not arrive keeps its previous one (as a
real robot keeps driving until its own watchdog) and that is counted.

The same node runs in the in-process runner (on the lockstep MemoryBus) and in
``palanquin sim`` (on Zenoh), lockstep or in real time.

Two ways to put more of the lab in the loop (docs/swarm.md):

- **localization**: with ``render`` the node publishes, instead of the truth frame, the overhead
  camera's rendered image of it (a :class:`~palanquin.messages.CameraImage` on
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
import json
import logging
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from palanquin import keys
from palanquin.bus import Bus
from palanquin.config.scenario import ScenarioConfig
from palanquin.messages import Command, CommandMode, Map, PlateTruth, PoseFrame, Reference, Scan, Telemetry
from palanquin.messages import Path as PathMsg
from sim.record import Recorder, RunResult
from sim.simulator import Simulator

if TYPE_CHECKING:
    from sim.rest import RestEmulation, SimulatedRobotLink

log = logging.getLogger("palanquin.sim")

MISSION_EVERY_STEPS = 5  # re-send the mission this often (1 s at 0.2 s), for agents that (re)start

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
        Truth frame -> published frame (e.g. :meth:`localization.inloop.RenderedLocalization.measure`).
    render : callable, optional
        Truth frame -> camera image; published as a CameraImage *instead of* a pose frame.
    links : dict {robot index: SimulatedRobotLink}, optional
        Robots driven over their REST emulation: their velocity is the link's, not the Command's.
    """

    def __init__(
        self, scenario: ScenarioConfig, bus: Bus, *, clock_offset_s: float = 0.0,
        measure: Measure | None = None, render: Render | None = None,
        links: dict[int, SimulatedRobotLink] | None = None,
    ) -> None:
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
        self.paths = bus.subscribe(keys.path(name), depth=16)
        self.maps = bus.subscribe(keys.map_(name), depth=16)
        self.sensor_keys = [(i, "scanner", keys.laser(name, rid)) for i, rid in enumerate(fleet.ids)
                            if i in self.sim.scanners]
        self.sensor_keys += [(i, "infrared", keys.scan(name, rid)) for i, rid in enumerate(fleet.ids)
                             if i in self.sim.infrared]
        self.token = bus.declare_token(keys.alive(name, "sim", "sim"))
        self.key_pose, self.key_path, self.key_plate = keys.pose(name), keys.path(name), keys.plate(name)
        self.key_image = keys.camera_image(name, CAMERA)
        self.mission = np.asarray(scenario.reference.mission_m, dtype=float)
        self.pending: dict[int, Command] = {}
        self.held = [Command(i, -1, CommandMode.VELOCITY, np.zeros(2), np.zeros(2)) for i in range(self.n)]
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
        if k % MISSION_EVERY_STEPS == 0:  # the mission does not change: often enough for a restart
            self.bus.publish(self.key_path, PathMsg(-1, k, self.mission))
        for i, kind, key in self.sensor_keys:  # scans first: they belong to this frame
            sensor = (self.sim.scanners if kind == "scanner" else self.sim.infrared)[i]
            ranges = self.sim.scan(i, kind)
            ranges = np.where(np.isfinite(ranges), np.minimum(ranges, sensor.max_range_m), sensor.max_range_m)
            self.bus.publish(key, Scan(i, k, self.sim.t_s + self.clock_offset_s, sensor.max_range_m,
                                       sensor.angles_rad, ranges))
        frame = pose_frame(self.sim)
        if self.clock_offset_s:
            frame = dataclasses.replace(frame, capture_time_s=frame.capture_time_s + self.clock_offset_s)
        if self.render is not None:  # the camera's picture of the truth; the localizer makes the frame
            from sim.camera import to_camera_image

            self.bus.publish(self.key_image, to_camera_image(self.render(frame), 0, k, frame.capture_time_s))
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
        return frame

    def commands_in(self) -> bool:
        """Take arrived commands of this step; True once every robot's is there."""
        for r in self.commands.take():
            cmd = r.msg
            if isinstance(cmd, Command) and cmd.k == self.sim.k and 0 <= cmd.robot < self.n:
                self.pending[cmd.robot] = cmd
        for r in self.telemetry.take():
            if isinstance(r.msg, Telemetry):
                self.recorder.telemetry_in(r.msg)
        return len(self.pending) == self.n

    def _navigation_in(self) -> None:
        """Record what the navigator sent: this step's reference, new paths and maps."""
        for r in self.references.take():
            if isinstance(r.msg, Reference) and r.msg.k == self.sim.k:
                self.recorder.navigated(r.msg.com_m[0], r.msg.scale[0] * self.fleet.offsets_m, r.msg.scale[0])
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
                cmd = self.held[i]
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

    def _update_links(self) -> None:
        """Report the robots' state to their REST emulations (odometry)."""
        pos, vel = self.sim.positions, self.sim.velocities
        for i, link in self.links.items():
            link.update(pos[i], vel[i])

    def result(self, wall_time_s: float) -> RunResult:
        self.commands_in()  # the last step's telemetry
        return self.recorder.result(wall_time_s)

    def close(self) -> None:
        self.token.undeclare()
        for sub in (self.commands, self.telemetry, self.references, self.paths, self.maps):
            sub.close()


# -- what the lab adds to the loop: a camera, REST APIs ---------------------------------------
def camera_area_m(scenario: ScenarioConfig) -> tuple[tuple[float, float], tuple[float, float]]:
    """The floor the overhead camera must cover: the world's ``bounds_m`` if given, else the box
    around the start, the mission and the formation at its end, and the obstacles, grown by one
    robot diameter [m]."""
    b = scenario.world.bounds_m
    if b is not None:
        return (float(b[0]), float(b[1])), (float(b[2]), float(b[3]))
    fleet = scenario.fleet
    mission = np.asarray(scenario.reference.mission_m, dtype=float)
    pts = [np.asarray(scenario.start_m, dtype=float), mission, mission[-1] + fleet.offsets_m]
    pts += [np.asarray(o.polygon_m, dtype=float) for o in scenario.world.obstacles]
    allp = np.vstack(pts)
    d = fleet.robot.diameter_m
    lo, hi = allp.min(axis=0) - d, allp.max(axis=0) + d
    return (float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1]))


def rendered_localization(scenario: ScenarioConfig):
    """The simulator's overhead camera of this scenario with its floor calibration
    (:class:`localization.inloop.RenderedLocalization`): ``.measure`` is the in-process hook of
    :func:`palanquin.runner.run`, ``.renderer`` what ``palanquin sim --with-localization`` renders."""
    from localization.inloop import RenderedLocalization

    return RenderedLocalization.from_config(scenario.fleet, camera_area_m(scenario))


def write_camera_calibration(loop, directory: Path) -> tuple[Path, Path]:
    """Write the rendered camera's intrinsics and floor calibration for ``palanquin localize
    --intrinsics I --floor F`` (the files ``palanquin calibrate`` writes in the lab)."""
    from localization.calibration import Intrinsics, write_floor, write_intrinsics

    cam = loop.renderer.camera
    intr = Intrinsics(cam.camera_matrix, cam.dist_coeffs, cam.width_px, cam.height_px)
    directory.mkdir(parents=True, exist_ok=True)
    ipath, fpath = directory / "intrinsics.yaml", directory / "floor.yaml"
    write_intrinsics(ipath, intr)
    write_floor(fpath, loop.floor, intr, loop.localizer.projector.marker_height_m)
    return ipath, fpath


def start_rest(scenario: ScenarioConfig) -> tuple[dict[int, SimulatedRobotLink], dict[str, RestEmulation]]:
    """One REST emulation per robot on 127.0.0.1 (a free port each), in front of its link."""
    from sim.rest import RestEmulation, SimulatedRobotLink

    links: dict[int, SimulatedRobotLink] = {}
    apis: dict[str, RestEmulation] = {}
    try:
        for i, rid in enumerate(scenario.fleet.ids):
            links[i] = SimulatedRobotLink(np.asarray(scenario.start_m[i], dtype=float))
            apis[rid] = RestEmulation(links[i])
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


# -- the ``palanquin sim`` service ------------------------------------------------------------
def main(
    scenario: ScenarioConfig,
    bus: Bus,
    *,
    lockstep: bool,
    duration_s: float,
    out: Path,
    start_timeout_s: float = 60.0,
    stop: threading.Event | None = None,
    with_localization: bool = False,
    with_driver: bool = False,
) -> int:
    """Run the scenario as a peer until done; write the run directory. Returns an exit code.

    ``with_localization``: publish rendered camera images instead of pose frames, write the
    camera's calibration to ``out/localization/{intrinsics,floor}.yaml`` and wait for
    ``palanquin localize`` (its token ``alive/localization/cam0``) at the start.
    ``with_driver`` (real time only): serve each robot's REST API on 127.0.0.1, write the URLs
    to ``out/rest.json``, wait for every driver's token, and drive the robots by what arrives
    over REST. Both files exist before the sim's own token appears.
    """
    from palanquin.config.loader import ConfigError
    from palanquin.evidence import write_run

    if with_driver and lockstep:
        raise ConfigError("command line", "--with-driver", "needs real time (--realtime): the REST "
                          "path carries no step index to wait for")
    stop = stop or threading.Event()
    fleet = scenario.fleet
    render = None
    wanted = {keys.alive(fleet.name, "agent", rid) for rid in fleet.ids}
    out.mkdir(parents=True, exist_ok=True)
    if with_localization:
        loop = rendered_localization(scenario)
        ipath, fpath = write_camera_calibration(loop, out / "localization")
        log.info("rendered camera %dx%d; calibration in %s, %s", loop.renderer.camera.width_px,
                 loop.renderer.camera.height_px, ipath, fpath)

        def render(truth: PoseFrame) -> np.ndarray:
            return loop.renderer.render(truth.positions, truth.yaw, loop.marker_ids)

        wanted.add(keys.alive(fleet.name, "localization", CAMERA))
    links: dict[int, SimulatedRobotLink] = {}
    apis: dict[str, RestEmulation] = {}
    if with_driver:
        links, apis = start_rest(scenario)
        urls = {rid: api.url for rid, api in apis.items()}
        (out / "rest.json").write_text(json.dumps(urls, indent=2) + "\n")
        log.info("REST emulation: %s", ", ".join(f"{r} {u}" for r, u in urls.items()))
        wanted |= {keys.alive(fleet.name, "driver", rid) for rid in fleet.ids}
    try:
        return _serve(scenario, bus, lockstep, duration_s, out, start_timeout_s, stop, wanted, render, links,
                      apis, write_run)
    finally:
        for api in apis.values():
            api.close()


def _serve(scenario, bus, lockstep, duration_s, out, start_timeout_s, stop, wanted, render, links, apis,
           write_run) -> int:
    fleet = scenario.fleet
    node = SimNode(scenario, bus, render=render, links=links)
    alive = bus.watch_alive(keys.alive_all(fleet.name))
    deadline = bus.now_s() + start_timeout_s
    while not wanted <= set(alive.alive()):  # the start barrier
        if stop.is_set():
            node.close()
            return 0
        if bus.now_s() >= deadline:
            missing = sorted("/".join(k.rsplit("/", 2)[-2:]) for k in wanted - set(alive.alive()))
            log.error("not present after %.0f s: %s", start_timeout_s, ", ".join(missing))
            node.close()
            return 1
        bus.wait([alive], min(deadline, bus.now_s() + 0.2))
    log.info("all %d agents present; running %s for %.1f s (%s%s%s)", fleet.n, scenario.name, duration_s,
             "lockstep" if lockstep else "real time", ", camera -> localize" if render else "",
             ", REST drivers" if links else "")
    steps = int(round(duration_s / fleet.controller.ts_s))
    ts = fleet.controller.ts_s
    timeout = fleet.network.lockstep_timeout_s
    t_wall = time.perf_counter()
    if not lockstep or render is not None:  # stamps on the wall clock: agents check pose ages
        node.clock_offset_s = bus.wall_s() - node.sim.t_s
        t0 = bus.now_s()
    for k in range(steps):
        if stop.is_set():
            break
        advanced = False
        if lockstep:
            if render is None:
                node.clock_offset_s = bus.wall_s() - node.sim.t_s  # stamp frames when they are sent
            # With the camera the stamps keep the simulated clock (start + k T_s): the localizer
            # differentiates positions over capture times, which must be T_s apart.
            node.publish_frame()
            step_deadline = bus.now_s() + timeout
            while not node.commands_in() and bus.now_s() < step_deadline and not stop.is_set():
                bus.wait([node.commands], min(step_deadline, bus.now_s() + 0.2))
        else:
            node.publish_frame()
            step_end = t0 + (k + 1) * ts
            # Once every command of step k is in, the state at k+1 is determined (zero-order
            # hold): advance now, so frame k+1 leaves at its instant like a camera's, instead of
            # one physics step late. REST-driven robots move by what their driver sends until
            # the boundary, so they advance at the boundary.
            while bus.now_s() < step_end and not stop.is_set():
                if node.commands_in() and not advanced and not links:
                    node.advance()
                    advanced = True
                bus.wait([node.commands], step_end)
        if not advanced:
            node.advance()
    rest = rest_figures(apis)  # at the end of the last step, before the drivers are stopped
    result = node.result(time.perf_counter() - t_wall)
    summary = write_run(result, out)
    if render is not None or apis:
        summary["in_loop"] = {"localization": render is not None, "driver": bool(apis),
                              "camera_frames": steps if render is not None else 0}
        if apis:
            summary["rest"] = rest
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    node.close()
    alive.close()
    log.info("run written to %s: COM error final %.4f m", out, summary["com_error_final_m"])
    return 0


def install_stop_handlers() -> threading.Event:
    """SIGINT/SIGTERM set the returned event (the loop then finishes cleanly)."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop
