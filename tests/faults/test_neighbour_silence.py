"""The agent's two rules for a formation member that cannot follow its plan (agent/node.py), in
process on the MemoryHub: a present neighbour whose agent has gone silent, and a fleet driven by
``palanquin drive`` with one robot's driver gone.

The silence rule against a model of it: pose frames come with gaps of 1 to 8 steps (a stalled
camera: nobody steps in between), neighbour r2's command of each frame arrives 0, 1 or 2 steps
late (a slow link) or, from some frame on, never (a stall). The agent must call r2 silent
exactly when the first of its own steps after the newest step r2 commanded lies more than
``network.neighbour_silence_s`` before the current one, and never without a stall.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.node import AgentNode
from contract import keys
from contract.bus import MemoryHub
from contract.config.scenario import load_scenario
from contract.messages import Command, CommandMode
from contract.wire import Decoder

FLEET = load_scenario("formation_acquisition").fleet


class Net:
    """An agent (r1, real-time rules) and the other robots' agents as bare buses on one hub."""

    def __init__(self) -> None:
        self.hub = MemoryHub(ts_s=FLEET.controller.ts_s)
        decoder = Decoder.for_fleet(FLEET)
        self.node = AgentNode(FLEET, "r1", self.hub.connect(decoder), lockstep=False)
        self.others = {rid: self.hub.connect(decoder) for rid in FLEET.ids[1:]}
        self.tokens = {rid: bus.declare_token(keys.alive(FLEET.name, "agent", rid))
                       for rid, bus in self.others.items()}

    def command(self, rid: str, k: int) -> None:
        cmd = Command(FLEET.index(rid), k, CommandMode.VELOCITY, np.zeros(2), np.zeros(2))
        self.others[rid].publish(keys.cmd(FLEET.name, rid), cmd)

    def close(self) -> None:
        self.node.close()
        for bus in self.others.values():
            bus.close()


@settings(max_examples=25, deadline=None)
@given(
    gaps=st.lists(st.integers(1, 8), min_size=12, max_size=12),  # steps between pose frames
    delays=st.lists(st.integers(0, 2), min_size=12, max_size=12),  # r2's commands arrive this late
    stall_at=st.one_of(st.none(), st.integers(1, 11)),  # r2 commands nothing from this frame on
)
def test_a_neighbour_is_silent_exactly_when_its_newest_command_is_stale(gaps, delays, stall_at):
    net = Net()
    ts, limit = FLEET.controller.ts_s, FLEET.network.neighbour_silence_s
    frames = list(np.cumsum([0, *gaps]))  # the steps with a pose frame: everyone steps on those
    try:
        due: dict[int, list[int]] = {}  # step -> r2's commands arriving then
        newest = frames[0]  # the newest of r2's commands to have arrived (counted from the start)
        done: list[int] = []  # the steps the agent did
        for f, k in enumerate(frames):
            for j in range(frames[max(f - 1, 0)] + (f > 0), k + 1):
                net.hub.set_step(j)
                for late in due.pop(j, []):
                    net.command("r2", late)
                    newest = max(newest, late)  # the newest step commanded, in whatever order
            silent = [FLEET.ids[i] for i in net.node.silent_neighbours(k)]
            unanswered = [d for d in done if d > newest]
            expect = bool(unanswered) and (k - unanswered[0]) * ts > limit + 1e-9
            assert silent == (["r2"] if expect else []), (k, done[-3:], newest, silent)
            if stall_at is None:  # a slow link, a gap in the frames: never silent
                assert silent == []
            net.node.step_done(k)  # as _stop_reason does after asking
            done.append(k)
            for rid in ("r3", "r4"):  # the others command this step at once
                net.command(rid, k)
            if stall_at is None or f < stall_at:
                due.setdefault(k + delays[min(f, len(delays) - 1)], []).append(k)
                if delays[min(f, len(delays) - 1)] == 0:
                    net.command("r2", due[k].pop())
                    newest = k
    finally:
        net.close()


def test_a_stalled_neighbour_is_silent_after_the_limit_and_heard_again_at_its_first_command():
    net = Net()
    n_limit = int(round(FLEET.network.neighbour_silence_s / FLEET.controller.ts_s))
    try:
        for k in range(5):
            for rid in FLEET.ids[1:]:
                net.command(rid, k)
            assert net.node.silent_neighbours(k) == []
            net.node.step_done(k)
        k = 5
        while not net.node.silent_neighbours(k):  # r3 stalls after its command of step 4
            net.command("r2", k)
            net.command("r4", k)
            net.node.step_done(k)
            k += 1
        assert net.node.silent_neighbours(k) == [FLEET.index("r3")]
        assert k == 5 + n_limit + 1  # the first step more than the limit after step 5, unanswered
        net.node.step_done(k)
        net.command("r3", k)  # it is back
        assert net.node.silent_neighbours(k + 1) == []
        # Its token gone (the lease) and back: it starts afresh, not silent at once.
        net.tokens["r3"].undeclare()
        assert FLEET.index("r3") not in net.node.silent_neighbours(k + 20)
        net.tokens["r3"] = net.others["r3"].declare_token(keys.alive(FLEET.name, "agent", "r3"))
        net.node.step_done(k + 20)
        assert FLEET.index("r3") not in net.node.silent_neighbours(k + 21)
    finally:
        net.close()


def test_once_a_driver_is_seen_every_robots_driver_is_needed():
    net = Net()
    try:
        assert net.node.drivers_present()  # no drivers at all: the simulator drives the robots
        drivers = {rid: net.others.get(rid, net.node.bus).declare_token(keys.alive(FLEET.name, "driver", rid))
                   for rid in FLEET.ids}
        assert net.node.drivers_present() and net.node.driven
        drivers["r2"].undeclare()  # killed: its token goes
        assert not net.node.drivers_present()
        drivers["r2"] = net.others["r2"].declare_token(keys.alive(FLEET.name, "driver", "r2"))
        assert net.node.drivers_present()
        for token in drivers.values():
            token.undeclare()
        assert not net.node.drivers_present()  # a fleet once driven stays driven
    finally:
        net.close()
