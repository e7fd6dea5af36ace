"""The fleet file's network section: new runtime settings and their errors."""

from __future__ import annotations

import pytest

from contract.config.loader import ConfigError, Section
from contract.config.network import NetworkConfig, parse_network


def _parse(data: dict) -> NetworkConfig:
    return parse_network(Section(data, "fleet.yaml", "network"))


def test_an_empty_section_gives_the_documented_defaults() -> None:
    assert _parse({}) == NetworkConfig()
    assert NetworkConfig().multicast_scouting is False


def test_runtime_settings_are_read() -> None:
    cfg = _parse(
        {
            "namespace": "lab/a",
            "lease_s": 2.0,
            "queue_depth": 8,
            "mode": "client",
            "connect": ["tcp/192.168.1.10:7447"],
        }
    )
    assert (cfg.namespace, cfg.lease_s, cfg.queue_depth, cfg.mode) == ("lab/a", 2.0, 8, "client")
    assert cfg.connect == ("tcp/192.168.1.10:7447",)


@pytest.mark.parametrize(
    "data, key, message",
    [
        ({"namespace": "lab//a"}, "network.namespace", "chunks"),
        ({"namespace": "lab/*"}, "network.namespace", "chunks"),
        ({"lease_s": 0.1}, "network.lease_s", ">= 0.5"),
        ({"queue_depth": 0}, "network.queue_depth", ">= 1"),
        ({"listen": ["127.0.0.1:7447"]}, "network.listen[0]", "endpoint"),
        ({"mode": "client"}, "network.connect", "at least one"),
        ({"lease": 3}, "network.lease", "unknown key"),
    ],
)
def test_bad_network_settings_name_file_key_and_problem(data: dict, key: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as err:
        _parse(data)
    assert (err.value.file, err.value.key) == ("fleet.yaml", key)
