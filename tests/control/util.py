"""Helpers shared by the control tests."""

from __future__ import annotations

import dataclasses

import numpy as np

from agent.reference import Reference

# The scale the solver is asked to solve to (contract/config/fleet.py, SolverConfig): what a
# robot can act on, 1e-4 m/s of velocity (20 µm of position per T_s, 150x below what the
# overhead camera localizes). Solutions are compared with independent answers at this scale.
ACT_VELOCITY_M_S = 1e-4


def act_force_n(fleet) -> float:
    """The force that changes a robot's velocity by ACT_VELOCITY_M_S in one T_s [N] (1e-2 N)."""
    return fleet.robot.mass_kg * ACT_VELOCITY_M_S / fleet.controller.ts_s


def random_reference(rng: np.random.Generator, fleet) -> Reference:
    """A constant COM setpoint somewhere near the robots, with the fleet's offsets."""
    return Reference.constant(rng.uniform(2.0, 6.0, 2), fleet.offsets_m, fleet.controller.horizon)


def with_idmpc(fleet, **idmpc):
    """A copy of ``fleet`` with IDMPC settings replaced."""
    ctrl = fleet.controller
    return dataclasses.replace(
        fleet, controller=dataclasses.replace(ctrl, idmpc=dataclasses.replace(ctrl.idmpc, **idmpc))
    )
