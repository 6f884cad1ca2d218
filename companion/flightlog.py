"""The flight log: MCAP with JSON messages (JSON-schema'd, so Foxglove plots every field),
written by a thread, flushed and fsync'ed every ``flush_interval_s``; and its reader.

File: ``<log.dir>/<namespace>-<UTC YYYYmmdd-HHMMSS>.mcap``. Each message's ``log_time`` is
the receiver's monotonic time mapped to UNIX time at start-up (so ordering never jumps with
the wall clock); every payload also carries ``t_s``, the monotonic seconds the service uses
everywhere. Topics (world ENU / body FLU unless a name says FRD; SI units):

==============  ==========================================================================
``/session``    once: namespace, controller, command path, vehicle, config file, start time
``/estimate``   each control tick: ``p_enu_m``, ``v_enu_m_s``, ``q_enu_flu`` (w, x, y, z),
                ``omega_flu_rad_s``, ``a_enu_m_s2``
``/reference``  each control tick: ``p_enu_m``, ``v_enu_m_s``, ``a_enu_m_s2``,
                ``j_enu_m_s3``, ``yaw_enu_rad``
``/command``    each control tick: ``path``, ``omega_sp_frd_rad_s``, ``thrust_norm``,
                ``torque_norm_frd``, ``sent`` (false: gated by the watchdog or non-finite)
``/mocap``      each mocap sample: ``p_enu_m``, ``q_enu_flu``, ``t_arrival_s``, ``used``
``/timing``     each control tick: ``lateness_s`` (wake-up - deadline), ``compute_s``,
                ``missed`` (deadlines skipped before this tick)
``/mode``       every change: ``kind`` (state, px4_mode, armed, landed, safety, command,
                event), ``old``, ``new``, ``reason``
``/task``       each task start: ``kind`` (takeoff, hover, goto, path_approach, path,
                landing, idle) and its parameters (path: ``name``, ``speed_m_s``,
                ``duration_s``, ``center_enu_m``, ``yaw_enu_rad``, ``start_t_s``)
==============  ==========================================================================

Crash safety: the writer finishes the MCAP chunk in progress, flushes and ``fsync``s every
``flush_interval_s`` (1 s), so a SIGKILL loses at most that much. A killed run's file has
no summary or footer; :func:`read_flight_log` streams it record by record and stops
cleanly at the torn end (``truncated = True``).

``companion report LOG`` turns a log into :class:`companion.report.FlightTrace` values
(:func:`traces_from_log`): one per flown path (reference: the path's analytic position,
e.g. the figure-eight of PAPER.md eq. (40)) and one per hover/goto hold of at least
:data:`MIN_HOLD_S`; the "flown" position is the estimate.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.io.jsonfmt import dumps
from companion.planning.references import FigureEight
from companion.report import FlightTrace

log = logging.getLogger(__name__)

#: hover/goto holds shorter than this are not turned into report traces
MIN_HOLD_S = 4.0
#: a hold's first part (settling) is not scored: min(HOLD_SETTLE_S, half the hold)
HOLD_SETTLE_S = 5.0

_NUM = {"type": "number"}
_VEC = {"type": "array", "items": {"type": "number"}}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}
_INT = {"type": "integer"}

#: topic -> (schema name, JSON-schema properties)
TOPICS: dict[str, tuple[str, dict[str, Any]]] = {
    "/session": (
        "companion.Session",
        {
            "t_s": _NUM,
            "namespace": _STR,
            "controller": _STR,
            "command_path": _STR,
            "vehicle": _STR,
            "config": _STR,
            "start_utc": _STR,
        },
    ),
    "/estimate": (
        "companion.Estimate",
        {
            "t_s": _NUM,
            "p_enu_m": _VEC,
            "v_enu_m_s": _VEC,
            "q_enu_flu": _VEC,
            "omega_flu_rad_s": _VEC,
            "a_enu_m_s2": _VEC,
        },
    ),
    "/reference": (
        "companion.Reference",
        {
            "t_s": _NUM,
            "p_enu_m": _VEC,
            "v_enu_m_s": _VEC,
            "a_enu_m_s2": _VEC,
            "j_enu_m_s3": _VEC,
            "yaw_enu_rad": _NUM,
        },
    ),
    "/command": (
        "companion.Command",
        {
            "t_s": _NUM,
            "path": _STR,
            "omega_sp_frd_rad_s": _VEC,
            "thrust_norm": _NUM,
            "torque_norm_frd": _VEC,
            "sent": _BOOL,
        },
    ),
    "/mocap": (
        "companion.Mocap",
        {"t_s": _NUM, "t_arrival_s": _NUM, "p_enu_m": _VEC, "q_enu_flu": _VEC, "used": _BOOL},
    ),
    "/timing": (
        "companion.Timing",
        {"t_s": _NUM, "lateness_s": _NUM, "compute_s": _NUM, "missed": _INT},
    ),
    "/mode": (
        "companion.ModeChange",
        {"t_s": _NUM, "kind": _STR, "old": _STR, "new": _STR, "reason": _STR},
    ),
    "/task": (
        "companion.Task",
        {
            "t_s": _NUM,
            "kind": _STR,
            "name": _STR,
            "p_enu_m": _VEC,
            "yaw_enu_rad": _NUM,
            "speed_m_s": _NUM,
            "duration_s": _NUM,
            "center_enu_m": _VEC,
            "start_t_s": _NUM,
        },
    ),
}


def _schema(name: str, props: dict[str, Any]) -> bytes:
    return json.dumps(
        {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": name,
            "type": "object",
            "properties": props,
        }
    ).encode()


@dataclass
class FlightLogStats:
    queued: int = 0
    written: int = 0
    dropped: int = 0  # the writer fell behind by more than the queue
    flushes: int = 0
    errors: int = 0
    last_flush_s: float = math.nan


class FlightLogWriter:
    """Non-blocking MCAP writer: :meth:`write` appends to a queue; a thread encodes, writes
    and flushes (see the module docstring)."""

    QUEUE = 200_000

    def __init__(
        self,
        path: str | Path,
        *,
        flush_interval_s: float = 1.0,
        metadata: dict[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        self.metadata = dict(metadata or {})
        self.stats = FlightLogStats()
        self._queue: deque[tuple[str, float, dict[str, Any]]] = deque(maxlen=self.QUEUE)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._writer: Any = None
        self._fh: Any = None
        self._channels: dict[str, int] = {}
        self._mono_to_unix_ns = 0
        self.error: BaseException | None = None

    def start(self) -> None:
        from mcap.writer import CompressionType, Writer

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._mono_to_unix_ns = time.time_ns() - time.monotonic_ns()
        self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._fh, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="companion.flightlog")
        for topic, (name, props) in TOPICS.items():
            sid = self._writer.register_schema(name, "jsonschema", _schema(name, props))
            self._channels[topic] = self._writer.register_channel(topic, "json", sid)
        if self.metadata:
            self._writer.add_metadata("session", {k: str(v) for k, v in self.metadata.items()})
        self._sync()
        self._thread = threading.Thread(target=self._run, name="flightlog", daemon=True)
        self._thread.start()

    def write(self, topic: str, t_s: float, payload: dict[str, Any]) -> None:
        """Queue one message (any thread, never blocks). ``payload`` must not be mutated."""
        if len(self._queue) == self.QUEUE:
            self.stats.dropped += 1
        self._queue.append((topic, t_s, payload))
        self.stats.queued += 1

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _drain(self) -> None:
        w = self._writer
        while self._queue:
            topic, t_s, payload = self._queue.popleft()
            ch = self._channels.get(topic)
            if ch is None:
                self.stats.errors += 1
                continue
            body = dict(payload)
            body["t_s"] = t_s
            data = dumps(body).encode()
            t_ns = int(t_s * 1e9) + self._mono_to_unix_ns
            w.add_message(ch, log_time=t_ns, data=data, publish_time=t_ns)
            self.stats.written += 1

    def _sync(self) -> None:
        self._writer.flush()  # finishes the chunk in progress
        os.fsync(self._fh.fileno())
        self.stats.flushes += 1
        self.stats.last_flush_s = time.monotonic()

    def _run(self) -> None:
        next_flush = time.monotonic() + self.flush_interval_s
        try:
            while not self._stop.is_set():
                self._stop.wait(min(0.1, self.flush_interval_s))
                self._drain()
                if time.monotonic() >= next_flush:
                    self._sync()
                    next_flush += self.flush_interval_s
                    if next_flush < time.monotonic():
                        next_flush = time.monotonic() + self.flush_interval_s
        except BaseException as exc:  # surfaced to the service's flight-log task
            self.error = exc
            log.exception("flight log writer failed")

    def close(self) -> None:
        """Stop the thread, write what is queued, finish the file (summary + footer)."""
        self._stop.set()
        th, self._thread = self._thread, None
        if th is not None:
            th.join(10.0)
        if self._writer is not None:
            try:
                self._drain()
                self._writer.finish()
                os.fsync(self._fh.fileno())
            finally:
                self._fh.close()
                self._writer = None


def log_path(directory: Path, namespace: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    safe = namespace.replace("/", "_")
    path = directory / f"{safe}-{stamp}.mcap"
    n = 1
    while path.exists():
        n += 1
        path = directory / f"{safe}-{stamp}-{n}.mcap"
    return path


# --- reading ------------------------------------------------------------------------------------


@dataclass
class FlightLogData:
    path: Path
    metadata: dict[str, str]
    messages: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    truncated: bool = False
    error: str = ""

    def topic(self, name: str) -> list[dict[str, Any]]:
        return self.messages.get(name, [])

    @property
    def last_t_s(self) -> float:
        ts = [m["t_s"] for msgs in self.messages.values() for m in msgs[-1:] if "t_s" in m]
        return max(ts) if ts else math.nan

    def array(self, topic: str, key: str) -> tuple[np.ndarray, np.ndarray]:
        """(t_s, values) of one vector/number field of a topic, rows without it skipped."""
        rows = [(m["t_s"], m[key]) for m in self.topic(topic) if m.get(key) is not None]
        if not rows:
            return np.empty(0), np.empty((0, 3))
        t = np.array([r[0] for r in rows], dtype=float)
        v = np.array([r[1] for r in rows], dtype=float)
        return t, v


def read_flight_log(path: str | Path) -> FlightLogData:
    """Read every message of a flight log; a torn end (killed writer) is tolerated."""
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    p = Path(path)
    data = FlightLogData(path=p, metadata={})
    channels: dict[int, str] = {}
    with open(p, "rb") as fh:
        reader = StreamReader(fh, skip_magic=False)
        try:
            for rec in reader.records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    topic = channels.get(rec.channel_id)
                    if topic is None:
                        continue
                    try:
                        obj = json.loads(rec.data)
                    except ValueError:
                        continue
                    data.messages.setdefault(topic, []).append(obj)
                elif isinstance(rec, Metadata) and rec.name == "session":
                    data.metadata.update(rec.metadata)
                elif isinstance(rec, Schema):
                    pass
        except Exception as exc:  # EndOfFile, struct.error, zstd errors at the torn end
            data.truncated = True
            data.error = f"{type(exc).__name__}: {exc}"
    return data


def _segments(data: FlightLogData) -> list[tuple[dict[str, Any], float]]:
    """Each task record with the time it ended (next task, or the log's end)."""
    tasks = sorted(data.topic("/task"), key=lambda m: m["t_s"])
    t_end = data.last_t_s
    out = []
    for i, task in enumerate(tasks):
        end = tasks[i + 1]["t_s"] if i + 1 < len(tasks) else t_end
        out.append((task, float(end)))
    return out


def read_truth_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A ground-truth track: a CSV ``t_mono_s,x_enu_m,y_enu_m,z_enu_m`` on the service's
    monotonic clock (the simulator's ``--truth-log``, or a second tracking system mapped to
    it); returns (t (n,), p_enu_m (n, 3)) sorted by time. Raises ``ValueError`` when the
    file has another header or fewer than two finite rows."""
    text = Path(path).read_text().splitlines()
    if not text or text[0].strip() != "t_mono_s,x_enu_m,y_enu_m,z_enu_m":
        raise ValueError(f"{path}: not a truth log (header t_mono_s,x_enu_m,y_enu_m,z_enu_m)")
    rows = []
    for line in text[1:]:
        parts = line.split(",")
        if len(parts) != 4:
            continue  # a line cut short by a killed writer
        try:
            v = [float(x) for x in parts]
        except ValueError:
            continue
        if all(math.isfinite(x) for x in v):
            rows.append(v)
    if len(rows) < 2:
        raise ValueError(f"{path}: fewer than two rows of truth")
    a = np.asarray(rows, dtype=float)
    a = a[np.argsort(a[:, 0], kind="stable")]
    return a[:, 0], a[:, 1:4]


def with_truth(
    trace: FlightTrace, t0_s: float, truth: tuple[np.ndarray, np.ndarray]
) -> FlightTrace:
    """``trace`` (times relative to ``t0_s``) scored against the truth instead of the
    estimate: the truth interpolated at the trace's times; NaN where the truth does not
    cover them (the metrics then say so with an infinite RMSE)."""
    t_truth, p_truth = truth
    t = trace.t_s + t0_s
    inside = (t >= t_truth[0]) & (t <= t_truth[-1])
    p = np.full((t.size, 3), np.nan)
    for k in range(3):
        p[inside, k] = np.interp(t[inside], t_truth, p_truth[:, k])
    return replace(trace, p_enu_m=p, path=f"{trace.path}, truth")


def traces_from_log(data: FlightLogData) -> list[FlightTrace]:
    """Report traces of a log (module docstring); estimate vs the task's reference. Each
    trace's ``extra["t0_s"]`` holds its time origin on the log's monotonic clock."""
    t_est, p_est = data.array("/estimate", "p_enu_m")
    if t_est.size == 0:
        return []
    controller = data.metadata.get("controller", "?")
    cmd_path = data.metadata.get("command_path", "?")
    traces: list[FlightTrace] = []
    for task, t_end in _segments(data):
        kind = task.get("kind")
        if kind == "path" and task.get("name") == "figure8":
            t0 = float(task.get("start_t_s", task["t_s"]))
            duration = float(task["duration_s"])
            end = min(t_end, t0 + duration)
            mask = (t_est >= t0) & (t_est <= end)
            if np.count_nonzero(mask) < 10:
                continue
            eight = FigureEight(
                float(task["speed_m_s"]),
                np.asarray(task["center_enu_m"], dtype=float),
                start_time_s=t0,
                duration_s=duration,
                yaw_enu_rad=float(task.get("yaw_enu_rad") or 0.0),
            )
            t = t_est[mask]
            traces.append(
                FlightTrace(
                    scenario=f"eight-{float(task['speed_m_s']):g}",
                    controller=controller,
                    path=cmd_path,
                    t_s=t - t0,
                    p_enu_m=p_est[mask],
                    p_ref_enu_m=eight.positions(t),
                    score_from_s=0.0,
                    score_until_s=end - t0,
                    extra={"t0_s": np.asarray(t0)},
                )
            )
        elif kind in ("hover", "goto") and task.get("p_enu_m") is not None:
            t0 = float(task["t_s"])
            if t_end - t0 < MIN_HOLD_S:
                continue
            mask = (t_est >= t0) & (t_est < t_end)  # the next task starts at t_end
            if np.count_nonzero(mask) < 10:
                continue
            target = np.asarray(task["p_enu_m"], dtype=float)
            t = t_est[mask]
            traces.append(
                FlightTrace(
                    scenario="hover",
                    controller=controller,
                    path=cmd_path,
                    t_s=t - t0,
                    p_enu_m=p_est[mask],
                    p_ref_enu_m=np.tile(target, (t.size, 1)),
                    score_from_s=min(HOLD_SETTLE_S, 0.5 * (t_end - t0)),
                    extra={"t0_s": np.asarray(t0)},
                )
            )
    return traces
