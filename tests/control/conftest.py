from __future__ import annotations

import pytest

from contract.config.scenario import load_scenario


@pytest.fixture(scope="session")
def scenario():
    return load_scenario("formation_acquisition")


@pytest.fixture(scope="session")
def fleet(scenario):
    return scenario.fleet
