"""Flight-log size cap and disk full (companion.log.writer): rotation into whole MCAP files
under ``max_file_bytes``, the flight's cap over its files (delete the oldest, or stop), a
stop below ``min_free_bytes`` and on a write error (EFBIG, made by RLIMIT_FSIZE), resumed
in a new file; every file readable alone and the set read back as one flight."""

from __future__ import annotations

import contextlib
import resource
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from companion.log.reader import flight_files, read_flight_log, read_flight_logs
from companion.log.schema import CHANNELS
from companion.log.writer import MIB, FlightLogWriter, LogLimits
from companion.section import ConfigError
from companion.service.config import load_service_config

pytestmark = pytest.mark.unit

KIB = 1024


def _estimate(rng: np.random.Generator) -> dict[str, Any]:
    # random values: compress badly, so a few thousand records fill a small file
    return {
        "p_enu_m": rng.normal(size=3),
        "v_enu_m_s": rng.normal(size=3),
        "q_enu_flu": np.array([1.0, 0.0, 0.0, 0.0]),
        "omega_flu_rad_s": rng.normal(size=3),
        "a_enu_m_s2": rng.normal(size=3),
    }


def _feed(
    w: FlightLogWriter,
    duration_s: float,
    *,
    t0: float = 1000.0,
    per_tick: int = 40,
    until: Callable[[], bool] | None = None,
) -> list[float]:
    """Log /estimate records (t_s = t0 + 1 ms steps) for ``duration_s`` of wall time (or
    until ``until()``), a few hundred a tick; returns their t_s."""
    rng = np.random.default_rng(7)
    ts: list[float] = []
    end = time.monotonic() + duration_s
    while time.monotonic() < end and not (until is not None and until()):
        for _ in range(per_tick):
            t = t0 + 1e-3 * len(ts)
            w.write("/estimate", t, _estimate(rng))
            ts.append(t)
        time.sleep(0.005)
    return ts


def _writer(path: Path, limits: LogLimits, **kw: Any) -> FlightLogWriter:
    w = FlightLogWriter(
        path,
        flush_interval_s=0.05,
        metadata={"namespace": "t", "controller": "paper"},
        limits=limits,
        **kw,
    )
    w.start()
    w.write("/session", 999.0, {"namespace": "t", "controller": "paper"})
    w.write("/task", 999.5, {"kind": "hover", "p_enu_m": [0.0, 0.0, 1.0]})
    return w


def _accounted(w: FlightLogWriter) -> None:
    """Every queued record is in a file or counted as lost."""
    s = w.stats
    assert s.queued == s.written + s.dropped + s.dropped_stopped, s


def _complete(path: Path) -> set[str]:
    """The topics of a file that has a summary (a whole MCAP); fails on a torn one."""
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None, f"{path.name}: no summary"
    return {ch.topic for ch in summary.channels.values()}


def test_rotated_files_are_whole_under_the_cap_and_read_back_as_one_flight(
    tmp_path: Path,
) -> None:
    first = tmp_path / "quad1-20260101-000000.mcap"
    cap = 256 * KIB
    w = _writer(first, LogLimits(max_file_bytes=cap, max_total_bytes=0, min_free_bytes=0))
    ts = _feed(w, 20.0, until=lambda: w.stats.rotations >= 2)
    ts += _feed(w, 0.2, t0=ts[-1] + 1.0)
    w.close()
    files = flight_files(first)
    assert len(files) >= 3, files
    assert files[0] == first and files[1].name == "quad1-20260101-000000-002.mcap"
    assert w.stats.rotations == len(files) - 1 and w.stats.state == "closed"
    for f in files:
        assert f.stat().st_size <= cap, (f.name, f.stat().st_size)
        assert _complete(f) == set(CHANNELS), f.name  # every channel registered again
        alone = read_flight_log(f)
        assert not alone.truncated, (f.name, alone.error)
        assert alone.metadata["controller"] == "paper"
        # the latched records open every file: it is readable on its own
        assert alone.topic("/task")[0]["kind"] == "hover"
        assert alone.topic("/session")[0]["namespace"] == "t"
    data = read_flight_logs(files)
    got = [m["t_s"] for m in data.topic("/estimate")]
    assert got == ts  # each record once, in order, none lost at a rotation
    _accounted(w)
    assert w.stats.dropped_stopped == 0
    assert len(data.topic("/task")) == 1 and len(data.topic("/session")) == 1
    # any file of the set finds the whole set
    assert flight_files(files[-1]) == files


def test_total_cap_deletes_the_flights_oldest_files(tmp_path: Path) -> None:
    first = tmp_path / "f.mcap"
    other = tmp_path / "another-flight.mcap"
    other.write_bytes(b"x" * 1000)  # not this flight's: never touched
    limits = LogLimits(max_file_bytes=256 * KIB, max_total_bytes=600 * KIB, min_free_bytes=0)
    w = _writer(first, limits)
    ts = _feed(w, 20.0, until=lambda: w.stats.deleted >= 1)
    ts += _feed(w, 0.2, t0=ts[-1] + 1.0)
    w.close()
    files = flight_files(first)
    assert w.stats.deleted >= 1 and not first.exists()
    on_disk = sum(f.stat().st_size for f in files)
    assert on_disk <= limits.max_total_bytes, on_disk
    assert other.read_bytes() == b"x" * 1000
    assert w.stats.bytes_written > on_disk  # the deleted files counted in what was written
    data = read_flight_logs(files)
    got = [m["t_s"] for m in data.topic("/estimate")]
    assert got and got[-1] == ts[-1]  # the newest data is kept
    assert got == ts[len(ts) - len(got) :]  # ... as one unbroken tail
    assert data.metadata["controller"] == "paper" and data.topic("/task")


def test_total_cap_with_stop_keeps_the_first_files_and_says_why(tmp_path: Path) -> None:
    first = tmp_path / "f.mcap"
    limits = LogLimits(
        max_file_bytes=256 * KIB, max_total_bytes=600 * KIB, when_full="stop", min_free_bytes=0
    )
    w = _writer(first, limits)
    ts = _feed(w, 10.0, until=lambda: w.stats.state == "stopped")
    time.sleep(0.2)
    st = w.status()
    assert st.state == "stopped" and st.reason.startswith("log cap reached"), st
    _feed(w, 0.3, t0=5000.0)
    time.sleep(0.3)
    assert w.status().dropped_stopped > 0
    w.close()
    files = flight_files(first)
    assert files[0] == first and w.stats.deleted == 0
    assert sum(f.stat().st_size for f in files) <= limits.max_total_bytes
    for f in files:
        _complete(f)  # the last one was finished whole at the stop, too
    got = [m["t_s"] for m in read_flight_logs(files).topic("/estimate")]
    assert got == ts[: len(got)] and len(got) > 0  # the beginning, unbroken
    _accounted(w)


def test_low_free_space_stops_whole_and_resumes_in_a_new_file(tmp_path: Path) -> None:
    first = tmp_path / "f.mcap"
    free = {"bytes": 10 * MIB}  # below min_free_bytes (50 MiB)
    w = _writer(
        first,
        LogLimits(max_file_bytes=0, max_total_bytes=0, min_free_bytes=50 * MIB, retry_s=0.2),
        free_bytes=lambda _d: free["bytes"],
    )
    before = _feed(w, 5.0, until=lambda: w.stats.state == "stopped")
    st = w.status()
    assert st.state == "stopped" and "disk almost full: 10.0 MiB free" in st.reason, st
    assert st.file is None
    _feed(w, 0.5, t0=2000.0)  # dropped: nowhere to write
    free["bytes"] = 50 * MIB + 512 * KIB  # not enough yet (1 MiB above the minimum)
    time.sleep(0.5)
    assert w.status().state == "stopped"
    free["bytes"] = 500 * MIB
    after = _feed(w, 5.0, t0=3000.0, until=lambda: w.stats.state == "writing")
    after += _feed(w, 0.3, t0=4000.0)
    w.close()
    assert w.stats.resumes == 1 and w.stats.stops == 1
    assert w.stats.dropped_stopped > 0
    files = flight_files(first)
    assert [f.name for f in files] == ["f.mcap", "f-002.mcap"]
    for f in files:
        _complete(f)
    first_data = read_flight_log(first)
    # nothing written before the stop is lost: the first file holds every record it took
    got = [m["t_s"] for m in first_data.topic("/estimate")]
    assert got == before[: len(got)] and got
    _accounted(w)
    resumed = read_flight_log(files[1])
    assert resumed.topic("/task")[0]["kind"] == "hover"  # latched into the new file
    assert [m["t_s"] for m in resumed.topic("/estimate")][-1] == after[-1]


@contextlib.contextmanager
def _file_size_limit(nbytes: int) -> Iterator[Callable[[], None]]:
    """RLIMIT_FSIZE on this process (the kernel then fails writes past ``nbytes`` with
    EFBIG; Python ignores SIGXFSZ); yields a function that lifts it again."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, hard))
    try:
        yield lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))


def test_write_error_cuts_the_file_back_seals_it_and_resumes(tmp_path: Path) -> None:
    first = tmp_path / "f.mcap"
    w = _writer(
        first,
        LogLimits(max_file_bytes=0, max_total_bytes=0, min_free_bytes=0, retry_s=0.2),
    )
    with _file_size_limit(300 * KIB) as lift:
        before = _feed(w, 10.0, until=lambda: w.stats.state == "stopped")
        st = w.status()
        assert st.state == "stopped", st
        assert st.reason.startswith("disk full (EFBIG: File too large) writing f.mcap"), st
        lift()
        _feed(w, 5.0, t0=3000.0, until=lambda: w.stats.state == "writing")
    after = _feed(w, 0.3, t0=4000.0)
    w.close()
    assert w.alive is False and w.error is None  # the thread never died
    # cut back to its last sync and sealed: a whole file (no summary) that reads back
    size = first.stat().st_size
    assert size <= 300 * KIB
    data = read_flight_log(first)
    assert not data.truncated, data.error
    got = [m["t_s"] for m in data.topic("/estimate")]
    assert len(got) > 100 and got == before[: len(got)]
    with first.open("rb") as fh:  # the mcap library's own reader agrees
        n = sum(1 for _ in make_reader(fh).iter_messages(topics=["/estimate"]))
    assert n == len(got)
    files = flight_files(first)
    assert len(files) == 2 and w.stats.resumes == 1
    assert read_flight_log(files[1]).topic("/estimate")[-1]["t_s"] == after[-1]
    _accounted(w)


def test_limits_are_checked_where_they_enter(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="at least twice max_file_bytes"):
        LogLimits(max_file_bytes=10 * MIB, max_total_bytes=15 * MIB)
    with pytest.raises(ValueError, match="when_full"):
        LogLimits(when_full="overwrite")
    with pytest.raises(ValueError, match="max_file_bytes"):
        LogLimits(max_file_bytes=1000, max_total_bytes=0)
    from tests.unit.test_params import CONFIG_DIR

    text = (CONFIG_DIR / "companion.toml").read_text()
    bad = tmp_path / "c.toml"
    bad.write_text(text.replace("max_total_mb = 2048.0", "max_total_mb = 150.0", 1))
    with pytest.raises(ConfigError, match=r"log\.max_total_mb: 150 MiB must be at least twice"):
        load_service_config(bad)
    bad.write_text(text.replace('when_full = "delete_oldest"', 'when_full = "wrap"', 1))
    with pytest.raises(ConfigError, match=r"log\.when_full"):
        load_service_config(bad)
    cfg = load_service_config(CONFIG_DIR / "companion.toml").log
    assert (cfg.max_file_mb, cfg.max_total_mb, cfg.when_full) == (100.0, 2048.0, "delete_oldest")


def test_report_reads_every_file_of_a_rotated_flight(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from companion.cli import main
    from companion.report import traces_from_log

    first = tmp_path / "q-20260101-000000.mcap"
    w = _writer(first, LogLimits(max_file_bytes=256 * KIB, max_total_bytes=0, min_free_bytes=0))
    # a 6 s hover logged at 1 kHz of log time: it spans the rotated files
    rng = np.random.default_rng(3)
    for k in range(6000):
        est = _estimate(rng)
        est["p_enu_m"] = np.array([0.0, 0.0, 1.0]) + 0.01 * est["p_enu_m"]
        w.write("/estimate", 1000.0 + 1e-3 * k, est)
        if k % 200 == 0:
            time.sleep(0.06)  # a few syncs: rotations
    w.close()
    files = flight_files(first)
    assert len(files) >= 2, files
    traces = traces_from_log(read_flight_logs(files))
    assert len(traces) == 1 and traces[0].scenario == "hover"
    assert traces[0].t_s[-1] - traces[0].t_s[0] > 5.9  # the whole hold, over every file
    assert main(["report", str(files[-1]), "--out", str(tmp_path / "r")]) == 0
    assert f"{len(files)} files of this flight" in capsys.readouterr().err


def test_the_mcap_chunk_index_grows_per_chunk_and_is_freed_at_each_rotation(
    tmp_path: Path,
) -> None:
    """What the soak's slow RSS growth is: mcap's Writer keeps one ChunkIndex (with a
    message-index offset per channel) for every chunk it finishes, for the file's summary
    section, and the writer finishes a chunk at every flush (``flush_interval_s``, 1 s in
    the shipped config): about 1.3 KB per chunk, 4.6 MB/h. Rotation starts a new Writer,
    so the growth is bounded by one file's chunks (``max_file_mb``), not by the flight."""
    import tracemalloc

    mcap_writer = tracemalloc.Filter(True, "*mcap/writer.py")
    first = tmp_path / "m.mcap"
    tracemalloc.start()
    try:
        w = FlightLogWriter(
            first,
            flush_interval_s=0.002,
            limits=LogLimits(max_file_bytes=256 * KIB, max_total_bytes=0, min_free_bytes=0),
        )
        w.start()
        peak: dict[int, int] = {}  # rotations so far -> most memory mcap's writer held
        chunks: dict[int, int] = {}  # ... -> chunks finished by then
        rng = np.random.default_rng(3)
        n, end = 0, time.monotonic() + 30.0
        while w.stats.rotations < 5 and time.monotonic() < end:
            for _ in range(4):
                n += 1
                w.write("/estimate", 1000.0 + 1e-3 * n, _estimate(rng))
            time.sleep(0.002)
            if n % 200 == 0:
                snap = tracemalloc.take_snapshot().filter_traces([mcap_writer])
                held = sum(s.size for s in snap.statistics("filename"))
                r = w.stats.rotations
                peak[r] = max(peak.get(r, 0), held)
                chunks[r] = w.stats.flushes
        w.close()
    finally:
        tracemalloc.stop()
    assert w.stats.rotations >= 5, w.stats
    per_file = chunks[0]
    assert per_file >= 50, chunks  # enough chunks in a file to see them
    # within the first file it grows with the chunks (so this test sees the growth) ...
    assert peak[0] > 500 * per_file, (peak, chunks)
    # ... and a later file holds no more than the first: the old index was freed
    assert peak[4] < 2.5 * peak[0], (peak, chunks)  # kept, it would be about 5x
