"""`palanquin router` configuration: the deploy file is honoured, router mode is forced, --listen
replaces the file's endpoints, and a missing or broken file is a configuration error (exit 2)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh

from contract.config.loader import ConfigError
from palanquin import cli
from palanquin.commands.router import DEFAULT_LISTEN, router_config

ZENOH_DIR = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"


def get(cfg: zenoh.Config, key: str) -> object:
    return json.loads(cfg.get_json(key))


def test_router_config_without_a_file_listens_on_the_default_with_multicast_off() -> None:
    cfg = router_config()
    assert get(cfg, "mode") == "router"
    assert get(cfg, "listen/endpoints") == list(DEFAULT_LISTEN)
    assert get(cfg, "scouting/multicast/enabled") is False


def test_router_config_keeps_the_files_settings_and_forces_router_mode(tmp_path: Path) -> None:
    client = ZENOH_DIR / "robot-client.json5"  # a client file: the mode must still become router
    cfg = router_config(str(client), ["tcp/127.0.0.1:7999"])
    assert get(cfg, "mode") == "router"
    assert get(cfg, "listen/endpoints") == ["tcp/127.0.0.1:7999"]
    assert get(cfg, "transport/link/tx/lease") == 3000

    cfg = router_config(str(ZENOH_DIR / "router.json5"))
    # Zenoh sorts the endpoint metadata
    assert get(cfg, "listen/endpoints") == ["tcp/0.0.0.0:7447", "udp/0.0.0.0:7447?mixed_rel=1;rel=1"]


def test_router_config_rejects_a_missing_or_broken_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        router_config(str(tmp_path / "absent.json5"))
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: ")
    with pytest.raises(ConfigError, match="not a valid Zenoh configuration"):
        router_config(str(broken))


def test_router_command_exits_2_for_a_missing_config_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = cli.main(["router", "--config", str(tmp_path / "absent.json5")])
    assert code == cli.EXIT_CONFIG
    assert "absent.json5" in capsys.readouterr().err
