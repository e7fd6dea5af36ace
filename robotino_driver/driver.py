"""The driving logic of one Robotino, without I/O: commands in, one robot-frame velocity per period out.

:class:`Driver` is stepped at a fixed rate (``rate_hz``, one period ``T = 1 / rate_hz``). It keeps
the newest world-frame command ``[vx, vy, omega]`` with the time it was received, the newest
heading, and the bumper state, and on every :meth:`Driver.step` returns the velocity to POST to
``/data/omnidrive``:

1. **Stops** (exact zero, at once, bypassing the acceleration ramp): no command yet, no heading
   yet, heading older than ``heading_max_age_s``, newest command older than ``deadman_s``
   (the deadman), the bumper latch, the operator's latched stop, or shutdown.
2. **Velocity limits**, direction-preserving: ``|v| <= v_max`` (the Euclidean norm, frame-free
   and no looser than the firmware's per-axis limit), ``|omega| <= omega_max``.
3. **Acceleration limits** on the world-frame change per period, direction-preserving:
   ``|v_k - v_{k-1}| <= a_max T``, ``|omega_k - omega_{k-1}| <= alpha_max T``.
4. **Frame**: ``v_robot = R(theta)^T v_world`` with ``theta`` the heading (world frame).

The bumper latch: contact latches a stop; only :meth:`Driver.release` clears it, and only
while the bumper no longer reports contact. (The service maps this to a message ``release``
on the key ``palanquin/<fleet>/robot/<id>/driver/release``.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np


class Stop(str, Enum):
    """Why a step returned zero (``NONE`` when driving)."""

    NONE = "none"
    NO_COMMAND = "no_command"
    NO_HEADING = "no_heading"
    STALE_HEADING = "stale_heading"
    DEADMAN = "deadman"
    BUMPER = "bumper"
    OPERATOR = "operator_stop"  # the operator's latched stop (palanquin operator stop ... release)
    SHUTDOWN = "shutdown"


@dataclass(frozen=True)
class DriveLimits:
    """Velocity and acceleration limits (defaults: Robotino firmware controld3)."""

    v_max_m_s: float = 0.8
    omega_max_rad_s: float = math.pi
    a_max_m_s2: float = 0.4
    alpha_max_rad_s2: float = 0.4 / 0.175  # the same wheel acceleration, wheel-centre distance 0.175 m

    def __post_init__(self) -> None:
        for name in ("v_max_m_s", "omega_max_rad_s", "a_max_m_s2", "alpha_max_rad_s2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: must be finite and > 0, got {value}")


@dataclass(frozen=True)
class DriveOutput:
    """One step's result."""

    v_robot: np.ndarray  # (3,) [vx, vy, omega] robot frame to POST [m/s, m/s, rad/s]
    v_world: np.ndarray  # (3,) the same velocity in the world frame
    stop: Stop
    limited: bool  # a velocity or acceleration limit changed the command this step


def world_to_robot(v_world: np.ndarray, heading_rad: float) -> np.ndarray:
    """Rotate ``[vx, vy, omega]`` from the world into the robot frame: ``R(theta)^T v``.

    Parameters
    ----------
    v_world : (3,) array
        World-frame velocity [m/s, m/s, rad/s].
    heading_rad : float
        Robot heading theta (robot x axis measured from world x, counter-clockwise) [rad].
    """
    v_world = np.asarray(v_world, dtype=float)
    if v_world.shape != (3,):
        raise ValueError(f"v_world: expected shape (3,), got {v_world.shape}")
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    # R(theta) = [[c, -s], [s, c]];  R^T v = [c vx + s vy, -s vx + c vy]
    return np.array([c * v_world[0] + s * v_world[1], -s * v_world[0] + c * v_world[1], v_world[2]])


def robot_to_world(v_robot: np.ndarray, heading_rad: float) -> np.ndarray:
    """The inverse of :func:`world_to_robot`: ``R(theta) v``."""
    return world_to_robot(np.asarray(v_robot, dtype=float), -heading_rad)


def _scale_to_norm(v: np.ndarray, limit: float) -> tuple[np.ndarray, bool]:
    """Scale the translational part v[0:2] of (3,) v to norm <= limit; v[2] is left alone."""
    n = float(np.hypot(v[0], v[1]))
    if n <= limit:
        return v, False
    out = v.copy()
    out[0:2] *= limit / n
    return out, True


class Driver:
    """The driving logic, stepped at a fixed rate (see the module docstring).

    Parameters
    ----------
    limits : DriveLimits
    rate_hz : float
        Step rate; the acceleration limit is applied per nominal period 1/rate_hz.
    deadman_s : float
        A command older than this stops the robot.
    heading_max_age_s : float
        A heading older than this stops the robot (it cannot convert frames safely).
    """

    def __init__(
        self, limits: DriveLimits, rate_hz: float, deadman_s: float, heading_max_age_s: float = 1.0
    ) -> None:
        if not rate_hz > 0.0 or not deadman_s > 0.0 or not heading_max_age_s > 0.0:
            raise ValueError("rate_hz, deadman_s and heading_max_age_s must be > 0")
        self.limits = limits
        self.period_s = 1.0 / rate_hz
        self.deadman_s = float(deadman_s)
        self.heading_max_age_s = float(heading_max_age_s)
        # per-period increments of the acceleration limits (constant)
        self._dv_max = limits.a_max_m_s2 * self.period_s
        self._domega_max = limits.alpha_max_rad_s2 * self.period_s
        self._cmd: np.ndarray | None = None
        self._cmd_s = -math.inf
        self._cmd_k: int | None = None  # the held command's step
        self._heading: float | None = None
        self._heading_s = -math.inf
        self._prev = np.zeros(3)  # last output, world frame
        self.bumper_pressed = False
        self.latched = False
        self.operator_stop = False
        self.stopped_for_shutdown = False

    # -- inputs ---------------------------------------------------------------------------------
    def command(self, v_world: np.ndarray, received_s: float, k: int | None = None) -> bool:
        """The newest world-frame command ``[vx, vy, omega]`` (3,), when it was received [s] and
        the step k it belongs to.

        A command of an older step than the one held is refused (returns False): over a
        best-effort link a late datagram can arrive after its successor, and must not replace
        it. Once the held command is older than the deadman, any step is taken again (the
        fleet restarted its step count).
        """
        v = np.asarray(v_world, dtype=float)
        if v.shape != (3,):
            raise ValueError(f"v_world: expected shape (3,), got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("v_world: must be finite")
        fresh = float(received_s) - self._cmd_s <= self.deadman_s
        if k is not None and self._cmd_k is not None and k < self._cmd_k and fresh:
            return False
        self._cmd = v.copy()
        self._cmd_s = float(received_s)
        self._cmd_k = k
        return True

    def set_heading(self, heading_rad: float, received_s: float) -> None:
        if not math.isfinite(heading_rad):
            raise ValueError("heading_rad: must be finite")
        self._heading = float(heading_rad)
        self._heading_s = float(received_s)

    def set_bumper(self, pressed: bool) -> None:
        """The bumper's state; contact latches a stop."""
        self.bumper_pressed = bool(pressed)
        if pressed:
            self.latched = True

    def release(self) -> bool:
        """Clear the bumper latch; refused (False) while the bumper still reports contact."""
        if self.bumper_pressed:
            return False
        self.latched = False
        return True

    def set_operator_stop(self, stopped: bool) -> None:
        """The operator's latched stop: while set, every step returns zero whatever comes in."""
        self.operator_stop = bool(stopped)

    def shutdown(self) -> None:
        """From now on every step returns zero."""
        self.stopped_for_shutdown = True

    @property
    def heading_rad(self) -> float | None:
        return self._heading

    # -- the step -------------------------------------------------------------------------------
    def stop_reason(self, now_s: float) -> Stop:
        if self.stopped_for_shutdown:
            return Stop.SHUTDOWN
        if self.operator_stop:
            return Stop.OPERATOR
        if self.latched:
            return Stop.BUMPER
        if self._cmd is None:
            return Stop.NO_COMMAND
        if now_s - self._cmd_s > self.deadman_s:
            return Stop.DEADMAN
        if self._heading is None:
            return Stop.NO_HEADING
        if now_s - self._heading_s > self.heading_max_age_s:
            return Stop.STALE_HEADING
        return Stop.NONE

    def step(self, now_s: float) -> DriveOutput:
        """The velocity to send for the period starting at ``now_s``."""
        reason = self.stop_reason(now_s)
        if reason is not Stop.NONE:
            self._prev = np.zeros(3)
            return DriveOutput(np.zeros(3), np.zeros(3), reason, False)
        assert self._cmd is not None and self._heading is not None
        lim = self.limits
        # 2. velocity limits: |v| <= v_max, |omega| <= omega_max
        target, limited = _scale_to_norm(self._cmd.copy(), lim.v_max_m_s)
        if abs(target[2]) > lim.omega_max_rad_s:
            target[2] = math.copysign(lim.omega_max_rad_s, target[2])
            limited = True
        # 3. acceleration limits: |v_k - v_{k-1}| <= a_max T, |omega_k - omega_{k-1}| <= alpha_max T
        delta = target - self._prev
        delta, hit = _scale_to_norm(delta, self._dv_max)
        limited |= hit
        if abs(delta[2]) > self._domega_max:
            delta[2] = math.copysign(self._domega_max, delta[2])
            limited = True
        v_world = self._prev + delta
        self._prev = v_world
        # 4. v_robot = R(theta)^T v_world
        return DriveOutput(world_to_robot(v_world, self._heading), v_world.copy(), Stop.NONE, limited)


class HeadingEstimator:
    """World heading from odometry, aligned to the localization's yaw when one is available.

    ``theta_world = rot_odom + offset``; each world yaw measurement sets
    ``offset = yaw_world - rot_odom`` (the odometry's arbitrary start and its drift cancel).
    Without any world yaw the odometry frame is taken as the world frame (offset 0), which is
    how the simulator's REST emulation reports it.
    """

    def __init__(self) -> None:
        self.offset_rad = 0.0
        self.rot_odom_rad: float | None = None

    def on_odometry(self, rot_rad: float) -> float:
        """Record an odometry heading; return the world heading [rad]."""
        self.rot_odom_rad = float(rot_rad)
        return _wrap(self.rot_odom_rad + self.offset_rad)

    def on_world_yaw(self, yaw_rad: float) -> None:
        """Align to a world-frame yaw measured (close to) now."""
        if self.rot_odom_rad is not None:
            self.offset_rad = _wrap(float(yaw_rad) - self.rot_odom_rad)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi
