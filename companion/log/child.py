"""The flight log's own process: ``python -m companion.log.child``, spawned by
:class:`companion.log.process.FlightLogProcess` (the pipes, the scheduling and why: that
module's docstring). It reads its settings from the first line of stdin, then records
(``[topic, t_s, payload]`` JSON lines) into a
:class:`~companion.log.writer.FlightLogWriter` until EOF; then it writes what is left,
finishes the file and exits. Status lines go to stdout, its log to stderr (the service's).

Its start-up: the writer's modules (numpy, scipy through the Foxglove derivation, mcap,
zstandard) take about a second to import here and longer on a small board; a thread empties
the pipe into memory meanwhile (up to ``PREFETCH_MAX_BYTES``), so the service's first
records are not dropped for want of room. Only the standard library and orjson are imported
before it runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import select
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import orjson

if TYPE_CHECKING:
    from companion.log.writer import FlightLogWriter

log = logging.getLogger("companion.log.child")

READ_BYTES = 1 << 16
#: the records kept in memory while the writer's modules load
PREFETCH_MAX_BYTES = 64 << 20
#: status lines: at once on a change, else this often
STATUS_PERIOD_S = 1.0


class _Prefetch:
    """A thread that keeps the record pipe empty while the writer is not there yet."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.chunks: list[bytes] = []
        self.size = 0
        self.eof = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="flightlog-prefetch", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> bytes:
        """Stop reading; what was read."""
        self._stop.set()
        self._thread.join()
        return b"".join(self.chunks)

    def _run(self) -> None:
        while not self._stop.is_set():
            if self.size >= PREFETCH_MAX_BYTES:  # full: the pipe fills, the service drops
                time.sleep(0.05)
                continue
            ready, _, _ = select.select([self.fd], [], [], 0.05)
            if not ready:
                continue
            chunk = os.read(self.fd, READ_BYTES)
            if not chunk:
                self.eof = True
                return
            self.chunks.append(chunk)
            self.size += len(chunk)


class _Reporter:
    """The status line to the parent (stdout): at once on a change of state, reason, file
    or count of files, else every ``STATUS_PERIOD_S``; a thread of its own, so a parent
    that reads late stalls only this."""

    def __init__(self, engine: FlightLogWriter, fd: int, dumps: Callable[[Any], bytes]) -> None:
        self.engine = engine
        self.fd = fd
        self.bad = 0  # lines that are not a record (added to the status' errors)
        self.torn = 0  # a last line cut off (the parent died writing it): dropped
        self._dumps = dumps
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="flightlog-status", daemon=True)
        self._gone = False

    def start(self) -> None:
        self.send()
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop, and send the last status."""
        self._stop.set()
        self._thread.join(timeout_s)

    def _key(self) -> tuple[Any, ...]:
        e = self.engine
        return (e.stats.state, e.stats.reason, e.path, len(e.files))

    def _run(self) -> None:
        last, next_s = self._key(), time.monotonic() + STATUS_PERIOD_S
        while not self._stop.wait(0.1):
            key = self._key()
            if key != last or time.monotonic() >= next_s:
                self.send()
                last, next_s = key, time.monotonic() + STATUS_PERIOD_S
        self.send()

    def send(self) -> None:
        if self._gone:
            return
        e = self.engine
        st = e.status()
        st = dataclasses.replace(st, errors=st.errors + self.bad, dropped=st.dropped + self.torn)
        stats = dataclasses.asdict(e.stats)
        stats["errors"] += self.bad
        stats["dropped"] += self.torn
        msg = {
            "status": st.as_dict(),
            "files": [str(p) for p in e.files],
            "path": str(e.path),
            "stats": stats,
        }
        view = memoryview(self._dumps(msg))
        try:
            while view:
                view = view[os.write(self.fd, view) :]
        except OSError:  # the parent is gone: nobody to tell (the records still go on)
            self._gone = True


def _feed(
    engine: FlightLogWriter,
    fd: int,
    rep: _Reporter,
    data: bytes,
    *,
    eof: bool = False,
    read_interval_s: float = 0.0,
) -> None:
    """``data``, then the pipe's records into the writer until EOF."""
    buf = b""
    while True:
        lines = (buf + data).split(b"\n")
        buf = lines.pop()
        for line in lines:
            try:
                topic, t_s, payload = orjson.loads(line)
            except (orjson.JSONDecodeError, TypeError, ValueError):
                rep.bad += 1
                continue
            if (
                isinstance(topic, str)
                and isinstance(t_s, int | float)
                and math.isfinite(t_s)
                and isinstance(payload, dict)
            ):
                engine.write(topic, float(t_s), payload)
            else:  # no time to log it at (a NaN t_s came as null), or not a record
                rep.bad += 1
        if eof:
            break
        if read_interval_s > 0.0:  # fewer, fuller reads: the service's writes wake nobody
            time.sleep(read_interval_s)
        data = os.read(fd, READ_BYTES)
        eof = not data
    if buf:
        rep.torn += 1
        log.warning("the last record was cut off (%d bytes)", len(buf))


def _read_line(fd: int) -> tuple[bytes, bytes]:
    """The first line of ``fd`` and what came after it (``b""`` at EOF before a newline)."""
    buf = b""
    while b"\n" not in buf:
        chunk = os.read(fd, READ_BYTES)
        if not chunk:
            return b"", b""
        buf += chunk
    line, _, rest = buf.partition(b"\n")
    return line, rest


def main() -> int:
    """Settings, records until EOF, the file finished (module docstring)."""
    for sig in (signal.SIGINT, signal.SIGTERM):  # EOF is the only way to end
        signal.signal(sig, signal.SIG_IGN)
    with contextlib.suppress(OSError):  # spawned SCHED_OTHER already; if started otherwise
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    line, rest = _read_line(0)
    if not line:
        return 0  # the parent went before a word
    cfg = orjson.loads(line)
    with contextlib.suppress(OSError):
        os.nice(int(cfg["nice"]))
    pre = _Prefetch(0)
    pre.start()

    from companion.io.jsonfmt import dumps_line
    from companion.log.writer import FlightLogWriter, LogLimits

    logging.basicConfig(
        level=int(cfg["log_level"]),
        format="%(asctime)s %(levelname)s %(name)s [flight log process]: %(message)s",
        stream=sys.stderr,
    )
    engine = FlightLogWriter(
        cfg["path"],
        flush_interval_s=float(cfg["flush_interval_s"]),
        metadata=dict(cfg["metadata"]),
        limits=LogLimits(**cfg["limits"]),
    )
    rep = _Reporter(engine, 1, dumps_line)
    try:
        engine.start()
    except Exception as exc:  # not even a directory for the log: said, then gone
        log.exception("the flight log could not start")
        engine.stats.state, engine.stats.reason = "failed", f"could not start: {exc!r}"
        rep.send()
        return 1
    rep.start()
    try:
        data = rest + pre.stop()
        _feed(
            engine,
            0,
            rep,
            data,
            eof=pre.eof,
            read_interval_s=float(cfg.get("read_interval_s", 0.0)),
        )
    finally:
        engine.close()
        rep.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
