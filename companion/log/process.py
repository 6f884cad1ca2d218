"""The flight log in a process of its own: :class:`FlightLogProcess` is the service's side,
:mod:`companion.log.child` the child (``python -m companion.log.child``), which runs the writer
(:class:`companion.log.writer.FlightLogWriter`: MCAP, zstd, the Foxglove derivation,
rotation, the caps, disk full) on the records it reads from a pipe.

Why: the writer's encoding, compression and derivation (3-5 % of a core at 120 Hz mocap)
and the GIL it holds while doing them were the control process's; now the control process
only encodes each record once (orjson) and hands it to the kernel (one ``write`` on a
non-blocking pipe, a few microseconds: ``benchmarks/flightlog.py``).

The pipes (both JSON lines, :func:`companion.io.jsonfmt.dumps_line`; neither encoder writes
a raw newline inside JSON, so a line is a frame and a torn last line is recognisable):

* **records**, parent -> child (the child's stdin): a first line with the child's settings
  (path, flush interval, metadata, limits, nice, log level), then one line per record,
  ``[topic, t_s, payload]``. The parent never waits on it: a record the full pipe (1 MiB,
  ``F_SETPIPE_SZ``: seconds of the service's ~500 records/s) will not take is dropped and
  counted (``dropped`` in the status), except a latched one (``/session``, ``/task``:
  every rotated file repeats them), which waits in a small buffer with the rest of a
  frame the pipe took only part of, sent before anything newer. The child reads the pipe
  every ``READ_INTERVAL_S`` (20 ms), so a write rarely has a reader to wake.
* **status**, child -> parent (its stdout): ``{"status": LogStatus, "files": [...],
  "path": ..., "stats": FlightLogStats}`` on every change of state, file or count of
  files, and once a second; :meth:`FlightLogProcess.status` reads what has come (without
  waiting), keeps the last and adds its own drops. The child gone (crashed, killed) is
  state ``failed`` with why (exit code or signal); the service's 1 Hz flight-log task
  raises an event, the vehicle flies on.

Ending: EOF on its stdin is the child's only signal to end, and it comes whether the
service closes the pipe (:meth:`FlightLogProcess.close`, which waits up to
``close_timeout_s`` for the file to be finished) or dies (SIGKILL, a crash: the kernel
closes the pipe). The child then writes every record still in the pipe, finishes the file
(summary, footer) and exits. The write end is close-on-exec, so no other program the
service starts can hold it open; the child ignores SIGINT and SIGTERM (a terminal's Ctrl-C,
systemd's stop signal to the whole unit) and runs in a session of its own (a process group
killed with the service leaves it to finish the file).

Scheduling: the child is spawned ``SCHED_OTHER`` (``posix_spawn``'s scheduler attribute,
before its first instruction, even when the service runs ``SCHED_FIFO`` as the systemd
unit starts it) and lowers its priority (``nice``, 5 by default), so it never competes with
the control loop; a full pipe costs records, never control ticks. Start-up costs the
service one ``posix_spawn`` (a few milliseconds); the child's own start (an interpreter,
numpy, mcap: a few hundred milliseconds) happens while the first records wait in the pipe.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import logging
import math
import os
import select
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import orjson

from companion.io.jsonfmt import dumps_line
from companion.log.schema import LATCHED_TOPICS
from companion.log.writer import MIB, FlightLogStats, LogLimits
from companion.records import LogStatus

log = logging.getLogger(__name__)

MODULE = "companion.log.child"
#: how much the record pipe may hold (F_SETPIPE_SZ; the kernel's pipe-max-size, 1 MiB by
#: default, bounds it for an unprivileged process; at worst the default 64 KiB)
PIPE_BYTES = 1 * MIB
#: latched records and the tail of a partly written frame waiting for room in the pipe
PENDING_MAX_BYTES = 1 * MIB
#: the child's niceness (added to the service's)
NICE = 5
#: the child reads the pipe this often (0: whenever a record comes). A reader waiting in
#: read() is woken by every write, and the waking is the service's CPU: 20 ms saves about a
#: quarter of write()'s cost (benchmarks/flightlog.py: 5.4 against 7.1 us a record)
READ_INTERVAL_S = 0.02


class FlightLogProcess:
    """The flight log written by a child process (module docstring), with
    :class:`~companion.log.writer.FlightLogWriter`'s interface for the service:
    :meth:`start`, :meth:`write` (never blocks, never raises), :meth:`status`,
    :attr:`alive`, :attr:`files`, :attr:`stats`, :attr:`path`, :meth:`close`."""

    def __init__(
        self,
        path: str | Path,
        *,
        flush_interval_s: float = 1.0,
        metadata: dict[str, str] | None = None,
        limits: LogLimits | None = None,
        nice: int = NICE,
        read_interval_s: float = READ_INTERVAL_S,
        close_timeout_s: float = 10.0,
    ) -> None:
        self.path = Path(path)  # the file being written (the last one when stopped)
        self.flush_interval_s = flush_interval_s
        self.metadata = dict(metadata or {})
        self.limits = limits or LogLimits()
        self.nice = nice
        self.read_interval_s = read_interval_s
        self.close_timeout_s = close_timeout_s
        self.pid = 0  # the child's
        self.spawn_s = math.nan  # how long start() took
        self._fd = -1  # the record pipe's write end
        self._status_fd = -1  # the status pipe's read end
        self._lock = threading.Lock()
        self._pending = bytearray()
        self._started = self._closed = False
        self._lost = ""  # why the record pipe broke ("" while it works)
        self._exit = ""  # how the child ended ("" while it runs)
        self._queued = self._dropped = self._errors = 0
        self._inbox = bytearray()
        self._status: LogStatus | None = None
        self._file_names: list[str] = []
        self._reports = 0  # status lines taken
        self._last: tuple[tuple[Any, ...], LogStatus] | None = None  # status()'s, cached
        self._child_stats: dict[str, Any] = {}

    # --- the service's side ------------------------------------------------------------

    def start(self) -> None:
        """Spawn the child and hand it its settings; returns at once (the child opens the
        file while the first records wait in the pipe)."""
        t0 = time.perf_counter()
        rec_r, rec_w = _above_stdio(os.pipe())
        st_r, st_w = _above_stdio(os.pipe())
        with contextlib.suppress(OSError):  # a bigger pipe where the kernel allows it
            fcntl.fcntl(rec_w, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
        try:
            self.pid = _spawn(rec_r, st_w, str(self.path))
        except BaseException:
            for fd in (rec_w, st_r):
                os.close(fd)
            raise
        finally:
            os.close(rec_r)
            os.close(st_w)
        settings = {
            "path": str(self.path),
            "flush_interval_s": self.flush_interval_s,
            "metadata": self.metadata,
            "limits": dataclasses.asdict(self.limits),
            "nice": self.nice,
            "read_interval_s": self.read_interval_s,
            "log_level": logging.getLogger("companion").getEffectiveLevel(),
        }
        with self._lock:
            self._fd, self._status_fd = rec_w, st_r
            self._started = True
            self._pending[:0] = dumps_line(settings)  # first, before what write() kept
            os.set_blocking(rec_w, False)
            os.set_blocking(st_r, False)
            self._flush_pending()
        self.spawn_s = time.perf_counter() - t0

    def write(self, topic: str, t_s: float, payload: dict[str, Any]) -> None:
        """One record to the child (any thread; never blocks: a full pipe drops it,
        counted). ``payload`` is encoded here and may be changed afterwards."""
        try:
            frame = dumps_line((topic, t_s, payload))
        except (TypeError, ValueError):  # not JSON-able: counted, skipped (as the writer)
            self._errors += 1
            return
        with self._lock:
            self._queued += 1
            if self._pending and not self._flush_pending():
                self._hold(topic, frame)
                return
            try:
                n = os.write(self._fd, frame)
            except BlockingIOError:
                n = 0
            except OSError as exc:  # not started yet or closed (EBADF), the child gone (EPIPE)
                if self._started and not self._closed:
                    self._broken(exc)
                    self._dropped += 1
                else:
                    self._hold(topic, frame)
                return
            if n == 0:
                self._hold(topic, frame)
            elif n < len(frame):  # the pipe took part of it: the rest goes before anything
                self._pending += memoryview(frame)[n:]

    @property
    def alive(self) -> bool:
        """The child runs."""
        with self._lock:
            self._poll()
        return self.pid != 0 and not self._exit

    @property
    def files(self) -> list[Path]:
        """This flight's files still on disk, oldest first (as the child last said)."""
        with self._lock:
            self._poll()
            return [Path(p) for p in self._file_names]

    @property
    def stats(self) -> FlightLogStats:
        """The writer's counters as the child last reported them, with this side's."""
        with self._lock:
            self._poll()
            raw = dict(self._child_stats)
        fields = {f.name for f in dataclasses.fields(FlightLogStats)}
        kw: dict[str, Any] = {k: math.nan if v is None else v for k, v in raw.items()}
        s = FlightLogStats(**{k: v for k, v in kw.items() if k in fields})
        s.queued = self._queued
        s.dropped += self._dropped
        s.errors += self._errors
        return s

    def status(self) -> LogStatus:
        """The ``logging`` block of the service's status (any thread, never waits): the
        child's last report, its drops and this side's; ``failed`` when the child or the
        pipe to it is gone."""
        with self._lock:
            self._poll()
            if self._pending:
                self._flush_pending()
            key = (self._reports, self._dropped, self._errors, self._exit, self._lost)
            if self._last is not None and self._last[0] == key:
                return self._last[1]  # 20 Hz from the telemetry: mostly nothing new
            st = self._status or self._starting()
            state, reason = st.state, st.reason
            if (self._exit or self._lost) and state != "closed":
                why = f"flight log process {self._exit or 'unreachable'}"
                if self._lost:
                    why += f" ({self._lost})"
                state = "failed"
                reason = f"{reason}; {why}" if st.state == "failed" and reason else why
            out = dataclasses.replace(
                st,
                state=state,
                reason=reason,
                file=st.file if state == "writing" else None,
                dropped=st.dropped + self._dropped,
                errors=st.errors + self._errors,
            )
            self._last = (key, out)
            return out

    def close(self) -> None:
        """Send what is left, close the pipe (the child's EOF: it writes every record, finishes
        the file and exits) and wait up to ``close_timeout_s`` for the child; killed after
        that (the file then reads back to its last sync)."""
        deadline = time.monotonic() + self.close_timeout_s
        with self._lock:
            if self._closed:
                return
            self._closed = True
            fd, self._fd = self._fd, -1
            pending, self._pending = self._pending, bytearray()
        if fd >= 0:
            self._send_rest(fd, pending, deadline)
            os.close(fd)
        if self.pid:
            while time.monotonic() < deadline:
                with self._lock:
                    self._poll()
                if self._exit:
                    break
                time.sleep(0.01)
            if not self._exit:
                log.error(
                    "flight log process %d did not finish in %gs: killed",
                    self.pid,
                    self.close_timeout_s,
                )
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self.pid, signal.SIGKILL)
                with contextlib.suppress(ChildProcessError):
                    _, st = os.waitpid(self.pid, 0)
                    self._exit = _ended(st)
        with self._lock:
            self._poll()
            if self._status_fd >= 0:
                os.close(self._status_fd)
                self._status_fd = -1

    # --- inside ---------------------------------------------------------------------------

    def _hold(self, topic: str, frame: bytes) -> None:
        """The pipe is full: a latched record waits (bounded), any other is dropped; before
        :meth:`start` every record waits (bounded), after :meth:`close` none."""
        keep = not self._started or topic in LATCHED_TOPICS
        if keep and not self._closed and len(self._pending) + len(frame) <= PENDING_MAX_BYTES:
            self._pending += frame
        else:
            self._dropped += 1

    def _flush_pending(self) -> bool:
        """As much of the waiting bytes as the pipe takes; True when none are left."""
        try:
            n = os.write(self._fd, self._pending)
        except BlockingIOError:
            return False
        except OSError as exc:
            if self._started:
                self._broken(exc)
            return False
        del self._pending[:n]
        return not self._pending

    def _broken(self, exc: OSError) -> None:
        if not self._lost:
            self._lost = f"record pipe: {exc.strerror or exc}"
            log.error("flight log: %s", self._lost)
        self._dropped += self._pending.count(b"\n")
        self._pending.clear()
        fd, self._fd = self._fd, -1
        if fd >= 0:
            os.close(fd)

    def _send_rest(self, fd: int, pending: bytearray, deadline: float) -> None:
        """close(): the waiting bytes, waiting for room until ``deadline``."""
        view = memoryview(pending)
        while view and time.monotonic() < deadline:
            try:
                view = view[os.write(fd, view) :]
            except BlockingIOError:
                select.select([], [fd], [], max(0.0, deadline - time.monotonic()))
            except OSError as exc:
                self._lost = self._lost or f"record pipe: {exc.strerror or exc}"
                break
        self._dropped += bytes(view).count(b"\n")

    def _poll(self) -> None:
        """Under the lock: has the child ended? Then what it has said (the last line)."""
        if self.pid and not self._exit:
            try:
                pid, st = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere (SIGCHLD ignored)
                pid, st = self.pid, -1
            if pid:
                self._exit = _ended(st)
                log.log(
                    logging.INFO if self._closed else logging.ERROR,
                    "flight log process %d %s",
                    self.pid,
                    self._exit,
                )
        fd = self._status_fd
        if fd < 0:
            return
        while True:
            try:
                chunk = os.read(fd, 1 << 16)
            except BlockingIOError:
                break
            if not chunk:  # the child closed its end: it exited
                os.close(fd)
                self._status_fd = -1
                break
            self._inbox += chunk
        end = self._inbox.rfind(b"\n")
        if end < 0:
            return
        line = bytes(self._inbox[self._inbox.rfind(b"\n", 0, end) + 1 : end])
        del self._inbox[: end + 1]
        try:  # LogStatus(**) not .parse(): a tenth of the cost, every field a scalar
            msg = orjson.loads(line)
            st = msg["status"]
            if st.get("stopped_since_s") is None:  # NaN came as null
                st["stopped_since_s"] = math.nan
            self._status = LogStatus(**st)
            self._file_names = msg["files"]
            self._child_stats = msg["stats"]
            if msg["path"] != str(self.path):
                self.path = Path(msg["path"])
            self._reports += 1
        except (orjson.JSONDecodeError, KeyError, TypeError, ValueError):
            log.exception("flight log process: a status line that does not parse")

    def _starting(self) -> LogStatus:
        """Before the child's first word."""
        L = self.limits
        return LogStatus(
            state="starting",
            reason="",
            stopped_since_s=math.nan,
            file=None,
            files=0,
            first_file=None,
            bytes=0,
            bytes_on_disk=0,
            written=0,
            dropped=0,
            dropped_stopped=0,
            errors=0,
            stops=0,
            resumes=0,
            rotations=0,
            deleted=0,
            free_mb=None,
            max_file_mb=L.max_file_bytes / MIB,
            max_total_mb=L.max_total_bytes / MIB,
        )


def _spawn(stdin: int, stdout: int, path: str) -> int:
    """``python -m companion.log.child PATH`` on these pipes, ``SCHED_OTHER`` from its
    first instruction, in a session of its own; its pid."""
    argv = [sys.executable, "-m", MODULE, path]
    kw: dict[str, Any] = {
        "file_actions": [(os.POSIX_SPAWN_DUP2, stdin, 0), (os.POSIX_SPAWN_DUP2, stdout, 1)],
        "setsid": True,
        "setsigmask": (),
    }
    try:
        return os.posix_spawn(
            sys.executable, argv, os.environ, **kw, scheduler=(os.SCHED_OTHER, os.sched_param(0))
        )
    except PermissionError:  # a sandbox without sched_setscheduler: the child does it itself
        return os.posix_spawn(sys.executable, argv, os.environ, **kw)


def _above_stdio(fds: tuple[int, int]) -> tuple[int, int]:
    """A pipe's ends both above 2 (with the service's stdin or stdout closed one could be
    0 or 1 and be overwritten by the other's dup2 in the child)."""
    out = []
    for fd in fds:
        if fd <= 2:
            high = fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 3)
            os.close(fd)
            fd = high
        out.append(fd)
    return out[0], out[1]


def _ended(wait_status: int) -> str:
    """How a child ended, from its ``waitpid`` status."""
    if wait_status < 0:
        return "ended"
    code = os.waitstatus_to_exitcode(wait_status)
    if code < 0:
        with contextlib.suppress(ValueError):
            return f"killed by {signal.Signals(-code).name}"
        return f"killed by signal {-code}"
    return f"exited with code {code}"
