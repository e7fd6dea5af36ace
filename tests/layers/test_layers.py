"""The three layers hold (``lint-imports`` with pyproject.toml's contracts), and the check can fail.

The second test plants each kind of defect in a copy of the tree: a back-edge from the
contract into a service, an import between two services, and a cycle inside the contract.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("contract", "agent", "sim", "localization", "robotino_driver", "palanquin")
LINT = Path(sys.executable).with_name("lint-imports")


def lint(tree: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.run([str(LINT), "--no-cache", str(tree / "pyproject.toml")], cwd=tree,
                          env=env, capture_output=True, text=True, timeout=120)


def copy_tree(dst: Path) -> Path:
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, dst / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.yaml"))
    shutil.copy(ROOT / "pyproject.toml", dst / "pyproject.toml")
    return dst


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    return copy_tree(tmp_path_factory.mktemp("tree"))


def test_lint_imports_keeps_every_contract_on_this_tree():
    res = lint(ROOT)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "3 kept, 0 broken" in res.stdout


@pytest.mark.parametrize(("module", "line", "broken", "named"), [
    ("contract/keys.py", "import agent.sdmpc  # noqa", "palanquin (lab, CLI) above the services",
     "contract.keys -> agent.sdmpc"),
    ("sim/world.py", "import agent.mapping  # noqa", "the four services know nothing of each other",
     "sim.world -> agent.mapping"),
    ("contract/config/loader.py", "import contract.config.fleet  # noqa", "no import cycles",
     ".loader -> .fleet"),
])
def test_lint_imports_fails_on_a_planted_defect(tree, module, line, broken, named):
    path = tree / module
    original = path.read_text()
    try:
        path.write_text(original + "\n" + line + "\n")
        res = lint(tree)
    finally:
        path.write_text(original)
    assert res.returncode != 0
    assert f"{broken}" in res.stdout and "BROKEN" in res.stdout, res.stdout
    assert named in res.stdout, res.stdout
