"""Typed records that cross a boundary: the flight log's channels (:mod:`companion.log`),
``<ns>/telemetry`` and ``<ns>/status`` (:mod:`companion.service.status`,
:mod:`companion.io.telemetry`).

One frozen, slotted dataclass per record (a block of telemetry or status is a record of
its own). Producers build them; :meth:`Record.as_dict` is exactly the JSON object each
has always been (fields in declaration order; a log record's ``t_s``, the service's
monotonic seconds, last, where the writer has always put it); consumers (``companion
report``, the tests) read received or logged objects back with :meth:`Record.parse`. Each
log channel's JSON Schema is derived from its dataclass (:func:`json_schema`), so a field
is declared once. Frames and units are in the names (world ENU / body FLU unless a name
says FRD; SI units); vectors are numpy arrays when built by the service, and come back
from :meth:`Record.parse` as float arrays (a ``null`` element, a NaN sent, reads as NaN;
so does a ``null`` float field, while an optional field's ``null`` reads as None).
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

#: field metadata: leave the field out of :meth:`Record.as_dict` when it is None
OMIT_NONE = {"omit_none": True}
#: field metadata: a mapping (or a record) whose items are merged into the record's object
EXTRA = {"extra": True}

_JSON_SCHEMA = "https://json-schema.org/draft/2020-12/schema"


@dataclass(frozen=True, slots=True, kw_only=True)
class Record:
    """A record that crosses a boundary as a JSON object (module docstring)."""

    def as_dict(self) -> dict[str, Any]:
        """The JSON object as sent or logged: fields in order (a log record's ``t_s``
        last), nested records as objects, ``OMIT_NONE`` fields left out when None,
        ``EXTRA`` fields merged in. Values are not copied (numpy arrays stay arrays)."""
        out: dict[str, Any] = {}
        for name, kind in _plan(type(self)):
            value = getattr(self, name)
            if kind == "extra":
                out.update(value.as_dict() if isinstance(value, Record) else value)
            elif kind == "record":
                out[name] = None if value is None else value.as_dict()
            elif value is not None or kind != "omit_none":
                out[name] = value
        return out

    @classmethod
    def parse(cls, obj: Mapping[str, Any]) -> Self:
        """A received or logged JSON object as a record: a missing field takes its default
        (raises ``KeyError`` when it has none), vectors become float arrays, nested
        objects records; keys the record does not declare go to its ``EXTRA`` field (or
        are ignored)."""
        hints = _hints(cls)
        known = {f.name for f in fields(cls)}
        kwargs: dict[str, Any] = {}
        for f in fields(cls):
            if f.metadata.get("extra"):
                rec = _record_type(hints[f.name])
                rest = {k: v for k, v in obj.items() if k not in known}
                kwargs[f.name] = rest if rec is None else rec.parse(obj)
            elif f.name in obj:
                kwargs[f.name] = _coerce(hints[f.name], obj[f.name])
            elif f.default is MISSING and f.default_factory is MISSING:
                raise KeyError(f"{cls.__name__} without {f.name!r}")
        return cls(**kwargs)


@dataclass(frozen=True, slots=True, kw_only=True)
class LogRecord(Record):
    """A flight-log channel's record: ``TOPIC`` (the MCAP channel), ``SCHEMA_NAME`` (its
    JSON Schema's title) and ``t_s``, the monotonic time it is logged at (last in
    :meth:`as_dict`, where the writer has always put it)."""

    TOPIC: ClassVar[str]
    SCHEMA_NAME: ClassVar[str]

    t_s: float


_PLANS: dict[type[Record], tuple[tuple[str, str], ...]] = {}
_HINTS: dict[type[Record], dict[str, Any]] = {}


def _plan(cls: type[Record]) -> tuple[tuple[str, str], ...]:
    """(name, "extra" | "record" | "omit_none" | "") of each field, in the order of
    :meth:`Record.as_dict` (cached: it runs several times a control tick)."""
    plan = _PLANS.get(cls)
    if plan is None:
        hints = _hints(cls)
        names = [f for f in fields(cls) if f.name != "t_s" or not issubclass(cls, LogRecord)]
        if issubclass(cls, LogRecord):
            names += [f for f in fields(cls) if f.name == "t_s"]
        plan = tuple((f.name, _kind(f, hints[f.name])) for f in names)
        _PLANS[cls] = plan
    return plan


def _kind(f: Field[Any], hint: Any) -> str:
    if f.metadata.get("extra"):
        return "extra"
    if _record_type(hint) is not None:
        return "record"
    return "omit_none" if f.metadata.get("omit_none") else ""


def _hints(cls: type[Record]) -> dict[str, Any]:
    hints = _HINTS.get(cls)
    if hints is None:
        hints = _HINTS[cls] = get_type_hints(cls)
    return hints


def _is_vector(hint: Any) -> bool:
    origin = get_origin(hint)
    if origin in (Union, types.UnionType):
        args = [a for a in get_args(hint) if a is not type(None)]
        return bool(args) and all(_is_vector(a) for a in args)
    return origin is np.ndarray or (origin is Sequence and get_args(hint) == (float,))


def _scalar(hint: Any) -> Any:
    """``X | None`` -> ``X``; anything else as it is."""
    if get_origin(hint) in (Union, types.UnionType):
        args = [a for a in get_args(hint) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return hint


def _record_type(hint: Any) -> type[Record] | None:
    h = _scalar(hint)
    return h if isinstance(h, type) and issubclass(h, Record) else None


def _coerce(hint: Any, value: Any) -> Any:
    if value is None:  # JSON null: a NaN or infinity sent (a float), or an unknown value
        return math.nan if hint is float else None
    if _is_vector(hint):
        return np.array([math.nan if x is None else x for x in value], dtype=float)
    rec = _record_type(hint)
    if rec is not None:
        return rec.parse(value)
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
        if kind != "extra" and name != "t_s":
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
        return {name: getattr(self, name) for name, _ in _plan(type(self)) if name != "t_s"}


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

    @classmethod
    def event(cls, t_s: float, kind: str, text: str, reason: str = "") -> ModeRecord:
        """An event's record: ``kind`` "event", the event's kind in ``old``, its text in
        ``new`` (:class:`companion.service.events.EventLog`)."""
        return cls(t_s=t_s, kind="event", old=kind, new=text, reason=reason)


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


# --- telemetry and status (<ns>/telemetry, <ns>/status: companion.service.status) -------------

#: the telemetry's schema name (every message's ``schema``)
TELEMETRY_SCHEMA = "companion.telemetry/1"


@dataclass(frozen=True, slots=True, kw_only=True)
class Px4Telemetry(Record):
    """Telemetry's ``px4``: the link and PX4's state; samples ``rejected`` at the ingest by
    stream and reason, and how long the IMU or attitude has delivered only rejected ones
    (``data_bad_s``); ``imu_degraded``: attitude setpoints, PX4 closes attitude."""

    connected: bool
    armed: bool | None
    mode: str | None  # MAVSDK FlightMode name, e.g. "OFFBOARD"
    landed: str | None  # "ON_GROUND", "IN_AIR", ...
    attitude_age_s: float
    imu_age_s: float
    imu_rate_hz: float
    link_delay_s: float  # TIMESYNC round trip (or 2 x IMU lateness)
    slow_link: bool  # the rates path on attitude setpoints
    rejected: Mapping[str, Mapping[str, int]]
    data_bad_s: float
    imu_degraded: bool


@dataclass(frozen=True, slots=True, kw_only=True)
class PoseTelemetry(Record):
    """Telemetry's ``pose``: the estimate (``t_s`` its own time, for scoring against truth)."""

    t_s: float
    p_enu_m: Vector
    v_enu_m_s: Vector
    q_enu_flu: Vector
    rpy_deg: Vector


@dataclass(frozen=True, slots=True, kw_only=True)
class ReferenceTelemetry(Record):
    """Telemetry's ``reference``, while the controller flies."""

    p_enu_m: Vector
    v_enu_m_s: Vector
    yaw_enu_rad: float


@dataclass(frozen=True, slots=True, kw_only=True)
class ErrorTelemetry(Record):
    """Telemetry's ``error``: estimate - reference."""

    p_enu_m: Vector
    norm_m: float


@dataclass(frozen=True, slots=True, kw_only=True)
class CommandTelemetry(Record):
    """Telemetry's ``command``: the last setpoint sent (FRD, normalised)."""

    path: str
    omega_sp_frd_rad_s: Vector
    thrust_norm: float
    torque_norm_frd: Vector


@dataclass(frozen=True, slots=True, kw_only=True)
class SafetyTelemetry(Record):
    """Telemetry's ``safety``: level (ok, degraded, holding, failsafe), its flags, the last
    safety event's text, the watchdog's trips."""

    level: str
    flags: Sequence[str]
    last_event: str
    watchdog_trips: int


@dataclass(frozen=True, slots=True, kw_only=True)
class MocapTelemetry(Record):
    """Telemetry's ``mocap``: the last sample's age, the frozen detector (``frozen_since_s``:
    the sample stamp it fired at), the ingest's counts and latency (None before it has
    any), ``source``: the brief of ``companion mocap``'s last record (None: no bridge)."""

    age_s: float
    frozen: bool
    frozen_since_s: float | None
    accepted: int | None
    rejected: int | None
    latency_p50_ms: float | None
    source: Mapping[str, Any] | None


@dataclass(frozen=True, slots=True, kw_only=True)
class EstimatorTelemetry(Record):
    """Telemetry's ``estimator``: mode, health, position 1-sigma (m)."""

    mode: str
    healthy: bool
    position_std_m: float


@dataclass(frozen=True, slots=True, kw_only=True)
class LogBrief(Record):
    """Telemetry's ``log``: is the flight log being written, why not, what was lost."""

    state: str
    reason: str
    dropped: int


@dataclass(frozen=True, slots=True, kw_only=True)
class Telemetry(Record):
    """``<ns>/telemetry`` (:meth:`companion.service.status.StatusBuilder.telemetry`;
    world ENU / body FLU, SI units; a block is None when unknown). ``task``, ``timing``
    and ``planner`` are the task's, the loop timers' and the planner's own summaries."""

    schema: str = TELEMETRY_SCHEMA
    ns: str
    t_s: float
    state: str
    state_age_s: float
    task: Mapping[str, Any]
    px4: Px4Telemetry
    pose: PoseTelemetry | None
    reference: ReferenceTelemetry | None
    error: ErrorTelemetry | None
    command: CommandTelemetry | None
    timing: Mapping[str, Mapping[str, Any]]
    safety: SafetyTelemetry
    mocap: MocapTelemetry
    estimator: EstimatorTelemetry
    planner: Mapping[str, Any]
    log: LogBrief | None


@dataclass(frozen=True, slots=True, kw_only=True)
class LogStatus(Record):
    """Status' ``logging``: the flight log in full
    (:meth:`companion.log.process.FlightLogProcess.status`). ``state``: starting, writing,
    stopped (no room or an I/O error: retried), failed (the writer thread or its process
    died), closed."""

    state: str
    reason: str
    stopped_since_s: float
    file: str | None  # the file being written (None unless writing)
    files: int
    first_file: str | None
    bytes: int
    bytes_on_disk: int
    written: int
    dropped: int
    dropped_stopped: int
    errors: int
    stops: int
    resumes: int
    rotations: int
    deleted: int
    free_mb: float | None
    max_file_mb: float
    max_total_mb: float

    def brief(self) -> LogBrief:
        """Telemetry's view of it."""
        return LogBrief(state=self.state, reason=self.reason, dropped=self.dropped)


@dataclass(frozen=True, slots=True, kw_only=True)
class MocapIngestStatus(Record):
    """Status' ``mocap_ingest``: the ingest's counters; ``key`` the key subscribed to and,
    for the rmw_zenoh format, sequence gaps and the ROS publishers."""

    received: int
    accepted: int
    rejected: Mapping[str, int]
    queue_dropped: int
    loop_latency_p99_ms: float
    key: str
    seq_lost: int
    seq_repeated: int
    ros_publishers: Any


@dataclass(frozen=True, slots=True, kw_only=True)
class WatchdogStatus(Record):
    """Status' ``watchdog``: the setpoint watchdog's figures."""

    trips: int
    bound_s: float
    last_trip_silence_s: float
    last_trip_result: str
    host_stalls: int
    last_host_stall_s: float


@dataclass(frozen=True, slots=True, kw_only=True)
class ConfigStatus(Record):
    """Status' ``config``: what the service runs, and the ground's 3-D view (fence box,
    body size: ``companion foxglove``)."""

    source: str
    vehicle: str
    controller: str
    command_path: str
    control_rate_hz: float
    planner_rate_hz: float
    log_file: str | None
    fence_min_enu_m: Vector
    fence_max_enu_m: Vector
    arm_length_m: float
    #: ``[px4] link``: how setpoints reach PX4 (``mavlink`` | ``zenoh``: its Zenoh bridge)
    px4_link: str = "mavlink"


@dataclass(frozen=True, slots=True, kw_only=True)
class Status(Record):
    """``<ns>/status`` (:meth:`companion.service.status.StatusBuilder.status`): the
    telemetry's fields, then the blocks only a query gets. ``events``: the last ones,
    newest last, ``{"t_s", "kind", "text"}``; ``prearm``: the failing pre-arm checks."""

    telemetry: Telemetry = field(metadata=EXTRA)
    estimator_stats: Mapping[str, Any]
    mocap_source: Mapping[str, Any] | None
    mocap_ingest: MocapIngestStatus | None
    counters: Mapping[str, Any]
    watchdog: WatchdogStatus
    prearm: Sequence[str]
    events: Sequence[Mapping[str, Any]]
    logging: LogStatus | None
    queries: Mapping[str, Any]
    config: ConfigStatus
