"""Mutations of the built-in fleet and scenario files, and the checks every bad input must pass.

A mutation is applied to the parsed YAML of a built-in file (a value replaced by a value of
another type or out of range, a vector lengthened or shortened, a key removed or added, a value
buried in deep nesting) or to its bytes (another encoding, random bytes, empty, a duplicate key,
an alias bomb). :func:`check_config_error` states what a rejection must look like.
"""

from __future__ import annotations

import math
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml
from hypothesis import strategies as st

from contract.config.loader import ConfigError, builtin_dir

FLEETS = sorted(builtin_dir("fleets").glob("*.yaml"))
SCENARIOS = sorted(builtin_dir("scenarios").glob("*.yaml"))

# Values of the wrong type or out of every range: negative, zero, tiny, huge, not finite,
# beyond float64, text that looks like a number, containers where a scalar goes and back.
BAD_VALUES: list[Any] = [
    None, True, False, "", "text", "1.0", "nan", [], {}, {"x": 1},
    0, -1, 1, 2, 2**31, 10**400, -(10**400), 0.0, -0.0, -1e-9, 1e-300, 1e308, -1e308,
    math.nan, math.inf, -math.inf, [1.0], [1.0, 2.0, 3.0], [[1.0, 2.0]], [math.nan, 0.0], ["a", "b"],
]
bad_values = st.one_of(
    st.sampled_from(BAD_VALUES),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.text(max_size=12),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=5),
)


def paths(doc: Any, prefix: tuple = ()) -> Iterator[tuple]:
    """Every key path of a parsed YAML document (mapping keys and list indices), top first."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield (*prefix, k)
            yield from paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield (*prefix, i)
            yield from paths(v, (*prefix, i))


def _parent(doc: Any, path: tuple) -> Any:
    for p in path[:-1]:
        doc = doc[p]
    return doc


def mutate(doc: Any, kind: str, path: tuple, value: Any = None) -> None:
    """Apply one structural mutation in place (``path`` from :func:`paths`)."""
    parent, last = _parent(doc, path), path[-1]
    if kind == "replace":
        parent[last] = value
    elif kind == "delete":
        del parent[last]
    elif kind == "unknown":  # a key nobody asks for: in the mapping at ``path``, else beside it
        node = parent[last]
        target = node if isinstance(node, dict) else parent if isinstance(parent, dict) else doc
        target["no_such_option"] = 1
    elif kind == "longer":
        old = parent[last]
        parent[last] = [*old, 1.0] if isinstance(old, list) else [old, old]
    elif kind == "shorter":
        old = parent[last]
        parent[last] = old[:-1] if isinstance(old, list) else []
    elif kind == "nest":
        for _ in range(int(value)):
            parent[last] = [parent[last]] if int(value) % 2 else {"deeper": parent[last]}
    else:
        raise ValueError(kind)


STRUCTURAL = ("replace", "delete", "unknown", "longer", "shorter", "nest")


def raw_mutation(text: str, kind: str, data: bytes = b"") -> bytes:
    """A whole-file mutation of the YAML text: encodings, empty, duplicates, bombs, top level."""
    if kind == "latin-1":  # a file saved by an editor in ISO-8859-1
        return ("# réglages de la flotte\n" + text).encode("latin-1", errors="replace")
    if kind == "utf-16":
        return text.encode("utf-16")
    if kind == "random":
        return data
    if kind == "truncated-utf8":
        return text.encode() + "é".encode()[:1]
    if kind == "empty":
        return b""
    if kind == "comment":
        return b"# nothing here\n"
    if kind == "top-list":
        return b"- " + text.replace("\n", "\n  ").encode()
    if kind == "top-scalar":
        return b"just some words\n"
    if kind == "duplicate":  # the first top-level line once more at the end
        first = next(line for line in text.splitlines() if line and not line.startswith((" ", "#", "-")))
        return (text + "\n" + first + "\n").encode()
    if kind == "bomb":
        lines = ['l0: &l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
        lines += [f"l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * 9)}]" for i in range(1, 10)]
        return (text + "\n" + "\n".join(lines) + "\n").encode()
    if kind == "recursive":  # an anchor that contains its own alias
        return (text + "\nloop: &loop {again: *loop}\n").encode()
    if kind == "control-char":  # a BEL pasted from a terminal
        return (text + "\nnote: ring\x07\n").encode()
    if kind == "deep-text":
        return (text + "\ndeep: " + "[" * 5000 + "]" * 5000 + "\n").encode()
    raise ValueError(kind)


RAW = ("latin-1", "utf-16", "random", "truncated-utf8", "empty", "comment", "top-list", "top-scalar",
       "duplicate", "bomb", "recursive", "control-char",
       "deep-text")


_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def dump(doc: Any) -> bytes:
    return yaml.dump(doc, Dumper=_DUMPER, allow_unicode=True, sort_keys=False).encode()


def check_config_error(exc: ConfigError, path: Path, *, needs_key: bool) -> None:
    """A rejection names the file (and the key, for a value's mutation) and says what is wrong."""
    text = str(exc)
    assert exc.file == str(path), text
    assert text.startswith(f"{path}: "), text
    assert exc.message.strip(), text
    if needs_key:
        assert exc.key, f"no key named: {text}"
    if exc.key:
        assert text.startswith(f"{path}: {exc.key}: "), text


def palanquin(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    """The real command line in a subprocess."""
    return subprocess.run([sys.executable, "-m", "palanquin.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def check_cli_rejects(proc: subprocess.CompletedProcess, where: str) -> None:
    """Exit code 2, no traceback, and ``where`` (e.g. ``FILE: key: ``) in the message."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert where in proc.stderr, proc.stderr[-2000:]


def scenario_for_fleet(tmp: Path, fleet_file: Path, scenario: str = "formation_acquisition") -> Path:
    """A copy of a built-in scenario that takes ``fleet_file`` (same robot ids) as its fleet."""
    doc = yaml.safe_load((builtin_dir("scenarios") / f"{scenario}.yaml").read_text())
    doc["fleet"] = str(fleet_file)
    path = tmp / f"{scenario}.yaml"
    path.write_bytes(dump(doc))
    return path
