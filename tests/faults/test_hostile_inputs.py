"""Whatever decodable messages arrive, the agents and the simulator stay safe and recover.

In process, on the MemoryHub, through the real :class:`~agent.node.AgentNode` and
:class:`~sim.peer.SimNode` (the code the Zenoh services run): a hostile participant of the
fleet publishes, during a few steps of a running formation, any sequence of messages that
decode — pose frames, plans, iterates, commands, references, paths and scans with any step
index k, any robot index, on any robot's key or the wrong key altogether, with values from
sane to absurd. Then it falls silent. Properties:

- no agent ever returns (publishes) a command that is not finite or exceeds |u| <= u_max,
  |v| <= v_max; nothing raises; the simulated robots' states stay finite;
- from the second step after the last hostile message on, every agent runs its MPC on every
  frame again (not stopped, no neighbour data replaced by candidates): the first good frame
  may be spent re-establishing the pose source (agent/inputs.py's FrameGate);
- every message the receivers dropped is counted by reason.

Plus the particular cases the issue names: a forged Reference / Path from a robot that is not
the navigator, a pose frame or plan with k = 10^9, a restarted pose source.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Generator

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.node import AgentNode, Wait
from contract import keys
from contract.bus import MemoryBus, MemoryHub
from contract.config.scenario import ScenarioConfig, load_scenario
from contract.messages import Command, CommandMode, Iterate, Path, Plan, PoseFrame, Reference, Scan
from contract.wire import Decoder, Reason
from sim.peer import SimNode

FAR = 10**9


def _scenario(name: str, scheme: str, duration_s: float = 60.0) -> ScenarioConfig:
    sc = load_scenario(name)
    fleet = sc.fleet.with_scheme(scheme, 2 if scheme == "idmpc" else None)
    return dataclasses.replace(sc, fleet=fleet, duration_s=duration_s)


class Lab:
    """A simulator, one agent per robot and a hostile participant on one MemoryHub, stepped in
    lockstep like :func:`palanquin.runner.run`, recording what every agent commanded."""

    def __init__(self, scenario: ScenarioConfig) -> None:
        self.fleet = fleet = scenario.fleet
        self.hub = MemoryHub(ts_s=fleet.controller.ts_s)
        decoder = Decoder.for_fleet(fleet)
        self.world = SimNode(scenario, self.hub.connect(decoder))
        self.agents = [AgentNode(fleet, rid, self.hub.connect(decoder), lockstep=True) for rid in fleet.ids]
        self.hostile: MemoryBus = self.hub.connect(decoder)
        self.k = 0
        self.commands: list[dict[int, Command]] = []  # per step: robot -> the command its agent returned

    def step(self, before=(), after=()) -> dict[int, Command]:
        """One step; ``before``/``after``: (key, message) the hostile side sends around the frame."""
        self.hub.set_step(self.k)
        for key, msg in before:
            self.hostile.publish(key, msg)
        self.world.publish_frame()
        for key, msg in after:
            self.hostile.publish(key, msg)
        frames = [a.next_frame() for a in self.agents]
        out = _drive(
            [
                (i, a.step(f))
                for i, (a, f) in enumerate(zip(self.agents, frames, strict=True))
                if f is not None
            ]
        )
        self.world.advance()
        self.k += 1
        self.commands.append(out)
        return out

    def stopped(self) -> list[bool]:
        return [a._stopped for a in self.agents]

    def close(self) -> None:
        for a in self.agents:
            a.close()
        self.world.close()


def _drive(steps: list[tuple[int, Generator[Wait, None, Command]]]) -> dict[int, Command]:
    """Run step generators to completion (palanquin.runner.drive_lockstep), keeping their commands."""
    out: dict[int, Command] = {}
    pending: dict[int, tuple[Generator, Wait]] = {}

    def resume(i: int, gen: Generator) -> None:
        try:
            pending[i] = (gen, next(gen))
        except StopIteration as done:
            pending.pop(i, None)
            out[i] = done.value

    for i, gen in steps:
        resume(i, gen)
    while pending:
        ready = [i for i, (_, w) in pending.items() if w.ready()]
        for i in ready or [min(pending)]:
            resume(i, pending[i][0])
    return out


def _assert_safe(lab: Lab, cmds: dict[int, Command]) -> None:
    rc = lab.fleet.robot
    for i, c in cmds.items():
        vals = np.concatenate([c.force, c.velocity])
        assert np.all(np.isfinite(vals)), (i, c)
        assert np.abs(c.force).max() <= rc.u_max_n * (1 + 1e-3), (i, c)
        assert np.abs(c.velocity).max() <= rc.v_max_m_s * (1 + 1e-3), (i, c)
    assert np.all(np.isfinite(lab.world.sim.x))


def _assert_normal(lab: Lab, cmds: dict[int, Command], candidates_before: list[int]) -> None:
    """Every agent stepped on this frame, ran its MPC, used no candidate."""
    assert sorted(cmds) == list(range(lab.fleet.n)), (
        f"agents that did not step: {set(range(lab.fleet.n)) - set(cmds)}"
    )
    assert not any(lab.stopped()), [a.stop_reason for a in lab.agents if a._stopped]
    assert [a.counters.candidates_used for a in lab.agents] == candidates_before
    assert all(c.k == lab.world.sim.k - 1 for c in cmds.values())  # this frame's step


def _rejected(lab: Lab) -> int:
    return sum(sum(b.stats.rejected.values()) for b in [lab.world.bus, *(a.bus for a in lab.agents)])


# -- the hostile messages: anything the decoder accepts ------------------------------------------
_FINITE = st.one_of(st.floats(-5.0, 5.0), st.floats(-1e6, 1e6), st.sampled_from([0.0, 1e300, -1e300, 5e-324]))


def _arr(draw, shape) -> np.ndarray:
    n = int(np.prod(shape))
    vals = draw(st.lists(_FINITE, min_size=n, max_size=n))
    return np.array(vals, dtype=float).reshape(shape)


@st.composite
def hostile_message(draw, fleet, k_now: int):
    n, h = fleet.n, fleet.controller.horizon
    k = draw(st.one_of(st.integers(0, 2**62), st.integers(max(0, k_now - 3), k_now + 3), st.just(FAR)))
    robot = draw(st.integers(0, n - 1))
    kind = draw(st.sampled_from(["pose", "plan", "iterate", "cmd", "reference", "path", "scan"]))
    if kind == "pose":
        quality = np.array(draw(st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n)))
        seen = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
        msg = PoseFrame(
            k, draw(_FINITE), _arr(draw, (n, 2)), _arr(draw, (n,)), _arr(draw, (n, 2)), quality, seen
        )
    elif kind == "plan":
        msg = Plan(robot, k, _arr(draw, (h + 1, 4)), _arr(draw, (h, 2)))
    elif kind == "iterate":
        msg = Iterate(robot, k, draw(st.integers(0, 3)), _arr(draw, (h, 2)), _arr(draw, (2,)))
    elif kind == "cmd":
        msg = Command(robot, k, draw(st.sampled_from(list(CommandMode))), _arr(draw, (2,)), _arr(draw, (2,)))
    elif kind == "reference":
        scale = np.array(draw(st.lists(st.floats(1e-3, 1.0), min_size=h + 1, max_size=h + 1)))
        msg = Reference(robot, k, _arr(draw, (h + 1, 2)), scale)
    elif kind == "path":
        m = draw(st.integers(1, 4))
        msg = Path(draw(st.integers(-1, n - 1)), k, _arr(draw, (m, 2)))
    else:
        m = draw(st.integers(1, 5))
        rmax = draw(st.floats(0.1, 10.0))
        ranges = np.array(draw(st.lists(st.floats(0.0, rmax), min_size=m, max_size=m)))
        msg = Scan(robot, k, draw(_FINITE), rmax, _arr(draw, (m,)), ranges)
    # Any key: the message's own kind of key, of any robot, or another kind's key.
    name, rid = fleet.name, fleet.ids[draw(st.integers(0, n - 1))]
    key = draw(
        st.sampled_from(
            [
                keys.pose(name),
                keys.plan(name, rid),
                keys.iterate(name, rid),
                keys.cmd(name, rid),
                keys.reference(name),
                keys.path(name),
                keys.scan(name, rid),
                keys.laser(name, rid),
            ]
        )
    )
    return key, msg


WARM, HOSTILE, RECOVER = 3, 3, 3

_LABS: dict[str, tuple[Lab, int]] = {}


@pytest.mark.parametrize("scheme", ["sdmpc", "idmpc"])
@settings(
    max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
)
@given(data=st.data())
def test_no_sequence_of_decodable_messages_breaks_the_limits_and_good_ones_restore_normal_operation(
    scheme, data
):
    lab = Lab(_scenario("formation_acquisition", scheme))
    try:
        for _ in range(WARM):
            _assert_safe(lab, lab.step())
        for _ in range(HOSTILE):
            before = data.draw(st.lists(hostile_message(lab.fleet, lab.k), max_size=6), label="before")
            after = data.draw(st.lists(hostile_message(lab.fleet, lab.k), max_size=6), label="after")
            _assert_safe(lab, lab.step(before, after))
        _assert_safe(lab, lab.step())  # the first good frame may re-establish the source
        for _ in range(RECOVER):
            cand = [a.counters.candidates_used for a in lab.agents]
            cmds = lab.step()
            _assert_safe(lab, cmds)
            _assert_normal(lab, cmds, cand)
    finally:
        lab.close()


# -- the cases the issue names ---------------------------------------------------------------------
@pytest.mark.parametrize("scheme", ["sdmpc", "idmpc"])
def test_one_pose_frame_or_plan_far_in_the_future_is_dropped_and_costs_nothing(scheme):
    lab = Lab(_scenario("formation_acquisition", scheme))
    fleet, h = lab.fleet, lab.fleet.controller.horizon
    try:
        for _ in range(WARM):
            lab.step()
        frame = lab.agents[0].gate.last.frame
        far_frame = dataclasses.replace(frame, k=FAR)
        far_plan = Plan(0, FAR, np.zeros((h + 1, 4)), np.zeros((h, 2)))
        far_iterate = Iterate(0, FAR, 1, np.zeros((h, 2)), np.zeros(2))
        poison = [
            (keys.plan(fleet.name, fleet.ids[0]), far_plan),
            (keys.iterate(fleet.name, fleet.ids[0]), far_iterate),
        ]
        lab.step(
            before=[(keys.pose(fleet.name), far_frame)], after=poison
        )  # the frame is overwritten by the real one
        lab.step(after=[(keys.pose(fleet.name), far_frame)])  # now the far frame is the newest
        for _ in range(8):
            c2 = [a.counters.candidates_used for a in lab.agents]
            _assert_normal(lab, lab.step(), c2)
        assert [a.counters.epochs for a in lab.agents] == [0] * fleet.n
        # One step is lost (the far frame replaced the real one in the agents' latest-only queue)
        # and counted; nothing else.
        assert all(a.bus.stats.rejected[Reason.OUT_OF_WINDOW] >= 1 for a in lab.agents)
    finally:
        lab.close()


@pytest.mark.parametrize("scheme", ["sdmpc", "idmpc"])
def test_a_pose_source_that_restarts_counting_from_zero_is_followed_after_one_frame(scheme):
    lab = Lab(_scenario("formation_acquisition", scheme))
    try:
        for _ in range(30):
            lab.step()
        # The source restarts: the simulator's step counter (the frames' k) counts from 0 again.
        lab.world.sim.k = 0
        first = lab.step()
        assert first == {}, "the first frame of a new epoch is held, not stepped on"
        for _ in range(6):
            cand = [a.counters.candidates_used for a in lab.agents]
            cmds = lab.step()
            _assert_normal(lab, cmds, cand)
        assert [a.counters.epochs for a in lab.agents] == [1] * lab.fleet.n
    finally:
        lab.close()


def test_forged_references_and_paths_from_a_robot_that_is_not_the_navigator_are_dropped_and_counted():
    sc = _scenario("maze", "sdmpc")
    lab = Lab(sc)
    fleet, h = lab.fleet, lab.fleet.controller.horizon
    nav = fleet.index(fleet.navigation.mapper)
    impostor = next(i for i in range(fleet.n) if i != nav)
    try:
        for _ in range(3):
            lab.step()
        far_away = np.full((h + 1, 2), 50.0)
        forged = [
            (keys.reference(fleet.name), Reference(impostor, lab.k, far_away, np.ones(h + 1))),
            (keys.path(fleet.name), Path(impostor, lab.k, far_away[:3])),
        ]
        for _ in range(3):
            cand = [a.counters.candidates_used for a in lab.agents]
            cmds = lab.step(before=forged, after=forged)
            _assert_safe(lab, cmds)
            _assert_normal(lab, cmds, cand)
        for i, a in enumerate(lab.agents):
            if i != nav:
                assert a.bus.stats.rejected[Reason.NOT_SOURCE] >= 6, (i, a.bus.stats.rejected)
        # The formation follows the navigator's reference, not the forged one 50 m away.
        com = lab.world.sim.positions.mean(axis=0)
        assert np.linalg.norm(com - 50.0) > 40.0
    finally:
        lab.close()


def test_the_simulator_drops_a_command_whose_header_names_another_robot_and_counts_it():
    lab = Lab(_scenario("formation_acquisition", "sdmpc"))
    fleet = lab.fleet
    try:
        for _ in range(WARM):
            lab.step()
        r1, r3 = fleet.index("r1"), fleet.index("r3")
        x3 = lab.world.sim.positions[r3].copy()
        forged = Command(r3, lab.k, CommandMode.FORCE, np.array([-10.0, 10.0]), np.zeros(2))
        for _ in range(5):
            forged = dataclasses.replace(forged, k=lab.k)
            lab.step(before=[(keys.cmd(fleet.name, fleet.ids[r1]), forged)])
        assert lab.world.bus.stats.rejected[Reason.BAD_HEADER] == 5
        # r3 kept following its own agent: it did not pick up the (-10, 10) N push.
        assert np.all(np.abs(lab.world.recorder.forces[-1][:, r3] - lab.commands[-1][r3].force) < 1e-9)
        assert np.linalg.norm(lab.world.sim.positions[r3] - x3) < 0.5
    finally:
        lab.close()


def test_a_robot_whose_agent_is_gone_is_stopped_by_the_drive_watchdog_not_driven_on():
    lab = Lab(_scenario("formation_acquisition", "sdmpc"))
    fleet = lab.fleet
    try:
        for _ in range(10):
            lab.step()
        victim = fleet.index("r2")
        agent = lab.agents.pop(victim)  # the agent dies: its token goes, its commands stop
        agent.close()
        v_before = np.abs(lab.world.sim.velocities[victim]).max()
        for _ in range(15):
            lab.step()
        v = lab.world.sim.velocities[victim]
        assert np.abs(v).max() < 0.05 * max(v_before, 0.1), (v_before, v)
        assert lab.world.watchdog_stops >= 1
        assert np.abs(lab.world.sim.velocities).max() <= fleet.robot.v_max_m_s
    finally:
        lab.close()


def test_the_swarm_reports_outages_and_every_agents_rejected_inputs_by_reason():
    from contract.messages import Telemetry
    from palanquin.swarm import TelemetryLog

    log = TelemetryLog(["r1", "r2"])
    by_reason = [0] * len(Reason)
    for k in range(30):
        for i in (0, 1):
            if i == 1 and 10 <= k < 16:  # r2 silent (stalled) for 6 steps
                continue
            stopped = i == 0 and 11 <= k < 17  # r1 held meanwhile
            if i == 0 and k == 20:
                by_reason[Reason.OUT_OF_WINDOW - 1] = 2
            log.add(Telemetry(i, k, stopped=stopped, rejected=tuple(by_reason) if i == 0 else ()), k)
    # r2 restarted: its counters (and sequence numbers) from 0 again
    log.add(Telemetry(1, 30, rejected=(0,) * (Reason.NOT_SOURCE - 1) + (3,)), 0)
    out = {(o["robot"], o["from_k"], o["to_k"], o["silent_steps"]) for o in log.outages()}
    assert out == {("r1", 11, 16, 0), ("r2", 10, 15, 6)}
    assert log.rejected() == {"OUT_OF_WINDOW": 2, "NOT_SOURCE": 3}
    assert log.figures()["rejected_by_agents"] == log.rejected()
