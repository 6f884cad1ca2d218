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

import os
import threading
from pathlib import Path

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
