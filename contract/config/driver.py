"""The fleet file's ``driver`` section: the Robotino driver's rates, limits and addresses.

Example (every key optional; the values shown are the defaults)::

    driver:
      rate_hz: 20.0            # POST /data/omnidrive rate; 50 ms << the 200 ms drive watchdog
      deadman_s: 0.3           # zero the drive when the newest command is older than this
      v_max_m_s: 0.8           # |v| limit (firmware controld3 default)
      omega_max_deg_s: 180.0   # |omega| limit (firmware default)
      a_max_m_s2: 0.4          # |dv/dt| limit (firmware's shipped configuration)
      alpha_max_deg_s2: 131.0  # |domega/dt|: 0.4 m/s^2 at the wheels, 0.175 m from the centre
      timeout_s: 0.15          # HTTP connect/read timeout
      backoff_initial_s: 0.05  # first reconnect delay after a failure; doubles per failure
      backoff_max_s: 2.0       # longest reconnect delay
      robotino: http://127.0.0.1         # default REST address (driver on the onboard PC)
      robotino_urls: {r1: http://192.168.0.101}   # per-robot addresses, override the default
      sid: palanquin           # optional ?sid=<name> appended to every request
      poll:                    # GET rates [Hz]; 0 disables an endpoint
        odometry_hz: 20.0
        bumper_hz: 20.0
        distances_hz: 10.0
        scan_hz: 10.0
        power_hz: 1.0
        telemetry_hz: 2.0

Robot ids in ``robotino_urls`` are checked against the fleet by :func:`check_driver_robots`
(``parse_driver`` sees only its own section).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from urllib.parse import urlsplit

from contract.config.loader import ConfigError, Section

DEFAULT_URL = "http://127.0.0.1"  # restapid listens on port 80 of the robot's own PC


@dataclass(frozen=True)
class PollConfig:
    """GET rates of the polled endpoints [Hz]; 0 disables one."""

    odometry_hz: float = 20.0  # heading for the frame conversion; as fresh as the drive rate
    bumper_hz: float = 20.0  # a safety input: polled as often as the drive is refreshed
    distances_hz: float = 10.0  # infrared ranges for mapping; the camera runs at 5 Hz
    scan_hz: float = 10.0  # a typical laser scanner's rate; skipped when no scanner is fitted
    power_hz: float = 1.0  # battery voltage changes slowly
    telemetry_hz: float = 2.0  # driver health (reachability, counters) on Zenoh


@dataclass(frozen=True)
class DriverConfig:
    rate_hz: float = 20.0  # REST refresh rate; 50 ms << the Robotino's 200 ms drive watchdog
    deadman_s: float = 0.3  # zero the drive when the newest command is older than this
    v_max_m_s: float = 0.8  # firmware controld3 default vx, vy limit
    omega_max_deg_s: float = 180.0  # firmware default rotation limit
    a_max_m_s2: float = 0.4  # firmware's shipped acceleration limit
    # 0.4 m/s^2 of wheel acceleration at the wheel-centre distance 0.175 m: 2.29 rad/s^2
    alpha_max_deg_s2: float = math.degrees(0.4 / 0.175)
    timeout_s: float = 0.15  # a localhost REST call takes ~1 ms; 150 ms flags a sick robot
    backoff_initial_s: float = 0.05  # first retry soon: a restarted restapid is back in ~1 s
    backoff_max_s: float = 2.0  # retry an unreachable robot at least every 2 s
    robotino: str = DEFAULT_URL
    robotino_urls: dict[str, str] = field(default_factory=dict)
    sid: str | None = None
    poll: PollConfig = field(default_factory=PollConfig)

    @property
    def omega_max_rad_s(self) -> float:
        return math.radians(self.omega_max_deg_s)

    @property
    def alpha_max_rad_s2(self) -> float:
        return math.radians(self.alpha_max_deg_s2)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def url_for(self, robot_id: str) -> str:
        """The REST base URL of one robot: its entry in ``robotino_urls`` or the default."""
        return self.robotino_urls.get(robot_id, self.robotino)


def parse_driver(s: Section) -> DriverConfig:
    d = DriverConfig()
    rate_hz = s.number("rate_hz", d.rate_hz, gt=0.0, le=1000.0)  # an HTTP request per period
    if 1.0 / rate_hz >= 0.2:
        raise s.error("rate_hz", f"must be > 5 Hz so the Robotino's 200 ms drive watchdog never fires, "
                      f"got {rate_hz:g}")
    deadman_s = s.number("deadman_s", d.deadman_s, gt=0.0, le=10.0)  # a robot blind for 10 s is too long
    backoff_initial_s = s.number("backoff_initial_s", d.backoff_initial_s, gt=0.0, le=60.0)
    backoff_max_s = s.number("backoff_max_s", d.backoff_max_s, gt=0.0, le=600.0)
    if backoff_max_s < backoff_initial_s:
        raise s.error("backoff_max_s", f"must be >= backoff_initial_s ({backoff_initial_s:g})")
    robotino = parse_url(s, "robotino", s.raw("robotino", d.robotino))
    urls_section = s.section("robotino_urls", {})
    if len(urls_section.data) > 1000:
        raise s.error("robotino_urls", f"at most 1000 robots, got {len(urls_section.data)}")
    urls = {str(rid): parse_url(urls_section, str(rid), urls_section.raw(rid)) for rid in urls_section.data}
    urls_section.done()
    sid = s.raw("sid", None)
    if sid is not None:
        sid = s.string("sid")
    cfg = DriverConfig(
        rate_hz=rate_hz,
        deadman_s=deadman_s,
        # Upper bounds: an order of magnitude above the Robotino firmware's own limits.
        v_max_m_s=s.number("v_max_m_s", d.v_max_m_s, gt=0.0, le=10.0),
        omega_max_deg_s=s.number("omega_max_deg_s", d.omega_max_deg_s, gt=0.0, le=3600.0),
        a_max_m_s2=s.number("a_max_m_s2", d.a_max_m_s2, gt=0.0, le=100.0),
        alpha_max_deg_s2=s.number("alpha_max_deg_s2", d.alpha_max_deg_s2, gt=0.0, le=36000.0),
        timeout_s=s.number("timeout_s", d.timeout_s, gt=0.0, le=60.0),
        backoff_initial_s=backoff_initial_s,
        backoff_max_s=backoff_max_s,
        robotino=robotino,
        robotino_urls=urls,
        sid=sid,
        poll=_parse_poll(s.section("poll", {})),
    )
    s.done()
    return cfg


def _parse_poll(s: Section) -> PollConfig:
    d = PollConfig()
    top = 1000.0  # [Hz]: one HTTP request per period on the robot's PC
    cfg = PollConfig(
        odometry_hz=s.number("odometry_hz", d.odometry_hz, ge=0.0, le=top),
        bumper_hz=s.number("bumper_hz", d.bumper_hz, ge=0.0, le=top),
        distances_hz=s.number("distances_hz", d.distances_hz, ge=0.0, le=top),
        scan_hz=s.number("scan_hz", d.scan_hz, ge=0.0, le=top),
        power_hz=s.number("power_hz", d.power_hz, ge=0.0, le=top),
        telemetry_hz=s.number("telemetry_hz", d.telemetry_hz, ge=0.0, le=top),
    )
    s.done()
    return cfg


def parse_url(s: Section, name: str, value: object) -> str:
    """Check a Robotino REST base URL ``http://HOST[:PORT]``; return it without a trailing '/'."""
    error = url_problem(value)
    if error:
        raise s.error(name, error)
    assert isinstance(value, str)
    return value.rstrip("/")


def url_problem(value: object) -> str | None:
    """What is wrong with a REST base URL, or None when it is a valid ``http://HOST[:PORT]``."""
    if not isinstance(value, str) or not value:
        return f"must be a URL http://HOST[:PORT], got {value!r}"
    try:
        parts = urlsplit(value)
        port = parts.port
    except ValueError as exc:
        return f"not a valid URL ({exc}): {value!r}"
    if parts.scheme != "http":
        return f"must start with http:// (the Robotino REST API is plain HTTP), got {value!r}"
    if not parts.hostname:
        return f"has no host: {value!r}"
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        return f"must be only http://HOST[:PORT] (no path or query), got {value!r}"
    if port is not None and not 0 < port < 65536:
        return f"port must be 1-65535, got {port}"
    return None


def check_driver_robots(cfg: DriverConfig, robot_ids: tuple[str, ...], file: str) -> None:
    """Raise :class:`ConfigError` when ``robotino_urls`` names a robot the fleet does not have."""
    for rid in cfg.robotino_urls:
        if rid not in robot_ids:
            raise ConfigError(
                file, f"driver.robotino_urls.{rid}", f"no robot with this id (fleet: {', '.join(robot_ids)})"
            )
