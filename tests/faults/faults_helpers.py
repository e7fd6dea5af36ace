"""Helpers of the fault tests: real ``palanquin sim`` / ``palanquin agent`` processes on real
Zenoh sessions on 127.0.0.1 (multicast scouting off, free ports), each child in its own process
group and always ended, and a listener (our own :class:`ZenohBus`) that collects every robot's
telemetry and commands so that conditions can be awaited with deadlines."""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from contract import keys
from contract.config.fleet import FleetConfig
from contract.config.network import NetworkConfig
from contract.messages import Command, PoseFrame, Telemetry
from contract.wire import Decoder
from contract.zenoh_bus import ZenohBus
from tests.waiting import wait_for

PALANQUIN = (sys.executable, "-m", "palanquin.cli")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_open(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False



class Child:
    """One child process in its own process group, output in ``log_dir/<name>.log``."""

    def __init__(self, name: str, argv: list[str], log_dir: Path) -> None:
        self.name = name
        self.argv = argv
        self.log_path = log_dir / f"{name}.log"
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with self.log_path.open("ab") as out:
            self.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                         env=env, start_new_session=True)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill_group(self, sig: int = signal.SIGKILL) -> None:
        try:
            os.killpg(self.proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-3000:]
        except OSError:
            return ""


class Children:
    """The children of one test; :meth:`close` ends every one of them (TERM, then KILL)."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.all: list[Child] = []

    def start(self, name: str, *args: str) -> Child:
        child = Child(name, [*PALANQUIN, *args], self.log_dir)
        self.all.append(child)
        return child

    def logs(self) -> str:
        return "\n".join(f"--- {c.name} (rc {c.proc.poll()}) ---\n{c.log()}" for c in self.all)

    def close(self) -> None:
        for c in self.all:
            if c.alive():
                c.kill_group(signal.SIGTERM)
        deadline = time.monotonic() + 5.0
        for c in self.all:
            try:
                c.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
            c.kill_group(signal.SIGKILL)  # the leader or anything it left in its group
            c.proc.wait()


class Listener:
    """Our own Zenoh session on the swarm: every robot's telemetry and commands, by robot index,
    and the pose frames' step k (times on ``time.monotonic``)."""

    def __init__(self, fleet: FleetConfig, connect: str) -> None:
        net = NetworkConfig()
        self.fleet = fleet
        self.n = fleet.n
        self.bus = ZenohBus.open(net, Decoder.for_fleet(fleet), listen=["tcp/127.0.0.1:0"], connect=[connect])
        self.tele_sub = self.bus.subscribe(keys.telemetry(fleet.name, "*"), depth=4096)
        self.cmd_sub = self.bus.subscribe(keys.cmd(fleet.name, "*"), depth=4096)
        self.pose_sub = self.bus.subscribe(keys.pose(fleet.name), depth=4096)
        self.telemetry: list[list[tuple[float, Telemetry]]] = [[] for _ in range(fleet.n)]
        self.commands: list[list[tuple[float, Command]]] = [[] for _ in range(fleet.n)]
        self.frames: list[tuple[float, int]] = []  # (arrival, k) of every pose frame
        self.stamp_origin_s: float | None = None  # capture time - k T_s: the sim's wall clock at k = 0
        self.frame_speeds: list[float] = []  # the fastest robot of each of those frames [m/s]
        self.frame_com: np.ndarray | None = None  # the robots' centroid in the newest full frame [m]

    def pump(self, max_wait_s: float = 0.1) -> None:
        """Take what has arrived (waiting up to ``max_wait_s`` for something)."""
        self.bus.wait([self.tele_sub, self.cmd_sub, self.pose_sub], self.bus.now_s() + max_wait_s)
        now = time.monotonic()
        for r in self.tele_sub.take():
            if isinstance(r.msg, Telemetry) and 0 <= r.msg.robot < self.fleet.n:
                self.telemetry[r.msg.robot].append((now, r.msg))
        for r in self.cmd_sub.take():
            if isinstance(r.msg, Command) and 0 <= r.msg.robot < self.fleet.n:
                self.commands[r.msg.robot].append((now, r.msg))
        for r in self.pose_sub.take():
            if isinstance(r.msg, PoseFrame):
                self.frames.append((now, r.msg.k))
                if self.stamp_origin_s is None and r.msg.k < 10**6:
                    self.stamp_origin_s = r.msg.capture_time_s - r.msg.k * self.fleet.controller.ts_s
                self.frame_speeds.append(float(np.linalg.norm(r.msg.velocities, axis=1).max()))
                if r.msg.seen.all() and r.msg.k < 10**6:  # not our own far-future frame
                    self.frame_com = r.msg.positions.mean(axis=0)

    def last(self, i: int) -> Telemetry | None:
        return self.telemetry[i][-1][1] if self.telemetry[i] else None

    def k_now(self) -> int:
        """The newest step k any robot has reported (the current pose source's count)."""
        return max(m.k for m in (self.last(i) for i in range(self.n)) if m is not None)

    def newest_frame_k(self, t_s: float) -> int:
        """The step k of the newest pose frame that had arrived by ``t_s``."""
        return max(k for t, k in self.frames if t <= t_s)

    def sim_k_at(self, t_s: float) -> int:
        """The simulator's step at ``t_s`` (``time.monotonic``), from the frames' stamps (the
        simulator's wall clock at k = 0 plus k T_s), not from the newest frame that had arrived by
        then: on a loaded host the camera -> localizer pipeline runs seconds behind."""
        assert self.stamp_origin_s is not None, "no pose frame has come yet"
        wall_s = t_s + (time.time() - time.monotonic())
        return int((wall_s - self.stamp_origin_s) // self.fleet.controller.ts_s)

    def com_error_m(self, goal_m: np.ndarray) -> float:
        """||centroid of the newest full frame - goal|| [m] (inf before one has come)."""
        return float("inf") if self.frame_com is None else float(np.linalg.norm(self.frame_com - goal_m))

    def standing_since(self, t_s: float, speed_m_s: float, frames: int = 3) -> bool:
        """Whether the last ``frames`` pose frames after ``t_s`` show every robot slower than
        ``speed_m_s`` (the frames' own velocities: a camera's finite differences, or the truth)."""
        recent = [v for (t, _), v in zip(self.frames, self.frame_speeds, strict=True) if t >= t_s][-frames:]
        return len(recent) == frames and max(recent) < speed_m_s

    def running_since(self, t_s: float, robots=None) -> float | None:
        """When every robot (of ``robots``) had sent a not-stopped telemetry after ``t_s`` (the
        latest of their first ones), or None."""
        firsts = []
        for i in range(self.n) if robots is None else robots:
            t = next((t for t, m in self.telemetry[i] if t >= t_s and not m.stopped), None)
            if t is None:
                return None
            firsts.append(t)
        return max(firsts)

    def stopped_since(self, t_s: float, robots) -> float | None:
        """When every robot of ``robots`` had sent a stopped telemetry after ``t_s``, or None."""
        firsts = []
        for i in robots:
            t = next((t for t, m in self.telemetry[i] if t >= t_s and m.stopped), None)
            if t is None:
                return None
            firsts.append(t)
        return max(firsts)

    def zero_since(self, t_s: float, robots) -> float | None:
        """When every robot of ``robots`` had commanded zero after ``t_s``, from then on."""
        firsts = []
        for i in robots:
            cmds = [(t, c) for t, c in self.commands[i] if t >= t_s]
            t_zero = None
            for t, c in cmds:
                zero = not np.any(c.velocity) and not np.any(c.force)
                if zero and t_zero is None:
                    t_zero = t
                elif not zero:
                    t_zero = None
            if t_zero is None:
                return None
            firsts.append(t_zero)
        return max(firsts)

    def await_running(self, t_s: float, timeout_s: float, what: str, robots=None) -> float:
        wait_for(lambda: self.running_since(t_s, robots) is not None, timeout_s, what, poll=self.pump)
        return self.running_since(t_s, robots)

    def run_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.pump()

    def since(self, i: int, t_s: float) -> list[Telemetry]:
        return [m for t, m in self.telemetry[i] if t >= t_s]

    def commands_since(self, i: int, t_s: float) -> list[Command]:
        return [m for t, m in self.commands[i] if t >= t_s]

    def close(self) -> None:
        self.bus.close()


def read_trace(path: Path) -> tuple[dict[int, float], dict[int, np.ndarray], dict[int, np.ndarray]]:
    """Per step k of a run's trace.csv: ||COM - reference|| [m], the robots' velocities (N, 2)
    [m/s] and positions (N, 2) [m]."""
    err: dict[int, float] = {}
    vel: dict[int, list] = {}
    pos: dict[int, list] = {}
    with path.open() as fh:
        for row in csv.DictReader(fh):
            k = int(row["k"])
            err[k] = float(
                np.hypot(float(row["com_x"]) - float(row["ref_x"]), float(row["com_y"]) - float(row["ref_y"]))
            )
            vel.setdefault(k, []).append((float(row["vx"]), float(row["vy"])))
            pos.setdefault(k, []).append((float(row["x"]), float(row["y"])))
    return err, {k: np.array(v) for k, v in vel.items()}, {k: np.array(p) for k, p in pos.items()}


def gaps_m(pos: dict[int, np.ndarray], diameter_m: float) -> dict[int, float]:
    """The smallest rim-to-rim gap between two robots per step k [m] (< 0: overlapping)."""
    out = {}
    for k, p in pos.items():
        d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.where(np.eye(len(p), dtype=bool), np.inf, 0.0)
        out[k] = float(d.min() - diameter_m)
    return out


def phase_gaps(rows: list[dict], gaps: dict[int, float]) -> None:
    """Each row's smallest gap [m] over its steps, from its ``k_from`` to the next row's (in place)."""
    starts = [r["k_from"] for r in rows] + [max(gaps) + 1]
    for row, k0, k1 in zip(rows, starts, starts[1:], strict=False):
        inside = [g for k, g in gaps.items() if k0 <= k < max(k1, k0 + 1)]
        row["min_gap_m"] = round(min(inside), 3) if inside else None


def write_zenoh_peer_file(path: Path, connect: list[str]) -> Path:
    """A peer that listens nowhere and learns no other endpoints (gossip off): it talks only over
    the links it opens itself (``connect``), so everything it says and hears takes those links."""
    conf = {
        "mode": "peer",
        "listen": {"endpoints": []},
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": 3000, "queue": {
            "size": {p: 16 for p in ("control", "real_time", "interactive_high", "interactive_low",
                                     "data_high", "data", "data_low", "background")},
            "congestion_control": {"drop": {"wait_before_drop": 10000}}}}}},
    }
    path.write_text(json.dumps(conf, indent=2))
    return path


def write_rows(rows: list[dict], tmp_path: Path) -> None:
    """The matrix rows into ``tmp_path/fault_matrix.json``, and merged into the file named by
    ``PALANQUIN_FAULT_MATRIX`` when set (the other tests' rows stay; docs/results.md's table)."""
    (tmp_path / "fault_matrix.json").write_text(json.dumps(rows, indent=2))
    dump = os.environ.get("PALANQUIN_FAULT_MATRIX")
    if dump:
        path = Path(dump)
        old = json.loads(path.read_text()) if path.is_file() else []
        ours = {(r["scheme"], r["fault"]) for r in rows}
        path.write_text(json.dumps([r for r in old if (r["scheme"], r["fault"]) not in ours] + rows, indent=2)
                        + "\n")
