"""Mutated built-in fleet and scenario files: loading raises ConfigError naming the file and the
key, or succeeds; never another exception. A few of the same mutations through the real CLI."""

from __future__ import annotations

import copy
import tempfile
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from inputs_helpers import (
    FLEETS,
    RAW,
    SCENARIOS,
    STRUCTURAL,
    bad_values,
    check_cli_rejects,
    check_config_error,
    dump,
    mutate,
    palanquin,
    paths,
    raw_mutation,
    scenario_for_fleet,
)

from contract.config.fleet import load_fleet
from contract.config.loader import ConfigError
from contract.config.scenario import load_scenario

SETTINGS = settings(max_examples=60, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])
LOADERS = {"fleets": load_fleet, "scenarios": load_scenario}
_TEXTS = {p: p.read_text() for p in (*FLEETS, *SCENARIOS)}
_DOCS = {p: yaml.safe_load(t) for p, t in _TEXTS.items()}
_PATHS = {p: list(paths(d)) for p, d in _DOCS.items()}


def _load(kind: str, path: Path) -> ConfigError | None:
    """Load the file; None if it is valid, its ConfigError if not; any other exception escapes."""
    try:
        LOADERS[kind](str(path))
    except ConfigError as exc:
        return exc
    return None


@st.composite
def structural(draw, files: list[Path]) -> tuple[Path, str, tuple, bytes]:
    source = draw(st.sampled_from(files))
    path = draw(st.sampled_from(_PATHS[source]))
    kind = draw(st.sampled_from(STRUCTURAL))
    value = draw(bad_values) if kind == "replace" else draw(st.integers(1, 60)) if kind == "nest" else None
    doc = copy.deepcopy(_DOCS[source])
    mutate(doc, kind, path, value)
    return source, kind, path, dump(doc), value


def _check_structural(kind_dir: str, case) -> None:
    source, kind, path, data, value = case
    with tempfile.TemporaryDirectory() as tmp:
        file = Path(tmp) / source.name
        file.write_bytes(data)
        exc = _load(kind_dir, file)
        if kind == "unknown" or (kind == "nest" and value > 32):
            assert exc is not None, f"{kind} at {path} was accepted"
        if exc is not None:
            check_config_error(exc, file, needs_key=True)


@SETTINGS
@given(structural(FLEETS))
def test_mutated_fleet_files_fail_only_with_a_config_error_naming_file_and_key(case) -> None:
    _check_structural("fleets", case)


@settings(SETTINGS, max_examples=40)  # a scenario loads its fleet too: twice the YAML per example
@given(structural(SCENARIOS))
def test_mutated_scenario_files_fail_only_with_a_config_error_naming_file_and_key(case) -> None:
    _check_structural("scenarios", case)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.sampled_from([*FLEETS, *SCENARIOS]), st.sampled_from(RAW), st.binary(min_size=0, max_size=300))
def test_files_in_another_encoding_or_shape_are_rejected_by_name(source: Path, kind: str,
                                                                 data: bytes) -> None:
    kind_dir = "fleets" if source in FLEETS else "scenarios"
    with tempfile.TemporaryDirectory() as tmp:
        file = Path(tmp) / source.name
        file.write_bytes(raw_mutation(_TEXTS[source], kind, data))
        exc = _load(kind_dir, file)
        if kind != "random":  # random bytes may, rarely, be a valid YAML mapping of nothing useful
            assert exc is not None, kind
        if exc is not None:
            check_config_error(exc, file, needs_key=kind in ("duplicate", "bomb", "recursive", "deep-text"))


# -- the real command line, a few of the same mutations (each ~0.6 s) ---------------------------------
_FOUR = next(p for p in FLEETS if p.stem == "four_rectangle")  # formation_acquisition's fleet


def _fleet_doc() -> dict:
    return copy.deepcopy(_DOCS[_FOUR])


def _mutated_fleet(kind: str, path: tuple, value=None) -> bytes:
    doc = _fleet_doc()
    mutate(doc, kind, path, value)
    return dump(doc)


CLI_CASES = [
    ("fleet", lambda: raw_mutation(_TEXTS[_FOUR], "latin-1"), ""),
    ("fleet", lambda: _mutated_fleet("nest", ("robot", "mass_kg"), 41), "robot.mass_kg"),
    ("scenario", lambda: dump({**_DOCS[SCENARIOS[0]],
                               "start": {"r1": [0.5, 1.0, 2.0], "r2": [6.0, 0.5], "r3": [5.0, 6.5],
                                         "r4": [1.0, 5.5]}}), "start.r1"),
]


@pytest.mark.parametrize(("which", "make", "key"), CLI_CASES)
def test_the_cli_reports_a_mutated_file_with_exit_2_and_no_traceback(tmp_path, which, make, key) -> None:
    bad = tmp_path / ("fleet.yaml" if which == "fleet" else "scenario.yaml")
    bad.write_bytes(make())
    scenario = scenario_for_fleet(tmp_path, bad) if which == "fleet" else bad
    proc = palanquin("run", str(scenario), "--duration", "0.4", "--out", str(tmp_path / "out"))
    check_cli_rejects(proc, f"{bad}: {key}: " if key else f"{bad}: ")
    assert not (tmp_path / "out").exists()
