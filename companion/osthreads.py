"""The service's threads named for the operating system, so ``top -H``, ``ps -L`` and
``benchmarks.latency`` say which one uses the CPU (Linux: ``/proc/self/task/<tid>/comm``,
15 characters; elsewhere nothing is done).

Python does not pass a ``threading.Thread``'s name to the kernel (before 3.14), and the
threads of MAVSDK's C++ core and of Zenoh's Python callbacks all show as ``python``. The
service names its Python threads from their ``threading`` names (Zenoh's callback
threads ``zenoh-callback``) and the threads that appeared while MAVSDK connected
``mavsdk-N`` (:func:`new_threads` around the connection).
"""

from __future__ import annotations

import math
import os
import threading
import time
from pathlib import Path
from typing import Any

_TASKS = Path("/proc/self/task")
#: the kernel keeps 15 characters of a thread's name
COMM_CHARS = 15


def thread_ids() -> set[int]:
    """The native ids of this process' threads now (empty where ``/proc`` is not)."""
    try:
        return {int(t) for t in os.listdir(_TASKS)}
    except OSError:
        return set()


def set_os_name(tid: int, name: str) -> bool:
    """Name one of this process' threads for the kernel; False where that is not possible."""
    try:
        (_TASKS / str(tid) / "comm").write_text(name[:COMM_CHARS])
    except OSError:
        return False
    return True


def os_name(thread: threading.Thread) -> str:
    """The name a Python thread gets: its own, Zenoh's callback threads ``zenoh-callback``."""
    name = thread.name
    if "pyo3-closure" in name:  # eclipse-zenoh's callback threads: "Thread-N (pyo3-closure)"
        return "zenoh-callback"
    return name


def name_python_threads() -> int:
    """Every Python thread of this process named for the kernel (the main thread keeps the
    process' name); how many were named."""
    main = threading.main_thread()
    n = 0
    for t in threading.enumerate():
        if t is main or t.native_id is None:
            continue
        n += set_os_name(t.native_id, os_name(t))
    return n


def name_new_threads(before: set[int], prefix: str) -> int:
    """Threads that appeared since ``before`` (:func:`thread_ids`) and are not Python's
    named ``<prefix>-0``, ``<prefix>-1`` ... (MAVSDK's C++ threads); how many."""
    python_ids = {t.native_id for t in threading.enumerate()}
    new = sorted(thread_ids() - before - python_ids)
    return sum(set_os_name(tid, f"{prefix}-{i}") for i, tid in enumerate(new))


class CpuMeter:
    """This process' CPU use, percent of one core, over the last ``every_s`` (at least):
    the whole process and per thread name (the names above), for the service's telemetry
    ``timing.cpu`` and status. Reads ``/proc/self/task/*/stat`` at most once per
    ``every_s`` (about 0.3 ms for 20 threads); elsewhere the per-thread part is empty."""

    def __init__(self, every_s: float = 1.0) -> None:
        self.every_s = every_s
        self._t: float | None = None
        self._process_s = 0.0
        self._threads: dict[int, tuple[str, float]] = {}
        self._summary: dict[str, Any] = {"percent": math.nan, "threads": {}}
        self._tick_s = 1.0 / os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 0.01

    def summary(self, now_s: float | None = None) -> dict[str, Any]:
        """``{"percent": process %, "threads": {name: %}}`` (NaN / empty until two samples
        ``every_s`` apart were taken)."""
        now = time.monotonic() if now_s is None else now_s
        if self._t is not None and now - self._t < self.every_s:
            return self._summary
        t = os.times()
        process_s = t.user + t.system
        threads = self._read_threads()
        if self._t is not None:
            wall = now - self._t
            per_name: dict[str, float] = {}
            for tid, (name, cpu_s) in threads.items():
                old = self._threads.get(tid)
                used = cpu_s - old[1] if old is not None else cpu_s
                per_name[name] = per_name.get(name, 0.0) + used
            self._summary = {
                "percent": round(100.0 * (process_s - self._process_s) / wall, 1),
                "threads": {
                    k: round(100.0 * v / wall, 1)
                    for k, v in sorted(per_name.items(), key=lambda kv: -kv[1])
                    if v > 0.0
                },
            }
        self._t, self._process_s, self._threads = now, process_s, threads
        return self._summary

    def _read_threads(self) -> dict[int, tuple[str, float]]:
        out: dict[int, tuple[str, float]] = {}
        main = os.getpid()
        for tid in thread_ids():
            try:
                stat = (_TASKS / str(tid) / "stat").read_text()
            except OSError:
                continue  # ended meanwhile
            # "tid (comm) state ...": the name may hold spaces and parentheses
            close = stat.rfind(")")
            name = "main" if tid == main else stat[stat.find("(") + 1 : close]
            rest = stat[close + 2 :].split()
            # utime and stime are fields 14 and 15 of the whole line: 12 and 13 after comm
            out[tid] = (name, (int(rest[11]) + int(rest[12])) * self._tick_s)
        return out
