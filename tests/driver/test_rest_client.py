"""The REST client against the emulation over real HTTP: shapes, malformed replies, backoff, restarts."""

from __future__ import annotations

import numpy as np
import pytest

from robotino_driver.rest import NOT_FITTED, RobotinoRest
from sim.rest import FirstOrderRobot, RestEmulation
from tests.driver.conftest import free_port
from tests.waiting import wait_for


class EightSensorRobot(FirstOrderRobot):
    """A robot whose firmware reports 8 distances instead of 9 (a shape the client must refuse)."""

    def distances(self, now_s: float) -> np.ndarray:
        return super().distances(now_s)[:8]


@pytest.fixture
def emulation():
    emu = RestEmulation(FirstOrderRobot((0.5, -0.25, 1.0), scanner=True))
    emu.start()
    yield emu
    emu.close()


def test_readings_come_back_typed_over_one_persistent_connection(emulation):
    c = RobotinoRest(emulation.url, timeout_s=2.0)
    odo = c.odometry()
    assert (odo.x_m, odo.y_m, odo.rot_rad) == pytest.approx((0.5, -0.25, 1.0))
    assert c.distances().shape == (9,)
    assert c.bumper() is False
    assert c.power()["voltage"] == pytest.approx(24.0)
    assert c.scan().ranges_m.shape == (271,)
    assert c.drive(0.1, 0.0, 0.0)
    for _ in range(20):
        assert c.bumper() is False
    assert emulation.stats.connections == 1 and c.stats.reconnects == 0
    assert c.stats.reachable and c.stats.failures == 0 and c.stats.malformed == 0
    c.close()


def test_malformed_json_is_counted_and_skipped(emulation):
    c = RobotinoRest(emulation.url, timeout_s=2.0)
    emulation.inject_malformed("/data/odometry", 3)
    assert [c.odometry() for _ in range(3)] == [None, None, None]
    assert c.stats.malformed == 3
    assert c.odometry() is not None  # the next good reply is used
    assert c.stats.reachable and c.stats.failures == 0  # a bad body is not an unreachable robot
    c.close()


def test_a_reply_of_the_wrong_shape_is_counted_as_malformed():
    with RestEmulation(EightSensorRobot()) as emu:
        c = RobotinoRest(emu.url, timeout_s=2.0)
        assert c.distances() is None
        assert c.stats.malformed == 1
        c.close()


def test_an_endpoint_without_hardware_reports_not_fitted():
    with RestEmulation(FirstOrderRobot(scanner=False)) as emu:
        c = RobotinoRest(emu.url, timeout_s=2.0)
        assert c.scan() is NOT_FITTED
        assert c.stats.malformed == 0
        c.close()


def test_unreachable_robot_backs_off_exponentially_and_never_raises():
    now = [0.0]
    c = RobotinoRest(f"http://127.0.0.1:{free_port()}", timeout_s=1.0, backoff_initial_s=0.1,
                     backoff_max_s=0.4, clock=lambda: now[0])
    attempts, delays = [], []
    for _ in range(6):
        before = c.stats.requests
        assert c.odometry() is None
        attempts.append(c.stats.requests - before)
        # the next attempt is allowed only after the backoff: 0.1, 0.2, 0.4, 0.4, ...
        delay = c.backoff_s()
        delays.append(delay)
        now[0] += delay * 0.5
        assert c.odometry() is None and c.stats.skipped >= 1  # inside the window: no traffic
        now[0] += delay * 0.5 + 1e-9
    assert attempts == [1] * 6
    assert delays == pytest.approx([0.1, 0.2, 0.4, 0.4, 0.4, 0.4])
    assert c.stats.failures == 6 and not c.stats.reachable
    assert c.backoff_s() == pytest.approx(0.4)
    assert "ConnectionRefused" in c.stats.last_error


def test_killed_and_restarted_api_is_reconnected(emulation):
    c = RobotinoRest(emulation.url, timeout_s=1.0, backoff_initial_s=0.01, backoff_max_s=0.05)
    assert c.bumper() is False
    emulation.stop()
    assert c.bumper() is None and not c.stats.reachable
    emulation.start()
    wait_for(lambda: c.bumper() is False, what="the client to reconnect")
    assert c.stats.reachable and c.stats.reconnects >= 1
    c.close()
