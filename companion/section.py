"""Reading a TOML config file, range-checked: :class:`Section` and :class:`ConfigError`.

A :class:`Section` is one TOML table being read: each accessor (``number``, ``integer``,
``string``, ``boolean``, ``vector``, ``strings``, ``table``, ``tables``) checks the type and
range of one key and records it, and :meth:`Section.done` rejects the keys nobody asked
for, with a did-you-mean hint (usually a typo or a wrong unit suffix such as ``mass_g``).
A problem raises :class:`ConfigError` naming the file, the dotted key, the value and the
allowed range. Which keys a file has is declared once, on the settings dataclasses
(:mod:`companion.params`), and read through these accessors.

A rule between keys (``thrust_max > thrust_min``) is checked by the settings class that
holds the keys, on construction: it raises :class:`RuleError`, which names its key for any
table prefix; the loader re-raises it through :meth:`Section.rule_error`, naming the file
and the dotted key as every other error does.

A file may extend another: ``extends = "other.toml"`` (:meth:`Section.from_file`).

Pure: reads files, nothing else.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

#: How a rule's message spells a key: ``name -> "safety.thrust_max"`` (a file's table) or
#: ``name -> "SafetySettings.thrust_max"`` (a settings object built in code).
KeyName = Callable[[str], str]


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type, out of range or unknown."""

    def __init__(self, source: str, key: str, message: str) -> None:
        self.source = source
        self.key = key
        super().__init__(f"{source}: {message}")


class RuleError(ConfigError):
    """A rule between keys broken, raised by the ``__post_init__`` of the settings class
    that holds the keys (so ``dataclasses.replace`` cannot build a broken object).

    ``name``: the key (in the class's table) the error is reported on; ``message``: the
    text, given how keys are spelled. Built in code, keys are spelled ``Class.field``; a
    loader re-raises it with its table's dotted keys and file (:meth:`Section.rule_error`).
    """

    def __init__(self, owner: object, name: str, message: Callable[[KeyName], str]) -> None:
        cls = type(owner).__name__
        self.name = name
        self.message = message
        self.source = cls
        self.key = f"{cls}.{name}"
        ValueError.__init__(self, message(lambda key: f"{cls}.{key}"))


#: Top-level key naming the file a config file extends (see :meth:`Section.from_file`).
EXTENDS_KEY = "extends"


class Section:
    """A TOML table being read: each accessor checks type and range and records the key.

    Call :meth:`done` after reading to reject keys nobody asked for (usually typos or a
    wrong unit suffix such as ``mass_g``).

    ``origins`` maps each key to the file it came from (a nested map for a sub-table) when
    the data was merged from several files (``extends``); errors then name the file of the
    key. ``None``: every key came from ``source``.
    """

    def __init__(
        self,
        data: dict[str, Any],
        source: str,
        prefix: str = "",
        origins: dict[str, Any] | None = None,
    ) -> None:
        self._data = data
        self._source = source
        self._prefix = prefix
        self._origins = origins
        self._used: set[str] = set()

    @classmethod
    def from_file(cls, path: str | Path) -> Section:
        """Read a TOML file. A top-level ``extends = "base.toml"`` (relative to this file,
        or absolute) loads that file first and merges this one over it: tables key by key,
        arrays and scalars replaced. Chains are allowed, cycles refused. Errors name the
        file a key came from; ``source`` names the whole chain."""
        data, origins, chain = _read_extending(Path(path), ())
        if len(chain) == 1:
            return cls(data, chain[0])
        return cls(data, f"{chain[0]} (extends {' -> '.join(chain[1:])})", origins=origins)

    @property
    def source(self) -> str:
        return self._source

    def source_of(self, name: str) -> str:
        """The file key ``name`` came from (:attr:`source` for a missing key or a table)."""
        origin = self._origins.get(name) if self._origins is not None else None
        return origin if isinstance(origin, str) else self._source

    def key(self, name: str) -> str:
        return f"{self._prefix}{name}"

    def has(self, name: str) -> bool:
        return name in self._data

    def raw(self) -> dict[str, Any]:
        """A copy of this table's values as read from TOML (for merging tables)."""
        return dict(self._data)

    def names(self) -> list[str]:
        """The keys of this table, in file order (for tables keyed by free names)."""
        return list(self._data)

    def error(self, name: str, message: str) -> ConfigError:
        """A :class:`ConfigError` about key ``name``, naming the file it came from."""
        return ConfigError(self.source_of(name), self.key(name), message)

    def rule_error(self, broken: RuleError) -> ConfigError:
        """``broken`` reported on this table: its keys dotted, the file of its key named."""
        return self.error(broken.name, broken.message(self.key))

    def _get(self, name: str, default: Any = None, required: bool = True) -> Any:
        self._used.add(name)
        if name not in self._data:
            if required and default is None:
                raise self.error(name, f"missing key {self.key(name)}")
            return default
        return self._data[name]

    def number(
        self,
        name: str,
        lo: float,
        hi: float,
        unit: str,
        default: float | None = None,
        *,
        lo_open: bool = False,
    ) -> float:
        """A finite float with ``lo <= value <= hi`` (``lo < value`` when ``lo_open``)."""
        raw = self._get(name, default)
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise self.error(
                name, f"{self.key(name)} = {raw!r} is not a number ({unit}); expected {lo}..{hi}"
            )
        value = float(raw)
        below = value <= lo if lo_open else value < lo
        if not math.isfinite(value) or below or value > hi:
            op = "<" if lo_open else "<="
            raise self.error(
                name,
                f"{self.key(name)} = {raw!r} is out of range; "
                f"allowed {lo} {op} {name} <= {hi} ({unit})",
            )
        return value

    def integer(self, name: str, lo: int, hi: int, default: int | None = None) -> int:
        raw = self._get(name, default)
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise self.error(name, f"{self.key(name)} = {raw!r} is not an integer; {lo}..{hi}")
        if raw < lo or raw > hi:
            raise self.error(
                name, f"{self.key(name)} = {raw!r} is out of range; allowed {lo} <= {name} <= {hi}"
            )
        return int(raw)

    def string(
        self, name: str, choices: tuple[str, ...] | None = None, default: str | None = None
    ) -> str:
        raw = self._get(name, default)
        if not isinstance(raw, str):
            raise self.error(name, f"{self.key(name)} = {raw!r} is not a string")
        if choices is not None and raw not in choices:
            raise self.error(
                name, f"{self.key(name)} = {raw!r} is not allowed; choose one of {list(choices)}"
            )
        return raw

    def boolean(self, name: str, default: bool | None = None) -> bool:
        raw = self._get(name, default)
        if not isinstance(raw, bool):
            raise self.error(name, f"{self.key(name)} = {raw!r} is not true/false")
        return raw

    def strings(self, name: str, default: list[str] | None = None) -> tuple[str, ...]:
        """A list of strings, as a tuple."""
        raw = self._get(name, default)
        if not isinstance(raw, list) or not all(isinstance(item, str) for item in raw):
            raise self.error(name, f"{self.key(name)} = {raw!r} is not a list of strings")
        return tuple(raw)

    def vector(
        self,
        name: str,
        lo: float,
        hi: float,
        unit: str,
        length: int = 3,
        default: list[float] | None = None,
        *,
        lo_open: bool = False,
    ) -> np.ndarray:
        """A list of ``length`` numbers, each in range; a scalar is broadcast."""
        raw = self._get(name, default)
        if isinstance(raw, int | float) and not isinstance(raw, bool):
            raw = [raw] * length
        if not isinstance(raw, list) or len(raw) != length:
            raise self.error(
                name, f"{self.key(name)} = {raw!r} must be a list of {length} numbers ({unit})"
            )
        out = np.empty(length)
        for i, item in enumerate(raw):
            if isinstance(item, bool) or not isinstance(item, int | float):
                raise self.error(name, f"{self.key(name)}[{i}] = {item!r} is not a number ({unit})")
            v = float(item)
            below = v <= lo if lo_open else v < lo
            if not math.isfinite(v) or below or v > hi:
                op = "<" if lo_open else "<="
                raise self.error(
                    name,
                    f"{self.key(name)}[{i}] = {item!r} is out of range; "
                    f"allowed {lo} {op} {name} <= {hi} ({unit})",
                )
            out[i] = v
        return out

    def table(self, name: str) -> Section:
        raw = self._get(name, None)
        if not isinstance(raw, dict):
            raise self.error(name, f"[{self.key(name)}] must be a table")
        origins = self._origins.get(name) if self._origins is not None else None
        return Section(
            raw, self._source, f"{self.key(name)}.", origins if isinstance(origins, dict) else None
        )

    def optional_table(self, name: str) -> Section | None:
        if name not in self._data:
            self._used.add(name)
            return None
        return self.table(name)

    def tables(self, name: str) -> list[Section]:
        raw = self._get(name, None)
        if not isinstance(raw, list) or not all(isinstance(t, dict) for t in raw):
            raise self.error(name, f"[[{self.key(name)}]] must be an array of tables")
        # an array replaces the one of an extended file whole: its tables share one file
        source = self.source_of(name)
        return [Section(t, source, f"{self.key(name)}[{i}].") for i, t in enumerate(raw)]

    def done(self) -> None:
        """Reject keys that were not read (typos, wrong unit suffixes)."""
        for name in self._data:
            if name not in self._used:
                close = difflib.get_close_matches(name, sorted(self._used), n=1)
                hint = f" (did you mean {self.key(close[0])}?)" if close else ""
                raise self.error(name, f"unknown key {self.key(name)}{hint}")


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(str(path), "", "file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), "", f"is not valid TOML: {exc}") from None


def _origin_tree(data: dict[str, Any], source: str) -> dict[str, Any]:
    """Every key of ``data`` mapped to ``source`` (sub-tables to their own map)."""
    return {k: _origin_tree(v, source) if isinstance(v, dict) else source for k, v in data.items()}


def _merge(
    base: dict[str, Any],
    base_origins: dict[str, Any],
    top: dict[str, Any],
    top_origins: dict[str, Any],
) -> None:
    """Merge ``top`` over ``base`` in place: tables key by key, anything else replaced."""
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            _merge(base[key], base_origins[key], value, top_origins[key])
        else:
            base[key] = value
            base_origins[key] = top_origins[key]


def _read_extending(
    path: Path, extended_by: tuple[Path, ...]
) -> tuple[dict[str, Any], dict[str, Any], list[str]]:
    """``path``'s data merged over the files it extends, each key's file, and the chain of
    files (``path`` first). ``extended_by``: the files already on the chain (cycles)."""
    source = str(path)
    data = _read_toml(path)
    base_name = data.pop(EXTENDS_KEY, None)
    origins = _origin_tree(data, source)
    if base_name is None:
        return data, origins, [source]
    if not isinstance(base_name, str):
        raise ConfigError(
            source,
            EXTENDS_KEY,
            f"{EXTENDS_KEY} = {base_name!r} is not a string (the path of the file extended)",
        )
    base = Path(base_name)
    if not base.is_absolute():
        base = path.parent / base
    chain = (*extended_by, path.resolve())
    if base.resolve() in chain:
        cycle = " -> ".join(str(p) for p in (*chain, base.resolve()))
        raise ConfigError(source, EXTENDS_KEY, f"{EXTENDS_KEY} = {base_name!r} is a cycle: {cycle}")
    if not base.is_file():
        raise ConfigError(source, EXTENDS_KEY, f"{EXTENDS_KEY} = {base_name!r}: {base} not found")
    merged, merged_origins, files = _read_extending(base, chain)
    _merge(merged, merged_origins, data, origins)
    return merged, merged_origins, [source, *files]
