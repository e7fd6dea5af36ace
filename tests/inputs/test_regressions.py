"""The bad inputs of issue 14 (part 1), and their neighbours, one by one through ``cli.main``: each
ends in exit code 2 and ``file: key: what is wrong`` (or ``command line: --option: ...``), never
in a traceback, a wrong exit code, or an attempt to allocate what no machine has."""

from __future__ import annotations

import contextlib
import copy
import io
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml
from inputs_helpers import dump, raw_mutation

from contract.config.loader import builtin_dir
from palanquin import cli

_FLEET = yaml.safe_load((builtin_dir("fleets") / "four_rectangle.yaml").read_text())
_SCENARIO = yaml.safe_load((builtin_dir("scenarios") / "formation_acquisition.yaml").read_text())


class Files:
    """A fleet and a scenario using it in a temporary folder, each changed by a case."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.fleet_path, self.scenario_path = tmp / "fleet.yaml", tmp / "scenario.yaml"
        self.fleet, self.scenario = copy.deepcopy(_FLEET), copy.deepcopy(_SCENARIO)
        self.scenario["fleet"] = str(self.fleet_path)
        self.fleet_bytes: bytes | None = None
        self.scenario_bytes: bytes | None = None

    def write(self) -> None:
        self.fleet_path.write_bytes(self.fleet_bytes if self.fleet_bytes is not None else dump(self.fleet))
        self.scenario_path.write_bytes(self.scenario_bytes if self.scenario_bytes is not None
                                       else dump(self.scenario))


def _text(doc: dict) -> str:
    return dump(doc).decode()


def _set(doc: dict, dotted: str, value) -> None:
    *parents, last = dotted.split(".")
    for p in parents:
        doc = doc.setdefault(p, {})
    doc[last] = value


# (what, change the files, argv with FLEET/SCENARIO placeholders, expected text with FLEET/SCENARIO)
RUN = ["run", "SCENARIO", "--duration", "0.4", "--out", "OUT"]
CASES: list[tuple[str, Callable[[Files], None], list[str], str]] = [
    # -- named in the issue
    ("fleet file not UTF-8", lambda f: setattr(f, "fleet_bytes", raw_mutation(_text(f.fleet), "latin-1")),
     RUN, "FLEET: not UTF-8 text"),
    ("start pose with three numbers", lambda f: _set(f.scenario, "start.r1", [0.5, 1.0, 2.0]),
     RUN, "SCENARIO: start.r1: must have 2 numbers, got 3"),
    ("horizon 100000000", lambda f: _set(f.fleet, "controller.horizon", 100_000_000),
     RUN, "FLEET: controller.horizon: must be <= 250"),
    ("horizon 5000", lambda f: _set(f.fleet, "controller.horizon", 5000),
     RUN, "FLEET: controller.horizon: must be <= 250"),
    ("YAML nested thousands deep", lambda f: setattr(f, "scenario_bytes", raw_mutation(
        _text(f.scenario), "deep-text")), RUN, "SCENARIO: deep: nested more than 32 levels deep"),
    ("run --duration nan", lambda f: None, ["run", "SCENARIO", "--duration", "nan"],
     "command line: --duration: must be finite"),
    ("run --duration 1e-9", lambda f: None, ["run", "SCENARIO", "--duration", "1e-9"],
     "command line: --duration: must be at least one sampling period T_s = 0.2 s"),
    ("agent --listen notanendpoint", lambda f: None,
     ["agent", "--scenario", "SCENARIO", "--robot", "r1", "--listen", "notanendpoint"],
     "command line: --listen[0]: must be a Zenoh endpoint"),
    ("swarm --timeout -5", lambda f: None, ["swarm", "SCENARIO", "--timeout", "-5", "--out", "OUT"],
     "command line: --timeout: must be > 0, got -5"),
    # -- the same classes, further instances
    ("2 N H beyond the dense QP bound", lambda f: _set(f.fleet, "controller.horizon", 150),
     RUN, "FLEET: controller.horizon: 2 N H must be <= 1000"),
    ("billion laughs", lambda f: setattr(f, "fleet_bytes", raw_mutation(_text(f.fleet), "bomb")),
     RUN, "aliases are expanded (an alias bomb?)"),
    ("an anchor containing its own alias", lambda f: setattr(f, "fleet_bytes", raw_mutation(
        _text(f.fleet), "recursive")), RUN, "FLEET: loop: alias *loop inside its own anchor"),
    ("duplicate key", lambda f: setattr(f, "fleet_bytes", (_text(f.fleet) + "fleet: again\n").encode()),
     RUN, "FLEET: fleet: duplicate key (first at line 1)"),
    ("empty file", lambda f: setattr(f, "fleet_bytes", b""), RUN, "FLEET: the file is empty"),
    ("binary file", lambda f: setattr(f, "scenario_bytes", bytes(range(256))), RUN,
     "SCENARIO: a binary file (NUL byte at offset 0)"),
    ("a control character", lambda f: setattr(f, "fleet_bytes", raw_mutation(_text(f.fleet), "control-char")),
     RUN, "FLEET: not valid YAML"),
    ("top-level list", lambda f: setattr(f, "fleet_bytes", raw_mutation(_text(f.fleet), "top-list")),
     RUN, "FLEET: top level must be a mapping, got list"),
    ("integer beyond float range", lambda f: _set(f.fleet, "robot.mass_kg", 10**400),
     RUN, "FLEET: robot.mass_kg: must be finite, got int of 401 digits"),
    ("duration_s of 1e9 s", lambda f: _set(f.scenario, "duration_s", 1e9),
     RUN, "SCENARIO: duration_s: must be <= 86400"),
    ("duration_s inf", lambda f: _set(f.scenario, "duration_s", float("inf")),
     RUN, "SCENARIO: duration_s: must be finite"),
    ("T_s of 1e-9 s", lambda f: _set(f.fleet, "controller.ts_s", 1e-9),
     RUN, "FLEET: controller.ts_s: must be >= 0.01"),
    ("a network endpoint with port 99999",
     lambda f: _set(f.fleet, "network.connect", ["tcp/127.0.0.1:99999"]),
     ["agent", "--config", "FLEET", "--robot", "r1"],
     "FLEET: network.connect[0]: port must be a number 0-65535"),
    ("run --iterations 1000000", lambda f: None, ["run", "SCENARIO", "--iterations", "1000000"],
     "command line: --iterations: must be in 1..20, got 1000000"),
    ("sim --ts nan", lambda f: None, ["sim", "--scenario", "SCENARIO", "--ts", "nan"],
     "command line: --ts: must be finite"),
    ("obstacle of 200 vertices", lambda f: _set(f.scenario, "world", {"obstacles": [
        {"name": "big", "polygon": [[100.0 + i, 100.0 + (i % 2)] for i in range(200)]}]}),
     RUN, "SCENARIO: world.obstacles[0].polygon: at most 100 entries"),
    ("simulated camera of 16k px supersampled 8x", lambda f: _set(f.fleet, "camera", {"simulated": {
        "width_px": 16384, "height_px": 16384, "supersample": 8}}),
     RUN, "FLEET: camera.simulated.supersample: width_px x height_px x supersample^2 must be <="),
    ("swarm --listen port 70000", lambda f: None, ["swarm", "SCENARIO", "--listen", "tcp/127.0.0.1:70000"],
     "command line: --listen[0]: port must be a number 0-65535"),
    ("extends that is not a name", lambda f: _set(f.fleet, "extends", [1, 2]),
     RUN, "FLEET: extends: must be a fleet file or a built-in fleet's name"),
    ("bench solve beyond the dense QP bound", lambda f: None,
     ["bench", "solve", "--robots", "32", "--horizon", "250"],
     "command line: --horizon: 2 N H must be <= 1000"),
    ("a 2 MB file", lambda f: setattr(f, "fleet_bytes", _text(f.fleet).encode() + b"#" * 2_000_000),
     RUN, "FLEET: larger than 1024 KiB"),
    ("scenario name that is a path", lambda f: _set(f.scenario, "scenario", "../../elsewhere"),
     RUN, "SCENARIO: scenario: must be 1-64 letters"),
    ("run --out an existing file", lambda f: (f.tmp / "afile").write_text("x"),
     ["run", "SCENARIO", "--out", "AFILE"], "command line: --out: 'AFILE' is a file, not a folder"),
    ("physics step of 1 ns", lambda f: _set(f.scenario, "physics", {"dt_s": 1e-9}),
     RUN, "SCENARIO: physics.dt_s: must be >= 0.0001"),
    ("a client without an endpoint", lambda f: None,
     ["agent", "--scenario", "SCENARIO", "--robot", "r1", "--mode", "client"],
     "command line: --mode: a client must connect to at least one endpoint"),
]


@pytest.mark.parametrize(("what", "change", "argv", "expected"), CASES, ids=[c[0] for c in CASES])
def test_issue_inputs_exit_2_with_file_key_and_reason(tmp_path, what, change, argv, expected) -> None:
    files = Files(tmp_path)
    change(files)
    files.write()
    names = {"FLEET": str(files.fleet_path), "SCENARIO": str(files.scenario_path),
             "OUT": str(tmp_path / "out"), "AFILE": str(tmp_path / "afile")}
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = cli.main([names.get(a, a) for a in argv])
    text = err.getvalue()
    assert code == 2, text
    for k, v in names.items():
        expected = expected.replace(k, v)
    assert expected in text, text
    assert "Traceback" not in text
    assert not (tmp_path / "out").exists()  # nothing ran, nothing was written


def test_a_config_error_raised_in_a_worker_process_reaches_the_parent_whole() -> None:
    # A process pool (the scenario tests' background runs) pickles a worker's exception; a
    # ConfigError that could not be rebuilt broke the whole pool instead of naming the bad key.
    import pickle

    from contract.config.loader import ConfigError

    err = pickle.loads(pickle.dumps(ConfigError("fleet.yaml", "controller.separation", "unknown key")))
    assert isinstance(err, ConfigError) and (err.file, err.key, err.message) == (
        "fleet.yaml", "controller.separation", "unknown key")
    assert str(err) == "fleet.yaml: controller.separation: unknown key"
