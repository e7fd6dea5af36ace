"""Reading YAML configuration with errors that name the file, the key and what is wrong.

Every configuration section is parsed through a :class:`Section`, a read-only view of one
YAML mapping that remembers where it came from. Each typed getter validates its value and
raises :class:`ConfigError` (``file: key.path: what is wrong``); :meth:`Section.done` turns
keys nobody asked for into errors, so a misspelt option never passes silently.

Example
-------
>>> s = Section({"ts_s": 0.2}, "fleet.yaml", "controller")
>>> s.number("ts_s", gt=0.0)
0.2
>>> s.done()
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

_MISSING: Any = object()


class ConfigError(ValueError):
    """A configuration or scenario value is wrong; ``str()`` is ``file: key: message``."""

    def __init__(self, file: str, key: str, message: str) -> None:
        self.file = file
        self.key = key
        self.message = message
        super().__init__(f"{file}: {key}: {message}" if key else f"{file}: {message}")


def read_yaml(path: str | Path) -> dict:
    """Load one YAML file whose top level is a mapping; errors are :class:`ConfigError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read file ({exc.strerror or exc})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(str(path), "", f"not valid YAML{where}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(str(path), "", f"top level must be a mapping, got {type(data).__name__}")
    return data


class Section:
    """A validated view of one YAML mapping.

    Parameters
    ----------
    data : mapping
        The parsed YAML mapping.
    file : str
        The file it came from (for error messages).
    path : str
        Dotted key path of this mapping inside the file ('' for the top level).
    """

    def __init__(self, data: Any, file: str, path: str = "") -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(file, path or "(top level)", f"must be a mapping, got {_kind(data)}")
        self.data = data
        self.file = file
        self.path = path
        self._used: set[str] = set()

    # -- plumbing ---------------------------------------------------------------------------
    def key(self, name: str | int) -> str:
        """The dotted path of a child key, for messages."""
        if isinstance(name, int):
            return f"{self.path}[{name}]"
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str, message: str) -> ConfigError:
        return ConfigError(self.file, self.key(name), message)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        self._used.add(name)
        if name in self.data:
            return self.data[name]
        if default is _MISSING:
            raise self.error(name, "missing (required)")
        return default

    def done(self) -> None:
        """Raise for the first key that no getter asked for."""
        unknown = sorted(str(k) for k in self.data if k not in self._used)
        if unknown:
            known = ", ".join(sorted(self._used)) or "none"
            raise self.error(unknown[0], f"unknown key (known here: {known})")

    # -- typed getters ----------------------------------------------------------------------
    def number(
        self,
        name: str,
        default: Any = _MISSING,
        *,
        gt: float | None = None,
        ge: float | None = None,
        lt: float | None = None,
        le: float | None = None,
    ) -> float:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(name, f"must be a number, got {_kind(value)}")
        value = float(value)
        if not np.isfinite(value):
            raise self.error(name, f"must be finite, got {value}")
        _check_range(self, name, value, gt, ge, lt, le)
        return value

    def integer(
        self, name: str, default: Any = _MISSING, *, ge: int | None = None, le: int | None = None
    ) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"must be an integer, got {_kind(value)}")
        _check_range(self, name, value, None, ge, None, le)
        return int(value)

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            raise self.error(name, f"must be true or false, got {_kind(value)}")
        return value

    def string(self, name: str, default: Any = _MISSING, *, choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str) or not value:
            raise self.error(name, f"must be a non-empty string, got {_kind(value)}")
        if choices is not None and value not in choices:
            raise self.error(name, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def vector(self, name: str, default: Any = _MISSING, *, length: int | None = None) -> np.ndarray:
        """A list of finite numbers as a float64 array of shape (length,)."""
        value = self.raw(name, default)
        return as_vector(value, self.file, self.key(name), length)

    def matrix_weight(self, name: str, default: Any = _MISSING, *, size: int = 2) -> np.ndarray:
        """A weight matrix: a scalar (times identity), a diagonal list, or a full square matrix,
        checked to be symmetric positive definite."""
        value = self.raw(name, default)
        key = self.key(name)
        if isinstance(value, np.ndarray):  # the (already valid) default matrix
            return value.copy()
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            mat = float(value) * np.eye(size)
        elif isinstance(value, list) and value and all(isinstance(v, list) for v in value):
            mat = np.array([as_vector(row, self.file, key, size) for row in value])
            if mat.shape != (size, size):
                raise self.error(name, f"must be {size}x{size}, got {mat.shape[0]}x{mat.shape[1]}")
        elif isinstance(value, list):
            mat = np.diag(as_vector(value, self.file, key, size))
        else:
            raise self.error(name, f"must be a number, a diagonal list or a {size}x{size} matrix")
        if not np.all(np.isfinite(mat)) or not np.allclose(mat, mat.T):
            raise self.error(name, "must be a finite symmetric matrix")
        if np.linalg.eigvalsh(mat).min() <= 0.0:
            raise self.error(name, "must be positive definite")
        return mat

    def section(self, name: str, default: Any = _MISSING) -> Section:
        value = self.raw(name, {} if default is _MISSING else default)
        if default is _MISSING and name not in self.data:
            raise self.error(name, "missing (required)")
        return Section(value if value is not None else {}, self.file, self.key(name))

    def items(self, name: str, default: Any = _MISSING) -> list[Any]:
        value = self.raw(name, default)
        if not isinstance(value, list):
            raise self.error(name, f"must be a list, got {_kind(value)}")
        return value

    def sections(self, name: str, default: Any = _MISSING) -> list[Section]:
        """A list of mappings, each as a Section with an indexed path (``robots[2]``)."""
        values = self.items(name, default)
        base = self.key(name)
        return [Section(v, self.file, f"{base}[{i}]") for i, v in enumerate(values)]


def as_vector(value: Any, file: str, key: str, length: int | None = None) -> np.ndarray:
    if not isinstance(value, list) or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
    ):
        raise ConfigError(file, key, f"must be a list of numbers, got {_kind(value)}")
    arr = np.asarray(value, dtype=float)
    if length is not None and arr.shape != (length,):
        raise ConfigError(file, key, f"must have {length} numbers, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(file, key, "numbers must be finite")
    return arr


def _check_range(section: Section, name: str, value: float, gt, ge, lt, le) -> None:
    if gt is not None and not value > gt:
        raise section.error(name, f"must be > {gt}, got {value}")
    if ge is not None and not value >= ge:
        raise section.error(name, f"must be >= {ge}, got {value}")
    if lt is not None and not value < lt:
        raise section.error(name, f"must be < {lt}, got {value}")
    if le is not None and not value <= le:
        raise section.error(name, f"must be <= {le}, got {value}")


def _kind(value: Any) -> str:
    if value is None:
        return "nothing"
    if isinstance(value, str):
        return f"the text {value!r}"
    if isinstance(value, (list, dict)):
        return type(value).__name__
    return f"{type(value).__name__} {value!r}"


def builtin_dir(kind: str) -> Path:
    """The folder of built-in ``fleets`` or ``scenarios``."""
    return Path(str(resources.files("contract") / "data" / kind))


def builtin_names(kind: str) -> list[str]:
    return sorted(p.stem for p in builtin_dir(kind).glob("*.yaml"))


def resolve(name_or_path: str, kind: str, relative_to: Path | None = None) -> Path:
    """A path for a built-in name, a path relative to another file, or a plain path."""
    candidates = []
    p = Path(name_or_path)
    if relative_to is not None and not p.is_absolute():
        candidates.append(relative_to.parent / p)
    candidates.append(p)
    candidates.append(builtin_dir(kind) / f"{name_or_path}.yaml")
    for c in candidates:
        if c.is_file():
            return c
    known = ", ".join(builtin_names(kind))
    raise ConfigError(name_or_path, "", f"no such file and no built-in {kind[:-1]} (built-in: {known})")
