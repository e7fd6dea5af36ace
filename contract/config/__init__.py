"""Configuration schema and loading: fleet files and scenario files (YAML, validated on load)."""

from contract.config.fleet import FleetConfig, load_fleet
from contract.config.loader import ConfigError, Section
from contract.config.scenario import ScenarioConfig, load_scenario

__all__ = ["ConfigError", "FleetConfig", "ScenarioConfig", "Section", "load_fleet", "load_scenario"]
