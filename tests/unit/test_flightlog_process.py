"""The flight log in a process of its own (companion.log.process, companion.log.child): records
in through the pipe, a whole MCAP out; the service SIGKILLed, the child still finishes the
file; the child dead or stalled, the service neither blocks nor raises and the status says
why. Every process a test starts ends with it (the fixture kills what close() left)."""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from companion.log.process import FlightLogProcess
from companion.log.reader import read_flight_log
from companion.records import CommandRecord, ModeRecord
from companion.service.mission import Task
from tests.unit.test_flightlog import _fly

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
TIMING = {"lateness_s": 0.0, "compute_s": 0.0, "missed": 0}


def _running(pid: int) -> bool:
    """``pid`` exists and is not a zombie (an orphan is reaped by whoever adopts it)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False
    return stat.rpartition(")")[2].split()[0] != "Z"


def _kill(pid: int) -> None:
    """SIGKILL ``pid`` if it is still a flight-log process (not a recycled pid)."""
    with contextlib.suppress(OSError):
        if b"companion.log.child" in Path(f"/proc/{pid}/cmdline").read_bytes():
            os.kill(pid, signal.SIGCONT)
            os.kill(pid, signal.SIGKILL)


def _wait(pred: Callable[[], Any], timeout_s: float) -> Any:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if v := pred():
            return v
        time.sleep(0.02)
    return pred()


@pytest.fixture
def logs() -> Iterator[Callable[..., FlightLogProcess]]:
    """Makes started FlightLogProcess; each is closed (and its child killed if that fails)."""
    made: list[FlightLogProcess] = []

    def make(path: Path, **kw: Any) -> FlightLogProcess:
        w = FlightLogProcess(path, close_timeout_s=kw.pop("close_timeout_s", 10.0), **kw)
        made.append(w)
        return w

    try:
        yield make
    finally:
        for w in made:
            if w.pid:
                with contextlib.suppress(OSError):
                    os.kill(w.pid, signal.SIGCONT)
            with contextlib.suppress(Exception):
                w.close()
            if w.pid:
                _kill(w.pid)


def test_records_in_a_whole_mcap_out(tmp_path: Path, logs: Callable[..., FlightLogProcess]) -> None:
    path = tmp_path / "flight.mcap"
    w = logs(path, flush_interval_s=0.2, metadata={"controller": "paper", "namespace": "q1"})
    w.write("/mode", 99.0, ModeRecord.event(99.0, "", "started", "before start()").as_dict())
    w.start()
    assert w.spawn_s < 0.5, w.spawn_s  # a posix_spawn, not the child's start-up
    assert w.status().state == "starting" and w.alive
    eight_offset = np.array([0.03, 0.0, -0.04])
    _fly(w, 100.0, eight_offset)  # type: ignore[arg-type]  # FlightLogWriter's interface
    cmd = {
        "path": "rates",
        "omega_sp_frd_rad_s": np.array([math.nan, 0, 0]),
        "thrust_norm": 0.5,
        "torque_norm_frd": np.zeros(3)[::-1],  # not contiguous: orjson's fallback
        "sent": False,
    }
    w.write("/command", 100.0, cmd)
    w.write("/timing", math.nan, TIMING)  # no time to log it at: an error, not a crash
    w.write("/nope", 100.0, {})  # an unknown topic: an error, as in-process
    assert _wait(lambda: w.status().state == "writing", 30.0), w.status()
    st = w.status()
    assert st.file == str(path) and st.first_file == str(path) and w.files == [path]
    w.close()
    st = w.status()
    assert st.state == "closed" and not w.alive, st
    assert st.dropped == 0 and st.errors == 2, st
    assert st.written == 2 + 2 * 950 + 2 + 1, st  # before start, the flight, the command
    assert w.stats.written == st.written and w.stats.queued == st.written + 2

    data = read_flight_log(path)
    assert not data.truncated, data.error
    assert data.metadata == {"controller": "paper", "namespace": "q1"}
    assert len(data.topic("/estimate")) == 950 and len(data.topic("/timing")) == 950
    assert [m["new"] for m in data.topic("/mode")] == ["started", "landing"]
    c = data.records(CommandRecord)[0]
    assert math.isnan(c.omega_sp_frd_rad_s[0]) and c.sent is False
    assert data.topic("/tf") and data.topic("/scene/path")  # derived in the child
    with path.open("rb") as fh:
        assert make_reader(fh).get_summary() is not None  # finished: summary and footer


def test_the_child_runs_sched_other_and_niced_under_a_fifo_service(
    tmp_path: Path, logs: Callable[..., FlightLogProcess]
) -> None:
    w = logs(tmp_path / "f.mcap", nice=7)
    before = os.sched_getscheduler(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except PermissionError:
        pytest.skip("SCHED_FIFO not permitted here")
    try:
        w.start()  # only the spawn runs SCHED_FIFO
    finally:
        os.sched_setscheduler(0, before, os.sched_param(0))
    assert os.sched_getscheduler(w.pid) == os.SCHED_OTHER
    nice0 = os.getpriority(os.PRIO_PROCESS, 0)
    # make test runs the unit tests at nice 19, the kernel's ceiling: niced further, it stays
    expected = min(nice0 + 7, 19)
    assert _wait(lambda: os.getpriority(os.PRIO_PROCESS, w.pid) == expected, 30.0)


PARENT = """
import os, signal, sys
from companion.log.process import FlightLogProcess

w = FlightLogProcess(sys.argv[1], flush_interval_s=30.0, metadata={"namespace": "killed"})
w.start()
n = int(sys.argv[2])
w.write("/task", 0.0, {"kind": "hover", "start_t_s": 0.0, "p_enu_m": [0.0, 0.0, 1.0]})
for k in range(n):
    w.write("/timing", float(k), {"lateness_s": 0.0, "compute_s": 0.0, "missed": k})
print(w.pid, w.status().dropped, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_sigkilled_service_still_gets_a_whole_file_with_every_record(tmp_path: Path) -> None:
    """The flush interval is 30 s: nothing was synced when the parent dies, so every record
    and the summary in the file are the child's work after EOF."""
    path = tmp_path / "killed.mcap"
    n = 3000
    done = subprocess.run(
        [sys.executable, "-c", PARENT, str(path), str(n)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == -signal.SIGKILL, done.stderr
    pid_s, dropped = done.stdout.split()
    pid = int(pid_s)
    try:
        assert int(dropped) == 0
        assert _wait(lambda: not _running(pid), 30.0), "the child outlived its parent"
    finally:
        _kill(pid)
    data = read_flight_log(path)
    assert not data.truncated, data.error
    assert [m["missed"] for m in data.topic("/timing")] == list(range(n))
    assert data.topic("/task") and data.metadata == {"namespace": "killed"}
    with path.open("rb") as fh:
        assert make_reader(fh).get_summary() is not None


def test_a_dead_child_is_failed_with_why_and_write_never_blocks(
    tmp_path: Path, logs: Callable[..., FlightLogProcess]
) -> None:
    w = logs(tmp_path / "f.mcap", flush_interval_s=0.2)
    w.start()
    assert _wait(lambda: w.status().state == "writing", 30.0), w.status()
    os.kill(w.pid, signal.SIGKILL)
    st = _wait(lambda: (s := w.status()).state == "failed" and s, 5.0)
    assert st, w.status()
    assert "SIGKILL" in st.reason and not w.alive and st.file is None, st
    slowest = 0.0
    for k in range(20_000):  # far more than the pipe holds
        t0 = time.perf_counter()
        w.write("/timing", float(k), TIMING)
        slowest = max(slowest, time.perf_counter() - t0)
    assert slowest < 0.05, slowest
    st = w.status()
    assert st.state == "failed" and st.dropped >= 20_000, st
    t0 = time.monotonic()
    w.close()
    assert time.monotonic() - t0 < 1.0
    assert w.status().state == "failed"
    assert read_flight_log(w.path).metadata is not None  # what the child synced, readable


def test_a_stalled_child_costs_records_not_time_and_keeps_the_latched_ones(
    tmp_path: Path, logs: Callable[..., FlightLogProcess]
) -> None:
    path = tmp_path / "f.mcap"
    w = logs(path, flush_interval_s=0.2)
    w.start()
    assert _wait(lambda: w.status().state == "writing", 30.0), w.status()
    os.kill(w.pid, signal.SIGSTOP)  # a child that does not read (a disk that hangs, say)
    try:
        big = {"lateness_s": 0.0, "compute_s": 0.0, "missed": 0, "pad": "x" * 1000}
        n, slowest = 3000, 0.0  # 3 MB: more than the pipe (1 MiB at most) holds
        for k in range(n):
            t0 = time.perf_counter()
            w.write("/timing", float(k), big)
            slowest = max(slowest, time.perf_counter() - t0)
        task = Task("hover", 5.0, np.array([0.0, 0.0, 1.0])).log_record()
        w.write("/task", 5.0, task.as_dict())  # the pipe is full: latched, so it waits
        dropped = w.status().dropped
        assert dropped > 0 and slowest < 0.05, (dropped, slowest)
    finally:
        os.kill(w.pid, signal.SIGCONT)
    w.close()
    st = w.status()
    assert st.state == "closed" and st.dropped == dropped, st
    assert st.written == n - dropped + 1, st
    data = read_flight_log(path)
    assert not data.truncated
    assert len(data.topic("/timing")) == n - dropped
    assert [m["kind"] for m in data.topic("/task")] == ["hover"]


def test_a_record_is_one_line_whatever_it_holds() -> None:
    """The pipe's framing: newlines in strings escaped, the fallback encoder likewise."""
    from companion.io.jsonfmt import dumps_line

    for payload in (
        {"text": "two\nlines\r\n", "v": np.array([1.0, math.nan])},
        {"v": np.arange(6.0)[::2], "s": {1, 2}},  # orjson refuses: the standard encoder
    ):
        line = dumps_line(("/mode", 1.0, payload))
        assert line.endswith(b"\n") and line.count(b"\n") == 1, line
