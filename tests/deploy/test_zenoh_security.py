"""The deploy/zenoh configurations do what their comments say, checked with an in-process router on
127.0.0.1: user/password authentication keeps unknown clients out, the access-control policy lets
only robot r1's agent publish r1's commands and only localization publish pose frames, and the
TLS router accepts only clients with a certificate of the lab CA.

Each test loads the real deploy file and replaces only what must differ on a test machine:
endpoints (loopback, a free port), file paths (the dictionary and certificates)."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from contract import keys

ZENOH_DIR = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"
USERS = ZENOH_DIR / "users.example.txt"
PASSWORDS = dict(line.split(":", 1) for line in USERS.read_text().split())
FLEET = "lab"



def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]

def router_config(port: int, scheme: str = "tcp") -> zenoh.Config:
    cfg = zenoh.Config.from_file(str(ZENOH_DIR / "router-secure.json5"))
    cfg.insert_json5("listen/endpoints", json.dumps([f"{scheme}/127.0.0.1:{port}"]))
    cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(USERS)))
    return cfg


def client_config(port: int, user: str | None, password: str | None, scheme: str = "tcp") -> zenoh.Config:
    cfg = zenoh.Config.from_file(str(ZENOH_DIR / "robot-client-secure.json5"))
    cfg.insert_json5("connect/endpoints", json.dumps([f"{scheme}/127.0.0.1:{port}"]))
    # Tests must fail fast instead of retrying forever as a robot would.
    cfg.insert_json5("connect/timeout_ms", "0")
    cfg.insert_json5("connect/exit_on_failure", "true")
    if user is None:
        cfg.insert_json5("transport/auth/usrpwd", "{}")
    else:
        cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return cfg


def login(port: int, user: str) -> zenoh.Session:
    return zenoh.open(client_config(port, user, PASSWORDS[user]))


@pytest.fixture
def router() -> Iterator[int]:
    port = free_port()
    with zenoh.open(router_config(port)):
        yield port


class Recorder:
    """Collects (key, payload) of every sample under palanquin/lab/** seen by one session."""

    def __init__(self, session: zenoh.Session) -> None:
        self.samples: list[tuple[str, str]] = []
        self._cond = threading.Condition()
        self._sub = session.declare_subscriber(f"palanquin/{FLEET}/**", self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._cond:
            self.samples.append((str(sample.key_expr), sample.payload.to_string()))
            self._cond.notify_all()

    def wait_for(self, key: str, payload: str, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while (key, payload) not in self.samples:
                left = deadline - time.monotonic()
                assert left > 0, f"{key} = {payload!r} never arrived; got {self.samples}"
                self._cond.wait(left)


def put_until_seen(session: zenoh.Session, recorder: Recorder, key: str, payload: str) -> None:
    """Publish until the recorder sees it: the subscription's declaration needs a moment to reach
    the router, and a put routed before that is not delivered to anyone."""
    deadline = time.monotonic() + 10
    while True:
        session.put(key, payload)
        try:
            recorder.wait_for(key, payload, timeout_s=0.05)
            return
        except AssertionError:
            assert time.monotonic() < deadline, f"{key} = {payload!r} never arrived"


@pytest.mark.parametrize(
    ("user", "password"),
    [("r1-agent", "wrong-password"), ("intruder", "change-me-r1-agent"), (None, None)],
    ids=["wrong-password", "unknown-user", "no-credentials"],
)
def test_client_with_wrong_credentials_cannot_connect(
    router: int, user: str | None, password: str | None
) -> None:
    with pytest.raises(zenoh.ZError):
        zenoh.open(client_config(router, user, password))


def test_client_with_right_credentials_connects(router: int) -> None:
    with login(router, "r1-agent") as session:
        assert list(session.info.routers_zid()), "connected but sees no router"


# Each impostor's marker is a key it IS allowed to publish, sent on the same session after the
# forged command: Zenoh keeps one session's messages in order, so once the marker has arrived the
# forged command would have arrived too, had the router let it through.
IMPOSTORS = {
    "r2-agent": f"palanquin/{FLEET}/robot/r2/cmd",
    "r1-driver": f"palanquin/{FLEET}/robot/r1/odom",
    "localization": f"palanquin/{FLEET}/pose",
    "operator": f"palanquin/{FLEET}/probe/operator/ping",
}


@pytest.mark.parametrize("impostor", sorted(IMPOSTORS))
def test_only_r1s_agent_can_publish_r1s_commands(router: int, impostor: str) -> None:
    r1_cmd = f"palanquin/{FLEET}/robot/r1/cmd"
    with login(router, "operator") as watcher, login(router, impostor) as other, \
            login(router, "r1-agent") as agent:
        seen = Recorder(watcher)
        put_until_seen(agent, seen, r1_cmd, "warm-up")  # the watcher's subscription is in place

        other.put(r1_cmd, "forged")
        put_until_seen(other, seen, IMPOSTORS[impostor], "marker")
        assert (r1_cmd, "forged") not in seen.samples

        agent.put(r1_cmd, "genuine")
        seen.wait_for(r1_cmd, "genuine")


def test_only_localization_can_publish_pose_frames(router: int) -> None:
    pose = f"palanquin/{FLEET}/pose"
    with login(router, "operator") as watcher, login(router, "r1-agent") as agent, \
            login(router, "localization") as localization:
        seen = Recorder(watcher)
        put_until_seen(localization, seen, pose, "frame-0")

        agent.put(pose, "forged-frame")
        put_until_seen(agent, seen, f"palanquin/{FLEET}/robot/r1/cmd", "marker")
        assert (pose, "forged-frame") not in seen.samples

        localization.put(pose, "frame-1")
        seen.wait_for(pose, "frame-1")


def test_only_a_robots_driver_can_publish_its_laser_scan(router: int) -> None:
    r1_laser = keys.laser(FLEET, "r1")
    with login(router, "operator") as watcher, login(router, "r2-driver") as other, \
            login(router, "r1-driver") as driver:
        seen = Recorder(watcher)
        put_until_seen(driver, seen, r1_laser, "scan-0")

        other.put(r1_laser, "forged-scan")
        put_until_seen(other, seen, keys.laser(FLEET, "r2"), "marker")  # r2's driver: its own laser
        assert (r1_laser, "forged-scan") not in seen.samples

        driver.put(r1_laser, "scan-1")
        seen.wait_for(r1_laser, "scan-1")


# Who else tries to release a latch, and a key each of them may publish (the in-order marker).
RELEASE_IMPOSTORS = {
    "r3-agent": keys.cmd(FLEET, "r3"),
    "r3-driver": keys.bumper(FLEET, "r3"),
    "localization": keys.pose(FLEET),
}


@pytest.mark.parametrize("impostor", sorted(RELEASE_IMPOSTORS))
def test_only_the_operator_can_release_a_bumper_latch(router: int, impostor: str) -> None:
    r3_release = keys.release(FLEET, "r3")
    with login(router, "r1-agent") as watcher, login(router, impostor) as other, \
            login(router, "operator") as operator:
        seen = Recorder(watcher)
        put_until_seen(operator, seen, r3_release, "release-0")
        put_until_seen(operator, seen, keys.release(FLEET, "r5"), "release-r5")  # any robot's

        other.put(r3_release, "forged-release")
        put_until_seen(other, seen, RELEASE_IMPOSTORS[impostor], "marker")
        assert (r3_release, "forged-release") not in seen.samples


def test_the_operator_still_cannot_publish_anything_but_releases(router: int) -> None:
    with login(router, "r1-agent") as watcher, login(router, "operator") as operator:
        seen = Recorder(watcher)
        put_until_seen(operator, seen, keys.release(FLEET, "r1"), "release")
        for key in (keys.bumper(FLEET, "r1"), keys.laser(FLEET, "r1"), keys.plan(FLEET, "r1")):
            operator.put(key, "forged")
        put_until_seen(operator, seen, keys.release(FLEET, "r1"), "marker")
        assert not [s for s in seen.samples if s[1] == "forged"]


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


@pytest.fixture(scope="module")
def lab_ca(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A throw-away lab CA, a router certificate for 127.0.0.1 and a client certificate for r1."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed; cannot make test certificates")
    d = tmp_path_factory.mktemp("tls")
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", "/CN=palanquin lab CA",
             "-keyout", "ca.key", "-out", "ca.pem", cwd=d)
    for name, san in (("router", "IP:127.0.0.1,DNS:localhost"), ("r1", "DNS:r1")):
        _openssl("req", "-newkey", "rsa:2048", "-nodes", "-subj", f"/CN={name}", "-keyout", f"{name}.key",
                 "-out", f"{name}.csr", cwd=d)
        (d / f"{name}.ext").write_text(f"subjectAltName={san}\n")
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
                 "-days", "2", "-extfile", f"{name}.ext", "-out", f"{name}.pem", cwd=d)
    return d


def _with_tls_files(cfg: zenoh.Config, ca: Path, side: str, name: str) -> zenoh.Config:
    cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca / "ca.pem")))
    cfg.insert_json5(f"transport/link/tls/{side}_certificate", json.dumps(str(ca / f"{name}.pem")))
    cfg.insert_json5(f"transport/link/tls/{side}_private_key", json.dumps(str(ca / f"{name}.key")))
    return cfg


def test_tls_router_accepts_a_certified_client_and_refuses_plain_tcp_and_uncertified_ones(
    lab_ca: Path,
) -> None:
    port = free_port()
    with zenoh.open(_with_tls_files(router_config(port, "tls"), lab_ca, "listen", "router")):
        certified = _with_tls_files(client_config(port, "r1-agent", PASSWORDS["r1-agent"], "tls"),
                                    lab_ca, "connect", "r1")
        with zenoh.open(certified) as session:
            assert list(session.info.routers_zid())

        with pytest.raises(zenoh.ZError):  # no TLS at all
            zenoh.open(client_config(port, "r1-agent", PASSWORDS["r1-agent"], "tcp"))

        uncertified = client_config(port, "r1-agent", PASSWORDS["r1-agent"], "tls")
        uncertified.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(lab_ca / "ca.pem")))
        uncertified.insert_json5("transport/link/tls/enable_mtls", "false")
        with pytest.raises(zenoh.ZError):  # mutual TLS: a client certificate is required
            zenoh.open(uncertified)


@pytest.mark.parametrize("name", sorted(p.name for p in ZENOH_DIR.glob("*.json5")))
def test_every_deploy_zenoh_file_is_a_valid_zenoh_configuration_with_multicast_off_and_short_lease(
    name: str,
) -> None:
    cfg = zenoh.Config.from_file(str(ZENOH_DIR / name))
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("transport/link/tx/lease")) < 10_000
