"""Bad scenario and fleet files: a clear `file: key: what is wrong`, exit code 2, no traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from contract.config.loader import ConfigError, builtin_dir
from contract.config.scenario import load_scenario


def fleet_text() -> dict:
    return yaml.safe_load((builtin_dir("fleets") / "four_rectangle.yaml").read_text())


def scenario_text() -> dict:
    return yaml.safe_load((builtin_dir("scenarios") / "formation_acquisition.yaml").read_text())


def write_pair(tmp_path: Path, fleet: dict, scenario: dict) -> Path:
    (tmp_path / "fleet.yaml").write_text(yaml.safe_dump(fleet))
    scenario["fleet"] = "fleet.yaml"
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(scenario))
    return path


FLEET_CASES = [
    (lambda f: f["controller"].update(ts_s=-0.2), "controller.ts_s", "must be > 0"),
    (lambda f: f["controller"].update(horizon=1), "controller.horizon", "must be >= 2"),
    (lambda f: f["controller"]["sdmpc"].update(q_com=[[1.0, 2.0], [2.0, 1.0]]), "controller.sdmpc.q_com",
     "positive definite"),
    (lambda f: f["controller"]["idmpc"].update(r=-1.0), "controller.idmpc.r", "positive definite"),
    (lambda f: f["controller"]["idmpc"].update(r=[[1.0, 0.5], [0.0, 1.0]]), "controller.idmpc.r",
     "symmetric"),
    (lambda f: f["controller"].update(sampling=0.2), "controller.sampling", "unknown key"),
    (lambda f: f["robot"].update(mass_kg=0.0), "robot.mass_kg", "must be > 0"),
    (lambda f: f["robot"].update(v_max_m_s="fast"), "robot.v_max_m_s", "must be a number"),
    (lambda f: f["robots"][1].update(id="r1"), "robots[1].id", "duplicate robot id"),
    (lambda f: f["robots"][2].update(marker=1), "robots[2].marker", "duplicate marker"),
    (lambda f: f["robots"][0].update(offset=[5.0, 0.6]), "robots", "average to zero"),
    (lambda f: f["robots"][0].pop("offset"), "robots[0].offset", "missing"),
    (lambda f: f["controller"].update(scheme="fast"), "controller.scheme", "must be one of"),
    (lambda f: f["controller"]["pi"].update(rate_hz=7.0), "controller.pi.rate_hz", "whole number"),
    (lambda f: f["controller"]["sdmpc"].update(order=["r1", "r2"]), "controller.sdmpc.order", "every robot"),
    (lambda f: f["controller"]["offset_free"].update(sdmpc="yes"), "controller.offset_free.sdmpc",
     "true or false"),
    (lambda f: f["controller"]["offset_free"].update(force_max_n=10.0), "controller.offset_free.force_max_n",
     "must be < robot.u_max_n"),
    (lambda f: f["controller"]["offset_free"].update(velocity_max_m_s=0.6),
     "controller.offset_free.velocity_max_m_s", "must be < robot.v_max_m_s"),
    (lambda f: f["controller"]["offset_free"].update(force_walk_n=0.0), "controller.offset_free.force_walk_n",
     "must be > 0"),
]


@pytest.mark.parametrize(("mutate", "key", "message"), FLEET_CASES)
def test_bad_fleet_values_name_the_key(tmp_path, mutate, key, message):
    fleet = fleet_text()
    mutate(fleet)
    path = write_pair(tmp_path, fleet, scenario_text())
    with pytest.raises(ConfigError, match=message) as info:
        load_scenario(str(path))
    assert info.value.key == key
    assert info.value.file.endswith("fleet.yaml")


SCENARIO_CASES = [
    (lambda s: s.pop("duration_s"), "duration_s", "missing"),
    (lambda s: s["start"].pop("r3"), "start.r3", "missing"),
    (lambda s: s["start"].update(r5=[1.0, 1.0]), "start.r5", "unknown key"),
    (lambda s: s["start"].update(r2=[0.6, 1.1]), "start.r2", "overlaps robot r1"),
    (lambda s: s["reference"].update(com=[1.0]), "reference.com", "must have 2 numbers"),
    (lambda s: s.update(duration_s=float("nan")), "duration_s", "finite"),
    (lambda s: s.update(physics={"external_force_n": {"r9": [1.0, 0.0]}}), "physics.external_force_n.r9",
     "no robot"),
    (lambda s: s.update(physics={"external_force_n": {"r1": [1.0]}}), "physics.external_force_n.r1",
     "must have 2 numbers"),
]


@pytest.mark.parametrize(("mutate", "key", "message"), SCENARIO_CASES)
def test_bad_scenario_values_name_the_key(tmp_path, mutate, key, message):
    scenario = scenario_text()
    mutate(scenario)
    path = write_pair(tmp_path, fleet_text(), scenario)
    with pytest.raises(ConfigError, match=message) as info:
        load_scenario(str(path))
    assert info.value.key == key
    assert info.value.file == str(path)


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "palanquin.cli", *args], capture_output=True, text=True,
                          timeout=120)


def test_cli_reports_a_bad_file_with_exit_code_2_and_no_traceback(tmp_path):
    fleet = fleet_text()
    fleet["controller"]["ts_s"] = -0.2
    path = write_pair(tmp_path, fleet, scenario_text())
    proc = run_cli("run", str(path), "--out", str(tmp_path / "out"))
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert f"{tmp_path / 'fleet.yaml'}: controller.ts_s: must be > 0" in proc.stderr
    assert not (tmp_path / "out").exists()  # nothing half-written


@pytest.mark.parametrize(
    ("content", "message"),
    [("scenario: [unclosed", "not valid YAML at line 1"), ("- a\n- b\n", "top level must be a mapping")],
)
def test_cli_reports_unparsable_yaml(tmp_path, content, message):
    path = tmp_path / "broken.yaml"
    path.write_text(content)
    proc = run_cli("run", str(path))
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr


def test_unknown_scenario_name_lists_the_built_in_ones():
    proc = run_cli("run", "no_such_scenario")
    assert proc.returncode == 2
    assert "formation_acquisition" in proc.stderr and "Traceback" not in proc.stderr


def test_command_line_overrides_are_validated():
    proc = run_cli("run", "formation_acquisition", "--iterations", "0")
    assert proc.returncode == 2 and "--iterations: must be >= 1" in proc.stderr
