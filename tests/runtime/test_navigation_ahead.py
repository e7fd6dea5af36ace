"""The mapping robot makes Reference(k+1) after its command k, from frame k (navigation off the
critical path): replayed from the messages on the bus alone — frame k, the scans of step k,
the plans or final iterates of step k that the mapping robot holds — a fresh navigator gives
the same Reference(k+1) to the last bit, and the message was published during step k, after
the mapping robot's command k, so no robot's step k+1 waits for it. With ``reference_ahead:
false`` Reference(k) is published in step k before any plan of step k (the others wait)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agent.core import integrate_velocities
from agent.navigator import Navigator, closest_range_m
from agent.node import AgentNode
from contract import keys
from contract.bus import MemoryHub
from contract.config.scenario import load_scenario
from contract.messages import Command, Iterate, Mission, Path, Plan, PoseFrame, Reference, Scan
from contract.wire import Decoder
from palanquin.runner import drive_lockstep
from sim.peer import SimNode

STEPS = 45  # 9 s: the block (6 m ahead, scanner range 4 m) is mapped from step 40 on, replans follow


def _run(reference_ahead: bool, scheme: str = "sdmpc", steps: int = STEPS):
    """plate_transport without the plate (its physics costs time, not coverage), in process;
    every message of each step as the listener saw it, in order."""
    base = load_scenario("plate_transport")
    nav = dataclasses.replace(base.fleet.navigation, reference_ahead=reference_ahead)
    fleet = dataclasses.replace(base.fleet, navigation=nav)
    fleet = fleet.with_scheme(scheme, 2 if scheme == "idmpc" else None)
    scenario = dataclasses.replace(base, fleet=fleet, plate=None)
    hub = MemoryHub(ts_s=fleet.controller.ts_s)
    decoder = Decoder.for_fleet(fleet)
    listener = hub.connect(decoder).subscribe(f"{keys.fleet_root(fleet.name)}/**", depth=100_000)
    world = SimNode(scenario, hub.connect(decoder))
    agents = [AgentNode(fleet, rid, hub.connect(decoder), lockstep=True) for rid in fleet.ids]
    per_step = []
    for k in range(steps):
        hub.set_step(k)
        world.publish_frame()
        drive_lockstep([a.step(a.latest_pose()) for a in agents])
        per_step.append([(r.key, r.msg) for r in listener.take()])
        world.advance()
    for a in agents:
        a.close()
    world.close()
    return fleet, per_step


# SDMPC long enough to map and replan; IDMPC, whose predicted errors come from the final
# iterates (SDMPC's mapping robot, not last in the order, holds no complete set of plans), shorter
@pytest.fixture(scope="module", params=[("sdmpc", STEPS), ("idmpc", 15)], ids=["sdmpc", "idmpc"])
def ahead(request):
    return _run(reference_ahead=True, scheme=request.param[0], steps=request.param[1])


def test_reference_k_plus_1_is_the_navigator_on_frame_k_its_scans_and_the_plans_of_step_k(ahead):
    fleet, per_step = ahead
    scheme, ts = fleet.controller.scheme, fleet.controller.ts_s
    n, h, mapper = fleet.n, fleet.controller.horizon, fleet.index(fleet.navigation.mapper)
    lasers = {keys.laser(fleet.name, rid) for rid in fleet.ids}
    radius = 0.5 * fleet.robot.diameter_m
    frames, scans, plans, finals, refs, mission = {}, {}, {}, {}, {}, None
    for msgs in per_step:
        for key, m in msgs:
            if isinstance(m, PoseFrame):
                frames[m.k] = m
            elif isinstance(m, Scan):
                scans.setdefault(m.k, {})[(m.robot, key in lasers)] = m
            elif isinstance(m, Plan):
                plans.setdefault(m.k, {})[m.robot] = m
            elif isinstance(m, Iterate) and m.iteration == fleet.controller.idmpc.iterations:
                finals.setdefault(m.k, {})[m.robot] = m
            elif isinstance(m, Reference):
                refs[m.k] = m
            elif isinstance(m, Mission) or (isinstance(m, Path) and m.robot == -1):
                mission = m.waypoints_m  # the scenario's mission (a latched Mission since issue 19)
    steps = len(per_step)
    assert sorted(refs) == list(range(steps + 1))  # the last one was made in the last step

    navigator = Navigator(fleet, frames[0].positions.mean(axis=0), mission)
    formed = []  # the steps whose predicted errors were formed

    def replay(k: int, last: Reference | None) -> object:
        """The navigator on frame k, the scans of step k and (with ``last``, the reference
        step k tracked) every robot's plan of step k."""
        f = frames[k]
        closest = np.full(n, np.inf)
        for (j, laser), s in scans[k].items():
            closest[j] = min(closest[j], closest_range_m(s, radius, laser))
        e_f = e_t = 0.0
        p = None
        if last is not None and scheme == "idmpc":  # everyone's final iterate of step k (Iterate: du, v_prev)
            du = np.stack([finals[k][j].du for j in range(n)])
            v_prev = np.stack([finals[k][j].v_prev for j in range(n)])
            p = integrate_velocities(f.positions, v_prev, du, ts)
        elif last is not None and fleet.sdmpc_order()[-1] == mapper:  # SDMPC: held only if it solves last
            p = np.stack([plans[k][j].states[:, 0:2] for j in range(n)])
        if p is not None:
            formed.append(k)
            idx = np.minimum(np.arange(1, h + 2), h)  # step k's plans seen from step k+1
            com = p[:, idx].mean(axis=0)
            off = last.scale[idx, None, None] * fleet.offsets_m[None]
            e_f = np.linalg.norm(p[:, idx] - com[None] - off.transpose(1, 0, 2), axis=2).max(axis=0)
            e_t = np.linalg.norm(com - last.com_m[idx], axis=1)
        return navigator.step(f.positions.mean(axis=0), f.positions, closest, scans[k][(mapper, True)],
                              e_f, e_t)

    # Reference(0) from frame 0 before anyone solved; then Reference(k+1) from step k.
    for k_ref, got in [(0, replay(0, None))] + [(k + 1, None) for k in range(steps)]:
        if got is None:
            got = replay(k_ref - 1, refs[k_ref - 1])
        np.testing.assert_array_equal(refs[k_ref].com_m, got.com_m, err_msg=f"Reference({k_ref})")
        np.testing.assert_array_equal(refs[k_ref].scale, got.scale, err_msg=f"Reference({k_ref})")
    if scheme == "sdmpc":
        assert navigator.map.polygons  # the replay did map something
    else:
        assert formed == list(range(steps))  # every Reference(k+1) was timed with step k's errors


def test_reference_k_plus_1_goes_out_in_step_k_after_the_mapping_robots_command(ahead):
    fleet, per_step = ahead
    mapper = fleet.index(fleet.navigation.mapper)
    for k, msgs in enumerate(per_step):
        order = [(type(m).__name__, getattr(m, "robot", None), getattr(m, "k", None)) for _, m in msgs]
        cmd_at = order.index(("Command", mapper, k))
        ref_at = [i for i, m in enumerate(order) if m[0] == "Reference"]
        expected = [k + 1] if k > 0 else [0, 1]
        assert [order[i][2] for i in ref_at] == expected
        assert ref_at[-1] > cmd_at
        assert all(not isinstance(m, Command) or m.k == k for _, m in msgs)


def test_without_reference_ahead_reference_k_goes_out_in_step_k_before_any_plan():
    fleet, per_step = _run(reference_ahead=False, steps=5)
    for k, msgs in enumerate(per_step):
        kinds = [(type(m).__name__, m.k) for _, m in msgs if isinstance(m, Reference | Plan)]
        assert kinds[0] == ("Reference", k)
        assert [x for x in kinds if x[0] == "Reference"] == [("Reference", k)]


@pytest.mark.parametrize(("realtime", "reference_ahead", "frame_first"),
                         [(True, True, True), (True, False, False), (False, True, False)])
def test_the_frame_goes_before_its_scans_only_in_real_time_with_the_reference_made_ahead(
        realtime, reference_ahead, frame_first):
    """In real time with reference_ahead no one uses frame k's scans before command k, so the
    simulator sends the frame at its instant and the scans after it; in-step navigation (and
    lockstep, which must not depend on arrival order) gets the scans first."""
    base = load_scenario("plate_transport")
    nav = dataclasses.replace(base.fleet.navigation, reference_ahead=reference_ahead)
    scenario = dataclasses.replace(base, fleet=dataclasses.replace(base.fleet, navigation=nav), plate=None)
    fleet = scenario.fleet
    hub = MemoryHub(ts_s=fleet.controller.ts_s)
    decoder = Decoder.for_fleet(fleet)
    listener = hub.connect(decoder).subscribe(f"{keys.fleet_root(fleet.name)}/**", depth=1000)
    world = SimNode(scenario, hub.connect(decoder), realtime=realtime)
    try:
        world.publish_frame()
        kinds = [type(r.msg).__name__ for r in listener.take() if isinstance(r.msg, PoseFrame | Scan)]
    finally:
        world.close()
    assert sorted(kinds) == ["PoseFrame"] + ["Scan"] * len(world.sensor_keys)
    assert len(world.sensor_keys) == fleet.n  # every robot's scanner
    assert (kinds[0] == "PoseFrame") == frame_first
