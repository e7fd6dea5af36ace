"""A message that arrives after its deadline is never used for the wrong step (issue 16).

Over a best-effort link a plan, iterate or command can arrive late and out of order. Each
consumer is fed arrivals in any order and checked against an independent answer:

- SDMPC (Algorithm 1): a neighbour's plan is used shifted by its age; a late plan of an older
  step never replaces a newer one, and the positions assumed for step k are those of the newest
  plan with k' <= k, shifted by k - k' (written out here by indexing, not with shift_states);
- IDMPC (Algorithm 2): an iterate of another step or round is refused and changes nothing;
- the driver: a command of an older step than the one held is refused, until the held one is
  older than the deadman (a restarted fleet counts from 0 again);
- the simulator applies only commands of its current step (``late_commands`` counts the rest).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.core import IdmpcAgent, SdmpcAgent
from agent.reference import Reference
from agent.sdmpc import assumed_positions
from contract.config.scenario import load_scenario
from contract.messages import Iterate, Plan, PoseFrame
from robotino_driver.driver import DriveLimits, Driver, Stop

FLEET = load_scenario("formation_acquisition").fleet  # four robots, H = 20
H, N = FLEET.controller.horizon, FLEET.n
SDMPC_AGENT = SdmpcAgent(0, FLEET)  # built once (its QP set-up is the slow part); plans reset per case
IDMPC_AGENT = IdmpcAgent(0, FLEET)


def _plan(robot: int, k: int) -> Plan:
    """A plan whose states encode (k, step s) so that any mix-up shows: x = k, y = s."""
    states = np.zeros((H + 1, 4))
    states[:, 0] = k
    states[:, 1] = np.arange(H + 1)
    states[:, 2:4] = 1.0
    return Plan(robot, k, states, np.zeros((H, 2)))


@settings(max_examples=60, deadline=None)
@given(arrivals=st.lists(st.integers(0, 12), min_size=1, max_size=15), extra=st.integers(0, 5))
def test_sdmpc_uses_the_newest_plan_up_to_this_step_shifted_by_its_age(arrivals, extra):
    agent = SDMPC_AGENT
    agent.plans.clear()
    for k in arrivals:  # robot 1's plans, in any order (late ones after newer ones)
        agent.receive(_plan(1, k))
    newest = max(arrivals)
    assert agent.plans[1].k == newest  # a late, older plan never replaced a newer one
    k_now = newest + extra
    out = assumed_positions(0, k_now, agent.plans, np.zeros((N, 2)), H)
    age = k_now - newest
    # x*(t+s | t-age) = states[min(s + age, H)]: x = the plan's own k, y = the step it predicted
    np.testing.assert_array_equal(out[1, :, 0], np.full(H + 1, newest))
    np.testing.assert_array_equal(out[1, :, 1], np.minimum(np.arange(H + 1) + age, H))
    # a plan of a later step than this one (a clock ahead) is not used: the robot stands still
    if newest:
        future = assumed_positions(0, newest - 1, {1: agent.plans[1]}, np.full((N, 2), 7.0), H)
        np.testing.assert_array_equal(future[1], np.full((H + 1, 2), 7.0))


def _frame(k: int) -> PoseFrame:
    pos = np.asarray(FLEET.offsets_m, dtype=float) + 1.0
    return PoseFrame(k, 0.0, pos, np.zeros(N), np.zeros((N, 2)), np.ones(N), np.ones(N, bool))


@settings(max_examples=25, deadline=None)
@given(k=st.integers(1, 50), dk=st.integers(-3, 3), dround=st.integers(-1, 1))
def test_idmpc_refuses_an_iterate_of_another_step_or_round_and_changes_nothing(k, dk, dround):
    agent = IDMPC_AGENT
    ref = Reference.constant(np.array([5.0, 5.0]), FLEET.offsets_m, H)
    agent.begin_step(_frame(k), ref)
    agent.solve_round()  # round 1 is out; iterates of round 1 of step k are awaited
    before = agent.controller.u.copy()
    du = np.full((H, 2), 0.123)
    it = Iterate(1, k + dk, 1 + dround, du, np.zeros(2))
    used = agent.receive(it)
    assert used == (dk == 0 and dround == 0)
    if used:
        np.testing.assert_array_equal(agent.controller.u[1], du)
    else:
        np.testing.assert_array_equal(agent.controller.u, before)


DEADMAN_S = 0.3


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 20), st.floats(0.0, 0.5)), min_size=1, max_size=30))
def test_the_driver_never_applies_an_older_steps_command_after_a_newer_one(arrivals):
    d = Driver(DriveLimits(a_max_m_s2=1e6, v_max_m_s=10.0), rate_hz=20.0, deadman_s=DEADMAN_S)
    t, held_k, held_t = 0.0, None, -np.inf
    for k, gap in arrivals:
        t += gap
        d.set_heading(0.0, t)
        # the model: take it unless an older step's command arrives while a newer one is fresh
        take = held_k is None or k >= held_k or t - held_t > DEADMAN_S
        assert d.command(np.array([0.01 * (k + 1), 0.0, 0.0]), t, k) == take
        if take:
            held_k, held_t = k, t
        out = d.step(t)
        assert out.stop is Stop.NONE
        assert out.v_world[0] == pytest.approx(0.01 * (held_k + 1), abs=1e-12)  # the held step's command


def test_a_lost_command_is_covered_by_the_deadman_then_the_next_one_is_taken():
    # T_s = 0.2 s, command k = 3 lost: k = 2's velocity is held until it is deadman_s old, then zero
    d = Driver(DriveLimits(a_max_m_s2=1e6, v_max_m_s=10.0), rate_hz=20.0, deadman_s=DEADMAN_S)
    d.set_heading(0.0, 0.0)
    d.command(np.array([0.2, 0.0, 0.0]), 0.4, 2)
    for t in np.arange(0.4, 0.4 + DEADMAN_S, 0.05):
        d.set_heading(0.0, t)
        assert d.step(t).v_world[0] == 0.2
    d.set_heading(0.0, 0.75)
    stopped = d.step(0.75)
    assert stopped.stop is Stop.DEADMAN and not stopped.v_world.any()
    assert d.command(np.array([0.25, 0.0, 0.0]), 0.8, 4)  # k = 4 arrives: taken, driving again
    d.set_heading(0.0, 0.8)
    assert d.step(0.8).stop is Stop.NONE
