"""An agent takes robot j's plan (SDMPC) or iterate (IDMPC) only from robot j's own key; a
message on that key that claims another robot is dropped and counted (the bus's rejected
counts, which telemetry reports as dropped_messages), never used as robot j's."""

from __future__ import annotations

import numpy as np
import pytest

from agent.node import AgentNode
from contract import keys
from contract.bus import MemoryHub
from contract.config.scenario import load_scenario
from contract.messages import Iterate, Plan
from contract.wire import Decoder, Reason


@pytest.mark.parametrize("scheme", ["sdmpc", "idmpc"])
def test_a_message_claiming_another_robot_on_a_neighbours_key_is_dropped_and_counted(scheme):
    fleet = load_scenario("formation_acquisition").fleet.with_scheme(scheme, 1 if scheme == "idmpc" else None)
    h = fleet.controller.horizon
    hub = MemoryHub(ts_s=fleet.controller.ts_s)
    decoder = Decoder.for_fleet(fleet)
    node = AgentNode(fleet, fleet.ids[0], hub.connect(decoder), lockstep=True)
    sender = hub.connect(decoder)
    if scheme == "sdmpc":
        key = keys.plan(fleet.name, fleet.ids[1])
        make = lambda robot: Plan(robot, 0, np.zeros((h + 1, 4)), np.zeros((h, 2)))  # noqa: E731
    else:
        key = keys.iterate(fleet.name, fleet.ids[1])
        make = lambda robot: Iterate(robot, 0, 1, np.zeros((h, 2)), np.zeros(2))  # noqa: E731
    sender.publish(key, make(1))  # robot 1 on its own key
    sender.publish(key, make(2))  # robot 2's message on robot 1's key
    if scheme == "sdmpc":
        node._take_plans()
        assert set(node.core.plans) == {1}
    else:
        node._take_iterates()
        assert set(node._iterate_buffer) == {(0, 1, 1)}
    assert node.bus.stats.rejected[Reason.BAD_HEADER] == 1
    assert node.bus.stats.dropped == 1
    node.close()
