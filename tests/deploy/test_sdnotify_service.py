"""sd_notify as systemd sees it: the router service under a real notify socket, and the Notifier's
rules (abstract sockets, WATCHDOG_PID, rate limit, no-op without a manager)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import uuid

import pytest
import zenoh

from contract.sdnotify import Notifier, socket_address

WATCHDOG_USEC = 400_000  # 0.4 s: pings every 0.1 s, so a few seconds show many of them



def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]

def fields(datagram: bytes) -> dict[str, str]:
    """Parse one sd_notify datagram into its KEY=VALUE fields."""
    out = {}
    for line in datagram.decode().split("\n"):
        key, _, value = line.partition("=")
        out[key] = value
    return out


def next_message(sock: socket.socket, deadline_s: float) -> dict[str, str]:
    """The next datagram, waiting at most until the monotonic deadline."""
    sock.settimeout(max(deadline_s - time.monotonic(), 0.001))
    return fields(sock.recv(4096))


def expect_pings_then_stopping(sock: socket.socket, proc: subprocess.Popen, pings_wanted: int = 5) -> None:
    """After READY: periodic WATCHDOG=1 (and nothing else but STATUS), then STOPPING=1 on SIGTERM."""
    pings, deadline = 0, time.monotonic() + 20
    while pings < pings_wanted:
        msg = next_message(sock, deadline)
        assert "READY" not in msg and "STOPPING" not in msg
        pings += msg.get("WATCHDOG") == "1"
    proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 20
    while "STOPPING" not in (msg := next_message(sock, deadline)):
        assert msg.get("WATCHDOG") == "1" or "STATUS" in msg
    assert msg["STOPPING"] == "1"


def start_router(notify_path: str, port: int) -> subprocess.Popen:
    env = dict(os.environ, NOTIFY_SOCKET=notify_path, WATCHDOG_USEC=str(WATCHDOG_USEC))
    env.pop("WATCHDOG_PID", None)
    return subprocess.Popen(
        [sys.executable, "-m", "palanquin.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )


def stop(proc: subprocess.Popen, grace_s: float = 10.0) -> int:
    """Wait for the exit a SIGTERM already asked for; signal only if none comes within ``grace_s``.

    A second SIGTERM must not race the first one's shutdown: Python restores the default
    handlers while it finalizes, so a signal then ends the process with -15 instead of 0."""
    try:
        return proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise


def test_router_service_is_ready_with_its_session_pings_periodically_and_says_stopping_on_sigterm(
    notify_socket: tuple[socket.socket, str],
) -> None:
    sock, path = notify_socket
    port = free_port()
    proc = start_router(path, port)
    try:
        first = next_message(sock, time.monotonic() + 30)
        assert first.get("READY") == "1"
        assert f"tcp/127.0.0.1:{port}" in first.get("STATUS", "")

        # READY means the router routes: a client session can connect to it now.
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"client"')
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
        with zenoh.open(cfg) as client:
            assert list(client.info.routers_zid()), "client sees no router"

        expect_pings_then_stopping(sock, proc)
    finally:
        code = stop(proc)
    assert code == 0, proc.stderr.read().decode() if proc.stderr else code


def test_stalled_router_loop_stops_watchdog_pings(notify_socket: tuple[socket.socket, str]) -> None:
    sock, path = notify_socket
    proc = start_router(path, free_port())
    try:
        assert next_message(sock, time.monotonic() + 30).get("READY") == "1"
        deadline = time.monotonic() + 20
        while next_message(sock, deadline).get("WATCHDOG") != "1":
            pass

        proc.send_signal(signal.SIGUSR1)  # the drill: the loop hangs, the process lives on
        deadline = time.monotonic() + 20
        while "drill" not in (msg := next_message(sock, deadline)).get("STATUS", ""):
            pass
        # Ten ping intervals (2.5 watchdog periods): a live loop would have pinged ~10 times.
        quiet_until = time.monotonic() + 10 * WATCHDOG_USEC / 4e6
        with pytest.raises(TimeoutError):
            while True:
                msg = next_message(sock, quiet_until)
                assert "WATCHDOG" not in msg, "a stalled loop still pinged the watchdog"
        assert proc.poll() is None, "the process should be alive (only its loop is stuck)"
    finally:
        code = stop(proc, grace_s=0.0)  # nothing asked it to stop yet
    assert code == 0


def test_notifier_reaches_an_abstract_socket() -> None:
    name = f"palanquin-test-{uuid.uuid4().hex}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(b"\0" + name.encode())
        sock.settimeout(5)
        notifier = Notifier({"NOTIFY_SOCKET": "@" + name, "WATCHDOG_USEC": "1000000"})
        assert notifier.ready("up")
        assert fields(sock.recv(4096)) == {"READY": "1", "STATUS": "up"}
        assert notifier.watchdog(force=True)
        assert fields(sock.recv(4096)) == {"WATCHDOG": "1"}
        assert notifier.stopping()
        assert fields(sock.recv(4096)) == {"STOPPING": "1"}
        notifier.close()


def test_socket_address_maps_at_sign_to_nul_and_keeps_paths() -> None:
    assert socket_address("@abc") == b"\0abc"
    assert socket_address("/run/systemd/notify") == "/run/systemd/notify"
    assert socket_address("vsock:2:1234") is None


@pytest.mark.parametrize(
    ("watchdog_pid", "armed"), [(None, True), ("4242", True), ("4243", False)]
)
def test_watchdog_is_armed_only_when_watchdog_pid_is_unset_or_ours(
    notify_socket: tuple[socket.socket, str], watchdog_pid: str | None, armed: bool
) -> None:
    sock, path = notify_socket
    env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"}
    if watchdog_pid is not None:
        env["WATCHDOG_PID"] = watchdog_pid
    notifier = Notifier(env, pid=4242)
    assert notifier.watchdog_enabled is armed
    assert notifier.watchdog(force=True) is armed
    notifier.status("marker")  # a datagram that always arrives, after any ping
    sock.settimeout(5)
    received = [fields(sock.recv(4096))]
    if armed:
        received.append(fields(sock.recv(4096)))
    assert received == ([{"WATCHDOG": "1"}] if armed else []) + [{"STATUS": "marker"}]
    assert notifier.watchdog_period_s == (2.0 if armed else None)


def test_watchdog_sends_at_most_once_per_quarter_period(notify_socket: tuple[socket.socket, str]) -> None:
    sock, path = notify_socket
    now = [0.0]
    notifier = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000"}, clock=lambda: now[0])
    sent = []
    for step in range(41):  # a 100 Hz loop for 0.4 s: calls at 0.00, 0.01, ..., 0.40 s
        now[0] = step * 0.01
        if notifier.watchdog():
            sent.append(round(now[0], 2))
    assert sent == [0.0, 0.25]
    assert notifier.sent == 2


def test_without_notify_socket_every_call_is_a_noop() -> None:
    notifier = Notifier({})
    assert not notifier.enabled and not notifier.watchdog_enabled
    assert notifier.ready("x") is False
    assert notifier.watchdog(force=True) is False
    assert notifier.stopping() is False
    assert notifier.sent == 0 and notifier.failures == 0


def test_status_text_with_newlines_cannot_add_fields(notify_socket: tuple[socket.socket, str]) -> None:
    sock, path = notify_socket
    notifier = Notifier({"NOTIFY_SOCKET": path})
    notifier.status("line one\nREADY=1")
    sock.settimeout(5)
    assert fields(sock.recv(4096)) == {"STATUS": "line one READY=1"}


def test_send_to_a_vanished_socket_is_counted_not_raised(short_dir: str) -> None:
    notifier = Notifier({"NOTIFY_SOCKET": os.path.join(short_dir, "gone")})
    assert notifier.ready() is False
    assert notifier.status("x") is False
    assert notifier.failures == 2


def test_agent_service_is_ready_pings_from_its_loop_and_says_stopping_on_sigterm(
    notify_socket: tuple[socket.socket, str],
) -> None:
    """The agent as its unit runs it: READY once it has its Zenoh session and configuration,
    WATCHDOG from the loop that waits for pose frames, STOPPING on SIGTERM, exit 0."""
    sock, path = notify_socket
    env = dict(os.environ, NOTIFY_SOCKET=path, WATCHDOG_USEC=str(WATCHDOG_USEC))
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "palanquin.cli", "agent", "--scenario", "formation_acquisition",
         "--robot", "r2", "--listen", f"tcp/127.0.0.1:{free_port()}"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    try:
        first = next_message(sock, time.monotonic() + 60)
        assert first.get("READY") == "1" and "robot r2" in first.get("STATUS", "")
        expect_pings_then_stopping(sock, proc)
    finally:
        code = stop(proc)
    assert code == 0, proc.stderr.read().decode() if proc.stderr else code
