"""The laptop swarm: the simulator peer and one agent process per robot, over real Zenoh.

``run_swarm`` starts ``palanquin sim`` first (listening on a free loopback port, plus any
``listen`` endpoints for outside clients), waits until its liveliness token
``palanquin/<fleet>/alive/sim/sim`` is seen, then starts ``palanquin agent`` once per robot,
each connected to the sim's endpoint (or to ``connect_via(endpoint)``, an impairment relay).
Every child is a separate OS process in its own process group, with multicast scouting off.

While the run goes, a :class:`~contract.zenoh_bus.ZenohBus` of the swarm's own follows the
agents' Telemetry (``palanquin/<fleet>/robot/*/telemetry``). When the sim exits 0 the agents
see its token go and exit by themselves; the swarm then adds the step-latency figures of
:class:`TelemetryLog` to the run directory's ``summary.json`` that the sim wrote.

Stopping is always the same (:meth:`Supervisor.stop_all`): SIGINT to every child's process
group, a grace period, SIGKILL to what is left, every child reaped. It happens when the run
ends, when a child dies unexpectedly (:class:`SwarmError` names it, its exit code and its last
stderr lines), on SIGINT/SIGTERM of the swarm (:class:`SwarmInterrupted`) and on timeout. On
Linux each child also gets ``PR_SET_PDEATHSIG`` = SIGKILL, so even a swarm killed with SIGKILL
leaves no orphans behind.

Each child's stderr and stdout go to ``DIR/logs/<name>.stderr`` / ``.stdout``; ``DIR/logs/swarm.json``
records the commands, process ids and exit codes, also when the run failed.

More of the lab in the loop (docs/swarm.md): ``with_localization`` starts ``palanquin sim
--with-localization`` (rendered camera images instead of pose frames) and one ``palanquin
localize --source zenoh`` with the calibration the sim wrote to ``DIR/localization/``;
``with_driver`` (real time) starts ``palanquin sim --with-driver`` (a REST emulation per robot,
URLs in ``DIR/rest.json``) and one ``palanquin drive`` per robot against its emulation. Both
kinds of children start after the sim's token and before the agents, and are stopped with
the rest when the run ends.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from contract import keys
from contract.config.network import _ENDPOINT, MIXED_RELIABILITY
from contract.config.scenario import ScenarioConfig
from contract.messages import Command, PoseFrame, Telemetry

log = logging.getLogger(__name__)

PALANQUIN = (sys.executable, "-m", "palanquin.cli")  # how a child runs a palanquin subcommand
SIM_NAME = "sim"
AGENT_LISTEN = "tcp/127.0.0.1:0"  # each agent's own endpoint: loopback, an ephemeral port
POLL_S = 0.05  # the supervisor loop's period when nothing arrives [s]
STOP_GRACE_S = 5.0  # SIGINT -> SIGKILL [s]
AGENT_EXIT_GRACE_S = 10.0  # after the sim finished, agents exit by themselves within this [s]
START_TIMEOUT_S = 60.0  # the sim must listen and show its token within this [s]
SIM_GONE_GRACE_S = 5.0  # an agent that left because the sim token went: we must see it go too within this [s]
#   (1 s was too short on a loaded host: the agents behind relays saw it first)
PORT_ATTEMPTS = 3  # a free port can be taken between our probe and the sim's bind
STDERR_TAIL_LINES = 20
PR_SET_PDEATHSIG = 1
RECORDING_FILE = "run.mcap"  # what --record writes into the run directory

# Run as `python -c PRELUDE PARENT_PID ARGV...`: ask the kernel for SIGKILL when the parent
# dies, give up if it already has, then become the real command (same pid, same group).
_PDEATHSIG_PRELUDE = (
    "import ctypes, os, signal, sys\n"
    f"ctypes.CDLL(None, use_errno=True).prctl({PR_SET_PDEATHSIG}, int(signal.SIGKILL), 0, 0, 0)\n"
    "if os.getppid() != int(sys.argv[1]):\n"
    "    os._exit(70)\n"
    "os.execv(sys.argv[2], sys.argv[2:])\n"
)


class SwarmError(RuntimeError):
    """The swarm could not complete its run.

    ``reason`` is one of ``"child_died"``, ``"timeout"``, ``"start"``, ``"no_summary"``,
    ``"signal"``; for a child's death ``child``, ``returncode`` and ``stderr_tail`` (its last
    stderr lines) say which one and why.
    """

    def __init__(
        self, reason: str, message: str, *, child: str = "", returncode: int | None = None,
        stderr_tail: Sequence[str] = (),
    ) -> None:
        tail = "".join(f"\n    {line}" for line in stderr_tail)
        super().__init__(message + (f"\n  last stderr lines of {child}:{tail}" if tail else ""))
        self.reason = reason
        self.child = child
        self.returncode = returncode
        self.stderr_tail = tuple(stderr_tail)


class SwarmInterrupted(SwarmError):
    """The swarm got SIGINT or SIGTERM (``signum``); every child has been stopped."""

    def __init__(self, signum: int) -> None:
        super().__init__("signal", f"interrupted by {signal.Signals(signum).name}; all children stopped")
        self.signum = signum


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (bind to port 0, read it, release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def tcp_accepts(host: str, port: int, timeout_s: float = 0.2) -> bool:
    """Whether something listens on ``host:port`` (a TCP connect succeeds)."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


# --- child processes ------------------------------------------------------------------------


class Child:
    """One child process in its own process group, its stderr/stdout in ``log_dir``.

    Parameters
    ----------
    name : str
        ``sim`` or ``agent-<id>``: names the log files and the child in reports.
    argv : sequence of str
        The command.
    log_dir : Path
        Where ``<name>.stderr`` and ``<name>.stdout`` go.
    env : dict, optional
        Environment (default: ours, with unbuffered Python output).
    """

    def __init__(
        self, name: str, argv: Sequence[str], log_dir: Path, env: dict[str, str] | None = None
    ) -> None:
        self.name = name
        self.argv = list(argv)
        self.stderr_path = log_dir / f"{name}.stderr"
        self.stdout_path = log_dir / f"{name}.stdout"
        self.returncode: int | None = None
        self.stopped_by: str = ""  # "" (exited by itself), "SIGINT" or "SIGKILL"
        env = dict(os.environ if env is None else env)
        env.setdefault("PYTHONUNBUFFERED", "1")
        cmd = self.argv
        if sys.platform.startswith("linux"):
            cmd = [sys.executable, "-c", _PDEATHSIG_PRELUDE, str(os.getpid()), *self.argv]
        with self.stderr_path.open("wb") as err, self.stdout_path.open("wb") as out:
            # start_new_session: setsid() in the child, so it leads its own process group and
            # a Ctrl-C on the swarm's terminal reaches only the swarm (which stops the rest).
            self.proc = subprocess.Popen(
                cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=err, env=env, start_new_session=True
            )
        self.pid = self.proc.pid

    def exited(self) -> bool:
        """Whether the process has ended; it stays a zombie until :meth:`reap`, so its pid
        and process group id cannot be reused while we still signal them."""
        if self.returncode is not None:
            return True
        try:
            info = os.waitid(os.P_PID, self.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
        except ChildProcessError:
            return True
        return info is not None and info.si_pid == self.pid

    def signal_group(self, sig: int) -> None:
        """Send ``sig`` to the child's process group (nothing if it is already reaped)."""
        if self.returncode is not None:
            return
        try:
            os.killpg(self.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def reap(self) -> int:
        """Collect the exit code of an ended child; SIGKILL whatever it left in its group."""
        if self.returncode is None:
            self.signal_group(signal.SIGKILL)  # leftovers of the group; the leader is a zombie
            self.returncode = self.proc.wait()
        return self.returncode

    def stderr_tail(self, lines: int = STDERR_TAIL_LINES) -> list[str]:
        """The last ``lines`` lines of the child's stderr."""
        try:
            with self.stderr_path.open("rb") as fh:
                tail = deque(fh, maxlen=lines)
        except OSError:
            return []
        return [b.decode("utf-8", "replace").rstrip("\n") for b in tail]

    def describe(self) -> dict:
        return {
            "name": self.name, "pid": self.pid, "argv": self.argv, "exit_code": self.returncode,
            "stopped_by": self.stopped_by, "stderr": self.stderr_path.name, "stdout": self.stdout_path.name,
        }


class Supervisor:
    """The children of one swarm run; :meth:`stop_all` (also on ``with`` exit) ends them all.

    Parameters
    ----------
    log_dir : Path
        Where the children's logs go (created).
    stop_grace_s : float
        Time between SIGINT and SIGKILL when stopping [s].
    """

    def __init__(self, log_dir: Path, *, stop_grace_s: float = STOP_GRACE_S) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.stop_grace_s = stop_grace_s
        self.children: list[Child] = []
        self._tick = threading.Event()  # never set: the stop loop's polling interval

    def start(self, name: str, argv: Sequence[str], env: dict[str, str] | None = None) -> Child:
        child = Child(name, argv, self.log_dir, env)
        self.children.append(child)
        log.info("started %s (pid %d): %s", name, child.pid, " ".join(argv))
        return child

    def first_exited(self, among: Iterable[Child] | None = None) -> Child | None:
        """A child (of ``among``, default all) that has ended and is not yet reaped, reaped now."""
        for child in self.children if among is None else among:
            if child.returncode is None and child.exited():
                child.reap()
                return child
        return None

    def running(self) -> list[Child]:
        return [c for c in self.children if c.returncode is None and not c.exited()]

    def wait_all(self, children: Sequence[Child], timeout_s: float, on_tick: Callable[[], None] = lambda: None
                 ) -> bool:
        """Wait until every child of ``children`` has ended (reaping them); False at the deadline."""
        deadline = time.monotonic() + timeout_s
        while True:
            for c in children:
                if c.returncode is None and c.exited():
                    c.reap()
            if all(c.returncode is not None for c in children):
                return True
            if time.monotonic() >= deadline:
                return False
            on_tick()
            self._tick.wait(0.02)

    def stop_all(self) -> None:
        """SIGINT to every live child's group, then SIGKILL after the grace period; reap all."""
        live = [c for c in self.children if c.returncode is None]
        for c in live:
            if not c.exited():
                c.stopped_by = "SIGINT"
                c.signal_group(signal.SIGINT)
        if not self.wait_all(live, self.stop_grace_s):
            for c in live:
                if c.returncode is None and not c.exited():
                    log.warning("%s (pid %d) ignored SIGINT for %.1f s: SIGKILL", c.name, c.pid,
                                self.stop_grace_s)
                    c.stopped_by = "SIGKILL"
                    c.signal_group(signal.SIGKILL)
            self.wait_all(live, 30.0)
        for c in live:
            c.reap()

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()


# --- telemetry --------------------------------------------------------------------------------


@dataclass
class _Incarnation:
    last_seq: int = -1
    counters: dict[str, int] = field(default_factory=dict)
    rejected: list[int] = field(default_factory=list)  # cumulative, by contract.wire.Reason


class TelemetryLog:
    """The agents' Telemetry of one run, reduced to the run's step-latency figures.

    Pure bookkeeping (no clock, no I/O). Step k's critical path is the slowest robot's
    ``step_latency_s`` at k (the step is done when the last command is out). Counters in
    Telemetry are cumulative per agent process; a restarted agent starts again from 0 and
    shows as a sequence number going back, so totals add each incarnation's largest value.

    Parameters
    ----------
    robot_ids : sequence of str
        The fleet's robot ids, in fleet order (Telemetry names robots by index).
    """

    COUNTERS = ("deadline_misses", "dropped_messages", "candidates_used", "stale_poses")

    def __init__(self, robot_ids: Sequence[str]) -> None:
        self.ids = tuple(robot_ids)
        self.messages = 0
        self.ignored = 0  # service telemetry (robot -1) or a robot index outside the fleet
        self._latency_s: dict[int, dict[int, float]] = {}  # k -> robot -> step_latency_s
        self._solve_s: list[list[float]] = [[] for _ in self.ids]
        self._wait_s: list[list[float]] = [[] for _ in self.ids]
        self._lives: list[list[_Incarnation]] = [[_Incarnation()] for _ in self.ids]
        self._stopped_k: list[set[int]] = [set() for _ in self.ids]  # steps the robot was held

    def add(self, msg: Telemetry, seq: int) -> None:
        """One Telemetry message and its header sequence number."""
        if not 0 <= msg.robot < len(self.ids):
            self.ignored += 1
            return
        self.messages += 1
        i = msg.robot
        self._latency_s.setdefault(msg.k, {})[i] = float(msg.step_latency_s)
        self._solve_s[i].append(float(msg.solve_time_s))
        self._wait_s[i].append(float(msg.wait_time_s))
        if msg.stopped:
            self._stopped_k[i].add(msg.k)
        life = self._lives[i][-1]
        if seq < life.last_seq:  # the agent restarted: its counters count from 0 again
            life = _Incarnation()
            self._lives[i].append(life)
        life.last_seq = max(life.last_seq, seq)
        for name in self.COUNTERS:
            life.counters[name] = max(life.counters.get(name, 0), int(getattr(msg, name)))
        got = [int(v) for v in msg.rejected]
        life.rejected = [max(a, b) for a, b in zip(life.rejected or [0] * len(got), got, strict=True)]

    def total(self, counter: str) -> int:
        """Sum over robots and agent incarnations of a cumulative counter."""
        return sum(life.counters.get(counter, 0) for lives in self._lives for life in lives)

    def rejected(self) -> dict[str, int]:
        """Every agent's dropped inputs by reason (name), summed over robots and incarnations."""
        from contract.wire import Reason

        total = [0] * len(Reason)
        for lives in self._lives:
            for life in lives:
                for j, v in enumerate(life.rejected[: len(total)]):
                    total[j] += v
        return {r.name: total[r - 1] for r in Reason if total[r - 1]}

    def outages(self, min_steps: int = 3) -> list[dict]:
        """Stretches of at least ``min_steps`` steps in which a robot was held (``stopped``) or
        sent no telemetry at all (its agent dead or stalled), between its first and last report."""
        out = []
        for i, rid in enumerate(self.ids):
            ks = sorted(k for k, v in self._latency_s.items() if i in v)
            if not ks:
                continue
            seen = set(ks)
            running = seen - self._stopped_k[i]
            start = None
            for k in range(ks[0], ks[-1] + 2):
                if k not in running and k <= ks[-1]:
                    start = k if start is None else start
                elif start is not None:
                    if k - start >= min_steps:
                        silent = sum(1 for j in range(start, k) if j not in seen)
                        out.append({"robot": rid, "from_k": start, "to_k": k - 1, "steps": k - start,
                                    "silent_steps": silent})
                    start = None
        return out

    def critical_path_s(self) -> np.ndarray:
        """(K_seen,) per step with telemetry, in k order: max over robots of step_latency_s [s]."""
        return np.array([max(self._latency_s[k].values()) for k in sorted(self._latency_s)])

    def figures(self) -> dict:
        """What goes into summary.json: step_time_ms {median, p99, max}, the counters, coverage."""
        crit_ms = 1000.0 * self.critical_path_s()
        n = len(self.ids)
        per_robot = {}
        for i, rid in enumerate(self.ids):
            lat = [v[i] for v in self._latency_s.values() if i in v]
            per_robot[rid] = {
                "reports": len(lat),
                "step_latency_ms": _stats_ms(lat),
                "solve_time_ms": _stats_ms(self._solve_s[i]),
                "wait_time_ms": _stats_ms(self._wait_s[i]),
                "restarts": len(self._lives[i]) - 1,
                "stopped_steps": len(self._stopped_k[i]),
                "first_stopped_k": min(self._stopped_k[i], default=None),
                **{c: sum(life.counters.get(c, 0) for life in self._lives[i]) for c in self.COUNTERS},
            }
        return {
            "step_time_ms": _percentiles(crit_ms),
            "deadline_misses": self.total("deadline_misses"),
            "dropped_messages": self.total("dropped_messages"),
            "candidates_used": self.total("candidates_used"),
            "stopped_steps": sum(len(s) for s in self._stopped_k),
            "outages": self.outages(),
            "rejected_by_agents": self.rejected(),
            "telemetry": {
                "messages": self.messages,
                "steps": int(crit_ms.size),
                "steps_incomplete": sum(1 for v in self._latency_s.values() if len(v) < n),
                "ignored": self.ignored,
                "per_robot": per_robot,
            },
        }


class StepObserver:
    """The step time as a listener sees it, independent of the agents' own clocks.

    Step k, observed: from the arrival of pose frame k to the arrival of the last robot's
    command of step k, both on the listener's clock (one network hop more than the agents'
    critical path, and no trust in the frames' capture stamps). Pure bookkeeping.

    Parameters
    ----------
    n_robots : int
        N: a step is complete when N distinct robots' commands of step k have arrived.
    """

    def __init__(self, n_robots: int) -> None:
        self.n = n_robots
        self._pose_s: dict[int, float] = {}  # k -> first arrival of frame k [s]
        self._cmd_s: dict[int, dict[int, float]] = {}  # k -> robot -> first arrival [s]

    def pose(self, k: int, recv_time_s: float) -> None:
        self._pose_s.setdefault(k, recv_time_s)

    def last_frame(self) -> int:
        """The largest k of the frames seen (-1: none)."""
        return max(self._pose_s, default=-1)

    def command(self, robot: int, k: int, recv_time_s: float) -> None:
        if 0 <= robot < self.n:
            self._cmd_s.setdefault(k, {}).setdefault(robot, recv_time_s)

    def step_times_s(self) -> np.ndarray:
        """(K_complete,) in k order: last command of k minus frame k, for complete steps [s]."""
        ks = [k for k in sorted(self._pose_s) if len(self._cmd_s.get(k, {})) == self.n]
        return np.array([max(self._cmd_s[k].values()) - self._pose_s[k] for k in ks])

    def figures(self) -> dict:
        return {"step_time_ms": _percentiles(1000.0 * self.step_times_s()),
                "steps": int(self.step_times_s().size), "frames": len(self._pose_s)}


def _percentiles(values: np.ndarray) -> dict[str, float | None]:
    if values.size == 0:
        return {"median": None, "p99": None, "max": None}
    return {
        "median": float(np.median(values)),
        "p99": float(np.percentile(values, 99)),
        "max": float(values.max()),
    }


def _stats_ms(values_s: Sequence[float]) -> dict[str, float | None]:
    return _percentiles(1000.0 * np.asarray(values_s, dtype=float))


# --- the run ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SwarmPlan:
    """Everything the swarm decided before starting a process (also written to logs/swarm.json)."""

    scenario: str  # what the children get: a built-in name or an absolute path
    fleet: str
    robot_ids: tuple[str, ...]
    scheme: str
    lockstep: bool
    common_args: tuple[str, ...]  # --scheme/--iterations/--lockstep|--realtime/--ts for both
    sim_args: tuple[str, ...]  # --duration and extras, sim only
    agent_args: tuple[str, ...]  # extras, agents only
    out: Path
    with_localization: bool = False  # camera -> palanquin localize -> agents
    with_driver: bool = False  # agents -> palanquin drive -> REST emulation -> simulator
    fleet_file: str = ""  # the fleet file localize and drive read
    record: bool = False  # a `palanquin record` child writes DIR/run.mcap


def plan_swarm(
    scenario_name_or_path: str,
    *,
    scheme: str | None = None,
    iterations: int | None = None,
    lockstep: bool = True,
    duration_s: float | None = None,
    ts_s: float | None = None,
    out: str | Path | None = None,
    listen: Sequence[str] = (),
    extra_sim_args: Sequence[str] = (),
    extra_agent_args: Sequence[str] = (),
    with_localization: bool = False,
    with_driver: bool = False,
    record: bool = False,
    robots: int | None = None,
    formation: str | None = None,
) -> tuple[SwarmPlan, ScenarioConfig]:
    """Load and check the scenario and overrides (ConfigError on bad input); the children's
    arguments. Returns ``(plan, scenario)``, ``scenario`` with the overrides applied."""
    import dataclasses

    from contract.config.loader import ConfigError
    from contract.config.scenario import load_scenario

    scenario = load_scenario(scenario_name_or_path)
    if robots is not None or formation is not None:  # --robots N [--formation SHAPE]
        from contract.config.scenario import with_robots

        scenario = with_robots(scenario, robots or scenario.fleet.n, formation)
    # The same overrides as the children apply (so bad ones fail here, before any process).
    fleet = scenario.fleet.with_scheme(scheme, iterations, ts_s)
    if duration_s is not None and not duration_s > 0:
        raise ConfigError("command line", "--duration", f"must be > 0, got {duration_s}")
    for j, e in enumerate(listen):
        if not _ENDPOINT.match(e):
            raise ConfigError("command line", f"--listen[{j}]", f"must be a Zenoh endpoint like "
                              f"tcp/127.0.0.1:7447, got {e!r}")
    if with_driver and lockstep:
        raise ConfigError("command line", "--with-driver", "runs in real time only (--realtime): the "
                          "REST path carries no step index to wait for")
    fleet_file = ""
    if with_localization or with_driver:
        fleet_path = Path(scenario.fleet.source)
        if not fleet_path.is_file():
            raise ConfigError(scenario.source, "fleet", f"--with-localization and --with-driver need the "
                              f"fleet as a file (localize and drive read it), got {scenario.fleet.source!r}")
        fleet_file = str(fleet_path.resolve())
    scenario = dataclasses.replace(scenario, fleet=fleet)
    given = Path(scenario_name_or_path)
    name = str(given.resolve()) if given.is_file() else scenario_name_or_path  # children share our cwd
    common = []
    if scheme is not None:
        common += ["--scheme", scheme]
    if iterations is not None:
        common += ["--iterations", str(iterations)]
    common.append("--lockstep" if lockstep else "--realtime")
    if ts_s is not None:
        common += ["--ts", repr(float(ts_s))]
    if robots is not None or formation is not None:
        common += ["--robots", str(fleet.n), "--formation", fleet.formation.shape]
    sim_args = ["--duration", repr(float(duration_s))] if duration_s is not None else []
    sim_args += ["--with-localization"] if with_localization else []
    sim_args += ["--with-driver"] if with_driver else []
    sim_args += ["--wait-for", "tool/recorder"] if record else []
    scheme_name = fleet.controller.scheme
    out_dir = Path(out) if out is not None else Path("runs") / f"{scenario.name}-{scheme_name}-swarm"
    out_dir = out_dir.resolve()
    plan = SwarmPlan(
        scenario=name, fleet=fleet.name, robot_ids=fleet.ids, scheme=scheme_name, lockstep=lockstep,
        common_args=tuple(common), sim_args=tuple(sim_args) + tuple(extra_sim_args),
        agent_args=tuple(extra_agent_args), out=out_dir, with_localization=with_localization,
        with_driver=with_driver, fleet_file=fleet_file, record=record,
    )
    return plan, scenario


def run_swarm(
    scenario_name_or_path: str,
    *,
    scheme: str | None = None,
    iterations: int | None = None,
    lockstep: bool = True,
    duration_s: float | None = None,
    ts_s: float | None = None,
    listen: Sequence[str] = (),
    connect_via: Callable[[str], str] | None = None,
    out: str | Path | None = None,
    extra_agent_args: Sequence[str] = (),
    extra_sim_args: Sequence[str] = (),
    timeout_s: float | None = None,
    start_timeout_s: float = START_TIMEOUT_S,
    stop_grace_s: float = STOP_GRACE_S,
    palanquin: Sequence[str] = PALANQUIN,
    handle_signals: bool = True,
    with_localization: bool = False,
    with_driver: bool = False,
    record: bool = False,
    udp: bool = False,
    robots: int | None = None,
    formation: str | None = None,
) -> dict:
    """Run a scenario as a swarm of processes and return the run's summary (as in summary.json).

    Parameters
    ----------
    scenario_name_or_path : str
        Built-in scenario name or path to a scenario YAML.
    scheme, iterations : optional
        Controller overrides (``sdmpc`` | ``idmpc`` | ``central``; IDMPC n_max).
    lockstep : bool
        ``--lockstep`` (the sim advances when every command of step k is in) or ``--realtime``.
    duration_s, ts_s : float, optional
        Simulated duration [s] (sim only) and sampling period T_s [s] (sim and agents).
    listen : sequence of str
        Extra endpoints the sim listens on, for outside Zenoh clients (``tcp/127.0.0.1:7447``).
    connect_via : callable, optional
        ``endpoint -> endpoint``, called once per agent in fleet order with the sim's
        endpoint (and, with ``udp``, once more with its UDP endpoint); the agent connects to
        what it returns (an impairment relay).
    udp : bool
        The sim also listens on a mixed-reliability ``udp/...?rel=1;mixed_rel=1`` endpoint and
        the agents connect to that one instead of the TCP one: reliable keys on a QUIC stream,
        the hot keys' best-effort messages as datagrams (docs/results.md, "Lossy links").
    out : path, optional
        The run directory (default ``runs/<scenario>-<scheme>-swarm``); logs in ``out/logs``.
    extra_agent_args, extra_sim_args : sequence of str
        Appended to every agent's / the sim's command line.
    timeout_s : float, optional
        The whole run's limit [s]; default 60 s + 4 x duration (lockstep) or + 1 x duration
        (real time).
    start_timeout_s, stop_grace_s : float
        Limit for the sim to show its token [s]; SIGINT -> SIGKILL when stopping [s].
    palanquin : sequence of str
        The command that runs a palanquin subcommand (tests put stand-ins here).
    handle_signals : bool
        Turn SIGINT/SIGTERM into a clean stop (only possible in the main thread).
    with_localization : bool
        The sim publishes rendered camera images instead of pose frames; a ``palanquin localize
        --source zenoh`` process makes the pose frames the agents use (lockstep or real time).
    with_driver : bool
        The sim serves each robot's REST API and takes the velocities from there; one ``palanquin
        drive`` process per robot drives it from the agents' commands. Real time only.
    record : bool
        A ``palanquin record`` process, started before the agents (the swarm waits for its token),
        writes every message of the run to ``out/run.mcap`` (docs/recording.md).
    robots, formation : optional
        Run the scenario with a generated formation of this many robots and this shape
        (``--robots``/``--formation``, :func:`contract.config.scenario.with_robots`).

    Returns
    -------
    dict
        The sim's summary.json plus ``step_time_ms`` {median, p99, max} [ms],
        ``deadline_misses``, ``dropped_messages``, ``candidates_used`` and ``swarm`` (processes,
        endpoints, telemetry coverage); also written back to ``out/summary.json``.

    Raises
    ------
    ConfigError
        Bad scenario or overrides (before any process starts).
    SwarmError
        A child died, the sim did not start, or the timeout passed; every child is stopped.
    SwarmInterrupted
        SIGINT or SIGTERM; every child is stopped.
    """
    plan, scenario = plan_swarm(
        scenario_name_or_path, scheme=scheme, iterations=iterations, lockstep=lockstep,
        duration_s=duration_s, ts_s=ts_s, out=out, listen=listen,
        extra_sim_args=(*extra_sim_args, *(("--mode", "router") if connect_via is not None else ())),
        extra_agent_args=extra_agent_args, with_localization=with_localization, with_driver=with_driver,
        record=record,
        robots=robots, formation=formation,
    )
    if udp:
        listen = (*listen, f"udp/127.0.0.1:{free_udp_port()}{MIXED_RELIABILITY}")
    duration = duration_s or scenario.duration_s
    if timeout_s is None:
        timeout_s = 60.0 + (4.0 if lockstep else 1.0) * duration
    plan.out.mkdir(parents=True, exist_ok=True)
    fleet = scenario.fleet
    telemetry = TelemetryLog(fleet.ids)
    record: dict = {"plan": _jsonable(plan), "listen": list(listen), "error": None}
    stop = _StopSignal(handle_signals)
    sup = Supervisor(plan.out / "logs", stop_grace_s=stop_grace_s)
    with stop:  # a second Ctrl-C while stopping only sets the flag again: the stop completes
        try:
            last_step = int(round(duration / fleet.controller.ts_s)) - 1 if not lockstep else None
            return _run(plan, fleet, telemetry, sup, stop, record, listen, connect_via, palanquin,
                        timeout_s, start_timeout_s, udp, last_step)
        except SwarmError as exc:
            record["error"] = {"reason": exc.reason, "message": str(exc), "child": exc.child,
                               "returncode": exc.returncode}
            raise
        finally:
            sup.stop_all()
            record["processes"] = [c.describe() for c in sup.children]
            record["telemetry"] = telemetry.figures()  # also when the run failed: what happened
            try:
                (sup.log_dir / "swarm.json").write_text(json.dumps(record, indent=2) + "\n")
            except OSError as exc:
                log.warning("could not write %s: %s", sup.log_dir / "swarm.json", exc)


def _run(
    plan: SwarmPlan, fleet, telemetry: TelemetryLog, sup: Supervisor, stop: _StopSignal, record: dict,
    listen: Sequence[str], connect_via: Callable[[str], str] | None, palanquin: Sequence[str],
    timeout_s: float, start_timeout_s: float, udp: bool = False, last_step: int | None = None,
) -> dict:
    from contract.wire import Decoder
    from contract.zenoh_bus import ZenohBus

    t_start = time.monotonic()
    deadline = t_start + timeout_s
    observed = StepObserver(fleet.n)
    # 1. The sim, on a free port; retried when the port was taken in the meantime.
    sim, endpoint = _start_sim(sup, plan, palanquin, listen, start_timeout_s, stop)
    record["sim_endpoint"] = endpoint
    # 2. Our own session: telemetry, and the sim's token (it is up once we see it). Peer agents
    #    connect to it as well as to the sim, so their first telemetry cannot go out before the
    #    link to us is up (found by gossip alone, step 0's could be lost on a loaded host).
    observer = f"tcp/127.0.0.1:{free_port()}"
    with ZenohBus.open(fleet.network, Decoder.for_fleet(fleet), listen=[observer],
                       connect=[endpoint]) as bus:
        tele_sub = bus.subscribe(keys.telemetry(fleet.name, "*"), depth=1 << 16)
        seen = {"frames": 0, "frames_incomplete": 0, "robot_frames_missing": 0}
        pose_sub = bus.subscribe(keys.pose(fleet.name), depth=1 << 12)
        cmd_sub = bus.subscribe(keys.cmd(fleet.name, "*"), depth=1 << 14)

        def drain() -> None:
            for got in tele_sub.take():
                if isinstance(got.msg, Telemetry):
                    telemetry.add(got.msg, got.seq)
            for got in pose_sub.take():
                if isinstance(got.msg, PoseFrame):
                    observed.pose(got.msg.k, got.recv_time_s)
                    missing = int(np.count_nonzero(~got.msg.seen))
                    seen["frames"] += 1
                    seen["frames_incomplete"] += int(missing > 0)
                    seen["robot_frames_missing"] += missing
            for got in cmd_sub.take():
                if isinstance(got.msg, Command):
                    observed.command(got.msg.robot, got.msg.k, got.recv_time_s)

        sim_key = keys.alive(fleet.name, "sim", "sim")
        sim_watch = bus.watch_alive(sim_key)

        def left_after_sim(child: Child) -> bool:
            # An agent exits 0 by itself once the sim's token is gone: the sim is finishing
            # (closing its session before its process ends), so the exit is no failure.
            if child.returncode != 0:
                return False
            drain()
            if last_step is not None and observed.last_frame() >= last_step:
                # every step has been stepped: the sim is writing its run while the links idle,
                # and an agent whose link died then (a lossy link's lease) has done its work
                log.warning("%s left after the last step (k = %d)", child.name, last_step)
                return True
            limit = time.monotonic() + SIM_GONE_GRACE_S
            while sim_key in sim_watch.alive():
                if not bus.wait([sim_watch], limit):
                    return False
            return True

        start_deadline = time.monotonic() + start_timeout_s
        while sim_key not in sim_watch.alive():
            _check(sup, stop, sim, start_deadline, "start", "the sim's liveliness token did not appear")
            bus.wait([sim_watch], time.monotonic() + POLL_S)
        # 3. The recorder (subscribed before anything of step 0 is sent), the lab's services the
        #    sim asked for: the localizer, one driver per robot.
        if plan.record:
            _start_recorder(sup, plan, palanquin, endpoint, fleet, bus, stop, sim, start_timeout_s)
        _start_lab(sup, plan, palanquin, endpoint, fleet)
        # 4. One agent per robot.
        agents = []
        agent_endpoint = [e for e in listen if e.startswith("udp/")][-1] if udp else endpoint
        record["agent_endpoint"] = agent_endpoint
        for rid in plan.robot_ids:
            target = connect_via(agent_endpoint) if connect_via is not None else agent_endpoint
            # Agents listen on an ephemeral loopback port (not Zenoh's default of every
            # interface), so that the other peers can mesh with them after gossip.
            # Behind relays the agents are clients of the sim (a router): every message between
            # two agents then crosses both their relays, as it would cross a real network.
            link = (["--mode", "client"] if connect_via is not None
                    else ["--listen", AGENT_LISTEN, "--connect", observer])
            argv = [*palanquin, "agent", "--scenario", plan.scenario, *plan.common_args, "--robot", rid,
                    "--connect", target, *link, *plan.agent_args]
            agents.append(sup.start(f"agent-{rid}", argv))
        # 5. Run until the sim exits; anything else ending first is a failure.
        while sim.returncode is None:
            drain()
            _check(sup, stop, sim, deadline, "timeout", f"the run did not finish within {timeout_s:.0f} s",
                   left_after_sim)
            bus.wait([tele_sub, pose_sub, cmd_sub], time.monotonic() + POLL_S)
        if sim.returncode != 0:
            raise _died(sim)
        # 6. The agents see the sim's token go and exit by themselves; late telemetry still counts.
        grace = min(AGENT_EXIT_GRACE_S, max(0.0, deadline - time.monotonic()))
        if not sup.wait_all(agents, grace, drain):
            log.warning("agents still running %.0f s after the sim finished: stopping them", grace)
        drain()
        sup.stop_all()
        for a in agents:
            if a.returncode != 0:
                log.warning("%s exited with %s after the run: %s", a.name, a.returncode,
                            " | ".join(a.stderr_tail(5)))
        dropped = bus.stats.dropped
    # 7. The sim's run directory, plus the latency figures.
    summary_path = plan.out / "summary.json"
    if not summary_path.is_file():
        raise SwarmError("no_summary", f"the sim exited 0 but wrote no {summary_path}")
    summary = json.loads(summary_path.read_text())
    summary.update(telemetry.figures())
    summary.setdefault("rejected", {})["agents"] = summary.pop("rejected_by_agents")
    summary["swarm"] = {
        "mode": "lockstep" if plan.lockstep else "realtime",
        "out": str(plan.out),
        "sim_endpoint": endpoint,
        "listen": list(listen),
        "wall_time_s": time.monotonic() - t_start,
        "swarm_bus_dropped": dropped,
        "observed": observed.figures(),
        "localization": seen if plan.with_localization else None,
        "processes": [c.describe() for c in sup.children],
        "logs": "logs",
    }
    if plan.record:
        summary["swarm"]["recording"] = RECORDING_FILE
    summary_path.write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _start_recorder(sup: Supervisor, plan: SwarmPlan, palanquin: Sequence[str], endpoint: str, fleet, bus,
                    stop: _StopSignal, sim: Child, start_timeout_s: float) -> Child:
    """``palanquin record`` into DIR/run.mcap; returns once its liveliness token is seen."""
    scheme_args = [a for a in plan.common_args if a not in ("--lockstep", "--realtime")]
    child = sup.start("record", [*palanquin, "record", "--scenario", plan.scenario, *scheme_args,
                                 "--connect", endpoint, "--listen", AGENT_LISTEN,
                                 "--out", str(plan.out / RECORDING_FILE)])
    key = keys.alive(fleet.name, "tool", "recorder")
    watch = bus.watch_alive(key)
    deadline = time.monotonic() + start_timeout_s
    while key not in watch.alive():
        _check(sup, stop, sim, deadline, "start", "the recorder's liveliness token did not appear")
        bus.wait([watch], time.monotonic() + POLL_S)
    watch.close()
    return child


def _start_lab(sup: Supervisor, plan: SwarmPlan, palanquin: Sequence[str], endpoint: str, fleet) -> None:
    """``palanquin localize`` and ``palanquin drive`` children, from the files the sim wrote
    before its token appeared (the camera's calibration, the REST URLs)."""
    if plan.with_localization:
        cal = plan.out / "localization"
        sup.start("localize", [*palanquin, "localize", "--config", plan.fleet_file, "--source", "zenoh",
                               "--intrinsics", str(cal / "intrinsics.yaml"),
                               "--floor", str(cal / "floor.yaml"), "--connect", endpoint,
                               "--listen", AGENT_LISTEN])
    if plan.with_driver:
        try:
            urls = json.loads((plan.out / "rest.json").read_text())
        except (OSError, ValueError) as exc:
            raise SwarmError("start", f"the sim's REST addresses are not readable: {exc}") from None
        for rid in plan.robot_ids:
            zconf = plan.out / "logs" / f"zenoh-driver-{rid}.json5"
            zconf.write_text(json.dumps(driver_zenoh_config(fleet.network, endpoint), indent=2) + "\n")
            sup.start(f"driver-{rid}", [*palanquin, "drive", "--config", plan.fleet_file, "--robot", rid,
                                        "--robotino", urls[rid], "--zenoh-config", str(zconf)])


def driver_zenoh_config(net, endpoint: str) -> dict:
    """The Zenoh configuration (JSON, valid JSON5) of a driver child: the fleet's network
    settings as :func:`contract.zenoh_bus.zenoh_config` applies them, a loopback listener of its
    own, connected to the sim."""
    queue = {"size": {p: net.tx_queue_batches for p in ("real_time", "interactive_high", "interactive_low",
                                                        "data_high", "data", "data_low")},
             "congestion_control": {"drop": {"wait_before_drop": int(round(net.drop_wait_s * 1e6))}}}
    conf: dict = {
        "mode": "peer",
        "scouting": {"multicast": {"enabled": False}},
        "listen": {"endpoints": [AGENT_LISTEN]},
        "connect": {"endpoints": [endpoint]},
        "transport": {"link": {"tx": {"lease": int(round(net.lease_s * 1000.0)), "queue": queue}},
                      "unicast": {"max_links": int(net.max_links)},
                      "shared_memory": {"enabled": bool(net.shared_memory)}},
    }
    if net.namespace:
        conf["namespace"] = net.namespace
    return conf


def _start_sim(
    sup: Supervisor, plan: SwarmPlan, palanquin: Sequence[str], listen: Sequence[str], start_timeout_s: float,
    stop: _StopSignal,
) -> tuple[Child, str]:
    """Start the sim on a free loopback port and wait until it accepts connections."""
    for attempt in range(1, PORT_ATTEMPTS + 1):
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        argv = [*palanquin, "sim", "--scenario", plan.scenario, *plan.common_args, *plan.sim_args,
                "--listen", endpoint]
        for e in listen:
            argv += ["--listen", e]
        argv += ["--out", str(plan.out)]
        name = SIM_NAME if attempt == 1 else f"{SIM_NAME}-{attempt}"
        sim = sup.start(name, argv)
        deadline = time.monotonic() + start_timeout_s
        while not tcp_accepts("127.0.0.1", port):
            if stop.signum is not None:
                raise SwarmInterrupted(stop.signum)
            if sim.exited():
                sim.reap()
                tail = sim.stderr_tail()
                if attempt < PORT_ATTEMPTS and any("in use" in line.lower() for line in tail):
                    log.warning("port %d was taken before the sim could bind it: retrying", port)
                    break
                raise _died(sim, "the sim ended before it listened")
            if time.monotonic() > deadline:
                raise SwarmError(
                    "start", f"the sim did not listen on {endpoint} within {start_timeout_s:.0f} s",
                    child=sim.name, stderr_tail=sim.stderr_tail(),
                )
            stop.wait(0.02)
        else:
            return sim, endpoint
    raise SwarmError("start", f"no free port for the sim after {PORT_ATTEMPTS} attempts")


def _check(
    sup: Supervisor, stop: _StopSignal, sim: Child, deadline: float, reason: str, what: str,
    expected: Callable[[Child], bool] = lambda child: False,
) -> None:
    """Raise if a signal came, a child other than the sim ended (unless ``expected(child)``),
    or time is up."""
    if stop.signum is not None:
        raise SwarmInterrupted(stop.signum)
    ended = sup.first_exited()
    while ended is not None:
        if ended is not sim and not expected(ended):
            raise _died(ended)
        ended = sup.first_exited()
    if sim.returncode is not None and reason == "start":
        raise _died(sim, "the sim ended before its liveliness token was seen")
    if time.monotonic() > deadline:
        raise SwarmError(reason, what)


def _died(child: Child, what: str = "") -> SwarmError:
    code = child.returncode
    how = f"killed by {signal.Signals(-code).name}" if code is not None and code < 0 else f"exit code {code}"
    msg = f"{child.name} (pid {child.pid}) ended unexpectedly, {how}" + (f": {what}" if what else "")
    return SwarmError("child_died", msg, child=child.name, returncode=code, stderr_tail=child.stderr_tail())


class _StopSignal:
    """SIGINT/SIGTERM -> ``signum`` set (only in the main thread); old handlers restored on exit."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.signum: int | None = None
        self._event = threading.Event()
        self._old: dict[int, object] = {}

    def _handler(self, signum: int, frame: object) -> None:
        self.signum = signum
        self._event.set()

    def wait(self, timeout_s: float) -> None:
        self._event.wait(timeout_s)

    def __enter__(self) -> _StopSignal:
        if self.enabled:
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)  # type: ignore[arg-type]
        self._old.clear()


def _jsonable(plan: SwarmPlan) -> dict:
    return {
        "scenario": plan.scenario, "fleet": plan.fleet, "robots": list(plan.robot_ids), "scheme": plan.scheme,
        "lockstep": plan.lockstep, "common_args": list(plan.common_args), "sim_args": list(plan.sim_args),
        "agent_args": list(plan.agent_args), "out": str(plan.out),
        "with_localization": plan.with_localization, "with_driver": plan.with_driver,
        "fleet_file": plan.fleet_file, "record": plan.record,
    }
