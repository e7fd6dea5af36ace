"""The in-process runner: a scenario in one process, lockstep, every robot its own agent.

It wires the simulator peer (:class:`sim.peer.SimNode`) and one :class:`agent.node.AgentNode`
per robot to a deterministic in-memory network (:class:`contract.bus.MemoryHub`) and drives
them step by step. Every message goes through the wire codec, exactly as on Zenoh, and the
agents run the same code as ``palanquin agent``: the Zenoh swarm in lockstep reproduces
these trajectories.
"""

from __future__ import annotations

import time
from collections.abc import Generator, Iterable
from pathlib import Path

import numpy as np

from agent.node import AgentNode, Wait
from contract.bus import Fault, MemoryHub
from contract.config.scenario import ScenarioConfig
from contract.wire import Decoder
from sim.peer import Measure, SimNode
from sim.record import RunResult

__all__ = ["RunResult", "drive_lockstep", "run"]


def run(
    scenario: ScenarioConfig,
    *,
    duration_s: float | None = None,
    faults: Iterable[Fault] = (),
    seed: int = 0,
    measure: Measure | None = None,
    record: Path | None = None,
    settle_s: float | None = None,
) -> RunResult:
    """Run ``scenario`` with the scheme of its fleet's controller section.

    ``faults`` delay or drop messages on the in-memory network (deterministic for ``seed``).
    ``measure`` (truth frame -> measured frame) puts localization in the loop: the agents get
    what it returns, the evidence stays the truth. For the simulator's rendered camera and the
    localizer: ``run(scenario, measure=palanquin.sim_service.rendered_localization(scenario).measure)``.
    ``record``: an MCAP file that gets every message on the network, as ``palanquin record``
    writes it (docs/recording.md); the clock in the headers is the virtual one, k T_s.
    ``settle_s``: end the run once the formation's COM has stayed within 0.05 m of the mission's
    goal, at rest (every robot slower than 1 cm/s), for this long (None: run the whole duration).
    """
    fleet = scenario.fleet
    ts = fleet.controller.ts_s
    steps = int(round((duration_s or scenario.duration_s) / ts))
    hub = MemoryHub(ts_s=ts, seed=seed, faults=faults)
    decoder = Decoder.for_fleet(fleet)
    world = SimNode(scenario, hub.connect(decoder), measure=measure)
    agents = [AgentNode(fleet, rid, hub.connect(decoder), lockstep=True) for rid in fleet.ids]
    recording = tap = None
    if record is not None:
        from palanquin.recording.recorder import Recording, Tap

        plate = scenario.plate
        recording = Recording(Path(record), fleet, plate_size_m=None if plate is None else plate.size_m,
                              plate_thickness_m=None if plate is None else plate.thickness_m)
        tap = Tap(hub.connect(decoder, queue_depth=fleet.recording.queue_depth), fleet, recording)
    t0 = time.perf_counter()
    goal, settled, need = scenario.reference.com_m, 0, None if settle_s is None else int(round(settle_s / ts))
    try:
        for k in range(steps):
            hub.set_step(k)
            world.publish_frame()
            frames = [a.next_frame() for a in agents]
            drive_lockstep([a.step(f) for a, f in zip(agents, frames, strict=True) if f is not None])
            world.advance()
            if tap is not None:
                tap.drain()
            if need is not None:
                sim = world.sim
                near = np.linalg.norm(sim.positions.mean(axis=0) - goal) <= 0.05
                settled = settled + 1 if near and np.abs(sim.velocities).max() < 0.01 else 0
                if settled >= need:
                    steps = k + 1
                    break
        hub.set_step(steps)
        result = world.result(time.perf_counter() - t0)
        result.navigation = navigation_report(agents)
        for a in agents:
            a.close()
        world.close()
        if tap is not None:
            tap.drain()
    finally:
        if recording is not None:
            recording.close()
    return result


def navigation_report(agents: list[AgentNode]) -> dict | None:
    """What the mapping robot's navigator knows that the ground truth does not: whether its last
    plan found a path, how many plans failed, how many replans had no room to brake."""
    nav = next((a.navigator for a in agents if a.navigator is not None), None)
    if nav is None:
        return None
    return {
        "no_path": bool(nav.no_path),
        "planner_failures": int(nav.planner_failures),
        "replans": int(nav.replans),
        "lead_in_misses": int(nav.lead_in_misses),
        "junction_violations": int(nav.timer.junction_violations),
    }


def drive_lockstep(steps: list[Generator[Wait, None, object]]) -> None:
    """Run step generators to completion, each resumed as soon as what it waits for is there.

    When every unfinished step is waiting and none has its data, the data is late (lost or
    delayed on the network): the first one is resumed anyway and falls back to its candidate.
    """
    pending: dict[int, Wait] = {}
    for i, gen in enumerate(steps):
        _resume(i, gen, pending)
    while pending:
        ready = [i for i, w in pending.items() if w.ready()]
        for i in ready or [min(pending)]:
            _resume(i, steps[i], pending)


def _resume(i: int, gen: Generator[Wait, None, object], pending: dict[int, Wait]) -> None:
    try:
        pending[i] = next(gen)
    except StopIteration:
        pending.pop(i, None)
