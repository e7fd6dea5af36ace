"""sd_notify(3) in a few lines: tell systemd that a service is ready, alive, or stopping.

The protocol (sd_notify(3), systemd.service(5)) is one datagram of newline-separated
``KEY=VALUE`` lines sent to the AF_UNIX datagram socket named by ``$NOTIFY_SOCKET``:

- a path names a socket in the file system; a leading ``@`` names an abstract socket, whose
  address is the name with the ``@`` replaced by a NUL byte;
- ``READY=1`` once the service can do its work (``Type=notify`` units wait for it),
  ``STATUS=text`` for ``systemctl status``, ``STOPPING=1`` when shutting down;
- the watchdog is armed when ``$WATCHDOG_USEC`` is set **and** ``$WATCHDOG_PID`` is unset or equal
  to this process's pid; ``WATCHDOG=1`` must then arrive at least every ``WATCHDOG_USEC``
  microseconds or systemd kills and (with ``Restart=on-failure``) restarts the service.

Without ``$NOTIFY_SOCKET`` (a terminal, a test, a container) every method is a cheap no-op, so
services call the :class:`Notifier` unconditionally. Sending never raises into a service loop:
a failed send is logged once and counted.

Usage in a service loop::

    notifier = Notifier()
    with zenoh.open(cfg) as session:            # configuration loaded, session open
        notifier.ready("robot r1: waiting for pose frames")
        while running:
            step()                              # the control loop itself ...
            notifier.watchdog()                 # ... pings, so a stuck loop stops the pings
        notifier.stopping()
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Callable, Mapping

log = logging.getLogger(__name__)

# Ping at least this many times per watchdog period. systemd advises twice; four times leaves
# room for a loop whose own period is a sizeable part of the watchdog period.
PINGS_PER_PERIOD = 4


def socket_address(notify_socket: str) -> str | bytes | None:
    """The ``sendto`` address for a ``$NOTIFY_SOCKET`` value, or None if unsupported.

    ``@name`` is the abstract socket ``\\0name``; an absolute path is used as is. Other forms
    (``vsock:``, relative paths) are not supported and give None.
    """
    if notify_socket.startswith("@"):
        return b"\0" + notify_socket[1:].encode()
    if notify_socket.startswith("/"):
        return notify_socket
    return None


class Notifier:
    """Sends sd_notify messages to the service manager, if there is one.

    The environment is read once, in the constructor.

    Parameters
    ----------
    environ : mapping, optional
        Where to read ``NOTIFY_SOCKET``, ``WATCHDOG_USEC`` and ``WATCHDOG_PID`` (default
        ``os.environ``).
    pid : int, optional
        This process's pid for the ``WATCHDOG_PID`` rule (default ``os.getpid()``).
    clock : callable, optional
        Monotonic clock in seconds, for rate-limiting :meth:`watchdog` (default
        ``time.monotonic``).
    """

    def __init__(
        self,
        environ: Mapping[str, str] | None = None,
        *,
        pid: int | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        env = os.environ if environ is None else environ
        self._clock = clock
        self._sock: socket.socket | None = None
        self._warned = False
        self.failures = 0  # sends that failed (socket gone, refused, ...)
        self.sent = 0  # datagrams delivered to the socket

        raw = env.get("NOTIFY_SOCKET", "")
        self.address = socket_address(raw) if raw else None
        if raw and self.address is None:
            log.warning("NOTIFY_SOCKET=%r is not a path or @abstract name; notifications disabled", raw)

        # Watchdog rule: WATCHDOG_USEC set, and WATCHDOG_PID unset or ours.
        self.watchdog_period_s: float | None = None
        usec = env.get("WATCHDOG_USEC", "")
        owner = env.get("WATCHDOG_PID", "")
        me = os.getpid() if pid is None else pid
        if self.address is not None and usec:
            try:
                period_s = int(usec) / 1e6
                mine = not owner or int(owner) == me
            except ValueError:
                log.warning("WATCHDOG_USEC=%r / WATCHDOG_PID=%r not integers; watchdog off", usec, owner)
            else:
                if period_s > 0 and mine:
                    self.watchdog_period_s = period_s
        self._last_ping_s = -float("inf")

    # -- what a service asks --------------------------------------------------------------------
    @property
    def enabled(self) -> bool:
        """True when there is a service manager to talk to."""
        return self.address is not None

    @property
    def watchdog_enabled(self) -> bool:
        return self.watchdog_period_s is not None

    @property
    def ping_interval_s(self) -> float | None:
        """How often :meth:`watchdog` actually sends (a quarter of the period), or None.

        A loop must call :meth:`watchdog` at least this often to be safe; calling it more
        often costs one clock read.
        """
        if self.watchdog_period_s is None:
            return None
        return self.watchdog_period_s / PINGS_PER_PERIOD

    # -- messages -------------------------------------------------------------------------------
    def notify(self, *lines: str) -> bool:
        """Send ``KEY=VALUE`` lines as one datagram. True if the manager got it."""
        if self.address is None:
            return False
        payload = "\n".join(lines).encode()
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto(payload, self.address)
        except OSError as exc:
            self.failures += 1
            if not self._warned:
                log.warning("sd_notify to %r failed: %s (further failures are counted)", self.address, exc)
                self._warned = True
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        """``READY=1`` (and a status line): the service has its configuration and session."""
        lines = ["READY=1"]
        if status:
            lines.append(_status_line(status))
        ok = self.notify(*lines)
        if ok and self.watchdog_enabled:
            self._last_ping_s = self._clock()  # READY counts as the first sign of life
        return ok

    def status(self, text: str) -> bool:
        """``STATUS=text``, shown by ``systemctl status``."""
        return self.notify(_status_line(text))

    def watchdog(self, *, force: bool = False) -> bool:
        """``WATCHDOG=1`` if the watchdog is armed and a quarter period has passed (or force).

        Call it from the loop that must not stall, every iteration. True if a ping was sent.
        """
        if self.watchdog_period_s is None:
            return False
        now = self._clock()
        if not force and now - self._last_ping_s < self.watchdog_period_s / PINGS_PER_PERIOD:
            return False
        if self.notify("WATCHDOG=1"):
            self._last_ping_s = now
            return True
        return False

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1`` (and a status line): the service is shutting down on purpose."""
        lines = ["STOPPING=1"]
        if status:
            lines.append(_status_line(status))
        return self.notify(*lines)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> Notifier:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _status_line(text: str) -> str:
    # One datagram line per field: a newline inside the text would start a new field.
    return "STATUS=" + " ".join(text.splitlines()).strip()
