"""The deploy/zenoh configurations do what their comments say, checked against a real
``palanquin router`` process on 127.0.0.1 running the secure configuration with certificates the
test makes: mutual TLS and user/password authentication keep unknown clients out; the
access-control policy binds every service to its machine's certificate common name AND its user
name, so only robot r1's agent (r1's certificate, user r1-agent) publishes r1's commands, one
robot's certificate cannot act as another robot, only localization publishes pose frames, and
only the operator publishes the mission, the run state and releases; only the router answers
for the operator's latched state.

Each test loads the real deploy file and replaces only what must differ on a test machine:
endpoints (loopback, a free port), file paths (the dictionary and certificates)."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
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
MACHINES = ("router", "r1", "r2", "r3", "r4", "r5", "cam", "operator")  # one certificate each


def machine_of(user: str) -> str:
    """The machine whose certificate a service presents (docs/deploy.md, section 9)."""
    return {"localization": "cam", "operator": "operator"}.get(user, user.split("-")[0])


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


@pytest.fixture(scope="module")
def lab_ca(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A throw-away lab CA and one certificate per machine (the router's for 127.0.0.1)."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed; cannot make test certificates")
    d = tmp_path_factory.mktemp("tls")
    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")  # fast to make
    _openssl("req", "-x509", *ec, "-days", "2", "-subj", "/CN=palanquin lab CA", "-keyout", "ca.key",
             "-out", "ca.pem", cwd=d)
    for name in MACHINES:
        san = "IP:127.0.0.1,DNS:localhost" if name == "router" else f"DNS:{name}"
        _openssl("req", *ec, "-subj", f"/CN={name}", "-keyout", f"{name}.key", "-out", f"{name}.csr", cwd=d)
        (d / f"{name}.ext").write_text(f"subjectAltName={san}\n")
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
                 "-days", "2", "-extfile", f"{name}.ext", "-out", f"{name}.pem", cwd=d)
    return d


def router_file(tmp: Path, port: int, ca: Path) -> Path:
    """The deploy file with the test's endpoint, certificates and dictionary; nothing else changed."""
    text = (ZENOH_DIR / "router-secure.json5").read_text()
    for old, new in (("tls/0.0.0.0:7447", f"tls/127.0.0.1:{port}"), ("/etc/palanquin/tls/", f"{ca}/"),
                     ("/etc/palanquin/zenoh/users.txt", str(USERS))):
        assert old in text, f"router-secure.json5 no longer contains {old!r}"
        text = text.replace(old, new)
    path = tmp / "router-secure.json5"
    path.write_text(text)
    return path


def client_config(port: int, user: str | None, password: str | None, ca: Path, cert: str | None,
                  scheme: str = "tls") -> zenoh.Config:
    cfg = zenoh.Config.from_file(str(ZENOH_DIR / "robot-client-secure.json5"))
    cfg.insert_json5("connect/endpoints", json.dumps([f"{scheme}/127.0.0.1:{port}"]))
    # Tests must fail fast instead of retrying forever as a robot would.
    cfg.insert_json5("connect/timeout_ms", "0")
    cfg.insert_json5("connect/exit_on_failure", "true")
    cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca / "ca.pem")))
    if cert is None:
        cfg.insert_json5("transport/link/tls/enable_mtls", "false")
        cfg.insert_json5("transport/link/tls/connect_certificate", "null")
        cfg.insert_json5("transport/link/tls/connect_private_key", "null")
    else:
        cfg.insert_json5("transport/link/tls/connect_certificate", json.dumps(str(ca / f"{cert}.pem")))
        cfg.insert_json5("transport/link/tls/connect_private_key", json.dumps(str(ca / f"{cert}.key")))
    if user is None:
        cfg.insert_json5("transport/auth/usrpwd", "{}")
    else:
        cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return cfg


class SecureRouter:
    """A real ``palanquin router --config router-secure.json5`` process (the deploy file)."""

    def __init__(self, tmp: Path, ca: Path) -> None:
        self.port, self.ca = free_port(), ca
        self.log = (tmp / "router.log").open("w")
        config = router_file(tmp, self.port, ca)
        argv = [sys.executable, "-m", "palanquin.cli", "router", "--config", str(config)]
        self.proc = subprocess.Popen(argv, stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 30
        while not _accepts(self.port):
            assert self.proc.poll() is None, f"palanquin router exited: {(tmp / 'router.log').read_text()}"
            assert time.monotonic() < deadline, "palanquin router never listened"
            threading.Event().wait(0.05)

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=10)
        self.log.close()


def _accepts(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


@pytest.fixture(scope="module")
def router(lab_ca: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[SecureRouter]:
    r = SecureRouter(tmp_path_factory.mktemp("router"), lab_ca)
    yield r
    r.close()


def login(router: SecureRouter, user: str, cert: str | None = None) -> zenoh.Session:
    """A session of service ``user`` presenting ``cert`` (default: its own machine's)."""
    return zenoh.open(client_config(router.port, user, PASSWORDS[user], router.ca, cert or machine_of(user)))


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
    router: SecureRouter, user: str | None, password: str | None
) -> None:
    with pytest.raises(zenoh.ZError):
        zenoh.open(client_config(router.port, user, password, router.ca, "r1"))


def test_client_with_right_credentials_connects(router: SecureRouter) -> None:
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
def test_only_r1s_agent_can_publish_r1s_commands(router: SecureRouter, impostor: str) -> None:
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


def test_only_localization_can_publish_pose_frames(router: SecureRouter) -> None:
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


@pytest.mark.parametrize("what", ["reference", "path", "map"])
def test_only_the_navigators_agent_publishes_the_reference_path_and_map(router: SecureRouter,
                                                                        what: str) -> None:
    from contract.config.fleet import load_fleet
    from contract.config.loader import builtin_dir

    # the file's "navigator" policy names r4-agent: the hardware experiment's navigation.mapper
    assert load_fleet(builtin_dir("fleets") / "four_hardware.yaml").navigation.mapper == "r4"
    key = f"palanquin/{FLEET}/{what}"
    with login(router, "operator") as watcher, login(router, "r1-agent") as other, \
            login(router, "r4-agent") as navigator:
        seen = Recorder(watcher)
        put_until_seen(navigator, seen, key, "warm-up")

        other.put(key, "forged")
        put_until_seen(other, seen, f"palanquin/{FLEET}/robot/r1/cmd", "marker")
        assert (key, "forged") not in seen.samples

        navigator.put(key, "genuine")
        seen.wait_for(key, "genuine")


def test_only_a_robots_driver_can_publish_its_laser_scan(router: SecureRouter) -> None:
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
def test_only_the_operator_can_release_a_bumper_latch(router: SecureRouter, impostor: str) -> None:
    r3_release = keys.release(FLEET, "r3")
    with login(router, "r1-agent") as watcher, login(router, impostor) as other, \
            login(router, "operator") as operator:
        seen = Recorder(watcher)
        put_until_seen(operator, seen, r3_release, "release-0")
        put_until_seen(operator, seen, keys.release(FLEET, "r5"), "release-r5")  # any robot's

        other.put(r3_release, "forged-release")
        put_until_seen(other, seen, RELEASE_IMPOSTORS[impostor], "marker")
        assert (r3_release, "forged-release") not in seen.samples


def test_the_operator_still_cannot_publish_anything_but_releases(router: SecureRouter) -> None:
    with login(router, "r1-agent") as watcher, login(router, "operator") as operator:
        seen = Recorder(watcher)
        put_until_seen(operator, seen, keys.release(FLEET, "r1"), "release")
        for key in (keys.bumper(FLEET, "r1"), keys.laser(FLEET, "r1"), keys.plan(FLEET, "r1")):
            operator.put(key, "forged")
        put_until_seen(operator, seen, keys.release(FLEET, "r1"), "marker")
        assert not [s for s in seen.samples if s[1] == "forged"]


def test_tls_router_accepts_a_certified_client_and_refuses_plain_tcp_and_uncertified_ones(
    router: SecureRouter,
) -> None:
    with login(router, "r1-agent") as session:
        assert list(session.info.routers_zid())
    with pytest.raises(zenoh.ZError):  # no TLS at all
        zenoh.open(client_config(router.port, "r1-agent", PASSWORDS["r1-agent"], router.ca, "r1", "tcp"))
    with pytest.raises(zenoh.ZError):  # mutual TLS: a client certificate is required
        zenoh.open(client_config(router.port, "r1-agent", PASSWORDS["r1-agent"], router.ca, None))


# -- bound identities: certificate common name AND user name (issue 19) ----------------------------
@pytest.mark.parametrize(("cert", "user"), [("r1", "r2-agent"), ("r2", "r1-agent"), ("cam", "r2-agent")])
def test_a_robots_certificate_cannot_act_as_another_robot(router: SecureRouter, cert: str, user: str) -> None:
    r2_cmd = keys.cmd(FLEET, "r2")
    marker = f"palanquin/{FLEET}/probe/{cert}/ping"  # allowed to every authenticated service
    with login(router, "operator") as watcher, login(router, user, cert=cert) as forger, \
            login(router, "r2-agent") as agent:
        seen = Recorder(watcher)
        put_until_seen(agent, seen, r2_cmd, "warm-up")
        forger.put(r2_cmd, "forged")
        forger.put(keys.cmd(FLEET, "r1"), "forged")
        put_until_seen(forger, seen, marker, "marker")
        assert not [x for x in seen.samples if x[1] == "forged"]
        agent.put(r2_cmd, "genuine")
        seen.wait_for(r2_cmd, "genuine")


OPERATOR_KEYS = (keys.mission(FLEET), keys.mode(FLEET))


@pytest.mark.parametrize(("user", "cert"), [("r1-agent", None), ("r1-driver", None), ("localization", None),
                                            ("operator", "r1")],
                         ids=["agent", "driver", "localization", "operator-password-on-a-robot"])
def test_only_the_operator_publishes_the_mission_and_the_run_state(
    router: SecureRouter, user: str, cert: str | None
) -> None:
    with login(router, "r1-agent") as watcher, login(router, user, cert=cert) as other, \
            login(router, "operator") as operator:
        seen = Recorder(watcher)
        for key in OPERATOR_KEYS:
            put_until_seen(operator, seen, key, f"genuine-{user}")
            other.put(key, "forged")
        put_until_seen(other, seen, f"palanquin/{FLEET}/probe/{user}/ping", "marker")
        assert not [x for x in seen.samples if x[1] == "forged"]


def test_only_the_router_answers_for_the_operators_latched_state(router: SecureRouter) -> None:
    """The router holds what the operator published; a robot that answers too is not heard."""
    mode = keys.mode(FLEET)
    with login(router, "operator") as operator, login(router, "r3-agent") as rogue, \
            login(router, "r1-agent") as watcher:
        seen = Recorder(watcher)
        forged = rogue.declare_queryable(mode, lambda q: q.reply(mode, "forged-answer"))
        put_until_seen(operator, seen, mode, "held-by-the-router")
        with login(router, "r2-agent") as restarted:  # a service that (re)starts asks
            answers = [r.ok.payload.to_string() for r in restarted.get(mode, timeout=2.0,
                       consolidation=zenoh.ConsolidationMode.NONE) if r.ok is not None]
        forged.undeclare()
    assert answers == ["held-by-the-router"]


def test_the_operator_command_works_through_the_secure_router(router: SecureRouter, tmp_path: Path) -> None:
    """`palanquin operator stop` with the operator's certificate and user: held by the router."""
    from palanquin.cli import main as cli

    conf = client_config(router.port, "operator", PASSWORDS["operator"], router.ca, "operator")
    path = tmp_path / "operator.json5"
    path.write_text(str(conf))
    fleet = Path(__file__).resolve().parents[2] / "deploy" / "fleet.example.yaml"
    assert cli(["operator", "--config", str(fleet), "--zenoh-config", str(path), "stop"]) == 0
    assert cli(["operator", "--config", str(fleet), "--zenoh-config", str(path), "release"]) == 0
    robot = tmp_path / "robot.json5"
    robot.write_text(str(client_config(router.port, "r1-agent", PASSWORDS["r1-agent"], router.ca, "r1")))
    assert cli(["operator", "--config", str(fleet), "--zenoh-config", str(robot), "--timeout-s", "1",
                "stop"]) == 1  # a robot's stop is dropped by the router: nobody holds it


@pytest.mark.parametrize("name", sorted(p.name for p in ZENOH_DIR.glob("*.json5")))
def test_every_deploy_zenoh_file_is_a_valid_zenoh_configuration_with_multicast_off_and_short_lease(
    name: str,
) -> None:
    cfg = zenoh.Config.from_file(str(ZENOH_DIR / name))
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("transport/link/tx/lease")) < 10_000
