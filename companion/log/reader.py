"""The flight log's reader: a file (:func:`read_flight_log`), torn ends tolerated, or all the
files of a rotated flight as one (:func:`flight_files`, :func:`read_flight_logs`).

A killed run's file has no summary or footer: :func:`read_flight_log` streams it record
by record and stops cleanly at the torn end (``truncated = True``). Messages come back as
the JSON objects logged; :meth:`FlightLogData.records` parses a channel into its
:mod:`companion.records` dataclass.
"""

from __future__ import annotations

import glob
import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from companion.log.schema import LATCHED_TOPICS
from companion.records import LogRecord

R = TypeVar("R", bound=LogRecord)


@dataclass
class FlightLogData:
    path: Path
    metadata: dict[str, str]
    messages: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    truncated: bool = False
    error: str = ""
    files: list[Path] = field(default_factory=list)  # read_flight_logs: the files read

    def topic(self, name: str) -> list[dict[str, Any]]:
        return self.messages.get(name, [])

    def records(self, kind: type[R]) -> list[R]:
        """The channel ``kind.TOPIC`` parsed into ``kind`` records (:mod:`companion.records`)."""
        return [kind.parse(m) for m in self.topic(kind.TOPIC)]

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
    from mcap.records import Channel, Message, Metadata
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
        except Exception as exc:  # EndOfFile, struct.error, zstd errors at the torn end
            data.truncated = True
            data.error = f"{type(exc).__name__}: {exc}"
    return data


def flight_files(path: str | Path) -> list[Path]:
    """All files of the flight ``path`` belongs to, in order: ``<stem>.mcap`` then its
    rotations ``<stem>-002.mcap``, ``-003`` ... (whichever are still on disk: the cap may
    have deleted the first ones). ``path`` may be any of them."""
    p = Path(path)
    m = re.fullmatch(r"(.+)-(\d{3})", p.stem)
    stem = m.group(1) if m else p.stem
    first = p.with_name(f"{stem}.mcap")
    parts = []
    for q in p.parent.glob(f"{glob.escape(stem)}-[0-9][0-9][0-9].mcap"):
        n = re.fullmatch(rf"{re.escape(stem)}-(\d{{3}})", q.stem)
        if n is not None:
            parts.append((int(n.group(1)), q))
    out = ([first] if first.is_file() else []) + [q for _, q in sorted(parts)]
    return out or [p]


def read_flight_logs(paths: Sequence[str | Path]) -> FlightLogData:
    """The files of one flight (:func:`flight_files`) read as one log: messages in file
    order, the latched repeats (:data:`LATCHED_TOPICS`) that open each later file
    dropped; ``truncated`` when any file is, ``error`` names each such file."""
    if not paths:
        raise ValueError("read_flight_logs: no files")
    parts = [read_flight_log(p) for p in paths]
    out = FlightLogData(path=parts[0].path, metadata={}, files=[d.path for d in parts])
    seen: dict[str, set[float]] = {t: set() for t in LATCHED_TOPICS}
    errors = []
    for d in parts:
        for k, v in d.metadata.items():
            out.metadata.setdefault(k, v)
        for topic, msgs in d.messages.items():
            dst = out.messages.setdefault(topic, [])
            if topic in seen:
                for msg in msgs:
                    t = float(msg.get("t_s", math.nan))
                    if t not in seen[topic]:
                        seen[topic].add(t)
                        dst.append(msg)
            else:
                dst.extend(msgs)
        if d.truncated:
            out.truncated = True
            errors.append(f"{d.path.name}: {d.error}")
    out.error = "; ".join(errors)
    return out
