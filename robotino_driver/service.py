"""The driver service: Zenoh commands -> Robotino REST API at a fixed rate; robot sensors -> Zenoh.

Two threads, each with its own persistent HTTP connection (:class:`~robotino_driver.rest.RobotinoRest`),
so a slow scan never delays a drive command:

* **drive** (``rate_hz``, 20 Hz): waits on the bus for commands, poses, releases and the
  operator's run state until the next period, then :meth:`Driver.step` and ``POST
  /data/omnidrive``. A stop (deadman, bumper latch, no heading, shutdown) sends exact zero at
  once; the operator's latched stop sends zero the moment it arrives, not at the next period;
  the last act on shutdown is a zero.
* **poll**: ``GET`` odometry (heading for the frame conversion), bumper (the latch),
  distance sensors, laser scan (dropped after a 404: not fitted), power, each at its own
  rate from ``driver.poll``, and publishes them stamped with the wall-clock time of the reply.

Keys (``<r> = palanquin/<fleet>/robot/<id>``; messages of :mod:`contract.wire`):

=================================================  ===  ======================================
``palanquin/<fleet>/pose``                         sub  PoseFrame: aligns odometry to world yaw
``<r>/cmd``                                        sub  Command: ``velocity`` (world) is driven
``<r>/release``                                    sub  Bumper with ``pressed=False``: release
``palanquin/<fleet>/operator/mode``                sub  Mode (latched): STOPPED sends zero at once
``<r>/odom``                                       pub  Odometry (pose odometry frame, twist robot)
``<r>/scan``                                       pub  Scan: 9 infrared distances, max 0.41 m
``<r>/laser``                                      pub  Scan: ``/data/scan0`` where fitted
``<r>/bumper``                                     pub  Bumper
``palanquin/<fleet>/service/driver/<id>/telemetry``  pub  Telemetry, robot -1 (stopped, drops, misses)
``palanquin/<fleet>/alive/driver/<id>``            tok  liveliness token while running
``palanquin-ops/<fleet>/driver/<id>/status``       pub  JSON: reachability, counters, stop reason
``palanquin-ops/<fleet>/driver/<id>/battery``      pub  JSON: ``/data/powermanagement`` + time_s
=================================================  ===  ======================================

The JSON side channel lives outside ``palanquin/<fleet>/**`` so that wire decoders listening
to the whole fleet never see (and count as malformed) a payload that is not a wire message.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from contract import keys
from contract.bus import Bus, Subscription, Token
from contract.config.driver import DriverConfig
from contract.messages import Bumper, Command, Mode, Odometry, PoseFrame, RunState, Scan, Telemetry
from contract.wire import Reason
from robotino_driver.driver import DriveLimits, Driver, HeadingEstimator, Stop
from robotino_driver.rest import NOT_FITTED, RobotinoRest

log = logging.getLogger(__name__)

IR_ANGLES_RAD = np.deg2rad(40.0 * np.arange(9))  # sensor k at 40 k deg from the robot's x axis
IR_RANGE_MAX_M = 0.41  # the Robotino infrared sensors read up to about 0.4 m
SHUTDOWN_ZERO_ATTEMPTS = 3
BUMPER_REPEAT_S = 1.0  # an unchanged bumper state is re-published this often
MODE_ASK_EVERY_S = 2.0  # while the operator's run state is unknown, ask its holders this often
OPS_ROOT = "palanquin-ops"


laser_key = keys.laser  # palanquin/<fleet>/robot/<id>/laser (kept under the old names)
release_key = keys.release  # palanquin/<fleet>/robot/<id>/release


def status_key(fleet: str, robot_id: str) -> str:
    return f"{OPS_ROOT}/{fleet}/driver/{robot_id}/status"


def battery_key(fleet: str, robot_id: str) -> str:
    return f"{OPS_ROOT}/{fleet}/driver/{robot_id}/battery"


@dataclass
class DriverCounters:
    """Cumulative figures of one driver service (published in its status)."""

    ticks: int = 0  # drive periods run
    late_ticks: int = 0  # periods started more than one period late (the schedule was reset)
    posts_ok: int = 0
    posts_failed: int = 0  # POSTs not accepted (robot unreachable, backing off, or an error reply)
    commands: int = 0  # commands accepted
    commands_rejected: int = 0  # cmd payloads rejected by the decoder or of another robot
    commands_out_of_order: int = 0  # commands of an older step than the one held, arriving late: ignored
    poses: int = 0  # pose frames used to align the heading
    poses_rejected: int = 0
    limited: int = 0  # steps where a velocity or acceleration limit changed the command
    deadman_stops: int = 0  # transitions into the deadman stop
    bumper_latches: int = 0
    releases: int = 0
    releases_refused: int = 0  # release asked while the bumper still reports contact
    operator_stops: int = 0  # transitions into the operator's latched stop
    published: int = 0


class DriverService:
    """One robot's driver: the threads around :class:`Driver` (see the module docstring).

    Parameters
    ----------
    cfg : DriverConfig
    bus : Bus
        A real-time bus (:class:`contract.zenoh_bus.ZenohBus`); its ``now_s`` is the driver's
        clock, its ``wall_s`` stamps the published readings. Only the poll thread publishes.
    robot_id : str
    robot_index : int
        The robot's index in the fleet (wire messages carry it).
    url : str
        The robot's REST base URL.
    """

    def __init__(self, cfg: DriverConfig, bus: Bus, *, robot_id: str, robot_index: int, url: str) -> None:
        self.cfg = cfg
        self.bus = bus
        self.fleet = bus.fleet
        self.robot_id = robot_id
        self.robot_index = robot_index
        self.url = url
        self.clock = bus.now_s
        self.wall = bus.wall_s
        limits = DriveLimits(cfg.v_max_m_s, cfg.omega_max_rad_s, cfg.a_max_m_s2, cfg.alpha_max_rad_s2)
        self.driver = Driver(limits, cfg.rate_hz, cfg.deadman_s)
        self.heading = HeadingEstimator()
        rest_args: dict[str, Any] = dict(
            timeout_s=cfg.timeout_s, backoff_initial_s=cfg.backoff_initial_s,
            backoff_max_s=cfg.backoff_max_s, sid=cfg.sid, clock=self.clock,
        )
        self.drive_rest = RobotinoRest(url, **rest_args)
        self.poll_rest = RobotinoRest(url, **rest_args)
        self.counters = DriverCounters()
        self.last_stop = Stop.NO_COMMAND
        self.last_output = np.zeros(3)
        self.laser_fitted: bool | None = None
        self.battery: dict[str, Any] | None = None
        self._was_reachable = False
        self._lock = threading.Lock()  # guards driver, heading, counters, last_*
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._k: dict[str, int] = {}
        self._bumper_sent: bool | None = None
        self._bumper_sent_s = -float("inf")
        self._token: Token | None = None
        self._subs: list[Subscription] = []
        self.mode: Mode | None = None  # the operator's run state (highest revision seen)
        self._stop_now = False  # the operator's stop arrived: POST zero without waiting for the tick
        self._latch = None

    # -- lifecycle ------------------------------------------------------------------------------------
    def start(self) -> None:
        f, r = self.fleet, self.robot_id
        self._subs = [
            self.bus.subscribe(keys.cmd(f, r), latest_only=True),
            self.bus.subscribe(keys.pose(f), latest_only=True),
            self.bus.subscribe(keys.release(f, r)),
            self.bus.subscribe(keys.mode(f), depth=16, latched=True),
        ]
        self._latch = self.bus.latch(keys.operator_all(f))  # we hold it too, for (re)starters
        self._threads = [
            threading.Thread(target=self._drive_loop, name=f"drive-{r}", daemon=True),
            threading.Thread(target=self._poll_loop, name=f"poll-{r}", daemon=True),
        ]
        for t in self._threads:
            t.start()
        self._token = self.bus.declare_token(keys.alive(f, "driver", r))
        log.info("driver %s: %s at %.0f Hz, deadman %.3f s", r, self.url, self.cfg.rate_hz,
                 self.cfg.deadman_s)

    def stop(self) -> None:
        """Stop both loops; the drive loop's last act is to send zero (a few attempts)."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5.0)
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        if self._latch is not None:
            try:
                self._latch.close()
            except Exception:  # the session may already be closing
                pass
        for sub in self._subs:
            try:
                sub.close()
            except Exception:  # the session may already be closing
                pass
        self.drive_rest.close()
        self.poll_rest.close()

    def __enter__(self) -> DriverService:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def drive_ticks(self) -> int:
        """Drive periods run so far (a watchdog pings only while this advances)."""
        with self._lock:
            return self.counters.ticks

    # -- inputs from the bus (on the drive thread) ----------------------------------------------------
    def _take_inputs(self) -> None:
        cmd_sub, pose_sub, release_sub, mode_sub = self._subs
        for rec in mode_sub.take():
            msg = rec.msg
            if isinstance(msg, Mode) and (self.mode is None or msg.revision > self.mode.revision):
                self.mode = msg
                stopped = msg.state is RunState.STOPPED
                with self._lock:
                    if stopped and not self.driver.operator_stop:
                        self.counters.operator_stops += 1
                        self._stop_now = True
                    self.driver.set_operator_stop(stopped)
                if stopped:
                    log.warning("driver %s: operator's stop, driving zero until released", self.robot_id)
        now, wall = self.clock(), self.wall()
        for rec in cmd_sub.take():
            msg = rec.msg
            if not isinstance(msg, Command) or msg.robot != self.robot_index:
                self.counters.commands_rejected += 1
                continue
            # received at recv_time_s (wall clock): its age in the driver's monotonic clock
            received = now - max(0.0, wall - rec.recv_time_s)
            with self._lock:
                if self.driver.command(np.array([msg.velocity[0], msg.velocity[1], 0.0]), received, msg.k):
                    self.counters.commands += 1
                else:  # an older step's command arriving after a newer one: never applied
                    self.counters.commands_out_of_order += 1
        for rec in pose_sub.take():
            frame = rec.msg
            if not isinstance(frame, PoseFrame):
                self.counters.poses_rejected += 1
                continue
            if frame.seen[self.robot_index]:
                with self._lock:
                    self.heading.on_world_yaw(float(frame.yaw[self.robot_index]))
                    self.counters.poses += 1
        for rec in release_sub.take():
            if not isinstance(rec.msg, Bumper) or rec.msg.robot != self.robot_index or rec.msg.pressed:
                continue
            with self._lock:
                released = self.driver.release()
                if released:
                    self.counters.releases += 1
                else:
                    self.counters.releases_refused += 1
            if released:
                log.info("driver %s: bumper latch released", self.robot_id)
            else:
                log.warning("driver %s: release refused, the bumper still reports contact", self.robot_id)

    # -- the drive loop ---------------------------------------------------------------------------------
    def _drive_loop(self) -> None:
        period = self.driver.period_s
        next_s = self.clock()
        try:
            while not self._stop.is_set():
                # wake for every incoming command (its receive time is taken at once), POST on the tick
                self.bus.wait(self._subs, next_s)
                self._take_inputs()
                now = self.clock()
                if self._stop_now:  # the operator's stop: zero now, then the schedule goes on
                    self._stop_now = False
                    self._drive_once(now)
                    continue
                if now < next_s:
                    continue
                if now - next_s > period:
                    self.counters.late_ticks += 1
                    next_s = now  # fell behind (machine stalled): restart the schedule from now
                self._drive_once(now)
                next_s += period
        finally:
            with self._lock:
                self.driver.shutdown()
                self.last_stop = Stop.SHUTDOWN
                self.last_output = np.zeros(3)
            for _ in range(SHUTDOWN_ZERO_ATTEMPTS):
                if self.drive_rest.drive(0.0, 0.0, 0.0, force=True):
                    break

    def _drive_once(self, now: float) -> None:
        with self._lock:
            out = self.driver.step(now)
            if out.stop is Stop.DEADMAN and self.last_stop is not Stop.DEADMAN:
                self.counters.deadman_stops += 1
            self.last_stop = out.stop
            self.last_output = out.v_robot
            self.counters.limited += int(out.limited)
            self.counters.ticks += 1
        ok = self.drive_rest.drive(*out.v_robot)
        with self._lock:
            if ok:
                self.counters.posts_ok += 1
            else:
                self.counters.posts_failed += 1
        reachable = self.drive_rest.stats.reachable
        if reachable != self._was_reachable:
            self._was_reachable = reachable
            if reachable:
                log.info("driver %s: robot reachable at %s", self.robot_id, self.url)
            else:
                log.warning("driver %s: robot unreachable (%s), retrying", self.robot_id,
                            self.drive_rest.stats.last_error)

    # -- the poll loop ----------------------------------------------------------------------------------
    def _poll_loop(self) -> None:
        p = self.cfg.poll
        rates = [
            (p.bumper_hz, self._poll_bumper),
            (p.odometry_hz, self._poll_odometry),
            (p.distances_hz, self._poll_distances),
            (p.scan_hz, self._poll_scan),
            (p.power_hz, self._poll_power),
            (p.telemetry_hz, self._publish_telemetry),
        ]
        tasks = [(1.0 / hz, fn) for hz, fn in rates if hz > 0.0]
        tasks.append((MODE_ASK_EVERY_S, self._ask_mode))
        due = [self.clock()] * len(tasks)
        while not self._stop.is_set():
            now = self.clock()
            for j, (period, fn) in enumerate(tasks):
                if now >= due[j]:
                    try:
                        fn()
                    except Exception:  # a bug in one poller must not end the driver
                        log.exception("driver %s: poll task failed", self.robot_id)
                    due[j] = max(due[j] + period, now)
            self._stop.wait(max(0.0, min(due) - self.clock()) if due else 1.0)
        self._publish_telemetry()

    def _ask_mode(self) -> None:
        """Ask the holders of the operator's run state while we do not know it (a start before
        the router, or one that nobody answered)."""
        if self.mode is None and len(self._subs) == 4:
            self._subs[3].refresh()

    def _next_k(self, key: str) -> int:
        k = self._k.get(key, 0)
        self._k[key] = k + 1
        return k

    def _publish(self, key: str, msg: Any) -> None:
        try:
            self.bus.publish(key, msg)
            self.counters.published += 1
        except Exception as exc:  # a transport hiccup is logged, the driver keeps driving
            log.warning("driver %s: publish on %s failed: %s", self.robot_id, key, exc)

    def _publish_json(self, key: str, value: dict[str, Any]) -> None:
        try:
            self.bus.publish_raw(key, json.dumps(value).encode())
        except Exception as exc:
            log.warning("driver %s: publish on %s failed: %s", self.robot_id, key, exc)

    def _poll_bumper(self) -> None:
        pressed = self.poll_rest.bumper()
        if pressed is None or pressed is NOT_FITTED:
            return
        t = self.wall()
        with self._lock:
            if pressed and not self.driver.latched:
                self.counters.bumper_latches += 1
                log.warning("driver %s: bumper contact, drive latched to zero", self.robot_id)
            self.driver.set_bumper(pressed)
        # on change and at least every BUMPER_REPEAT_S (docs/keyspace.md: "on change and 1 Hz")
        now = self.clock()
        if pressed == self._bumper_sent and now - self._bumper_sent_s < BUMPER_REPEAT_S:
            return
        self._bumper_sent, self._bumper_sent_s = pressed, now
        key = keys.bumper(self.fleet, self.robot_id)
        self._publish(key, Bumper(self.robot_index, self._next_k(key), t, bool(pressed)))

    def _poll_odometry(self) -> None:
        odo = self.poll_rest.odometry()
        if odo is None or odo is NOT_FITTED:
            return
        t, now = self.wall(), self.clock()
        with self._lock:
            self.driver.set_heading(self.heading.on_odometry(odo.rot_rad), now)
        key = keys.odom(self.fleet, self.robot_id)
        self._publish(key, Odometry(self.robot_index, self._next_k(key), t,
                                    np.array([odo.x_m, odo.y_m, odo.rot_rad]),
                                    np.array([odo.vx_m_s, odo.vy_m_s, odo.omega_rad_s])))

    def _poll_distances(self) -> None:
        d = self.poll_rest.distances()
        if d is None or d is NOT_FITTED:
            return
        t = self.wall()
        key = keys.scan(self.fleet, self.robot_id)
        ranges = np.clip(d, 0.0, IR_RANGE_MAX_M)
        scan = Scan(self.robot_index, self._next_k(key), t, IR_RANGE_MAX_M, IR_ANGLES_RAD, ranges)
        self._publish(key, scan)

    def _poll_scan(self) -> None:
        if self.laser_fitted is False:
            return
        s = self.poll_rest.scan()
        if s is NOT_FITTED:
            self.laser_fitted = False
            log.info("driver %s: no laser scanner fitted (/data/scan0: 404)", self.robot_id)
            return
        if s is None:
            return
        self.laser_fitted = True
        n = len(s.ranges_m)
        if not 1 <= n <= 65536 or not s.range_max_m > 0.0:
            self.poll_rest.stats.malformed += 1
            return
        t = self.wall()
        angles = s.angle_min_rad + s.angle_increment_rad * np.arange(n)
        ranges = np.clip(s.ranges_m, 0.0, s.range_max_m)
        key = keys.laser(self.fleet, self.robot_id)
        self._publish(key, Scan(self.robot_index, self._next_k(key), t, s.range_max_m, angles, ranges))

    def _poll_power(self) -> None:
        pm = self.poll_rest.power()
        if pm is None or pm is NOT_FITTED:
            return
        self.battery = {**pm, "time_s": self.wall()}
        self._publish_json(battery_key(self.fleet, self.robot_id), self.battery)

    # -- telemetry ----------------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """Reachability, stop reason, counters and HTTP statistics, JSON-ready."""
        with self._lock:
            counters = asdict(self.counters)
            stop = self.last_stop.value
            latched = self.driver.latched
            heading = self.driver.heading_rad
            out = self.last_output.tolist()
        return {
            "time_s": self.wall(),
            "robot": self.robot_id,
            "url": self.url,
            "reachable": self.drive_rest.stats.reachable and self.poll_rest.stats.reachable,
            "stop": stop,
            "bumper_latched": latched,
            "operator_mode": None if self.mode is None else self.mode.state.name.lower(),
            "heading_rad": heading,
            "output_robot_frame": out,
            "laser_fitted": self.laser_fitted,
            "battery": self.battery,
            "counters": counters,
            "bus_dropped": self.bus.stats.dropped,
            "drive_http": self.drive_rest.stats.as_dict(),
            "poll_http": self.poll_rest.stats.as_dict(),
        }

    def _rejected_by_reason(self, c: dict) -> tuple[int, ...]:
        """The bus's rejected counts by reason, plus the decoded commands and poses that were
        not for this driver (another type or another robot on its key: BAD_HEADER)."""
        counts = list(self.bus.stats.by_reason())
        counts[Reason.BAD_HEADER - 1] += c["commands_rejected"] + c["poses_rejected"]
        return tuple(counts)

    def _publish_telemetry(self) -> None:
        st = self.status()
        c, dh, ph = st["counters"], st["drive_http"], st["poll_http"]
        key = keys.service_telemetry(self.fleet, "driver", self.robot_id)
        self._publish(key, Telemetry(
            robot=-1,  # a service's telemetry (docs/keyspace.md); the key names the robot
            k=c["ticks"],
            cpu_time_s=time.process_time(),
            deadline_misses=c["late_ticks"] + c["posts_failed"],
            dropped_messages=c["commands_rejected"] + c["poses_rejected"] + st["bus_dropped"]
            + dh["malformed"] + ph["malformed"],
            stopped=st["stop"] != Stop.NONE.value,
            rejected=self._rejected_by_reason(c),
        ))
        self._publish_json(status_key(self.fleet, self.robot_id), st)
