"""``palanquin replay``: a recording's raw channels back onto Zenoh, and the new plans compared.

:func:`read_raw` reads the raw channels of an MCAP file written by :mod:`.recorder` (encoding
``palanquin-wire-v*``) in log-time order, with the liveliness tokens it saw. :func:`replay`
publishes the selected messages byte for byte on their keys, either

- at their recorded timing (``speed`` times faster), or
- **stepwise in lockstep**: before the first message of a later step than the newest pose
  frame's k (the next step's scans, say), it waits until every robot whose commands are not
  replayed (the agents under test) has sent its command for step k — the simulator's own
  barrier — so that agents on any machine, at any load, see exactly the inputs of the
  recorded run in the same order.

``for_agents`` replays what the agents took in (pose frames, the mission path, scans, images,
plate truth, everything a service other than an agent sent) and leaves out what the agents sent
(plans, iterates, commands, telemetry, the navigator's reference, path and map, probes): fresh
agents connected to the replayer then compute their own plans, which :class:`Comparison`
matches by key, step and round with the recorded ones (largest absolute difference of every
array). The liveliness tokens of the recorded services other than agents and tools (the
simulator's, say) are declared while the replay runs, so agents started with ``--scenario``
leave when it ends.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from contract import keys
from contract.bus import Bus
from contract.config.fleet import FleetConfig
from contract.messages import Command, Iterate, Map, Message, Plan, PoseFrame, Reference
from contract.messages import Path as PathMsg
from contract.wire import Decoder, Envelope
from palanquin.recording.recorder import LIVELINESS_TOPIC

log = logging.getLogger("palanquin.replay")

AGENT_KINDS = frozenset({"plan", "iterate", "cmd", "telemetry", "probe_ping", "probe_pong"})
NAVIGATOR_TYPES = (Reference, PathMsg, Map)  # sent by the mapping robot's agent when robot >= 0
COMPARED = (Plan, Iterate, Command)


@dataclass(frozen=True)
class RawMessage:
    key: str
    data: bytes
    log_time_ns: int
    env: Envelope | None  # None: the bytes do not decode for this fleet


def read_raw(path: Path, fleet: FleetConfig) -> tuple[list[RawMessage], set[str]]:
    """The raw messages of a recording in log-time order, and every liveliness token it saw."""
    decoder = Decoder.for_fleet(fleet)
    out: list[RawMessage] = []
    tokens: set[str] = set()
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            if channel.message_encoding.startswith("palanquin-wire"):
                got = decoder.decode(message.data)
                out.append(RawMessage(channel.topic, bytes(message.data), message.log_time,
                                      got if isinstance(got, Envelope) else None))
            elif channel.topic == LIVELINESS_TOPIC:
                import json

                event = json.loads(message.data)
                if event.get("alive"):
                    tokens.add(str(event["key"]))
    return out, tokens


def sent_by_agent(m: RawMessage) -> bool:
    """Whether an agent sent this message (what fresh agents will send themselves)."""
    info = keys.parse(m.key)
    if info is None:
        return False
    if info.kind in AGENT_KINDS:
        return True
    return m.env is not None and isinstance(m.env.msg, NAVIGATOR_TYPES) and m.env.msg.robot >= 0


def select(messages: Sequence[RawMessage], *, only: Sequence[str] = (), exclude: Sequence[str] = (),
           for_agents: bool = False) -> list[RawMessage]:
    """The messages to publish: matching one of ``only`` (all if empty), none of ``exclude``,
    and not sent by an agent if ``for_agents``."""
    chosen = []
    for m in messages:
        if only and not any(keys.intersects(e, m.key) for e in only):
            continue
        if any(keys.intersects(e, m.key) for e in exclude):
            continue
        if for_agents and sent_by_agent(m):
            continue
        chosen.append(m)
    return chosen


def _ident(key: str, msg: Message) -> tuple[str, int, int]:
    return key, int(msg.k), int(getattr(msg, "iteration", 0))


def _arrays(msg: Message) -> list[np.ndarray]:
    if isinstance(msg, Plan):
        return [msg.states, msg.inputs]
    if isinstance(msg, Iterate):
        return [msg.du, msg.v_prev]
    if isinstance(msg, Command):
        return [msg.force, msg.velocity]
    return []


@dataclass
class Comparison:
    """New plans, iterates and commands against the recorded ones, by (key, k, round)."""

    recorded: dict[tuple[str, int, int], Message]
    new: dict[tuple[str, int, int], Message] = field(default_factory=dict)

    @classmethod
    def of(cls, messages: Sequence[RawMessage]) -> Comparison:
        rec = {}
        for m in messages:
            if m.env is not None and isinstance(m.env.msg, COMPARED):
                rec.setdefault(_ident(m.key, m.env.msg), m.env.msg)
        return cls(rec)

    def add(self, key: str, msg: Message) -> None:
        if isinstance(msg, COMPARED):
            self.new.setdefault(_ident(key, msg), msg)

    def report(self) -> dict:
        """``compared``, ``missing`` (recorded, not sent anew), ``extra``, ``max_abs_diff`` overall
        and per kind of key (plan, iterate, cmd)."""
        per_kind: dict[str, dict] = {}
        worst = 0.0
        for ident, old in self.recorded.items():
            info = keys.parse(ident[0])
            kind = per_kind.setdefault(info.kind if info else ident[0],
                                       {"compared": 0, "missing": 0, "max_abs_diff": 0.0})
            new = self.new.get(ident)
            if new is None:
                kind["missing"] += 1
                continue
            diff = max((float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) if np.size(a) else 0.0)
                       for a, b in zip(_arrays(old), _arrays(new), strict=True))
            kind["compared"] += 1
            kind["max_abs_diff"] = max(kind["max_abs_diff"], diff)
            worst = max(worst, diff)
        return {
            "compared": sum(v["compared"] for v in per_kind.values()),
            "missing": sum(v["missing"] for v in per_kind.values()),
            "extra": len(set(self.new) - set(self.recorded)),
            "max_abs_diff": worst,
            "per_kind": per_kind,
        }


def _robot_index(fleet: FleetConfig, key: str) -> int | None:
    info = keys.parse(key)
    if info is None or info.owner not in fleet.ids:
        return None
    return fleet.ids.index(info.owner)


def replay(bus: Bus, fleet: FleetConfig, messages: Sequence[RawMessage], *, lockstep: bool,
           speed: float = 1.0, tokens: Sequence[str] = (), compare: Comparison | None = None,
           stop: threading.Event | None = None, start_timeout_s: float = 60.0,
           step_timeout_s: float | None = None, wait_for: Sequence[str] = ()) -> dict:
    """Publish ``messages`` on ``bus``; returns figures (and the comparison's report).

    Parameters
    ----------
    lockstep : bool
        Stepwise: before the first message of a step after the newest pose frame's, wait for the
        commands of that frame's step from every robot whose commands are not among ``messages`` (at most
        ``step_timeout_s``, default the fleet's ``network.lockstep_timeout_s``). Else at the
        recorded timing divided by ``speed``.
    tokens : sequence of str
        Liveliness tokens to declare while replaying (the recorded simulator's, say).
    compare : Comparison, optional
        Collects the plans, iterates and commands sent anew, for its report.
    wait_for : sequence of str
        Liveliness token keys that must be present before the first message (in lockstep the
        tokens of the agents under test are waited for anyway).

    Raises
    ------
    TimeoutError
        What was waited for at the start did not appear within ``start_timeout_s``.
    """
    stop = stop or threading.Event()
    step_timeout_s = fleet.network.lockstep_timeout_s if step_timeout_s is None else step_timeout_s
    replayed_cmd = {i for m in messages if keys.parse(m.key) is not None and keys.parse(m.key).kind == "cmd"
                    for i in [_robot_index(fleet, m.key)] if i is not None}
    live = [i for i in range(fleet.n) if i not in replayed_cmd]  # robots whose agents run now
    cmds = bus.subscribe(keys.cmd(fleet.name, "*"), depth=1 << 14)
    outputs = [bus.subscribe(keys.plan(fleet.name, "*"), depth=1 << 14),
               bus.subscribe(keys.iterate(fleet.name, "*"), depth=1 << 16)]
    alive = bus.watch_alive(keys.alive_all(fleet.name))
    held = [bus.declare_token(t) for t in tokens]
    got_cmd: dict[int, set[int]] = {}
    got_plan: dict[int, set[int]] = {}
    figures = {"published": 0, "steps": 0, "steps_timed_out": 0, "wall_time_s": 0.0}

    def collect() -> None:
        for r in cmds.take():
            if isinstance(r.msg, Command):
                got_cmd.setdefault(r.msg.k, set()).add(r.msg.robot)
                if compare is not None:
                    compare.add(r.key, r.msg)
        for sub in outputs:
            for r in sub.take():
                if isinstance(r.msg, Plan):
                    got_plan.setdefault(r.msg.k, set()).add(r.msg.robot)
                if compare is not None:
                    compare.add(r.key, r.msg)

    def wait_commands(k: int) -> bool:
        deadline = bus.now_s() + step_timeout_s
        while not set(live) <= got_cmd.get(k, set()):
            if stop.is_set() or bus.now_s() >= deadline:
                return False
            bus.wait([cmds], min(deadline, bus.now_s() + 0.1))
            collect()
        return True

    t_start = time.monotonic()
    try:
        # The start barrier: every agent under test (lockstep) and whatever else was asked for.
        wanted = set(wait_for) | ({keys.alive(fleet.name, "agent", fleet.ids[i]) for i in live}
                                  if lockstep else set())
        deadline = bus.now_s() + start_timeout_s
        while not wanted <= set(alive.alive()):
            if stop.is_set() or bus.now_s() >= deadline:
                raise TimeoutError(f"not present after {start_timeout_s:.0f} s: "
                                   f"{', '.join(sorted(wanted - set(alive.alive())))}")
            bus.wait([alive], min(deadline, bus.now_s() + 0.2))
        t0_ns = messages[0].log_time_ns if messages else 0
        t0_wall = bus.now_s()
        last_k: int | None = None  # the step of the newest pose frame sent
        waited = False  # whether its commands have been waited for
        for m in messages:
            if stop.is_set():
                break
            frame = m.env is not None and isinstance(m.env.msg, PoseFrame)
            later = m.env is not None and last_k is not None and m.env.msg.k > last_k
            if lockstep and later and live and not waited:  # the first message of the next step
                figures["steps_timed_out"] += int(not wait_commands(last_k))
                waited = True
            elif not lockstep:
                due = t0_wall + (m.log_time_ns - t0_ns) * 1e-9 / speed
                while bus.now_s() < due and not stop.is_set():
                    bus.wait([cmds], due)
                    collect()
            if frame:
                last_k, waited = m.env.msg.k, False
                figures["steps"] += 1
            bus.publish_raw(m.key, m.data)
            figures["published"] += 1
            collect()
        if lockstep and live and last_k is not None and not waited:
            figures["steps_timed_out"] += int(not wait_commands(last_k))
        # What the agents still send for the last step is collected too: a plan may arrive after its
        # command (another publisher), so for half a second, or until every live robot's plan of the
        # last step is in (SDMPC in lockstep: the usual case, which then costs no wait).
        end = bus.now_s() + 0.5
        while bus.now_s() < end and not (last_k is not None and set(live) <= got_plan.get(last_k, set())):
            bus.wait([cmds, *outputs], end)
            collect()
        collect()
    finally:
        for t in held:
            t.undeclare()
        cmds.close()
        for sub in outputs:
            sub.close()
        alive.close()
    figures["wall_time_s"] = time.monotonic() - t_start
    if compare is not None:
        figures["comparison"] = compare.report()
    return figures


def iter_keys(messages: Sequence[RawMessage]) -> Iterator[str]:
    seen: set[str] = set()
    for m in messages:
        if m.key not in seen:
            seen.add(m.key)
            yield m.key
