"""The driver service end to end: Zenoh (real sessions on 127.0.0.1) -> driver -> HTTP -> emulated robot.

Timing bounds here are the behavioural ones the issue states (deadman + one period; the 200 ms
watchdog never fires while commands are fresh), measured with generous margins: the machine
is shared and loaded.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from contract import keys
from contract.config.driver import DriverConfig
from contract.messages import Bumper, Command, CommandMode, Odometry, PoseFrame, Scan, Telemetry
from robotino_driver.driver import world_to_robot
from robotino_driver.service import DriverService, laser_key, release_key, status_key
from sim.rest import WATCHDOG_S, FirstOrderRobot, RestEmulation
from tests.driver.conftest import FLEET, N_ROBOTS, free_port
from tests.waiting import wait_for

RID, INDEX = "r1", 0
CFG = DriverConfig()
MARGIN_S = 0.15  # scheduling slack on a loaded 2-core machine


class CommandStream:
    """Publishes robot r1's world-frame velocity command at 10 Hz (an agent runs at 5 Hz)."""

    def __init__(self, bus, velocity=(0.0, 0.0)) -> None:
        self.bus = bus
        self.velocity = np.array(velocity, dtype=float)
        self.last_publish_s = -math.inf
        self.k = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = Command(INDEX, self.k, CommandMode.VELOCITY, np.zeros(2), self.velocity.copy())
            self.bus.publish(keys.cmd(FLEET, RID), msg)
            self.last_publish_s = time.monotonic()
            self.k += 1
            self._stop.wait(0.1)

    def stop(self) -> float:
        """Stop publishing; return the monotonic time of the last command sent."""
        self._stop.set()
        self._thread.join()
        return self.last_publish_s


class Rig:
    """An emulated robot behind its REST API, a driver service, and the test's Zenoh bus."""

    def __init__(self, buses, robot: FirstOrderRobot, cfg: DriverConfig = CFG, port: int | None = None):
        self.driver_bus, self.bus = buses
        self.robot = robot
        self.emu = RestEmulation(robot, port or 0)
        if port is None:
            self.emu.start()
            port = self.emu.port
        self.url = f"http://127.0.0.1:{port}"
        self.service = DriverService(cfg, self.driver_bus, robot_id=RID, robot_index=INDEX, url=self.url)
        self.service.start()

    def posts_after(self, t_s: float) -> np.ndarray:
        return self.emu.commands_since(t_s)

    def close(self) -> None:
        self.service.stop()
        self.emu.close()


@pytest.fixture
def rig_factory(buses):
    made: list[Rig] = []
    streams: list[CommandStream] = []

    def make(robot=None, cfg=CFG, port=None, velocity=None):
        rig = Rig(buses, robot or FirstOrderRobot(), cfg, port)
        made.append(rig)
        if velocity is not None:
            rig.stream = CommandStream(rig.bus, velocity)
            streams.append(rig.stream)
        return rig

    yield make
    for s in streams:
        s.stop()
    for r in made:
        r.close()


def moving(rig: Rig, since_s: float, speed: float, tol: float = 1e-6):
    rows = rig.posts_after(since_s)
    return len(rows) and np.hypot(rows[-1, 1], rows[-1, 2]) >= speed - tol


def test_fresh_commands_reach_the_robot_at_the_configured_rate_without_the_watchdog(rig_factory):
    rig = rig_factory(velocity=(0.2, 0.0))
    wait_for(lambda: moving(rig, 0.0, 0.2), what="the commanded speed at the robot")
    t0 = time.monotonic()
    wait_for(lambda: len(rig.posts_after(t0)) >= 41, what="40 periods of POSTs")
    rows = rig.posts_after(t0)
    assert rig.emu.stats.watchdog_trips == 0  # the driver, never the 200 ms watchdog, held the drive
    gaps = np.diff(rows[:, 0])
    rate_hz = len(gaps) / (rows[-1, 0] - rows[0, 0])
    assert 0.6 * CFG.rate_hz <= rate_hz <= 1.4 * CFG.rate_hz
    assert gaps.max() < WATCHDOG_S
    np.testing.assert_allclose(rows[:, 1:], np.tile([0.2, 0.0, 0.0], (len(rows), 1)), atol=1e-12)
    wait_for(lambda: abs(rig.robot.world_velocity(time.monotonic())[0] - 0.2) < 1e-3, what="robot at 0.2 m/s")


def test_a_stale_command_stream_stops_the_robot_within_deadman_plus_one_period(rig_factory):
    rig = rig_factory(velocity=(0.0, 0.15))
    wait_for(lambda: moving(rig, 0.0, 0.15), what="the commanded speed at the robot")
    t_last = rig.stream.stop()

    def first_zero():
        rows = rig.posts_after(t_last)
        zero = rows[np.all(rows[:, 1:] == 0.0, axis=1)]
        return zero[0, 0] if len(zero) else None

    t_zero = wait_for(first_zero, what="a zero command after the stream went stale")
    assert CFG.deadman_s - 0.02 <= t_zero - t_last <= CFG.deadman_s + CFG.period_s + MARGIN_S
    assert rig.emu.stats.watchdog_stops == 0  # the deadman stopped it, not the robot's watchdog
    assert rig.service.status()["stop"] == "deadman"
    wait_for(lambda: np.hypot(*rig.robot.world_velocity(time.monotonic())[:2]) < 1e-3, what="robot at rest")


def test_velocity_and_acceleration_limits_hold_on_the_wire(rig_factory):
    cfg = replace(CFG, v_max_m_s=0.5, a_max_m_s2=2.0)
    rig = rig_factory(cfg=cfg, velocity=(3.0, -4.0))  # far beyond the limit
    wait_for(lambda: moving(rig, 0.0, 0.5), what="the clamped speed at the robot")
    rows = rig.posts_after(0.0)
    speeds = np.hypot(rows[:, 1], rows[:, 2])
    assert speeds.max() <= 0.5 + 1e-12
    steps = np.hypot(*np.diff(rows[:, 1:3], axis=0).T)
    assert steps.max() <= 2.0 * cfg.period_s + 1e-12  # a_max per period, however late a period ran
    last = rows[-1, 1:3]
    np.testing.assert_allclose(last, 0.5 * np.array([0.6, -0.8]), atol=1e-12)  # direction kept
    assert rig.service.status()["counters"]["limited"] > 0


@pytest.mark.parametrize("heading_deg", [90.0, -135.0])
def test_world_commands_are_converted_to_the_robot_frame_with_the_odometry_heading(rig_factory, heading_deg):
    theta = math.radians(heading_deg)
    rig = rig_factory(FirstOrderRobot((0.0, 0.0, theta)), velocity=(0.3, 0.0))
    wait_for(lambda: moving(rig, 0.0, 0.3), what="the commanded speed at the robot")
    # the independent answer: world (0.3, 0) seen from a robot rotated by theta
    expected = 0.3 * np.array([math.cos(theta), -math.sin(theta)])
    np.testing.assert_allclose(rig.posts_after(0.0)[-1, 1:3], expected, atol=1e-9)
    wait_for(lambda: np.allclose(rig.robot.world_velocity(time.monotonic())[:2], [0.3, 0.0], atol=2e-3),
             what="the robot moving along world +x")


def test_pose_frames_align_the_heading_when_odometry_has_its_own_origin(rig_factory):
    # odometry says 0 rad while the camera sees the robot at +90 deg (world)
    rig = rig_factory(FirstOrderRobot((0.0, 0.0, 0.0)), velocity=(0.2, 0.0))
    frame = PoseFrame(0, time.time(), np.zeros((N_ROBOTS, 2)), np.array([math.pi / 2, 0.0]),
                      np.zeros((N_ROBOTS, 2)), np.ones(N_ROBOTS), np.ones(N_ROBOTS, dtype=bool))
    expected = world_to_robot(np.array([0.2, 0.0, 0.0]), math.pi / 2)

    def aligned():
        rig.bus.publish(keys.pose(FLEET), frame)
        rows = rig.posts_after(0.0)
        return len(rows) and np.allclose(rows[-1, 1:], expected, atol=1e-9)

    wait_for(aligned, what="the POSTed command in the camera's frame")
    assert rig.service.status()["counters"]["poses"] >= 1


def test_odometry_distances_laser_bumper_and_telemetry_appear_on_zenoh(rig_factory):
    robot = FirstOrderRobot((0.5, -0.25, 1.0), scanner=True, obstacles=[[1.5, 1.0, 0.3]])
    rig = rig_factory(robot)
    subs = {name: rig.bus.subscribe(key, latest_only=True) for name, key in {
        "odom": keys.odom(FLEET, RID),
        "scan": keys.scan(FLEET, RID),
        "laser": laser_key(FLEET, RID),
        "bumper": keys.bumper(FLEET, RID),
        "telemetry": keys.service_telemetry(FLEET, "driver", RID),
    }.items()}
    got: dict = {}
    status: list[dict] = []
    raw = rig.bus.session.declare_subscriber(status_key(FLEET, RID),
                                             lambda s: status.append(json.loads(s.payload.to_bytes())))

    def all_seen():
        for name, sub in subs.items():
            rec = sub.latest()
            if rec is not None:
                got[name] = rec.msg
        return len(got) == len(subs) and status

    wait_for(all_seen, what="every sensor stream and the status on Zenoh")
    raw.undeclare()
    alive = rig.bus.watch_alive(keys.alive(FLEET, "driver", "*"))
    wait_for(lambda: keys.alive(FLEET, "driver", RID) in alive.alive(), what="the driver's liveliness token")
    odo = got["odom"]
    assert isinstance(odo, Odometry) and odo.robot == INDEX and odo.time_s > 0.0
    np.testing.assert_allclose(odo.pose, [0.5, -0.25, 1.0], atol=1e-12)
    scan = got["scan"]
    assert isinstance(scan, Scan) and scan.ranges_m.shape == (9,) and scan.range_max_m == pytest.approx(0.41)
    np.testing.assert_allclose(scan.angles_rad, np.deg2rad(40.0 * np.arange(9)))
    laser = got["laser"]
    assert isinstance(laser, Scan) and laser.ranges_m.shape == (271,)
    # the obstacle is seen by the laser: the shortest beam agrees with the geometry
    centre = np.array([1.5, 1.0]) - np.array([0.5, -0.25])
    assert laser.ranges_m.min() == pytest.approx(np.linalg.norm(centre) - 0.3, abs=0.01)
    assert isinstance(got["bumper"], Bumper) and got["bumper"].pressed is False
    assert isinstance(got["telemetry"], Telemetry) and got["telemetry"].stopped  # no command yet
    assert got["telemetry"].robot == -1  # a service's telemetry; the key names the robot
    assert status[-1]["reachable"] is True and status[-1]["laser_fitted"] is True


def test_bumper_contact_latches_a_stop_until_released_on_the_release_key(rig_factory):
    rig = rig_factory(velocity=(0.1, 0.0))
    wait_for(lambda: moving(rig, 0.0, 0.1), what="the commanded speed at the robot")
    rig.robot.bumper_forced = True
    t_press = time.monotonic()
    wait_for(lambda: rig.service.driver.latched, what="the latch")
    t_latched = time.monotonic()
    wait_for(lambda: len(rig.posts_after(t_latched)) >= 1, what="a POST after the latch")
    assert not np.any(rig.posts_after(t_latched)[:, 1:])
    release = Bumper(INDEX, 0, time.time(), False)
    rig.bus.publish(release_key(FLEET, RID), release)
    wait_for(lambda: rig.service.counters.releases_refused >= 1, what="a refused release (still pressed)")
    rig.robot.bumper_forced = False
    wait_for(lambda: not rig.service.driver.bumper_pressed, what="the driver to see the contact end")
    t_clear = time.monotonic()
    wait_for(lambda: len(rig.posts_after(t_clear)) >= 5, what="5 periods after the contact ended")
    assert not np.any(rig.posts_after(t_clear)[:, 1:])  # still latched without a release
    rig.bus.publish(release_key(FLEET, RID), release)
    wait_for(lambda: moving(rig, t_clear, 0.1), what="driving again after the release")
    assert rig.service.counters.bumper_latches == 1 and rig.service.counters.releases == 1
    assert rig.emu.stats.watchdog_stops == 0 and t_press < t_latched


def test_killing_and_restarting_the_robot_api_is_survived(rig_factory):
    cfg = replace(CFG, backoff_max_s=0.2)
    rig = rig_factory(cfg=cfg, velocity=(0.1, 0.1))
    wait_for(lambda: moving(rig, 0.0, math.hypot(0.1, 0.1)), what="the commanded speed at the robot")
    status: list[dict] = []
    raw = rig.bus.session.declare_subscriber(status_key(FLEET, RID),
                                             lambda s: status.append(json.loads(s.payload.to_bytes())))
    rig.emu.stop()
    wait_for(lambda: status and status[-1]["reachable"] is False, what="'unreachable' in the telemetry")
    # the status can say so from a failed sensor poll before the next POST has failed
    wait_for(lambda: rig.service.counters.posts_failed >= 1, what="a failed POST counted")
    rig.emu.start()
    t_back = time.monotonic()
    wait_for(lambda: moving(rig, t_back, math.hypot(0.1, 0.1)), what="driving again after the restart")
    wait_for(lambda: status[-1]["reachable"] is True, what="'reachable' in the telemetry")
    raw.undeclare()
    assert rig.service.drive_rest.stats.reconnects >= 1
    assert all(t.is_alive() for t in rig.service._threads)


def test_a_robot_unreachable_from_the_start_is_retried_until_it_appears(rig_factory):
    port = free_port()
    rig = rig_factory(port=port, cfg=replace(CFG, backoff_max_s=0.2), velocity=(0.1, 0.0))
    wait_for(lambda: rig.service.counters.posts_failed >= 3, what="failed attempts")
    assert rig.service.status()["reachable"] is False
    rig.emu.start()
    assert rig.emu.port == port
    wait_for(lambda: moving(rig, 0.0, 0.1), what="driving once the robot appeared")


def test_malformed_json_from_the_robot_and_garbage_on_zenoh_are_counted_and_skipped(rig_factory):
    rig = rig_factory(velocity=(0.1, 0.0))
    wait_for(lambda: moving(rig, 0.0, 0.1), what="the commanded speed at the robot")
    rig.emu.inject_malformed("/data/odometry", 4)
    rig.emu.inject_malformed("/data/bumper", 2)
    rig.bus.publish_raw(keys.cmd(FLEET, RID), b"not a palanquin message")
    wait_for(lambda: rig.service.poll_rest.stats.malformed >= 6, what="6 malformed replies counted")
    wait_for(lambda: rig.driver_bus.stats.dropped >= 1, what="the garbage command counted")
    t = time.monotonic()
    wait_for(lambda: len(rig.posts_after(t)) >= 5, what="driving on")
    np.testing.assert_allclose(rig.posts_after(t)[:, 1], 0.1)
    assert rig.emu.stats.watchdog_trips == 0


def test_shutdown_sends_zero_last(rig_factory):
    rig = rig_factory(velocity=(0.1, 0.0))
    wait_for(lambda: moving(rig, 0.0, 0.1), what="the commanded speed at the robot")
    rig.service.stop()
    rows = rig.posts_after(0.0)
    np.testing.assert_array_equal(rows[-1, 1:], np.zeros(3))
    assert rig.emu.stats.watchdog_stops == 0
