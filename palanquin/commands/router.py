"""``palanquin router``: a Zenoh router for a lab network, run as a systemd service.

Robots normally talk peer to peer; a router is optional (robots as clients of one lab router,
see deploy/zenoh/). The Python wheel ships no ``zenohd``, but a session opened in router mode
routes for clients and peers, so this command is the router: it opens the session, tells
systemd ``READY=1``, pings the watchdog from its loop, and closes cleanly on SIGINT/SIGTERM
(``STOPPING=1``).

The router also holds the operator's latched state (``palanquin/<fleet>/operator/mission`` and
``.../mode`` of every fleet, as raw bytes: it decodes nothing) and answers queries for it, so a
service that (re)starts learns the mission and the run state from the lab's one always-on
machine even when the operator's laptop is gone; in the secure configuration it is the only one
allowed to answer (deploy/zenoh/router-secure.json5).

SIGUSR1 is a watchdog drill: the loop stops pinging (as a hung loop would) while the process
stays up, so ``systemctl kill -s SIGUSR1 palanquin-router`` must end in a watchdog restart.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import select
import signal
import time
from collections.abc import Sequence
from pathlib import Path

import zenoh

from contract import keys
from contract.config.loader import ConfigError
from contract.sdnotify import Notifier
from palanquin.commands._common import Endpoints

log = logging.getLogger(__name__)

DEFAULT_LISTEN = ("tcp/0.0.0.0:7447",)
STATUS_EVERY_S = 5.0  # refresh the STATUS= line (connected sessions) this often
IDLE_WAKE_S = 1.0  # loop period when no watchdog is armed
OPERATOR_KEYS = f"**/{keys.operator_all()}"  # every fleet's, with or without a namespace prefix


class OperatorLatch:
    """The newest sample of every operator key, held and served (Bus.latch without a fleet)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.held: dict[str, bytes] = {}
        self._sub = session.declare_subscriber(OPERATOR_KEYS, self._on_sample)
        self._queryable = session.declare_queryable(OPERATOR_KEYS, self._on_query)

    def _on_sample(self, sample: zenoh.Sample) -> None:  # Zenoh's thread; a dict store is atomic
        self.held[str(sample.key_expr)] = sample.payload.to_bytes()

    def _on_query(self, query: zenoh.Query) -> None:
        asked = str(query.key_expr)
        for key, data in list(self.held.items()):
            if keys.intersects(asked, key):
                query.reply(key, data)

    def close(self) -> None:
        self._sub.undeclare()
        self._queryable.undeclare()


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "router",
        help="run a Zenoh router (lab network: robots as clients)",
        description="Run a Zenoh session in router mode until SIGINT/SIGTERM, with sd_notify "
        "READY/WATCHDOG/STOPPING for systemd. SIGUSR1 stalls the loop on purpose (watchdog drill).",
    )
    p.add_argument(
        "--listen", action=Endpoints, metavar="ENDPOINT", default=None,
        help=f"endpoint to listen on, repeatable (default: the config file's, else {DEFAULT_LISTEN[0]})",
    )
    p.add_argument(
        "--config", metavar="ZENOH_JSON5", help="Zenoh configuration file (see deploy/zenoh/router.json5)"
    )
    p.set_defaults(func=_run)


def router_config(config_file: str | None = None, listen: Sequence[str] | None = None) -> zenoh.Config:
    """The router's Zenoh configuration: the file (if any), mode forced to router.

    Without a file, multicast scouting is off (Wi-Fi multicast is unreliable; endpoints are
    explicit) and the router listens on :data:`DEFAULT_LISTEN`. ``listen`` replaces the
    file's listen endpoints.
    """
    if config_file is not None:
        if not Path(config_file).is_file():
            raise ConfigError(config_file, "", "no such file")
        try:
            cfg = zenoh.Config.from_file(config_file)
        except zenoh.ZError as exc:
            raise ConfigError(config_file, "", f"not a valid Zenoh configuration: {exc}") from None
    else:
        cfg = zenoh.Config()
        cfg.insert_json5("scouting/multicast/enabled", "false")
        if not listen:
            listen = DEFAULT_LISTEN
    cfg.insert_json5("mode", json.dumps("router"))
    if listen:
        try:
            cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
        except zenoh.ZError as exc:
            raise ConfigError("command line", "--listen", f"not a Zenoh endpoint: {exc}") from None
    return cfg


class _Signals:
    """SIGINT/SIGTERM ask to stop, SIGUSR1 asks to stall; :meth:`wait` wakes on any of them.

    The handlers only set flags; a wakeup pipe (``signal.set_wakeup_fd``) makes the wait return
    at once, without taking locks inside a signal handler.
    """

    def __init__(self) -> None:
        self.stop = False
        self.stall = False
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)
        os.set_blocking(self._w, False)
        self._old_fd = signal.set_wakeup_fd(self._w)
        self._old = {
            signal.SIGINT: signal.signal(signal.SIGINT, self._on_stop),
            signal.SIGTERM: signal.signal(signal.SIGTERM, self._on_stop),
            signal.SIGUSR1: signal.signal(signal.SIGUSR1, self._on_stall),
        }

    def _on_stop(self, signum: int, frame: object) -> None:
        self.stop = True

    def _on_stall(self, signum: int, frame: object) -> None:
        self.stall = True

    def wait(self, timeout_s: float | None) -> None:
        select.select([self._r], [], [], timeout_s)
        try:
            while os.read(self._r, 512):
                pass
        except BlockingIOError:
            pass

    def close(self) -> None:
        for signum, handler in self._old.items():
            signal.signal(signum, handler)
        signal.set_wakeup_fd(self._old_fd)
        os.close(self._r)
        os.close(self._w)


def _connected(session: zenoh.Session) -> str:
    kinds: dict[str, int] = {}
    for t in session.info.transports():
        kind = str(t.whatami).lower()
        kinds[kind] = kinds.get(kind, 0) + 1
    if not kinds:
        return "nothing connected"
    return ", ".join(f"{n} {kind}{'s' if n != 1 else ''}" for kind, n in sorted(kinds.items()))


def main(cfg: zenoh.Config, notifier: Notifier | None = None) -> int:
    """Route until SIGINT/SIGTERM. Returns the exit code (0 on a requested stop)."""
    notifier = notifier or Notifier()
    signals = _Signals()
    try:
        with zenoh.open(cfg) as session:
            listening = json.loads(cfg.get_json("listen/endpoints") or "[]")
            where = ", ".join(listening) if isinstance(listening, list) else str(listening)
            latch = OperatorLatch(session)
            log.info("router %s listening on %s", session.zid(), where)
            notifier.ready(f"routing on {where}; {_connected(session)}")
            period_s = notifier.ping_interval_s or IDLE_WAKE_S
            next_status_s = time.monotonic()
            while not signals.stop:
                if signals.stall:
                    # Watchdog drill: behave like a hung loop (no pings) but still honour SIGTERM.
                    log.warning("SIGUSR1: loop stalled on purpose; the watchdog should restart us")
                    notifier.status("watchdog drill: loop stalled on purpose (SIGUSR1), no pings")
                    while not signals.stop:
                        signals.wait(None)
                    break
                notifier.watchdog()
                if time.monotonic() >= next_status_s:
                    notifier.status(f"routing on {where}; {_connected(session)}")
                    next_status_s = time.monotonic() + STATUS_EVERY_S
                signals.wait(period_s)
            notifier.stopping("stopping on request")
            latch.close()
            log.info("router stopping")
    except zenoh.ZError as exc:
        log.error("cannot run the router: %s", exc)
        notifier.status(f"failed: {exc}")
        return 1
    finally:
        signals.close()
        notifier.close()
    return 0


def _run(args: argparse.Namespace) -> int:
    return main(router_config(args.config, args.listen))
