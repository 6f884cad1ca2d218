"""Configuration parameters declared once: on the dataclass field that holds them.

A settings dataclass (``@settings``: a frozen, slotted dataclass) declares each TOML key on
its field, with the key's kind, range, unit, default and doc::

    @settings
    class Limits:
        rate_hz: float = real(0.5, 200.0, "Hz", default=20.0, doc="telemetry JSON rate")
        max_tilt_rad: float = degrees(5.0, 89.0, key="max_tilt_deg", default=60.0)

and one generic loader reads them all: ``load(Limits, section)`` reads every declared
field through the matching :class:`companion.config.Section` accessor (so a bad value is
reported as always: file, dotted key, value, allowed range, unit), builds the dataclass
and calls ``section.done()`` (unknown keys, with the did-you-mean hint). A class that is
also built in code calls :func:`check_fields` from ``__post_init__``, so the same ranges
hold for ``Limits(rate_hz=-1.0)`` (a ``ValueError`` naming ``Limits.rate_hz``).

Defaults: ``default=`` is what a file that omits the key gets, and the dataclass default
(converted to the field's units). ``file_default=`` is the file's default only: the
constructor keeps the argument required (the service settings, which only their loader
builds, had required constructor arguments before their declarations moved here, and
keep them). Neither: the key is required. Rules between keys (``thrust_max >
thrust_min``) live in the class's ``__post_init__``, which raises
:class:`companion.section.RuleError`: they hold for ``dataclasses.replace`` as for a file,
where :func:`load` (and :func:`build`) report them naming the file and the dotted key.

``key=`` names the TOML key when it differs from the field (``max_tilt_deg`` for
``max_tilt_rad``) and ``convert=`` maps the file's value to the field's (``math.radians``,
an enum, ``"" -> None``). Fields that are not declared (sub-tables, computed values) are
passed to :func:`load` by keyword.

Pure: reads only what a Section hands it.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any, Literal, TypeVar, dataclass_transform

import numpy as np

from companion.section import RuleError

if TYPE_CHECKING:
    from companion.section import Section


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


#: No default: the key must be in the file (and the argument given in code).
REQUIRED: Any = _Required()

_METADATA_KEY = "companion.params"

Kind = Literal["real", "integer", "string", "boolean", "vector", "strings"]
T = TypeVar("T")


@dataclasses.dataclass(frozen=True, slots=True)
class Param:
    """One TOML key: what :func:`load` reads for a field and :func:`check_fields` checks.

    ``lo``, ``hi``, ``unit`` and ``default`` are in the file's units; ``convert`` maps a
    file value (per element for a vector) to the field's, ``field_unit`` names the result.
    """

    kind: Kind
    unit: str = ""
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    length: int = 0
    choices: tuple[str, ...] | None = None
    default: Any = REQUIRED
    key: str | None = None
    convert: Callable[[Any], Any] | None = None
    field_unit: str | None = None
    as_tuple: bool = False
    in_file: bool = True
    doc: str = ""

    def read(self, s: Section, name: str) -> Any:
        """The field's value from ``s`` (TOML key ``key`` or ``name``), in field units."""
        key = self.key or name
        # Section treats a None default as "required"
        d = None if self.default is REQUIRED else self.default
        raw: Any
        if self.kind == "real":
            raw = s.number(key, self.lo, self.hi, self.unit, d, lo_open=self.lo_open)
        elif self.kind == "integer":
            raw = s.integer(key, int(self.lo), int(self.hi), d)
        elif self.kind == "string":
            raw = s.string(key, self.choices, d)
        elif self.kind == "boolean":
            raw = s.boolean(key, d)
        elif self.kind == "vector":
            default = None if d is None else list(d)
            raw = s.vector(
                key, self.lo, self.hi, self.unit, self.length, default, lo_open=self.lo_open
            )
        else:
            raw = s.strings(key, None if d is None else list(d))
        return self.to_field(raw)

    def to_field(self, value: Any) -> Any:
        """A file value (or default) in the field's type and units."""
        if self.kind == "strings":
            return tuple(value)
        if self.kind != "vector":
            return value if self.convert is None else self.convert(value)
        if self.convert is None and not self.as_tuple:
            return value if isinstance(value, np.ndarray) else np.array(value, dtype=float)
        convert = self.convert or float
        items = [convert(float(v)) for v in value]
        return tuple(items) if self.as_tuple else np.array(items)

    def field_bounds(self) -> tuple[float, float, str]:
        """``lo``, ``hi`` and the unit in the field's units (``convert`` is increasing)."""
        if self.convert is None:
            return self.lo, self.hi, self.unit
        return self.convert(self.lo), self.convert(self.hi), self.field_unit or self.unit

    def check(self, label: str, name: str, value: Any) -> None:
        """Raise ``ValueError`` naming ``label`` (``Class.field``) if ``value`` breaks the
        declaration. Strings are checked against their choices; booleans and string lists
        are not checked."""
        if self.kind == "real":
            self._check_number(label, name, value)
        elif self.kind == "integer":
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise ValueError(f"{label} = {value!r} is not an integer")
            if not self.lo <= int(value) <= self.hi:
                raise ValueError(
                    f"{label} = {value!r} is out of range; "
                    f"allowed {int(self.lo)} <= {name} <= {int(self.hi)}"
                )
        elif self.kind == "vector":
            items = list(value) if isinstance(value, Sequence | np.ndarray) else None
            if items is None or len(items) != self.length:
                raise ValueError(f"{label} = {value!r} must hold {self.length} numbers")
            for i, item in enumerate(items):
                self._check_number(f"{label}[{i}]", name, item)
        elif self.kind == "string" and self.choices is not None and value not in self.choices:
            raise ValueError(f"{label} = {value!r} is not allowed; choose one of {self.choices}")

    def _check_number(self, label: str, name: str, value: Any) -> None:
        lo, hi, unit = self.field_bounds()
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ValueError(f"{label} = {value!r} is not a number ({unit})")
        v = float(value)
        below = v <= lo if self.lo_open else v < lo
        if not math.isfinite(v) or below or v > hi:
            op = "<" if self.lo_open else "<="
            raise ValueError(
                f"{label} = {value!r} is out of range; allowed {lo} {op} {name} <= {hi} ({unit})"
            )


def _declare(param: Param, default: Any, file_default: Any) -> Any:
    """The ``dataclasses.field`` carrying ``param``; see the module docstring on defaults."""
    if default is not REQUIRED and file_default is not REQUIRED:
        raise TypeError("give default= or file_default=, not both")
    in_file = default if default is not REQUIRED else file_default
    param = dataclasses.replace(param, default=in_file)
    metadata = {_METADATA_KEY: param}
    if default is REQUIRED:
        return dataclasses.field(metadata=metadata)
    if param.kind == "vector" and not param.as_tuple:  # arrays are mutable: one per instance
        return dataclasses.field(default_factory=lambda: param.to_field(default), metadata=metadata)
    return dataclasses.field(default=param.to_field(default), metadata=metadata)


def real(
    lo: float,
    hi: float,
    unit: str,
    *,
    default: Any = REQUIRED,
    file_default: Any = REQUIRED,
    lo_open: bool = False,
    key: str | None = None,
    convert: Callable[[float], float] | None = None,
    field_unit: str | None = None,
    doc: str = "",
) -> Any:
    """A finite float with ``lo <= value <= hi`` (``lo < value`` with ``lo_open``), in
    ``unit``; ``convert`` (increasing) maps it to the field's ``field_unit``."""
    p = Param(
        "real", unit, lo, hi, lo_open, key=key, convert=convert, field_unit=field_unit, doc=doc
    )
    return _declare(p, default, file_default)


def degrees(
    lo: float,
    hi: float,
    *,
    key: str,
    default: Any = REQUIRED,
    file_default: Any = REQUIRED,
    lo_open: bool = False,
    doc: str = "",
) -> Any:
    """An angle in degrees in the file (``key``, e.g. ``max_tilt_deg``) held in radians
    (``math.radians``, as the loaders always converted it)."""
    return real(
        lo,
        hi,
        "deg",
        default=default,
        file_default=file_default,
        lo_open=lo_open,
        key=key,
        convert=math.radians,
        field_unit="rad",
        doc=doc,
    )


def integer(
    lo: int,
    hi: int,
    unit: str,
    *,
    default: Any = REQUIRED,
    file_default: Any = REQUIRED,
    key: str | None = None,
    in_file: bool = True,
    doc: str = "",
) -> Any:
    """An integer with ``lo <= value <= hi``. ``in_file=False``: a setting of the code only,
    range-checked by :func:`check_fields` but not read from (nor accepted in) a file."""
    p = Param("integer", unit, lo, hi, key=key, in_file=in_file, doc=doc)
    return _declare(p, default, file_default)


def string(
    *,
    choices: Sequence[str] | None = None,
    default: Any = REQUIRED,
    file_default: Any = REQUIRED,
    key: str | None = None,
    convert: Callable[[str], Any] | None = None,
    doc: str = "",
) -> Any:
    """A string, one of ``choices`` when given; ``convert`` maps it to the field's type."""
    options = None if choices is None else tuple(choices)
    p = Param("string", choices=options, key=key, convert=convert, doc=doc)
    return _declare(p, default, file_default)


def boolean(
    *, default: Any = REQUIRED, file_default: Any = REQUIRED, key: str | None = None, doc: str = ""
) -> Any:
    """``true`` or ``false``."""
    return _declare(Param("boolean", key=key, doc=doc), default, file_default)


def vector(
    lo: float,
    hi: float,
    unit: str,
    *,
    length: int = 3,
    default: Any = REQUIRED,
    file_default: Any = REQUIRED,
    lo_open: bool = False,
    key: str | None = None,
    convert: Callable[[float], float] | None = None,
    field_unit: str | None = None,
    as_tuple: bool = False,
    doc: str = "",
) -> Any:
    """``length`` numbers, each in range (a scalar in the file is broadcast); a float64
    array, or a tuple of floats with ``as_tuple``; ``convert`` applies per element."""
    p = Param(
        "vector",
        unit,
        lo,
        hi,
        lo_open,
        length,
        key=key,
        convert=convert,
        field_unit=field_unit,
        as_tuple=as_tuple,
        doc=doc,
    )
    return _declare(p, default, file_default)


def strings(
    *, default: Any = REQUIRED, file_default: Any = REQUIRED, key: str | None = None, doc: str = ""
) -> Any:
    """A list of strings, held as a tuple."""
    return _declare(Param("strings", key=key, doc=doc), default, file_default)


@dataclass_transform(
    frozen_default=True,
    field_specifiers=(real, degrees, integer, string, boolean, vector, strings, dataclasses.field),
)
def settings(cls: type[T]) -> type[T]:
    """``@dataclasses.dataclass(frozen=True, slots=True)`` for a class whose fields are
    declared with :func:`real`, :func:`integer`, ... The decorator only tells type checkers
    (PEP 681) that those calls declare fields, with a default exactly when ``default=`` is
    given."""
    return dataclasses.dataclass(frozen=True, slots=True)(cls)


# --- reading and checking ------------------------------------------------------------------


def declared(cls: type) -> Iterator[tuple[str, Param]]:
    """``(field name, Param)`` of every declared field of dataclass ``cls``, in order."""
    for f in dataclasses.fields(cls):
        param = f.metadata.get(_METADATA_KEY)
        if param is not None:
            yield f.name, param


def file_keys(cls: type) -> dict[str, Param]:
    """The declaration of each key a file holds for dataclass ``cls``, by TOML key."""
    return {p.key or name: p for name, p in declared(cls) if p.in_file}


def param_of(cls: type, name: str) -> Param:
    """The declaration of field ``name`` of ``cls``."""
    for field_name, param in declared(cls):
        if field_name == name:
            return param
    raise KeyError(f"{cls.__name__}.{name} is not a declared parameter")


def read_field(cls: type, section: Section, name: str, **override: Any) -> Any:
    """Read one declared field of ``cls`` from ``section`` (which need not be the table
    the other fields are in). ``override`` replaces parts of the declaration for this read:
    a range or default that depends on another key (``hi=duration_s``)."""
    param = param_of(cls, name)
    if override:
        param = dataclasses.replace(param, **override)
    return param.read(section, name)


def read_fields(cls: type, section: Section, **given: Any) -> dict[str, Any]:
    """Every declared field of ``cls`` read from ``section``, except those in ``given``
    (which are returned as they are), as constructor keywords."""
    values = dict(given)
    for name, param in declared(cls):
        if name not in values and param.in_file:
            values[name] = param.read(section, name)
    return values


def build(cls: type[T], section: Section, **values: Any) -> T:
    """``cls(**values)``, a broken rule between keys (:class:`RuleError` from its
    ``__post_init__``) reported on ``section``: the file and the table's dotted key."""
    try:
        return cls(**values)
    except RuleError as broken:
        raise section.rule_error(broken) from None


def load(cls: type[T], section: Section, **given: Any) -> T:
    """Build ``cls`` from ``section``: the declared fields read from it, the others from
    ``given``; the keys nobody read are rejected (``section.done()``), then the class's
    rules between keys are checked (:func:`build`)."""
    values = read_fields(cls, section, **given)
    section.done()
    return build(cls, section, **values)


def load_each(cls: type[T], section: Section, name: str) -> tuple[T, ...]:
    """``cls`` loaded from each table of the array of tables ``[[name]]`` (none if absent)."""
    if not section.has(name):
        return ()
    return tuple(load(cls, t) for t in section.tables(name))


def check_fields(obj: Any) -> None:
    """Check every declared field of the dataclass instance ``obj`` against its declaration
    (call from ``__post_init__``); raises ``ValueError`` naming ``Class.field``."""
    cls = type(obj).__name__
    for name, param in declared(type(obj)):
        param.check(f"{cls}.{name}", name, getattr(obj, name))


def to_file_dict(obj: Any) -> dict[str, Any]:
    """The TOML keys and file-unit values of a :func:`settings` object: what :func:`load`
    reads back into an equal object (written gain files)."""
    out: dict[str, Any] = {}
    for name, p in declared(type(obj)):
        if not p.in_file:
            continue
        if p.convert is None:
            back: Callable[[float], float] = float
        elif p.convert is math.radians:
            back = math.degrees
        else:
            raise ValueError(f"{type(obj).__name__}.{name}: no inverse of its conversion")
        v = getattr(obj, name)
        if isinstance(v, bool | str | int) and not isinstance(v, float):
            out[p.key or name] = v
        elif isinstance(v, np.ndarray | tuple | list):
            out[p.key or name] = [round(back(float(x)), 10) for x in v]
        else:
            out[p.key or name] = round(back(float(v)), 10)
    return out
