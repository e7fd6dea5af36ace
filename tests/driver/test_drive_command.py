"""``palanquin drive`` as a process: drives the emulated robot, zero on SIGINT, exit 2 on bad config."""

from __future__ import annotations

import signal
import subprocess
import sys

import numpy as np

from contract import keys
from contract.config.network import NetworkConfig
from contract.messages import Command, CommandMode
from contract.zenoh_bus import ZenohBus
from sim.rest import FirstOrderRobot, RestEmulation
from tests.driver.conftest import decoder, free_port
from tests.waiting import wait_for

FLEET_FILE = """
fleet: drv
robots:
  - {{id: r1, marker: 1, offset: [-0.5, 0.0]}}
  - {{id: r2, marker: 2, offset: [0.5, 0.0]}}
controller: {{horizon: 5}}
network: {{listen: ["tcp/127.0.0.1:{port}"]}}
driver: {{robotino_urls: {{r2: "{url}"}}}}
"""


def test_drive_command_drives_the_robot_and_sends_zero_on_sigint(tmp_path):
    port = free_port()
    with RestEmulation(FirstOrderRobot()) as emu:
        path = tmp_path / "fleet.yaml"
        path.write_text(FLEET_FILE.format(port=port, url=emu.url))
        proc = subprocess.Popen(
            [sys.executable, "-m", "palanquin.cli", "drive", "--config", str(path), "--robot", "r2"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        )
        try:
            bus = ZenohBus.open(NetworkConfig(connect=(f"tcp/127.0.0.1:{port}",)), decoder())
            with bus:
                cmd = Command(1, 0, CommandMode.VELOCITY, np.zeros(2), np.array([0.0, 0.1]))

                def driving():
                    bus.publish(keys.cmd("drv", "r2"), cmd)
                    rows = emu.commands_since(0.0)
                    return len(rows) and rows[-1, 2] >= 0.1 - 1e-9

                wait_for(driving, timeout_s=30.0, what="the driver process to drive the robot")
                proc.send_signal(signal.SIGINT)
                assert proc.wait(timeout=20) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        np.testing.assert_array_equal(emu.commands_since(0.0)[-1, 1:], np.zeros(3))


def test_drive_command_exits_2_naming_the_key_of_a_bad_driver_section(tmp_path):
    path = tmp_path / "fleet.yaml"
    path.write_text(FLEET_FILE.format(port=free_port(), url="https://robot"))
    out = subprocess.run(
        [sys.executable, "-m", "palanquin.cli", "drive", "--config", str(path), "--robot", "r2"],
        capture_output=True, text=True, timeout=60,
    )
    assert out.returncode == 2
    assert "driver.robotino_urls.r2" in out.stderr and "Traceback" not in out.stderr
