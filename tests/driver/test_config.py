"""The fleet file's ``driver`` section: defaults, per-robot addresses, and errors naming file and key."""

from __future__ import annotations

import math

import pytest

from contract.config.driver import DriverConfig, parse_driver
from contract.config.fleet import load_fleet
from contract.config.loader import ConfigError, Section, builtin_dir
from palanquin.commands.drive import resolve_url

FLEET = """
fleet: t
robots:
  - {id: r1, marker: 1, offset: [-0.5, 0.0]}
  - {id: r2, marker: 2, offset: [0.5, 0.0]}
"""


def parse(data: dict) -> DriverConfig:
    return parse_driver(Section(data, "fleet.yaml", "driver"))


def test_defaults_are_the_firmware_limits_and_a_rate_well_inside_the_watchdog():
    cfg = parse({})
    assert (cfg.rate_hz, cfg.deadman_s) == (20.0, 0.3)
    assert (cfg.v_max_m_s, cfg.omega_max_rad_s, cfg.a_max_m_s2) == (0.8, pytest.approx(math.pi), 0.4)
    assert cfg.alpha_max_rad_s2 == pytest.approx(0.4 / 0.175)
    assert cfg.url_for("r1") == "http://127.0.0.1"


def test_per_robot_urls_override_the_default_and_lose_a_trailing_slash():
    cfg = parse({"robotino": "http://192.168.0.1", "robotino_urls": {"r2": "http://10.0.0.2:8080/"}})
    assert cfg.url_for("r1") == "http://192.168.0.1"
    assert cfg.url_for("r2") == "http://10.0.0.2:8080"


@pytest.mark.parametrize(
    "data, key, message",
    [
        ({"rate_hz": 4.0}, "driver.rate_hz", "200 ms drive watchdog"),
        ({"deadman_s": 0}, "driver.deadman_s", "must be > 0"),
        ({"robotino": "https://robot"}, "driver.robotino", "http://"),
        ({"robotino": "http://robot/data"}, "driver.robotino", "no path"),
        ({"robotino_urls": {"r1": 5}}, "driver.robotino_urls.r1", "must be a URL"),
        ({"poll": {"scan_hz": -1}}, "driver.poll.scan_hz", ">= 0"),
        ({"poll": {"lidar_hz": 1}}, "driver.poll.lidar_hz", "unknown key"),
        ({"v_max": 1.0}, "driver.v_max", "unknown key"),
        ({"backoff_initial_s": 1.0, "backoff_max_s": 0.5}, "driver.backoff_max_s", ">= backoff_initial_s"),
    ],
)
def test_bad_values_raise_config_errors_naming_file_and_key(data, key, message):
    with pytest.raises(ConfigError, match=message) as err:
        parse(data)
    assert err.value.file == "fleet.yaml" and err.value.key == key


def test_urls_of_robots_not_in_the_fleet_and_bad_overrides_are_config_errors(tmp_path):
    path = tmp_path / "fleet.yaml"
    path.write_text(FLEET + "driver:\n  robotino_urls: {r9: http://10.0.0.9}\n")
    fleet = load_fleet(path)
    with pytest.raises(ConfigError, match="no robot with this id") as err:
        resolve_url(fleet, "r1", None)
    assert err.value.key == "driver.robotino_urls.r9"
    path.write_text(FLEET)
    fleet = load_fleet(path)
    assert resolve_url(fleet, "r2", "http://127.0.0.1:8001/") == "http://127.0.0.1:8001"
    with pytest.raises(ConfigError, match="--robotino"):
        resolve_url(fleet, "r2", "ftp://x")
    with pytest.raises(ConfigError, match="no robot with id"):
        resolve_url(fleet, "r7", None)


def test_the_shipped_fleet_files_load_with_their_driver_section():
    for path in sorted(builtin_dir("fleets").glob("*.yaml")):
        assert load_fleet(path).driver.rate_hz > 5.0
