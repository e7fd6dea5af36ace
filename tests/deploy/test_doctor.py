"""`palanquin doctor` against real parts on 127.0.0.1: an in-process Zenoh router, sessions that
hold the services' liveliness tokens, and a local HTTP server standing in for the Robotino REST
API. (Never the robot's real address.)"""

from __future__ import annotations

import io
import json
import socket
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
import zenoh

from palanquin import cli
from palanquin.commands import doctor

EXAMPLE = Path(__file__).resolve().parents[2] / "deploy" / "fleet.example.yaml"
ROBOTS = ("r1", "r2", "r3", "r4", "r5")
ODOMETRY = [1.25, -0.5, 0.125, 0.0, 0.0, 0.0, 42]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zconfig(mode: str, listen: list[str], connect: list[str]) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    return cfg


class Robotino:
    """A local HTTP server answering GET /data/odometry with a chosen status and body."""

    def __init__(self) -> None:
        self.status, self.body = 200, json.dumps(ODOMETRY).encode()
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802 (http.server's naming)
                status, body = (owner.status, owner.body) if self.path == "/data/odometry" else (404, b"")
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args: object) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def robotino() -> Iterator[Robotino]:
    server = Robotino()
    yield server
    server.close()


@pytest.fixture
def router() -> Iterator[int]:
    port = free_port()
    with zenoh.open(zconfig("router", [f"tcp/127.0.0.1:{port}"], [])):
        yield port


def fleet_file(tmp_path: Path, zenoh_port: int, robotino_url: str) -> str:
    """deploy/fleet.example.yaml with the lab addresses replaced by the local test servers."""
    text = EXAMPLE.read_text()
    text = text.replace('connect: ["udp/192.168.10.2:7447?rel=1;mixed_rel=1"]',
                        f'connect: ["tcp/127.0.0.1:{zenoh_port}"]')  # the test router listens on tcp
    text = text.replace('listen: ["udp/0.0.0.0:0?rel=1;mixed_rel=1"]', 'listen: ["tcp/127.0.0.1:0"]')
    text = text.replace("robotino: http://127.0.0.1 ", f"robotino: {robotino_url} ")
    assert str(zenoh_port) in text and robotino_url in text
    path = tmp_path / "fleet.yaml"
    path.write_text(text)
    return str(path)


class Services:
    """Client sessions holding liveliness tokens palanquin/lab/alive/<role>/<id>."""

    def __init__(self, port: int, tokens: list[tuple[str, str]]) -> None:
        self.session = zenoh.open(zconfig("client", [], [f"tcp/127.0.0.1:{port}"]))
        self.keys = {f"palanquin/lab/alive/{role}/{sid}" for role, sid in tokens}
        self.tokens = [self.session.liveliness().declare_token(k) for k in sorted(self.keys)]
        # Wait until the router answers for every token, as the doctor's query will go through it.
        with zenoh.open(zconfig("client", [], [f"tcp/127.0.0.1:{port}"])) as probe:
            deadline = time.monotonic() + 10
            while True:
                replies = probe.liveliness().get("palanquin/lab/alive/**", timeout=1.0)
                seen = {str(r.ok.key_expr) for r in replies if r.ok is not None}
                if self.keys <= seen:
                    break
                assert time.monotonic() < deadline, f"tokens never visible: {self.keys - seen}"

    def close(self) -> None:
        for t in self.tokens:
            t.undeclare()
        self.session.close()


def run_doctor(*args: str, **kwargs: object) -> tuple[int, str]:
    out = io.StringIO()
    code = doctor.main(*args, out=out, timeout_s=1.0, **kwargs)  # type: ignore[arg-type]
    return code, out.getvalue()


def fails(report: str) -> list[str]:
    return [line for line in report.splitlines() if line.startswith("FAIL")]


def test_doctor_passes_when_all_agents_and_this_driver_are_alive_and_the_rest_api_answers(
    tmp_path: Path, router: int, robotino: Robotino
) -> None:
    tokens = [("agent", r) for r in ROBOTS] + [("driver", "r1"), ("localization", "cam0")]
    services = Services(router, tokens)
    try:
        code, report = run_doctor(fleet_file(tmp_path, router, robotino.url), "r1")
    finally:
        services.close()
    assert fails(report) == [], report
    assert code == doctor.EXIT_OK
    assert "All checks passed." in report
    assert "x 1.250 m, y -0.500 m, rot 0.125 rad, seq 42" in report
    assert "agent: r1, r2, r3, r4, r5" in report
    assert "not available until agents answer" in report


def test_doctor_names_each_missing_agent_and_this_robots_missing_driver(
    tmp_path: Path, router: int, robotino: Robotino
) -> None:
    services = Services(router, [("agent", r) for r in ("r1", "r2", "r4")] + [("driver", "r2")])
    try:
        code, report = run_doctor(fleet_file(tmp_path, router, robotino.url), "r1")
    finally:
        services.close()
    assert code == doctor.EXIT_PROBLEMS
    problems = fails(report)
    assert len(problems) == 3, report
    assert "robot r3's agent is not visible" in problems[0] and "palanquin-agent@r3" in problems[0]
    assert "robot r5's agent is not visible" in problems[1]
    assert "this robot's driver is not visible" in problems[2] and "palanquin-driver@r1" in problems[2]
    assert "3 problems found." in report


@pytest.mark.parametrize(
    ("status", "body", "words"),
    [
        (200, b'{"x": 1.0}', "not with odometry"),
        (200, b"[1, 2, 3, 4, 5, 6, NaN]", "not with odometry"),
        (500, b"", "answered HTTP 500"),
    ],
    ids=["not-a-list", "not-finite", "server-error"],
)
def test_doctor_explains_a_rest_api_that_answers_wrongly(
    tmp_path: Path, router: int, robotino: Robotino, status: int, body: bytes, words: str
) -> None:
    robotino.status, robotino.body = status, body
    services = Services(router, [("agent", r) for r in ROBOTS] + [("driver", "r1")])
    try:
        code, report = run_doctor(fleet_file(tmp_path, router, robotino.url), "r1")
    finally:
        services.close()
    assert code == doctor.EXIT_PROBLEMS
    (problem,) = fails(report)
    assert problem.startswith("FAIL  robotino:") and words in problem


def test_doctor_says_when_nothing_listens_at_the_rest_address(tmp_path: Path, router: int) -> None:
    dead = f"http://127.0.0.1:{free_port()}"
    services = Services(router, [("agent", r) for r in ROBOTS] + [("driver", "r1")])
    try:
        code, report = run_doctor(fleet_file(tmp_path, router, dead), "r1")
    finally:
        services.close()
    assert code == doctor.EXIT_PROBLEMS
    (problem,) = fails(report)
    assert "does not answer: connection refused" in problem and dead in problem


def test_doctor_reports_an_unreachable_zenoh_network(tmp_path: Path, robotino: Robotino) -> None:
    code, report = run_doctor(fleet_file(tmp_path, free_port(), robotino.url), "r1")
    assert code == doctor.EXIT_PROBLEMS
    (problem,) = fails(report)
    assert problem.startswith("FAIL  zenoh: cannot open a session") and "running and reachable" in problem
    assert "ok  robotino:" in report  # the other checks still run


def test_doctor_exits_2_naming_the_file_and_key_of_a_configuration_error(tmp_path: Path) -> None:
    path = tmp_path / "fleet.yaml"
    path.write_text(EXAMPLE.read_text().replace("mode: peer", "mode: mesh"))
    code, report = run_doctor(str(path))
    assert code == doctor.EXIT_CONFIG
    assert f"{path}: network.mode: must be one of peer, client, router" in report


def test_doctor_command_line_rejects_an_unknown_robot_with_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(["doctor", "--config", str(EXAMPLE), "--robot", "r9"])
    assert code == doctor.EXIT_CONFIG
    assert "no robot with id 'r9'" in capsys.readouterr().out


def test_doctor_uses_a_zenoh_file_instead_of_the_fleets_network_section(
    tmp_path: Path, router: int, robotino: Robotino
) -> None:
    services = Services(router, [("agent", r) for r in ROBOTS] + [("driver", "r1"), ("localization", "cam0")])
    try:
        code, report = run_doctor(
            str(EXAMPLE), "r1", zenoh_file=str(EXAMPLE.parent / "zenoh" / "robot-client.json5"),
            connect=[f"tcp/127.0.0.1:{router}"], robotino=robotino.url,
        )
    finally:
        services.close()
    assert fails(report) == [], report
    assert code == doctor.EXIT_OK
    assert "connected to 1 router(s)" in report
