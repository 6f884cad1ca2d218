"""Typed records that cross a boundary: the flight log's channels (:mod:`companion.log`).

One frozen, slotted dataclass per record. Producers build them and hand
:meth:`LogRecord.as_dict` to the writer: exactly the JSON object each channel has always
carried, fields in declaration order, ``t_s`` (the service's monotonic seconds) last;
consumers (``companion report``, the tests) read logged objects back with
:meth:`LogRecord.parse`. Each channel's JSON Schema is derived from its dataclass
(:func:`json_schema`), so a field is declared once. Frames and units are in the names
(world ENU / body FLU unless a name says FRD; SI units); vectors are numpy arrays when
built by the service, and come back from :meth:`LogRecord.parse` as float arrays
(a ``null`` element, a logged NaN, reads as NaN; a ``null`` scalar as None).
"""

from __future__ import annotations

import math
import types
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, Field, dataclass, field, fields
from typing import Any, ClassVar, Self, Union, get_args, get_origin, get_type_hints

import numpy as np
from numpy.typing import NDArray

#: a vector field: a numpy array from the service, a list in JSON
Vector = NDArray[np.float64] | Sequence[float]

#: field metadata: leave the field out of :meth:`LogRecord.as_dict` when it is None
OMIT_NONE = {"omit_none": True}
#: field metadata: a mapping whose items are merged into the record (not in its schema)
EXTRA = {"extra": True}

_JSON_SCHEMA = "https://json-schema.org/draft/2020-12/schema"


@dataclass(frozen=True, slots=True, kw_only=True)
class LogRecord:
    """A flight-log channel's record: ``TOPIC`` (the MCAP channel), ``SCHEMA_NAME`` (its
    JSON Schema's title) and ``t_s``, the monotonic time it is logged at."""

    TOPIC: ClassVar[str]
    SCHEMA_NAME: ClassVar[str]

    t_s: float

    def as_dict(self) -> dict[str, Any]:
        """The JSON object as logged (fields in order, ``t_s`` last; see module docstring)."""
        out: dict[str, Any] = {}
        for name, kind in _plan(type(self)):
            value = getattr(self, name)
            if kind == "extra":
                out.update(value)
            elif value is not None or kind != "omit_none":
                out[name] = value
        out["t_s"] = self.t_s
        return out

    @classmethod
    def parse(cls, obj: Mapping[str, Any]) -> Self:
        """A logged JSON object as a record: a missing field takes its default (raises
        ``KeyError`` when it has none), vectors become float arrays, keys the record does
        not declare go to its ``EXTRA`` field (or are ignored)."""
        hints = _hints(cls)
        known = {f.name for f in fields(cls)}
        kwargs: dict[str, Any] = {}
        for f in fields(cls):
            if f.metadata.get("extra"):
                kwargs[f.name] = {k: v for k, v in obj.items() if k not in known}
            elif f.name in obj:
                kwargs[f.name] = _coerce(hints[f.name], obj[f.name])
            elif f.default is MISSING and f.default_factory is MISSING:
                raise KeyError(f"{cls.SCHEMA_NAME} record without {f.name!r}")
        return cls(**kwargs)


_PLANS: dict[type[LogRecord], tuple[tuple[str, str], ...]] = {}
_HINTS: dict[type[LogRecord], dict[str, Any]] = {}


def _plan(cls: type[LogRecord]) -> tuple[tuple[str, str], ...]:
    """(name, "extra" | "omit_none" | "") of each field but ``t_s``, in order (cached:
    :meth:`LogRecord.as_dict` runs several times a control tick)."""
    plan = _PLANS.get(cls)
    if plan is None:
        plan = tuple((f.name, _kind(f)) for f in fields(cls) if f.name != "t_s")
        _PLANS[cls] = plan
    return plan


def _kind(f: Field[Any]) -> str:
    if f.metadata.get("extra"):
        return "extra"
    return "omit_none" if f.metadata.get("omit_none") else ""


def _hints(cls: type[LogRecord]) -> dict[str, Any]:
    hints = _HINTS.get(cls)
    if hints is None:
        hints = _HINTS[cls] = get_type_hints(cls)
    return hints


def _is_vector(hint: Any) -> bool:
    origin = get_origin(hint)
    if origin in (Union, types.UnionType):
        args = [a for a in get_args(hint) if a is not type(None)]
        return bool(args) and all(_is_vector(a) for a in args)
    return origin in (np.ndarray, Sequence, list, tuple)


def _scalar(hint: Any) -> Any:
    """``X | None`` -> ``X``; anything else as it is."""
    if get_origin(hint) in (Union, types.UnionType):
        args = [a for a in get_args(hint) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return hint


def _coerce(hint: Any, value: Any) -> Any:
    if value is None:  # a NaN logged as null, or an unknown value
        return None
    if _is_vector(hint):
        return np.array([math.nan if x is None else x for x in value], dtype=float)
    if _scalar(hint) is float:
        return float(value)
    return value


def _json_type(hint: Any) -> dict[str, Any]:
    if _is_vector(hint):
        return {"type": "array", "items": {"type": "number"}}
    h = _scalar(hint)
    for py, name in ((bool, "boolean"), (int, "integer"), (float, "number"), (str, "string")):
        if h is py:
            return {"type": name}
    raise TypeError(f"no JSON type for {hint!r}")


def json_schema(cls: type[LogRecord]) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a channel: one property per field (``t_s``
    first), typed from the field's annotation; an ``EXTRA`` field adds none."""
    hints = _hints(cls)
    props = {"t_s": _json_type(hints["t_s"])}
    for name, kind in _plan(cls):
        if kind != "extra":
            props[name] = _json_type(hints[name])
    return {
        "$schema": _JSON_SCHEMA,
        "title": cls.SCHEMA_NAME,
        "type": "object",
        "properties": props,
    }


# --- the flight log's channels ----------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class SessionRecord(LogRecord):
    """``/session``, once per file: who flies what. Every value is text (it is also the
    MCAP ``session`` metadata, whose values are strings); the fence corners are the JSON
    text of ``[x, y, z]`` and the arm length its ``repr``, for the Foxglove scene."""

    TOPIC: ClassVar[str] = "/session"
    SCHEMA_NAME: ClassVar[str] = "companion.Session"

    namespace: str
    controller: str
    command_path: str
    vehicle: str
    config: str
    start_utc: str
    fence_min_enu_m: str
    fence_max_enu_m: str
    arm_length_m: str

    def metadata(self) -> dict[str, str]:
        """The MCAP ``session`` metadata: every field but ``t_s``."""
        return {name: getattr(self, name) for name, _ in _plan(type(self))}


@dataclass(frozen=True, slots=True, kw_only=True)
class EstimateRecord(LogRecord):
    """``/estimate``, each control tick: the estimator's state (``q_enu_flu`` w, x, y, z)."""

    TOPIC: ClassVar[str] = "/estimate"
    SCHEMA_NAME: ClassVar[str] = "companion.Estimate"

    p_enu_m: Vector
    v_enu_m_s: Vector
    q_enu_flu: Vector
    omega_flu_rad_s: Vector
    a_enu_m_s2: Vector


@dataclass(frozen=True, slots=True, kw_only=True)
class ReferenceRecord(LogRecord):
    """``/reference``, each control tick the controller flies: the planner's reference."""

    TOPIC: ClassVar[str] = "/reference"
    SCHEMA_NAME: ClassVar[str] = "companion.Reference"

    p_enu_m: Vector
    v_enu_m_s: Vector
    a_enu_m_s2: Vector
    j_enu_m_s3: Vector
    yaw_enu_rad: float


@dataclass(frozen=True, slots=True, kw_only=True)
class CommandRecord(LogRecord):
    """``/command``, each control tick: PX4's setpoint (FRD, normalised); ``sent`` false:
    gated by the watchdog or non-finite (then the raw, unguarded setpoint)."""

    TOPIC: ClassVar[str] = "/command"
    SCHEMA_NAME: ClassVar[str] = "companion.Command"

    path: str
    sent: bool
    omega_sp_frd_rad_s: Vector
    thrust_norm: float
    torque_norm_frd: Vector


@dataclass(frozen=True, slots=True, kw_only=True)
class MocapRecord(LogRecord):
    """``/mocap``, each mocap sample (``t_s`` its stamp, ``t_arrival_s`` when it came)."""

    TOPIC: ClassVar[str] = "/mocap"
    SCHEMA_NAME: ClassVar[str] = "companion.Mocap"

    t_arrival_s: float
    p_enu_m: Vector
    q_enu_flu: Vector
    used: bool


@dataclass(frozen=True, slots=True, kw_only=True)
class TimingRecord(LogRecord):
    """``/timing``, each control tick: ``lateness_s`` (wake-up - deadline), ``missed``
    (deadlines skipped before this tick), ``compute_s``."""

    TOPIC: ClassVar[str] = "/timing"
    SCHEMA_NAME: ClassVar[str] = "companion.Timing"

    lateness_s: float
    missed: int
    compute_s: float


@dataclass(frozen=True, slots=True, kw_only=True)
class ModeRecord(LogRecord):
    """``/mode``, every change: ``kind`` (state, px4_mode, armed, landed, safety, command,
    event), ``old``, ``new``, ``reason`` (an event: its kind in ``old``, text in ``new``)."""

    TOPIC: ClassVar[str] = "/mode"
    SCHEMA_NAME: ClassVar[str] = "companion.ModeChange"

    kind: str
    old: str
    new: str
    reason: str


@dataclass(frozen=True, slots=True, kw_only=True)
class TaskRecord(LogRecord):
    """``/task``, each task start: ``kind`` (takeoff, hover, goto, path_approach, path,
    landing, idle), its target and, for a path, the figure-eight's parameters; ``params``
    the task's own extras (e.g. ``altitude_m``), logged beside them."""

    TOPIC: ClassVar[str] = "/task"
    SCHEMA_NAME: ClassVar[str] = "companion.Task"

    kind: str
    yaw_enu_rad: float = 0.0
    p_enu_m: Vector | None = field(default=None, metadata=OMIT_NONE)
    name: str | None = field(default=None, metadata=OMIT_NONE)
    speed_m_s: float | None = field(default=None, metadata=OMIT_NONE)
    duration_s: float | None = field(default=None, metadata=OMIT_NONE)
    center_enu_m: Vector | None = field(default=None, metadata=OMIT_NONE)
    start_t_s: float | None = field(default=None, metadata=OMIT_NONE)
    params: Mapping[str, Any] = field(default_factory=dict, metadata=EXTRA)


#: every channel the service logs, by topic
LOG_RECORDS: dict[str, type[LogRecord]] = {
    r.TOPIC: r
    for r in (
        SessionRecord,
        EstimateRecord,
        ReferenceRecord,
        CommandRecord,
        MocapRecord,
        TimingRecord,
        ModeRecord,
        TaskRecord,
    )
}
