"""Fault row 25: the flight-log disk fills up in flight.

The log directory is a small tmpfs of its own (``mount -t tmpfs -o size=...``), filled to
the last byte by a filler file while the vehicle hovers, then emptied again: the service's
writer meets a real ENOSPC from the kernel, exactly as on a companion computer whose SD
card or eMMC fills. (A tmpfs needs root with CAP_SYS_ADMIN, which the CI of this project
has; elsewhere the test is skipped and says why. The alternatives are less true to the
fault: RLIMIT_FSIZE gives EFBIG per file, not a full disk, and a loop-mounted image needs
a loop device: tests/unit/test_flightlog_rotation.py covers EFBIG without privileges.)

Expected: the vehicle flies on (offboard, hover held, commands answered); telemetry's
``log`` and status's ``logging`` say logging stopped and why ("disk full (ENOSPC ...)");
writing resumes in a new file once space returns; the file written before the fault is
cut back to its last sync, sealed, and reads back whole.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.log.reader import flight_files, read_flight_log
from sim.harness import Flight, FlightStack, fly_up, wait_for

pytestmark = [pytest.mark.timeout(120)]

#: the log disk: room for the first seconds of the flight, then the filler takes the rest
DISK_MB = 24
#: the writer's retry period while stopped ([log] retry_s)
RETRY_S = 1.0


@contextlib.contextmanager
def small_disk(path: Path, size_mb: int) -> Iterator[Path]:
    """A tmpfs of ``size_mb`` mounted on ``path`` (unmounted when the context ends, lazily
    if a process still holds a file on it); skips the test when mounting is not allowed."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        pytest.skip("a tmpfs log disk needs root (mount -t tmpfs)")
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size_mb}m,mode=0755", "tmpfs", str(path)],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def fill(path: Path) -> int:
    """Write zeros to ``path`` until the filesystem refuses (ENOSPC); bytes written."""
    n = 0
    chunk = b"\0" * (256 * 1024)
    with path.open("wb", buffering=0) as fh:
        with contextlib.suppress(OSError):
            while True:
                n += fh.write(chunk)
        with contextlib.suppress(OSError):  # the last few kilobytes
            while True:
                n += fh.write(b"\0" * 4096)
    return n


def log_tm(f: Flight, since_s: float) -> list[tuple[float, dict[str, Any]]]:
    """(t_s, telemetry ``log``) of the telemetry received since ``since_s``."""
    return [
        (float(m["t_s"]), m["log"])
        for m in list(f.client.telemetry)
        if float(m["t_s"]) >= since_s and m.get("log")
    ]


def first_tm(f: Flight, since_s: float, state: str) -> float | None:
    return next((t for t, lg in log_tm(f, since_s) if lg["state"] == state), None)


@pytest.mark.fault_row(25, "log disk fills up in flight", unit="s")
def test_row25_log_disk_full_keeps_flying_says_why_and_resumes(
    stack: FlightStack, tmp_path: Path, row
) -> None:
    with small_disk(tmp_path / "logdisk", DISK_MB) as disk:
        # min_free_mb 0: the writer meets the kernel's ENOSPC itself (the shipped 50 MiB
        # would stop it before, cleanly: tests/unit/test_flightlog_rotation.py)
        f = stack.make(log={"dir": str(disk), "min_free_mb": 0.0, "retry_s": RETRY_S})
        fly_up(f)
        time.sleep(3.0)  # a few seconds of log before the fault
        st0 = f.client.status()
        assert st0 is not None and st0["logging"]["state"] == "writing", st0
        first = Path(st0["logging"]["first_file"])
        missed0 = st0["timing"]["control"]["missed"]
        ticks0 = st0["timing"]["control"]["ticks"]

        # --- the disk fills ---------------------------------------------------------
        t_full = time.monotonic()
        filled = fill(disk / "filler")
        assert wait_for(lambda: first_tm(f, t_full, "stopped"), 10.0), log_tm(f, t_full)[-3:]
        t_stop = first_tm(f, t_full, "stopped")
        assert t_stop is not None
        st = f.client.status()
        assert st is not None
        lg = st["logging"]
        assert lg["state"] == "stopped" and lg["reason"].startswith("disk full (ENOSPC"), lg
        stop_event = wait_for(  # the service's 1 Hz flight-log watcher adds the event
            lambda: [e for e in f.events() if e.startswith("flight log stopped: ")], 3.0
        )
        assert stop_event and stop_event[0].startswith("flight log stopped: disk full (ENOSPC")
        # still flying while it cannot log: hovering in offboard, commands answered
        r = f.client.cmd("goto 0.3 0 1")
        assert r["accepted"], r
        time.sleep(4.0)
        sim = f.sim.status()
        assert sim["mode"] == "Offboard" and sim["armed"], sim
        assert f.client.state() == "flying"
        p_true = np.array(sim["p_enu_m"])
        assert np.linalg.norm(p_true - [0.3, 0.0, 1.0]) < 0.15, p_true
        st_full = f.client.status()
        assert st_full is not None
        assert st_full["logging"]["state"] == "stopped"
        dropped_full = st_full["logging"]["dropped_stopped"]
        assert dropped_full > 100, st_full["logging"]  # counted, not queued without bound

        # --- space returns ----------------------------------------------------------
        t_free = time.monotonic()
        (disk / "filler").unlink()
        resumed = wait_for(lambda: first_tm(f, t_free, "writing"), RETRY_S + 5.0)
        assert resumed, log_tm(f, t_free)[-3:]
        t_resume = first_tm(f, t_free, "writing")
        assert t_resume is not None
        time.sleep(2.0)
        st2 = f.client.status()
        assert st2 is not None
        lg2 = st2["logging"]
        assert lg2["state"] == "writing" and lg2["resumes"] == 1 and lg2["stops"] == 1, lg2
        assert Path(lg2["file"]).name == first.stem + "-002.mcap", lg2
        assert any("flight log resumed in" in e["text"] for e in st2["events"])
        ctl = st2["timing"]["control"]
        missed = ctl["missed"] - missed0
        ticks = ctl["ticks"] - ticks0
        hover_err_cm = [
            100.0 * float(m["error"]["norm_m"])
            for m in list(f.client.telemetry)
            if t_full <= float(m["t_s"]) and m.get("error")
        ]
        stack.close()  # SIGTERM: the service finishes the file it writes

        # --- what is on the disk --------------------------------------------------------
        files = flight_files(first)
        assert [p.name for p in files] == [first.name, first.stem + "-002.mcap"], files
        before = read_flight_log(files[0])
        after = read_flight_log(files[1])
    # the file of the fault: cut back to its last sync and sealed, it reads back whole,
    # from the take-off to within a second or two of the fault
    assert not before.truncated, before.error
    t_est = [m["t_s"] for m in before.topic("/estimate")]
    assert t_est[0] < t_full - 4.0 and t_est[-1] > t_full - 2.5, (t_est[0], t_est[-1], t_full)
    assert np.all(np.diff(t_est) > 0)
    assert before.topic("/task") and before.metadata.get("namespace") == "itest"
    # the resumed file: whole (finished at SIGTERM), from the resume on, with the latched
    # task and the resume event
    assert not after.truncated, after.error
    t_est2 = [m["t_s"] for m in after.topic("/estimate")]
    assert t_est2 and t_est2[0] >= t_resume - 1.5, (t_est2[0], t_resume)
    assert after.topic("/task") and after.topic("/session")
    assert any(m["new"].startswith("flight log resumed") for m in after.topic("/mode"))
    gap_s = t_est2[0] - t_est[-1]
    row.figure(
        {
            "detect_s": t_stop - t_full,
            "resume_s": t_resume - t_free,
            "log_gap_s": gap_s,
        },
        filled_mb=filled / 2**20,
        dropped_while_full=dropped_full,
        missed_deadlines=missed,
        ticks=ticks,
        hover_err_max_cm=max(hover_err_cm) if hover_err_cm else None,
        reason=lg["reason"],
    )
    assert t_stop - t_full < 3.0  # within a few syncs of the disk filling
    assert t_resume - t_free < RETRY_S + 2.5
    assert hover_err_cm and max(hover_err_cm) < 10.0, hover_err_cm
    # a writer blocking the loop (holding the GIL in a retry, say) would miss hundreds; a
    # loaded 2-core machine misses a few ticks at times with or without the fault
    assert missed <= 0.05 * ticks, (missed, ticks)
