"""The REST emulation: the standalone robot's dynamics and sensors, the 200 ms watchdog, stop/restart."""

from __future__ import annotations

import http.client
import json
import math

import numpy as np
import pytest

from contract.config.fleet import load_fleet
from contract.config.loader import builtin_dir
from contract.messages import Command, CommandMode
from robotino_driver.rest import RobotinoRest
from sim.rest import WATCHDOG_S, FirstOrderRobot, OmniGeometry, RestEmulation, SimulatedRobotLink
from sim.simulator import Simulator
from tests.waiting import wait_for


def test_first_order_response_and_straight_line_pose_match_the_analytic_solution():
    tau = 0.2
    robot = FirstOrderRobot((1.0, -1.0, 0.0), tau_s=tau, start_s=0.0, max_step_s=1e-4)
    robot.set_velocity(np.array([0.3, 0.0, 0.0]), 0.0)
    pose, v = robot.state(0.5)
    # v(t) = c (1 - exp(-t / tau)),  x(t) = x0 + c (t - tau (1 - exp(-t / tau)))
    assert v[0] == pytest.approx(0.3 * (1 - math.exp(-0.5 / tau)), rel=1e-9)
    assert pose[0] == pytest.approx(1.0 + 0.3 * (0.5 - tau * (1 - math.exp(-0.5 / tau))), abs=1e-8)
    assert pose[1] == pytest.approx(-1.0, abs=1e-12)


def test_robot_frame_velocity_moves_the_robot_along_its_heading():
    robot = FirstOrderRobot((0.0, 0.0, math.pi / 2), tau_s=0.05, start_s=0.0)
    robot.set_velocity(np.array([0.2, 0.0, 0.0]), 0.0)  # forward, facing world +y
    np.testing.assert_allclose(robot.world_velocity(2.0), [0.0, 0.2, 0.0], atol=1e-9)


def test_wheel_limit_scales_a_too_fast_command_to_the_fastest_wheel():
    g = OmniGeometry()
    robot = FirstOrderRobot(start_s=0.0, geometry=g)
    robot.set_velocity(np.array([3.0, 0.0, 0.0]), 0.0)
    wheels = g.wheel_matrix() @ robot.command
    assert np.max(np.abs(wheels)) == pytest.approx(g.wheel_speed_max_m_s)
    assert robot.command[1] == 0.0 and robot.command[0] > 0.0  # direction kept


def test_distance_sensors_see_a_circle_at_its_analytic_range():
    # obstacle of radius 0.1 centred 0.6 m ahead: sensor 0 (at the body edge, 0.185 m) reads 0.315 m
    robot = FirstOrderRobot((0.0, 0.0, 0.0), start_s=0.0, obstacles=[[0.6, 0.0, 0.1]])
    d = robot.distances(0.0)
    assert d[0] == pytest.approx(0.6 - 0.1 - 0.185)
    np.testing.assert_array_equal(d[1:], FirstOrderRobot.IR_RANGE_MAX_M)  # nothing else in range
    assert not robot.bumper(0.0)
    turned = FirstOrderRobot((0.0, 0.0, math.radians(-40.0)), start_s=0.0, obstacles=[[0.6, 0.0, 0.1]])
    d = turned.distances(0.0)  # now sensor 1 (40 deg) faces the circle
    assert d[1] == pytest.approx(0.6 - 0.1 - 0.185)
    assert d[0] == FirstOrderRobot.IR_RANGE_MAX_M
    behind = FirstOrderRobot((0.0, 0.0, 0.0), start_s=0.0, obstacles=[[-0.6, 0.0, 0.1]])
    assert behind.distances(0.0)[0] == FirstOrderRobot.IR_RANGE_MAX_M  # a circle behind a beam is not seen


def _get(conn: http.client.HTTPConnection, path: str) -> tuple[int, object]:
    conn.request("GET", path)
    r = conn.getresponse()
    body = r.read()
    return r.status, (json.loads(body) if r.status == 200 else None)


def _post(conn: http.client.HTTPConnection, body: bytes) -> int:
    conn.request("POST", "/data/omnidrive?sid=test", body=body, headers={"Content-Type": "application/json"})
    r = conn.getresponse()
    r.read()
    return r.status


def test_endpoints_serve_the_robotino_json_shapes():
    robot = FirstOrderRobot((1.0, 2.0, 0.5), scanner=True)
    with RestEmulation(robot) as emu:
        conn = http.client.HTTPConnection("127.0.0.1", emu.port, timeout=5)
        status, odo = _get(conn, "/data/odometry")
        assert status == 200 and len(odo) == 7 and odo[:3] == pytest.approx([1.0, 2.0, 0.5])
        assert len(_get(conn, "/data/distancesensorarray")[1]) == 9
        assert _get(conn, "/data/bumper")[1] == {"value": False}
        assert isinstance(_get(conn, "/data/powermanagement")[1]["voltage"], float)
        scan = _get(conn, "/data/scan0")[1]
        assert {"seq", "stamp", "angle_min", "angle_max", "angle_increment", "range_min", "range_max",
                "ranges", "intensities"} <= set(scan)
        span = (scan["angle_max"] - scan["angle_min"]) / scan["angle_increment"]
        assert len(scan["ranges"]) == round(span) + 1
        assert _post(conn, b"[0.1, 0.0, 0.0]") == 200
        assert _post(conn, b"[0.1, 0.0]") == 400
        assert emu.stats.posts == 1 and emu.stats.bad_posts == 1
        assert emu.stats.connections == 1  # keep-alive: every request on one connection
        conn.close()
    without = RestEmulation(FirstOrderRobot())
    with without:
        conn = http.client.HTTPConnection("127.0.0.1", without.port, timeout=5)
        assert _get(conn, "/data/scan0")[0] == 404  # no scanner fitted
        conn.close()


def test_watchdog_stops_the_drive_200_ms_after_the_last_command():
    robot = FirstOrderRobot(tau_s=0.05)
    with RestEmulation(robot) as emu:
        conn = http.client.HTTPConnection("127.0.0.1", emu.port, timeout=5)
        assert _post(conn, b"[0.2, 0.0, 0.0]") == 200
        t_post = emu.stats.commands[-1][0]
        wait_for(lambda: emu.stats.watchdog_trips == 1, what="the watchdog")
        assert emu.stats.watchdog_stops == 1
        # the stop takes effect at exactly last POST + 200 ms, whenever the thread noticed
        assert emu.stats.watchdog_times[0] == pytest.approx(t_post + WATCHDOG_S, abs=1e-9)
        np.testing.assert_array_equal(robot.command, np.zeros(3))
        conn.close()


def test_a_killed_api_refuses_connections_and_comes_back_on_the_same_port():
    robot = FirstOrderRobot()
    emu = RestEmulation(robot)
    port = emu.start()
    try:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
        assert _get(conn, "/data/bumper")[0] == 200
        emu.stop()
        with pytest.raises((ConnectionError, http.client.HTTPException, OSError)):
            _get(conn, "/data/bumper")  # the open keep-alive connection was cut
        conn.close()
        with pytest.raises(ConnectionRefusedError):
            http.client.HTTPConnection("127.0.0.1", port, timeout=5).connect()
        assert emu.start() == port
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
        assert _get(conn, "/data/bumper")[0] == 200
        conn.close()
    finally:
        emu.close()


def test_simulated_robot_link_carries_rest_commands_into_the_simulator_and_its_state_back():
    fleet = load_fleet(builtin_dir("fleets") / "four_rectangle.yaml")
    sim = Simulator(fleet, fleet.offsets_m)
    link = SimulatedRobotLink(sim.positions[0], yaw_rad=math.pi / 2)  # robot 0 faces world +y
    with RestEmulation(link) as emu:
        client = RobotinoRest(emu.url, timeout_s=5.0)
        for k in range(25):
            assert client.drive(0.2, 0.0, 0.0)  # forward in the robot frame = world +y
            v = [link.command_world() if i == 0 else np.zeros(2) for i in range(fleet.n)]
            commands = [Command(i, k, CommandMode.VELOCITY, np.zeros(2), v[i]) for i in range(fleet.n)]
            sim.advance(commands)
            link.update(sim.positions[0], sim.velocities[0])
        np.testing.assert_allclose(link.command_world(), [0.0, 0.2], atol=1e-12)
        odo = client.odometry()
        np.testing.assert_allclose([odo.x_m, odo.y_m], sim.positions[0], atol=1e-12)
        # the simulator's velocity loop has tracked the command; odometry reports it robot-frame
        assert odo.vx_m_s == pytest.approx(0.2, abs=0.02) and abs(odo.vy_m_s) < 0.02
        assert sim.positions[0][1] > fleet.offsets_m[0][1] + 0.3
        client.close()
