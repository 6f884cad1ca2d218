"""The flight log's writer: MCAP with JSON messages (:mod:`companion.log.schema`), written by a
thread, flushed and fsync'ed every ``flush_interval_s``. The service runs it in a process of
its own (:class:`companion.log.process.FlightLogProcess`, :mod:`companion.log.child`), so its
encoding, compression and Foxglove derivation cost the control process nothing but one
JSON encoding and a pipe write per record; tests use it in-process as well.

File: ``<log.dir>/<namespace>-<UTC YYYYmmdd-HHMMSS>.mcap``. Each message's ``log_time`` is
the receiver's monotonic time mapped to UNIX time at start-up (so ordering never jumps with
the wall clock); every payload also carries ``t_s``, the monotonic seconds the service uses
everywhere.

Crash safety:

* **the service dies** (SIGKILL, a crash, the OOM killer): the log's process reads EOF on
  its pipe, writes every record the service had handed over, finishes the file (summary,
  footer) and exits; nothing is lost but what the service had not written yet
  (``tests/unit/test_flightlog_process.py`` SIGKILLs a parent and reads every record back
  from a whole file). It ignores SIGINT and SIGTERM and has a session of its own, so a
  Ctrl-C, systemd's stop signal or the kill of the service's process group leave it to
  finish.
* **the writer itself dies** (its process killed, the board's power gone): the writer
  finishes the MCAP chunk in progress, flushes and ``fsync``s every ``flush_interval_s``
  (1 s), so that loses at most that much. Such a file has no summary or footer;
  :func:`companion.log.reader.read_flight_log` streams it record by record and stops
  cleanly at the torn end (``truncated = True``). The service sees the process gone:
  status ``failed``, with the exit code or signal, and an event; it flies on without a log.

Memory: mcap's ``Writer`` keeps one ``ChunkIndex`` per finished chunk (with an offset per
channel) for the file's summary section, so a chunk per second costs about 1.3 KB of RAM
per second with the service's 15 channels (4.6 MB/h, measured with ``tracemalloc``). It is
freed when the file is finished: rotation (``max_file_mb``) bounds it to one file's chunks
(about 1.8 MB at 100 MiB and 4.4 MB/min), which is what the soak sees as slow RSS growth
that levels off after the first rotation.

Size cap, rotation, disk full (``[log]``, :class:`LogLimits`; checked after each sync):

* **rotation**: before a file would pass ``max_file_mb`` (its size at the sync, twice the
  last second's growth and an estimate of its summary), it is finished (summary, footer)
  and the flight goes on in ``<name>-002.mcap``, ``-003`` ...; each file is a whole MCAP
  with every schema and channel registered again, the ``session`` metadata, and the last
  record of each :data:`LATCHED_TOPICS` topic (and the Foxglove scene) written again at
  its start, so it opens on its own; :func:`companion.log.reader.flight_files` finds
  a flight's files and :func:`~companion.log.reader.read_flight_logs` reads them as one
  (``companion report`` does). Names: 3-digit parts; a clash of two flights started in
  the same second gets an unpadded ``-2`` from :func:`log_path` instead.
* **cap over the flight's files** (``max_total_mb``; other flights' files are never
  touched): ``when_full = "delete_oldest"`` deletes this flight's oldest files (the
  newest minutes survive, as PX4's logger deletes its oldest logs for space:
  PX4-Autopilot ``src/modules/logger/util.cpp``, ``cleanup_old_logs``); ``"stop"`` finishes
  the file and stops logging (the beginning survives).
* **free space**: below ``min_free_mb`` on the log's filesystem (``statvfs``: what an
  unprivileged writer may use) logging stops with the file finished whole (PX4's logger
  likewise refuses to log on an almost full card, same file), before the disk is full for
  the rest of the system.
* **disk full and write errors**: an ``OSError`` from the disk (ENOSPC, EDQUOT, EFBIG are
  named "disk full"; EIO, EROFS ... "write error") never ends the thread: the file is cut
  back to its last sync (a record boundary: what was synced stays readable) and sealed
  with a DataEnd and a Footer without summary (the MCAP spec allows ``summary_start`` 0),
  logging is *stopped* (``stats.state``, ``stats.reason``); while stopped the queue is
  discarded and counted (``dropped_stopped``; memory stays bounded), and every
  ``retry_s`` the writer looks for ``min_free_mb`` + 1 MiB free and starts the next file.
  The service reports it: telemetry ``log``, status ``logging``, an event on each change
  (:mod:`companion.service.status`, ``Service._flightlog_loop``).
* No room for the first file at start-up: the service starts (and flies) with logging
  stopped, retried as above.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import math
import os
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.foxglove_msgs import LogDeriver
from companion.io.jsonfmt import dumps
from companion.log.schema import CHANNELS, LATCHED_TOPICS
from companion.records import LogStatus

log = logging.getLogger(__name__)

MIB = 1 << 20
#: ``[log] when_full``: the flight's files reach ``max_total_mb``
WHEN_FULL = ("delete_oldest", "stop")
#: errors that mean "no room": a recoverable stop that retries (any other OSError too, but
#: these are the disk-full ones the status names so)
DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})
#: writing resumes only with this much more free space than ``min_free_bytes`` (no
#: thrashing between stop and resume on the last few kilobytes)
RESUME_MARGIN_BYTES = 1 * MIB
#: the smallest file size limit (a file holds its headers and summary beside the data)
MIN_FILE_BYTES = 256 * 1024


@dataclass(frozen=True)
class LogLimits:
    """How big one flight's log may grow (module docstring, "Size cap, rotation, disk
    full"); ``[log]`` in the service config (:class:`companion.service.settings.LogSettings`)."""

    max_file_bytes: int = 100 * MIB  #: rotate before a file would pass this (0: never)
    max_total_bytes: int = 2048 * MIB  #: cap over the flight's files (0: none)
    when_full: str = "delete_oldest"  #: at the cap: delete the flight's oldest file, or stop
    min_free_bytes: int = 50 * MIB  #: less free space than this on the log's disk: stop
    retry_s: float = 5.0  #: stopped for want of space: look again this often

    @classmethod
    def from_mb(
        cls,
        *,
        max_file_mb: float,
        max_total_mb: float,
        when_full: str,
        min_free_mb: float,
        retry_s: float,
    ) -> LogLimits:
        """From ``[log]``'s MiB figures (1 MiB = 2**20 bytes)."""
        return cls(
            max_file_bytes=int(max_file_mb * MIB),
            max_total_bytes=int(max_total_mb * MIB),
            when_full=when_full,
            min_free_bytes=int(min_free_mb * MIB),
            retry_s=retry_s,
        )

    def __post_init__(self) -> None:
        if self.when_full not in WHEN_FULL:
            raise ValueError(f"LogLimits.when_full: {self.when_full!r} is not one of {WHEN_FULL}")
        for name in ("max_file_bytes", "max_total_bytes", "min_free_bytes"):
            if getattr(self, name) < 0:
                raise ValueError(f"LogLimits.{name}: {getattr(self, name)} < 0")
        if not (math.isfinite(self.retry_s) and self.retry_s > 0):
            raise ValueError(f"LogLimits.retry_s: {self.retry_s} is not > 0")
        if self.max_total_bytes and self.max_total_bytes < 2 * self.max_file_bytes:
            raise ValueError(
                f"LogLimits.max_total_bytes ({self.max_total_bytes}) must be at least twice "
                f"max_file_bytes ({self.max_file_bytes}) (or 0: no cap), so the cap can "
                "always be met by deleting or keeping whole files"
            )
        if 0 < self.max_file_bytes < MIN_FILE_BYTES:
            raise ValueError(
                f"LogLimits.max_file_bytes: {self.max_file_bytes} < {MIN_FILE_BYTES} (or 0)"
            )
        if self.max_total_bytes and not self.max_file_bytes:
            raise ValueError("LogLimits.max_total_bytes needs max_file_bytes (rotation)")


@dataclass
class FlightLogStats:
    queued: int = 0
    written: int = 0  # queued records in a file (queued = written + dropped + dropped_stopped)
    dropped: int = 0  # the writer fell behind by more than the queue
    flushes: int = 0
    errors: int = 0  # messages on an unknown topic or that would not encode
    last_flush_s: float = math.nan
    #: "starting", "writing", "stopped" (no room or an I/O error: retries), "failed" (the
    #: thread died on a bug: no retry), "closed"
    state: str = "starting"
    reason: str = ""  # why it stopped (or failed); "" while writing
    stopped_since_s: float = math.nan
    stops: int = 0
    resumes: int = 0
    #: messages lost to a stop: discarded while stopped, plus the part of the failed
    #: file after its last sync (cut back to the last record boundary)
    dropped_stopped: int = 0
    rotations: int = 0
    deleted: int = 0  # files of this flight deleted for max_total_bytes
    bytes_written: int = 0  # over all the flight's files, deleted ones included
    free_bytes: int = -1  # the log filesystem's free space at the last look


class FlightLogWriter:
    """Non-blocking MCAP writer: :meth:`write` appends to a queue; a thread encodes, writes
    and flushes, rotates files, keeps the size cap and stops and resumes on a full disk
    (see the module docstring). The thread never raises into the service: an I/O error
    stops writing (``stats.state == "stopped"``, retried every ``limits.retry_s``); only
    a bug ends it (``"failed"``, :attr:`error`)."""

    QUEUE = 200_000

    def __init__(
        self,
        path: str | Path,
        *,
        flush_interval_s: float = 1.0,
        metadata: dict[str, str] | None = None,
        limits: LogLimits | None = None,
        free_bytes: Callable[[Path], int] | None = None,
    ) -> None:
        self.path = Path(path)  # the file being written (the last one when stopped)
        self.flush_interval_s = flush_interval_s
        self.metadata = dict(metadata or {})
        self.limits = limits or LogLimits()
        self._free_bytes_of = free_bytes or _free_bytes
        self.stats = FlightLogStats()
        self._queue: deque[tuple[str, float, dict[str, Any]]] = deque(maxlen=self.QUEUE)
        self._latched: dict[str, tuple[float, dict[str, Any]]] = {}
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._writer: Any = None
        self._fh: Any = None
        self._channels: dict[str, int] = {}
        self._mono_to_unix_ns = 0
        self.error: BaseException | None = None
        self._first = self.path
        self._part = 1
        #: files of this flight on disk, oldest first, with their sizes (the current last)
        self._files: list[tuple[Path, int]] = []
        self._bytes_gone = 0  # sizes of the files deleted for the cap
        self._good_bytes = 0  # the current file's size at its last sync (a record boundary)
        self._last_sync_bytes = 0
        self._syncs_in_file = 0
        self._header_bytes = 0  # header + schemas + channels + metadata of the current file
        self._unsynced = 0  # messages added since the last sync
        self._unsealed: tuple[Path, int] | None = None
        self._next_retry_s = 0.0
        #: the Foxglove messages derived from the records (companion.foxglove_msgs)
        self._deriver = LogDeriver()

    # --- the service's side --------------------------------------------------------------

    def start(self) -> None:
        """Open the first file and start the thread (no room for the first file: stopped,
        retried as any stop)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._mono_to_unix_ns = time.time_ns() - time.monotonic_ns()
        try:
            self._open(self.path)
            self.stats.state = "writing"
        except OSError as exc:  # a full disk at start-up: the service flies, the log waits
            self._stopped(_why(exc, self.path))
        self._thread = threading.Thread(target=self._run, name="flightlog", daemon=True)
        self._thread.start()

    def write(self, topic: str, t_s: float, payload: dict[str, Any]) -> None:
        """Queue one message (any thread, never blocks). ``payload`` must not be mutated."""
        if len(self._queue) == self.QUEUE:
            self.stats.dropped += 1
        if topic in LATCHED_TOPICS:
            self._latched[topic] = (t_s, payload)
        self._queue.append((topic, t_s, payload))
        self.stats.queued += 1

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def files(self) -> list[Path]:
        """This flight's files still on disk, oldest first (the one being written last)."""
        return [p for p, _ in self._files]

    def status(self) -> LogStatus:
        """The ``logging`` block of the service's status (any thread)."""
        s = self.stats
        state = s.state if self.alive or s.state in ("closed", "starting") else "failed"
        reason = s.reason
        if state == "failed" and not reason:
            reason = f"writer thread ended: {self.error!r}"
        files = list(self._files)
        return LogStatus(
            state=state,
            reason=reason,
            stopped_since_s=s.stopped_since_s,
            file=str(self.path) if state == "writing" else None,
            files=len(files),
            first_file=str(files[0][0]) if files else None,
            bytes=s.bytes_written,
            bytes_on_disk=sum(n for _, n in files),
            written=s.written,
            dropped=s.dropped + s.dropped_stopped,
            dropped_stopped=s.dropped_stopped,
            errors=s.errors,
            stops=s.stops,
            resumes=s.resumes,
            rotations=s.rotations,
            deleted=s.deleted,
            free_mb=s.free_bytes / MIB if s.free_bytes >= 0 else None,
            max_file_mb=self.limits.max_file_bytes / MIB,
            max_total_mb=self.limits.max_total_bytes / MIB,
        )

    def close(self) -> None:
        """Stop the thread, write what is queued, finish the file (summary + footer)."""
        self._stop.set()
        th, self._thread = self._thread, None
        if th is not None:
            th.join(10.0)
        try:
            if self._writer is not None:
                self._drain()
                self._finish()
            elif self._unsealed is not None:
                self._seal()
        except OSError as exc:
            self._abandon(_why(exc, self.path))
        finally:
            self.stats.state = "closed"

    # --- the thread ------------------------------------------------------------------------

    def _run(self) -> None:
        next_flush = time.monotonic() + self.flush_interval_s
        try:
            while not self._stop.is_set():
                self._stop.wait(min(0.1, self.flush_interval_s))
                if self._writer is None:  # stopped: no room (or an I/O error)
                    self._discard()
                    if time.monotonic() >= self._next_retry_s:
                        self._next_retry_s = time.monotonic() + self.limits.retry_s
                        self._try_resume()
                    next_flush = time.monotonic() + self.flush_interval_s
                    continue
                try:
                    self._drain()
                    if time.monotonic() >= next_flush:
                        self._sync()
                        self._keep_limits()
                        next_flush += self.flush_interval_s
                        if next_flush < time.monotonic():
                            next_flush = time.monotonic() + self.flush_interval_s
                except OSError as exc:  # ENOSPC, EDQUOT, EFBIG, EIO ...: stop, retry later
                    self._abandon(_why(exc, self.path))
        except BaseException as exc:  # a bug: surfaced to the service's flight-log task
            self.error = exc
            self.stats.state = "failed"
            self.stats.reason = f"writer thread failed: {exc!r}"
            log.exception("flight log writer failed")

    def _add(self, topic: str, t_s: float, payload: dict[str, Any], *, queued: bool = True) -> None:
        """One record into the file (``queued=False``: a latched repeat, not counted)."""
        ch = self._channels.get(topic)
        if ch is None:
            self.stats.errors += 1
            return
        body = dict(payload)
        body["t_s"] = t_s
        try:
            data = dumps(body).encode()
        except (TypeError, ValueError):  # a payload that is not JSON-able: counted, skipped
            self.stats.errors += 1
            return
        t_ns = int(t_s * 1e9) + self._mono_to_unix_ns
        w = self._writer
        w.add_message(ch, log_time=t_ns, data=data, publish_time=t_ns)
        if queued:
            self.stats.written += 1
            self._unsynced += 1
        for d_topic, d_body in self._deriver.derive(topic, t_s, payload, t_ns):
            d_ch = self._channels[d_topic]
            w.add_message(d_ch, log_time=t_ns, data=dumps(d_body).encode(), publish_time=t_ns)

    def _drain(self) -> None:
        while self._queue:
            topic, t_s, payload = self._queue.popleft()
            self._add(topic, t_s, payload)

    def _discard(self) -> None:
        """Stopped: drop what is queued (memory stays bounded), counted."""
        q = self._queue
        while q:
            q.popleft()
            self.stats.dropped_stopped += 1

    def _sync(self) -> None:
        self._writer.flush()  # finishes the chunk in progress
        os.fsync(self._fh.fileno())
        self._last_sync_bytes = self._good_bytes
        self._good_bytes = self._fh.tell()
        self._unsynced = 0
        self._syncs_in_file += 1
        self._set_current_size(self._good_bytes)
        self.stats.flushes += 1
        self.stats.last_flush_s = time.monotonic()

    # --- files -----------------------------------------------------------------------------

    def _open(self, path: Path) -> None:
        """A new file: header, every topic's schema and channel, the session metadata, the
        latched messages; synced. On failure the partial file is removed and the error
        raised."""
        from mcap.writer import CompressionType, Writer

        fh = open(path, "wb")  # noqa: SIM115 - closed in _finish() / _abandon()
        try:
            self._writer, self._fh, self.path = None, fh, path
            self._channels = {}
            writer = Writer(fh, compression=CompressionType.ZSTD)
            # the library name every log so far carries (the format is unchanged)
            writer.start(profile="", library="companion.flightlog")
            for topic, (name, schema) in CHANNELS.items():
                sid = writer.register_schema(name, "jsonschema", schema)
                self._channels[topic] = writer.register_channel(topic, "json", sid)
            if self.metadata:
                writer.add_metadata("session", {k: str(v) for k, v in self.metadata.items()})
            self._writer = writer
            self._good_bytes = self._last_sync_bytes = self._syncs_in_file = 0
            self._files.append((path, 0))
            # Foxglove: the first poses of the new file come at once; its scene (fence,
            # path, vehicle) is derived again from the latched /session and /task below
            self._deriver.rearm()
            for topic, (t_s, payload) in self._latched.copy().items():
                self._add(topic, t_s, payload, queued=False)
            self._sync()
            self._header_bytes = self._good_bytes
            m = re.fullmatch(r".+-(\d{3})", path.stem) if path != self._first else None
            if m is not None:
                self._part = int(m.group(1))
        except BaseException:
            self._writer = self._fh = None
            with contextlib.suppress(OSError, ValueError):
                fh.close()
            with contextlib.suppress(OSError):
                path.unlink()
            if self._files and self._files[-1][0] == path:
                self._files.pop()
            raise

    def _finish(self) -> None:
        """Close the current file complete: summary, footer, fsync."""
        self._writer.finish()
        self._fh.flush()
        os.fsync(self._fh.fileno())
        size = self._fh.tell()
        self._fh.close()
        self._writer = self._fh = None
        self._good_bytes, self._unsynced = size, 0
        self._set_current_size(size)

    def _abandon(self, why: str) -> None:
        """The current file failed mid-write: cut it back to its last sync (a record
        boundary), seal it (readable, with no summary) and stop; what it held up to that
        sync stays readable."""
        fh, self._fh, self._writer = self._fh, None, None
        self._stopped(why)
        self.stats.dropped_stopped += self._unsynced  # cut off below: lost after all
        self.stats.written -= self._unsynced
        self._unsynced = 0
        if fh is None:
            return
        with contextlib.suppress(OSError, ValueError):  # its flush fails again: the fd closes
            fh.close()
        try:
            os.truncate(self.path, self._good_bytes)
        except OSError:
            log.exception(
                "flight log: could not cut %s back to %d bytes", self.path, self._good_bytes
            )
        self._set_current_size(self._good_bytes)
        self._unsealed = (self.path, self._good_bytes)
        with contextlib.suppress(OSError):
            self._seal()

    def _seal(self) -> None:
        """End a cut-back file with DataEnd + Footer (no summary section, allowed by the
        MCAP spec: summary_start 0) + magic, so readers see a whole file."""
        if self._unsealed is None:
            return
        from mcap.data_stream import RecordBuilder
        from mcap.records import DataEnd, Footer
        from mcap.writer import MCAP0_MAGIC

        path, size = self._unsealed
        rb = RecordBuilder()
        DataEnd(data_section_crc=0).write(rb)  # 0: no CRC (the spec's "not available")
        Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(rb)
        tail = rb.end() + MCAP0_MAGIC  # type: ignore[no-untyped-call]
        try:
            with open(path, "r+b") as fh:
                fh.seek(size)
                fh.write(tail)
                fh.truncate()
                fh.flush()
                os.fsync(fh.fileno())
        except OSError:
            with contextlib.suppress(OSError):
                os.truncate(path, size)  # no half tail
            raise
        self._unsealed = None
        self._resize(path, size + len(tail))

    def _stopped(self, why: str) -> None:
        s = self.stats
        s.state, s.reason = "stopped", why
        s.stopped_since_s = time.monotonic()
        s.stops += 1
        self._next_retry_s = time.monotonic() + self.limits.retry_s
        log.error("flight log stopped: %s", why)

    def _stop_clean(self, why: str) -> None:
        """Stop at a limit (not an error): the file is finished whole."""
        try:
            self._finish()
        except OSError as exc:
            self._abandon(f"{why}; {_why(exc, self.path)}")
            return
        self._stopped(why)

    def _try_resume(self) -> None:
        """Stopped: enough room again? Then a new file of the flight (a failed attempt
        removes its partial file and stays stopped)."""
        L, s = self.limits, self.stats
        self._refresh_sizes()
        try:
            free = self._free_bytes_of(self._first.parent)
        except OSError as exc:
            s.reason = _why(exc, self._first.parent)
            return
        s.free_bytes = free
        if free < L.min_free_bytes + RESUME_MARGIN_BYTES:
            return
        if L.max_total_bytes and L.when_full == "stop" and self._total() >= L.max_total_bytes:
            return
        try:
            self._seal()
            self._open(self._next_path() if self._files else self._first)
        except OSError as exc:
            s.reason = f"{s.reason.split('; retry: ')[0]}; retry: {_why(exc, self.path)}"
            return
        s.state, s.resumes = "writing", s.resumes + 1
        log.warning("flight log resumed in %s after: %s", self.path, s.reason)
        s.reason, s.stopped_since_s = "", math.nan

    def _keep_limits(self) -> None:
        """After a sync: rotate before the file passes ``max_file_bytes``; keep the
        flight's files under ``max_total_bytes``; stop below ``min_free_bytes``."""
        L = self.limits
        grow = max(0, self._good_bytes - self._last_sync_bytes)
        if (
            L.max_file_bytes
            and self._syncs_in_file >= 2  # never a file of headers alone
            and self._good_bytes + 2 * grow + self._summary_bytes() >= L.max_file_bytes
        ):
            self._finish()
            self.stats.rotations += 1
            log.info("flight log: %s full (max_file_bytes), next file", self.path.name)
            self._open(self._next_path())
        if L.max_total_bytes and self._total() + 2 * grow > L.max_total_bytes:
            if L.when_full == "stop":
                self._stop_clean(
                    f"log cap reached: {self._total() / MIB:.1f} MiB in {len(self._files)} "
                    f"files (max_total_mb {L.max_total_bytes / MIB:g}, when_full = stop)"
                )
                return
            while len(self._files) > 1 and self._total() + 2 * grow > L.max_total_bytes:
                old, size = self._files.pop(0)
                with contextlib.suppress(FileNotFoundError):
                    old.unlink()
                self._bytes_gone += size
                self.stats.deleted += 1
                log.info("flight log: deleted %s (max_total_bytes)", old.name)
        free = self._free_bytes_of(self.path.parent)
        self.stats.free_bytes = free
        if free < L.min_free_bytes:
            self._stop_clean(
                f"disk almost full: {free / MIB:.1f} MiB free on {self.path.parent} "
                f"(min_free_mb {L.min_free_bytes / MIB:g})"
            )

    def _summary_bytes(self) -> int:
        """What finishing the file will add (a generous estimate): the summary repeats the
        schemas and channels and indexes every chunk (one per sync at least)."""
        n_ch = len(self._channels)
        return self._header_bytes + (self._syncs_in_file + 2) * (96 + 16 * n_ch) + 4096

    def _next_path(self) -> Path:
        """The flight's next file name (``_open`` takes the number only when it opens)."""
        n = self._part
        while True:
            n += 1
            p = self._first.with_name(f"{self._first.stem}-{n:03d}.mcap")
            if not p.exists():
                return p

    def _total(self) -> int:
        return sum(n for _, n in self._files)

    def _set_current_size(self, size: int) -> None:
        if self._files:
            self._resize(self._files[-1][0], size)

    def _resize(self, path: Path, size: int) -> None:
        for i, (p, _n) in enumerate(self._files):
            if p == path:
                self._files[i] = (p, size)
        self.stats.bytes_written = self._bytes_gone + self._total()

    def _refresh_sizes(self) -> None:
        """Files removed or cut by hand while stopped: sizes as on disk."""
        kept = []
        for p, n in self._files:
            try:
                kept.append((p, p.stat().st_size))
            except FileNotFoundError:
                self._bytes_gone += n
        self._files = kept


def _free_bytes(directory: Path) -> int:
    """Bytes an unprivileged writer may still use on ``directory``'s filesystem."""
    st = os.statvfs(directory)
    return int(st.f_bavail * st.f_frsize)


def _why(exc: OSError, path: Path) -> str:
    """A stop reason: "disk full (ENOSPC: No space left on device) writing PATH"."""
    name = errno.errorcode.get(exc.errno or 0, str(exc.errno))
    what = "disk full" if exc.errno in DISK_FULL_ERRNOS else "write error"
    return f"{what} ({name}: {exc.strerror or exc}) writing {path.name}"


def log_path(directory: Path, namespace: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    safe = namespace.replace("/", "_")
    path = directory / f"{safe}-{stamp}.mcap"
    n = 1
    while path.exists():
        n += 1
        path = directory / f"{safe}-{stamp}-{n}.mcap"
    return path
