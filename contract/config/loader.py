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

    def __reduce__(self) -> tuple:
        # Picklable with its three fields (a process pool sends a worker's exception back; the
        # default would call __init__ with the message alone and fail in the parent).
        return (type(self), (self.file, self.key, self.message))


# Limits of a configuration file. The built-in files are at most 3 kB, 5 levels deep and 700
# nodes; these bounds are far above any real configuration and far below what hurts.
MAX_FILE_BYTES = 1 << 20  # 1 MiB of YAML text
MAX_DEPTH = 32  # nested mappings/lists; PyYAML's recursive composer overflows near 300
MAX_NODES = 100_000  # YAML nodes after expanding aliases (a "billion laughs" bomb is ~1e9)
MAX_ITEMS = 10_000  # entries of one list (waypoints, polygon vertices, ...) unless a getter says less
VECTOR_LIMIT = 1.0e6  # |number| in a list of numbers unless a getter says less: beyond is a typo
WEIGHT_MIN, WEIGHT_MAX = 1.0e-6, 1.0e6  # eigenvalues of a weight matrix (see Section.matrix_weight)


class _LimitsExceeded(yaml.YAMLError):
    def __init__(self, message: str, mark: Any, key: str = "") -> None:
        super().__init__(message)
        self.message, self.mark, self.key = message, mark, key


class _CheckedLoader(yaml.SafeLoader):
    """PyYAML's safe loader that refuses duplicate keys, deep nesting and alias bombs.

    Every node is counted as often as aliases repeat it: an anchor's size is known once its
    node is composed, each alias adds it again, so an exponential expansion stops at the
    count, long before anything is built from it.
    """

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0
        self._sizes: dict[str, int] = {}  # anchor -> its node's size, aliases expanded
        self._path: list[str] = []  # keys from the top to the mapping being composed

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            if event.anchor in self.anchors and event.anchor not in self._sizes:
                raise _LimitsExceeded(f"alias *{event.anchor} inside its own anchor (a structure that "
                                      "contains itself)", event.start_mark, ".".join(self._path))
            self._count(self._sizes.get(event.anchor, 1), event)
            return super().compose_node(parent, index)
        self._depth += 1
        if self._depth > MAX_DEPTH:
            raise _LimitsExceeded(f"nested more than {MAX_DEPTH} levels deep", event.start_mark,
                                  ".".join(self._path))
        before = self._nodes
        self._count(1, event)
        key = index.value if isinstance(index, yaml.ScalarNode) else None  # composing a mapping's value
        if key is not None:
            self._path.append(key)
        node = super().compose_node(parent, index)
        if key is not None:
            self._path.pop()
        self._depth -= 1
        if event.anchor is not None:
            self._sizes[event.anchor] = self._nodes - before
        return node

    def _count(self, n: int, event: Any) -> None:
        self._nodes += n
        if self._nodes > MAX_NODES:
            raise _LimitsExceeded(f"more than {MAX_NODES} values once aliases are expanded (an alias bomb?)",
                                  event.start_mark, ".".join(self._path))

    def compose_mapping_node(self, anchor: Any) -> Any:
        node = super().compose_mapping_node(anchor)
        first: dict[tuple[str, str], Any] = {}
        for key_node, _ in node.value:
            if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == "tag:yaml.org,2002:merge":
                continue  # '<<' merges: keys given here legitimately replace merged ones
            earlier = first.setdefault((key_node.tag, key_node.value), key_node)
            if earlier is not key_node:
                key = ".".join([*self._path, key_node.value])
                raise _LimitsExceeded(f"duplicate key (first at line {earlier.start_mark.line + 1})",
                                      key_node.start_mark, key)
        return node


def read_yaml(path: str | Path) -> dict:
    """Load one YAML file whose top level is a mapping; every problem is a :class:`ConfigError`.

    Refused, each with its own message: unreadable files and non-regular files, files over
    :data:`MAX_FILE_BYTES`, binary files, text that is not UTF-8, empty files, invalid YAML,
    duplicate keys, nesting deeper than :data:`MAX_DEPTH`, more than :data:`MAX_NODES` values
    after alias expansion, and a top level that is not a mapping.
    """
    path = Path(path)
    file = str(path)
    try:
        if not path.is_file():
            what = ("a directory" if path.is_dir() else "not a regular file" if path.exists()
                    else "no such file")
            raise ConfigError(file, "", f"cannot read file ({what})")
        with path.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(file, "", f"cannot read file ({exc.strerror or exc})") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(file, "", f"larger than {MAX_FILE_BYTES // 1024} KiB: not a configuration file")
    nul = raw.find(b"\0")
    if nul >= 0:
        raise ConfigError(file, "", f"a binary file (NUL byte at offset {nul}), not YAML text")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ConfigError(file, "", f"not UTF-8 text (byte 0x{raw[exc.start]:02x} at line {line}); "
                          "save the file as UTF-8") from None
    if not text.strip():
        raise ConfigError(file, "", "the file is empty")
    loader = None
    try:
        loader = _CheckedLoader(text)  # its reader refuses control characters at once
        data = loader.get_single_data()
    except _LimitsExceeded as exc:
        raise ConfigError(file, exc.key, f"{exc.message}{_where(exc.mark)}") from None
    except yaml.reader.ReaderError as exc:
        line = text[: exc.position].count("\n") + 1
        raise ConfigError(file, "", f"not valid YAML: control character #x{exc.character:02x} at line "
                          f"{line}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None)
        raise ConfigError(file, "", f"not valid YAML{_where(mark)}" + (f": {problem}" if problem else "")) \
            from None
    finally:
        if loader is not None:
            loader.dispose()
    if data is None:
        raise ConfigError(file, "", "holds no values (only comments?)")
    if not isinstance(data, dict):
        raise ConfigError(file, "", f"top level must be a mapping, got {_kind(data)}")
    return data


def _where(mark: Any) -> str:
    return f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""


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
        value = _finite(value)
        if value is None:
            raise self.error(name, f"must be finite, got {_kind(self.data.get(name, default))}")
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

    def vector(
        self, name: str, default: Any = _MISSING, *, length: int | None = None, limit: float = VECTOR_LIMIT
    ) -> np.ndarray:
        """A list of finite numbers, each within +-limit, as a float64 array of shape (length,)."""
        value = self.raw(name, default)
        return as_vector(value, self.file, self.key(name), length, limit)

    def matrix_weight(self, name: str, default: Any = _MISSING, *, size: int = 2) -> np.ndarray:
        """A weight matrix: a scalar (times identity), a diagonal list, or a full square matrix,
        checked to be symmetric positive definite."""
        value = self.raw(name, default)
        key = self.key(name)
        if isinstance(value, np.ndarray):  # the (already valid) default matrix
            return value.copy()
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            scalar = _finite(value)
            mat = (np.nan if scalar is None else scalar) * np.eye(size)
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
        eig = np.linalg.eigvalsh(mat)
        if eig.min() <= 0.0:
            raise self.error(name, "must be positive definite")
        if eig.max() > WEIGHT_MAX or eig.min() < WEIGHT_MIN:
            # The QPs' tolerances (solver.eps_*) are absolute: far outside the built-in weights'
            # range (0.01 .. 50) a solution stops meaning what the tolerances promise.
            raise self.error(name, f"eigenvalues must lie in [{WEIGHT_MIN:g}, {WEIGHT_MAX:g}], got "
                             f"{eig.min():.3g} .. {eig.max():.3g}")
        return mat

    def section(self, name: str, default: Any = _MISSING) -> Section:
        value = self.raw(name, {} if default is _MISSING else default)
        if default is _MISSING and name not in self.data:
            raise self.error(name, "missing (required)")
        return Section(value if value is not None else {}, self.file, self.key(name))

    def items(self, name: str, default: Any = _MISSING, *, max_len: int = MAX_ITEMS) -> list[Any]:
        value = self.raw(name, default)
        if not isinstance(value, list):
            raise self.error(name, f"must be a list, got {_kind(value)}")
        if len(value) > max_len:
            raise self.error(name, f"at most {max_len} entries, got {len(value)}")
        return value

    def sections(self, name: str, default: Any = _MISSING, *, max_len: int = MAX_ITEMS) -> list[Section]:
        """A list of mappings, each as a Section with an indexed path (``robots[2]``)."""
        values = self.items(name, default, max_len=max_len)
        base = self.key(name)
        return [Section(v, self.file, f"{base}[{i}]") for i, v in enumerate(values)]


def as_vector(
    value: Any, file: str, key: str, length: int | None = None, limit: float | None = None
) -> np.ndarray:
    """A list of finite numbers within +-limit (default :data:`VECTOR_LIMIT`) as a float64 array."""
    limit = VECTOR_LIMIT if limit is None else limit
    if not isinstance(value, list) or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
    ):
        raise ConfigError(file, key, f"must be a list of numbers, got {_kind(value)}")
    if length is not None and len(value) != length:
        raise ConfigError(file, key, f"must have {length} numbers, got {len(value)}")
    if len(value) > MAX_ITEMS:
        raise ConfigError(file, key, f"at most {MAX_ITEMS} numbers, got {len(value)}")
    numbers = [_finite(v) for v in value]
    if any(v is None for v in numbers):
        raise ConfigError(file, key, "numbers must be finite")
    arr = np.asarray(numbers, dtype=float)
    if arr.size and np.abs(arr).max() > limit:
        raise ConfigError(file, key, f"numbers must lie within +-{limit:g}, got {np.abs(arr).max():g}")
    return arr


def _finite(value: int | float) -> float | None:
    """float(value), or None when it is not finite (inf, nan, or an int beyond float range)."""
    try:
        out = float(value)
    except OverflowError:
        return None
    return out if np.isfinite(out) else None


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
        return f"the text {_short(repr(value))}"
    if isinstance(value, (list, dict)):
        return type(value).__name__
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**15:
        return f"int of {len(str(abs(value)))} digits"
    return f"{type(value).__name__} {_short(repr(value))}"


def _short(text: str, n: int = 60) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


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
