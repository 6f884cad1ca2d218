"""An hour of flight with nothing growing (issue 13 item 4): the full stack flown through
repeated hover / figure-eight / goto cycles, measured per window.

    .venv/bin/python -m benchmarks.soak --minutes 60 [--window-min 5] [--out DIR]
        [--warmup-min W] [--max-file-mb M] [--max-total-mb T] [--when-full delete_oldest]

Flies one ``python -m sim run`` (with ``--truth-log``, :mod:`sim.truth`) and one ``companion
run`` (the shipped simulator config, on the systemd unit's SCHED_FIFO priority) on ports of
their own (:class:`sim.harness.FlightStack`), takes off and repeats :data:`CYCLE` (hover,
``path name=figure8``, three ``goto``) until ``--minutes`` have passed since take-off.
Every second it samples the service process (psutil: RSS, CPU time of all its threads,
MAVSDK's included since it runs in-process), the service's ``status`` (flight-log bytes
and files, MAVLink and Zenoh counters, control-loop ticks and missed deadlines), the
simulator's ``status`` (MAVLink messages it received and sent, mocap samples it published
on Zenoh) and keeps the ground client's telemetry (20 Hz: the estimate with its own time,
the control loop's lateness p99 over its last 1000 ticks). The client's telemetry list is
drained as it goes, so the benchmark itself does not grow.

Per window (``--window-min``, default 5; a 3-minute run uses 1): service RSS, CPU %,
flight-log growth (MB/min, over all the flight's files, deleted ones included) and size on
disk, control-loop lateness p99 (exact, from the log's ``/timing`` records, where the
window's records are still on disk; else the median of the telemetry's 1000-tick p99s),
missed deadlines, estimator error against the truth (the telemetry estimate at its own
time against the simulator's true mocap body point interpolated there: RMS, max, mean
vector), and message rates: MAVLink service -> PX4 (setpoints + vision), PX4 -> service
(IMU as counted by the service; all messages as counted by the simulator), Zenoh mocap
(published by the simulator, received by the service) and telemetry (received by the
ground client).

Goal checks (``summary``):

* **RSS growth <= 5 MB per hour after warm-up**: least squares over the 10-second medians
  of RSS after ``--warmup-min`` (default: one window), with the slope's 95 % t interval
  (the residuals are autocorrelated, so the interval is optimistic; ``conclusive`` says
  whether it lies on one side of the goal). A short run cannot show 5 MB/h (RSS moves by
  a megabyte or so as allocations come and go): the CI test bounds it loosely.
* **no upward trend in lateness**: the Theil-Sen slope over one telemetry p99 per 1000
  ticks (non-overlapping windows of the loop timer); upward only if the slope's 95 %
  interval is above zero *and* the rise over the run exceeds ``max(1 ms, 10 % of the
  median)`` (1 ms: a tenth of the 10 ms control period).
  The same test on missed deadlines per window.
* **log growth**: MB/min stated; bounded by the cap: every file of the flight at most
  ``[log] max_file_mb``, all of them at most ``max_total_mb``, each one readable (complete
  with a summary, or cut back and sealed after a stop).

If the vehicle leaves the air (a PX4 failsafe after a host stall, say) the soak notes it
(``interruptions``: when, the service's last events), takes off again and goes on; any
interruption, refused command or stuck path fails ``summary.ok``.

Prints one JSON line last: ``{"benchmark": "soak", "windows": [...], "summary": {...}}``
(also written to ``DIR/soak.json`` with ``--out DIR``, which keeps the flight's logs, the
truth and the processes' output in DIR; without it they go to a temporary folder).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import psutil
from scipy import stats as _st

from companion.log.reader import flight_files
from companion.log.writer import MIB
from companion.report import read_truth_csv
from companion.service.config import load_service_config
from sim.harness import COMPANION_SIM, Flight, FlightStack, fly_up

#: the repeated mission: (command, hold s); ``None``: a path, held until the task is
#: "hover" again (it ends by itself after its duration)
CYCLE: tuple[tuple[str, float | None], ...] = (
    ("hover", 10.0),
    ("path name=figure8 speed=1.0 duration=20", None),
    ("goto 1.0 0.5 1.2", 8.0),
    ("goto -1.0 -0.5 1.0", 8.0),
    ("goto 0 0 1", 6.0),
)
#: a path that has not ended this long after its command is counted as a stuck step
PATH_TIMEOUT_S = 90.0
SAMPLE_S = 1.0
#: RSS is fitted on medians of this many seconds of samples
RSS_BIN_S = 10.0
RSS_GOAL_MB_PER_H = 5.0
#: service states in the air (companion.service.lifecycle)
AIRBORNE = frozenset({"takeoff", "flying", "suspended"})
#: the service's control-loop timer keeps this many ticks (companion.service.timing)
TIMER_WINDOW_TICKS = 1000
# A lateness rise below a tenth of the control period (10 ms at the shipped
# [control] control_rate_hz = 100) does not move a deadline; smaller "trends" over a short
# run on a shared machine are the machine, not the service.
LATENESS_RISE_FLOOR_MS = 1.0


@dataclass
class Sample:
    """One second's figures (cumulative counters as the processes report them)."""

    t_s: float
    state: str  # the service's state
    rss_mb: float
    cpu_s: float
    log_bytes: int
    log_on_disk: int
    log_files: int
    log_state: str
    ticks: int
    missed: int
    lateness_p99_ms: float
    setpoints_sent: int
    vision_sent: int
    imu_received: int
    mocap_received: int
    sim_rx: int
    sim_tx: int
    mocap_published: int
    telemetry_received: int


@dataclass
class Mission:
    """Sends :data:`CYCLE`'s commands in turn; :meth:`step` is called a few times a second."""

    f: Flight
    i: int = -1
    sent_s: float = -math.inf
    saw_path: bool = False
    cycles: int = 0
    steps: int = 0
    rejected: list[str] = field(default_factory=list)
    stuck: int = 0

    def restart(self) -> None:
        """After a new take-off: the cycle from its start."""
        self.i, self.sent_s, self.saw_path = -1, -math.inf, False

    def step(self, now: float, tm: dict[str, Any] | None) -> None:
        if self.i >= 0:
            line, hold_s = CYCLE[self.i]
            kind = ((tm or {}).get("task") or {}).get("kind")
            if hold_s is None:
                self.saw_path = self.saw_path or kind == "path"
                done = self.saw_path and kind == "hover"
                if not done and now - self.sent_s > PATH_TIMEOUT_S:
                    self.stuck += 1
                    done = True
            else:
                done = now - self.sent_s >= hold_s
            if not done:
                return
        self.i = (self.i + 1) % len(CYCLE)
        if self.i == 0:
            self.cycles += 1
        line = CYCLE[self.i][0]
        self.saw_path = False
        self.sent_s = now
        self.steps += 1
        try:
            r = self.f.client.cmd(line)
        except AssertionError:  # no reply
            self.rejected.append(f"{line}: no reply")
            return
        if not r.get("accepted"):
            self.rejected.append(f"{line}: {r.get('reason')}")


def _cpu_s(proc: psutil.Process) -> float:
    t = proc.cpu_times()
    return float(t.user + t.system)


def _sample(f: Flight, proc: psutil.Process, tm: dict[str, Any] | None, n_tm: int) -> Sample | None:
    st = f.client.status(2.0)
    if st is None:
        return None
    sim = f.sim.status()
    lg = st.get("logging") or {}
    c = st["counters"]
    ctl = st["timing"]["control"]
    lat = ((tm or {}).get("timing") or {}).get("control", {}).get("lateness_ms_p99")
    return Sample(
        t_s=time.monotonic(),
        state=str(st.get("state", "")),
        rss_mb=proc.memory_info().rss / MIB,
        cpu_s=_cpu_s(proc),
        log_bytes=int(lg.get("bytes", 0)),
        log_on_disk=int(lg.get("bytes_on_disk", 0)),
        log_files=int(lg.get("files", 0)),
        log_state=str(lg.get("state", "off")),
        ticks=int(ctl["ticks"]),
        missed=int(ctl["missed"]),
        lateness_p99_ms=float(lat) if lat is not None else math.nan,
        setpoints_sent=int(c["setpoints_sent"]),
        vision_sent=int(c["mocap_sent"]),
        imu_received=int(c["imu_received"]),
        mocap_received=int((st.get("mocap_ingest") or {}).get("received", 0)),
        sim_rx=int(sim["rx_messages"]),
        sim_tx=int(sim["tx_messages"]),
        mocap_published=int(sim["mocap"]["published"]),
        telemetry_received=n_tm,
    )


# --- statistics ---------------------------------------------------------------------------


def slope_ci(
    x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray
) -> tuple[float, float, float]:
    """Least-squares slope of y on x and its 95 % t interval (NaNs without 3 points)."""
    xa, ya = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(xa) & np.isfinite(ya)
    xa, ya = xa[ok], ya[ok]
    if xa.size < 3 or np.ptp(xa) == 0.0:
        return math.nan, math.nan, math.nan
    r = _st.linregress(xa, ya)
    half = float(_st.t.ppf(0.975, xa.size - 2)) * float(r.stderr)
    return float(r.slope), float(r.slope) - half, float(r.slope) + half


def binned_medians(t: np.ndarray, y: np.ndarray, bin_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Medians of ``y`` over consecutive ``bin_s`` bins of ``t`` (bin centres, medians)."""
    if t.size == 0:
        return t, y
    k = np.floor((t - t[0]) / bin_s).astype(int)
    centres, meds = [], []
    for b in np.unique(k):
        m = k == b
        centres.append(float(np.mean(t[m])))
        meds.append(float(np.median(y[m])))
    return np.asarray(centres), np.asarray(meds)


def trend(
    x_h: Sequence[float], y: Sequence[float], duration_h: float, floor: float
) -> dict[str, Any]:
    """An upward trend: the Theil-Sen slope's 95 % interval above 0 *and* a rise over the
    run above ``max(floor, 10 % of the median)``; ``upward`` False otherwise.

    Theil-Sen (the median of pairwise slopes, :func:`scipy.stats.theilslopes`) rather than
    least squares: on a shared machine a few windows hit by a host stall carry tail values
    several times the rest, and one of them near the end of a short run tilts a
    least-squares line by more than any leak would (the CI soak's 3-minute run was once
    flagged for a 0.3 ms "rise" from such windows); the median of slopes ignores up to
    29 % of such points and still follows a steady rise."""
    xa, ya = np.asarray(x_h, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(xa) & np.isfinite(ya)
    xa, ya = xa[ok], ya[ok]
    med = float(np.median(ya)) if ya.size else math.nan
    if xa.size < 3 or np.ptp(xa) == 0.0:
        slope, lo, hi = math.nan, math.nan, math.nan
    else:
        ts = _st.theilslopes(ya, xa, alpha=0.95)
        slope, lo, hi = float(ts[0]), float(ts[2]), float(ts[3])
    rise = slope * duration_h if math.isfinite(slope) else math.nan
    upward = bool(lo > 0.0 and rise > max(floor, 0.1 * abs(med)))
    return {
        "slope_per_h": slope,
        "ci95_per_h": [lo, hi],
        "rise_over_run": rise,
        "median": med,
        "points": int(ya.size),
        "floor": floor,
        "upward": upward,
    }


# --- the log, the truth ---------------------------------------------------------------------


def scan(path: Path, topics: set[str]) -> tuple[int, bool, list[dict[str, Any]]]:
    """One pass over a log file: (messages, read to its end without error, the JSON
    records of ``topics``)."""
    from mcap.records import Channel, Footer, Message
    from mcap.stream_reader import StreamReader

    out: list[dict[str, Any]] = []
    ids: dict[int, str] = {}
    n, ended = 0, False
    with path.open("rb") as fh:
        try:
            for rec in StreamReader(fh, skip_magic=False).records:
                if isinstance(rec, Message):
                    n += 1
                    if rec.channel_id in ids:
                        out.append(json.loads(rec.data))
                elif isinstance(rec, Channel) and rec.topic in topics:
                    ids[rec.id] = rec.topic
                elif isinstance(rec, Footer):
                    ended = True
        except Exception:  # a torn end: counted as not readable
            ended = False
    return n, ended, out


def check_files(
    first: Path, max_file_mb: float, max_total_mb: float
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Every file of the flight still on disk: size, complete (with a summary) or sealed,
    read to its end, its channels; and the ``/timing`` records they hold."""
    from mcap.reader import make_reader

    files = flight_files(first) if first.parent.exists() else []
    rows: list[dict[str, Any]] = []
    timing: list[dict[str, Any]] = []
    for p in files:
        with p.open("rb") as fh:
            try:
                summary = make_reader(fh).get_summary()
            except Exception:
                summary = None
        n, ended, tim = scan(p, {"/timing"})
        timing += tim
        rows.append(
            {
                "file": p.name,
                "mb": p.stat().st_size / MIB,
                "complete": summary is not None,
                "readable": ended,
                "channels": 0 if summary is None else len(summary.channels),
                "records": n,
            }
        )
    on_disk = sum(r["mb"] for r in rows)
    ok = bool(
        rows
        and all(r["readable"] for r in rows)
        and all(r["mb"] <= max_file_mb for r in rows)
        and (max_total_mb == 0 or on_disk <= max_total_mb)
    )
    return {"files": rows, "on_disk_mb": on_disk, "ok": ok}, timing


def _window_of(t: np.ndarray, t0: float, w_s: float) -> np.ndarray:
    windows: np.ndarray = np.floor((t - t0) / w_s).astype(int)
    return windows


# --- the flight -------------------------------------------------------------------------------


@dataclass
class Run:
    """What a soak flight collected."""

    samples: list[Sample]
    pose_t: np.ndarray  # the estimate's time (monotonic s)
    pose_p: np.ndarray  # (n, 3) the estimate's position, world ENU m
    t0_s: float  # take-off done: the soak's time origin
    t_end_s: float
    mission: Mission
    #: the vehicle left the air (a PX4 failsafe, say): what happened, and the new take-off
    interruptions: list[dict[str, Any]]
    setup_s: float  # stack start and take-off
    first_log: Path
    truth_csv: Path
    log_events: list[tuple[float, str, str]]


def _fly_again(f: Flight, s: Sample, t0: float, say: Callable[[str], None]) -> dict[str, Any]:
    """The vehicle is not in the air any more: note why, wait for READY, take off again
    (the soak goes on measuring growth; the interruption fails its summary)."""
    events = f.events()[-6:]
    say(f"interrupted in state {s.state}: {events[-3:]}; taking off again ...")
    t = time.monotonic()
    ready = f.client.wait_state("ready", 90.0) == "ready"
    # not ready: the service's failing pre-arm checks say why (its status carries them)
    st = None if ready else f.client.status()
    r = f.client.takeoff() if ready else None
    up = bool(r and r.get("accepted")) and f.client.wait_state("flying", 30.0) == "flying"
    return {
        "t_min": (s.t_s - t0) / 60.0,
        "state": s.state,
        "events": events,
        "down_s": time.monotonic() - t,
        "flying_again": up,
        "prearm_failing": None if st is None else st.get("prearm"),
    }


def fly(
    work: Path,
    minutes: float,
    *,
    log: dict[str, Any],
    land: bool = True,
    fly_again: bool = True,
    say: Callable[[str], None] = lambda _m: None,
) -> Run:
    """The soak flight (module docstring); every process it starts ends before it returns.
    ``fly_again=False``: an interruption ends the flight at once (a test's budget)."""
    truth = work / "truth.csv"
    stack = FlightStack(work)
    t_setup = time.monotonic()
    try:
        f = stack.make(log=log, sim_args=["--truth-log", str(truth)])
        say("taking off ...")
        fly_up(f)
        proc = psutil.Process(f.svc.pid)
        mission = Mission(f)
        pose_t: list[float] = []
        pose_p: list[list[float]] = []
        samples: list[Sample] = []
        events: list[tuple[float, str, str]] = []
        interruptions: list[dict[str, Any]] = []
        n_tm = 0
        last_tm: dict[str, Any] | None = None
        log_state = ""
        t0 = time.monotonic()
        setup_s = t0 - t_setup
        t_end = t0 + 60.0 * minutes
        next_sample = t0
        next_say = t0 + 60.0
        say(f"flying {minutes:g} min of hover / figure-eight / goto cycles ...")
        while (now := time.monotonic()) < t_end:
            for m in f.client.drain():
                n_tm += 1
                last_tm = m
                pose = m.get("pose")
                if pose:
                    pose_t.append(float(pose.get("t_s", m["t_s"])))
                    pose_p.append(pose["p_enu_m"])
                lg = m.get("log") or {}
                if lg.get("state") and lg["state"] != log_state:
                    log_state = lg["state"]
                    events.append((float(m["t_s"]), log_state, str(lg.get("reason", ""))))
            if f.svc.poll() is not None or f.sim.proc.poll() is not None:
                raise RuntimeError(f"a process ended during the soak:\n{f.log_tail()}")
            mission.step(now, last_tm)
            if now >= next_sample:
                s = _sample(f, proc, last_tm, n_tm)
                if s is not None:
                    samples.append(s)
                    if s.state not in AIRBORNE and not fly_again:
                        what = {"t_min": (s.t_s - t0) / 60.0, "state": s.state}
                        interruptions.append({**what, "events": f.events()[-6:]})
                        say(f"interrupted in state {s.state}: the soak ends here")
                        break
                    if s.state not in AIRBORNE:
                        interruptions.append(_fly_again(f, s, t0, say))
                        mission.restart()
                        if not interruptions[-1]["flying_again"]:
                            why = interruptions[-1]["prearm_failing"]
                            say(f"could not take off again (pre-arm: {why}): the soak ends here")
                            break
                next_sample = max(next_sample + SAMPLE_S, time.monotonic())
            if now >= next_say:
                s = samples[-1] if samples else None
                if s is not None:
                    say(
                        f"{(now - t0) / 60:5.1f} min: RSS {s.rss_mb:.1f} MB, log "
                        f"{s.log_bytes / MIB:.1f} MB in {s.log_files} files ({s.log_state}), "
                        f"{mission.cycles} cycles, missed {s.missed}"
                    )
                next_say += 60.0
            time.sleep(0.1)
        t_end = time.monotonic()
        if land:
            with contextlib.suppress(AssertionError):
                f.client.cmd("land")
            f.client.wait_state(("waiting", "ready"), 30.0)
        st = f.client.status()
        first = Path(st["logging"]["first_file"]) if st and st.get("logging") else work / "?"
    finally:
        stack.close()  # SIGTERM: the service finishes its log file, the simulator its truth
    return Run(
        samples=samples,
        pose_t=np.asarray(pose_t, dtype=float),
        pose_p=np.asarray(pose_p, dtype=float).reshape(-1, 3),
        t0_s=t0,
        t_end_s=t_end,
        mission=mission,
        interruptions=interruptions,
        setup_s=setup_s,
        first_log=first,
        truth_csv=truth,
        log_events=events,
    )


# --- the analysis -----------------------------------------------------------------------------


def _rate(a: Sample, b: Sample, name: str) -> float:
    dt = b.t_s - a.t_s
    return (getattr(b, name) - getattr(a, name)) / dt if dt > 0 else math.nan


def analyse(
    run: Run,
    window_min: float,
    warmup_min: float,
    max_file_mb: float,
    max_total_mb: float,
) -> dict[str, Any]:
    """Windows and goal checks (module docstring)."""
    w_s = 60.0 * window_min
    S = run.samples
    if len(S) < 3:
        raise RuntimeError(
            f"too few samples ({len(S)}): the service did not answer its status, or the "
            f"flight ended early: {run.interruptions}"
        )
    t = np.array([s.t_s for s in S])
    duration_s = run.t_end_s - run.t0_s
    n_win = max(1, math.ceil(duration_s / w_s - 1e-6))

    # the truth at the estimate's times
    t_truth, p_truth = read_truth_csv(run.truth_csv)
    inside = (run.pose_t >= t_truth[0]) & (run.pose_t <= t_truth[-1])
    pt, pe = run.pose_t[inside], run.pose_p[inside]
    truth_at = np.column_stack([np.interp(pt, t_truth, p_truth[:, k]) for k in range(3)])
    err = pe - truth_at
    err_norm = np.linalg.norm(err, axis=1)
    w_err = _window_of(pt, run.t0_s, w_s)

    # exact lateness from the log's /timing, where it is still on disk
    files, timing = check_files(run.first_log, max_file_mb, max_total_mb)
    tt = np.array([r["t_s"] for r in timing], dtype=float)
    tl = np.array([r["lateness_s"] for r in timing], dtype=float) * 1e3
    w_tim = _window_of(tt, run.t0_s, w_s)

    windows = []
    for k in range(n_win):
        a_s, b_s = run.t0_s + k * w_s, min(run.t0_s + (k + 1) * w_s, run.t_end_s)
        idx = np.nonzero((t >= a_s) & (t <= b_s))[0]
        if idx.size < 2:
            continue
        a, b = S[idx[0]], S[idx[-1]]
        dt = b.t_s - a.t_s
        lat_tm = np.array([S[i].lateness_p99_ms for i in idx])
        ticks = b.ticks - a.ticks
        m_tim = w_tim == k
        # the log covers the window when it holds at least 90 % of its ticks
        from_log = bool(ticks > 0 and np.count_nonzero(m_tim) >= 0.9 * ticks)
        m_err = w_err == k
        e = err_norm[m_err]
        windows.append(
            {
                "window": k,
                "start_min": (a_s - run.t0_s) / 60.0,
                "minutes": dt / 60.0,
                "partial": bool(b_s - a_s < 0.99 * w_s),
                "rss_mb": b.rss_mb,
                "rss_growth_mb": b.rss_mb - a.rss_mb,
                "cpu_percent": 100.0 * (b.cpu_s - a.cpu_s) / dt,
                "log_mb_per_min": (b.log_bytes - a.log_bytes) / MIB / (dt / 60.0),
                "log_on_disk_mb": b.log_on_disk / MIB,
                "log_files": b.log_files,
                "lateness_p99_ms": float(np.percentile(tl[m_tim], 99.0))
                if from_log
                else float(np.nanmedian(lat_tm)),
                "lateness_p99_source": "log" if from_log else "telemetry",
                "lateness_p99_max_ms": float(np.nanmax(lat_tm)),
                "ticks": ticks,
                "missed": b.missed - a.missed,
                "estimator_err_rms_cm": float(100.0 * np.sqrt(np.mean(e**2))) if e.size else None,
                "estimator_err_max_cm": float(100.0 * e.max()) if e.size else None,
                "estimator_err_mean_cm": (100.0 * err[m_err].mean(axis=0)).tolist()
                if e.size
                else None,
                "rates_hz": {
                    "mavlink_setpoints_out": _rate(a, b, "setpoints_sent"),
                    "mavlink_vision_out": _rate(a, b, "vision_sent"),
                    "mavlink_imu_in": _rate(a, b, "imu_received"),
                    "mavlink_sim_rx": _rate(a, b, "sim_rx"),
                    "mavlink_sim_tx": _rate(a, b, "sim_tx"),
                    "zenoh_mocap_published": _rate(a, b, "mocap_published"),
                    "zenoh_mocap_received": _rate(a, b, "mocap_received"),
                    "zenoh_telemetry_received": _rate(a, b, "telemetry_received"),
                },
            }
        )

    # RSS after warm-up: slope of 10 s medians
    rss_t = t - run.t0_s
    rss = np.array([s.rss_mb for s in S])
    m = rss_t >= 60.0 * warmup_min
    bc, bm = binned_medians(rss_t[m], rss[m], RSS_BIN_S)
    slope, lo, hi = slope_ci(bc / 3600.0, bm)
    rss_check = {
        "warmup_min": warmup_min,
        "start_mb": float(bm[0]) if bm.size else None,
        "end_mb": float(bm[-1]) if bm.size else None,
        "slope_mb_per_h": slope,
        "ci95_mb_per_h": [lo, hi],
        "fit": f"least squares over {bm.size} medians of {RSS_BIN_S:g} s after warm-up",
        "goal_mb_per_h": RSS_GOAL_MB_PER_H,
        "ok": bool(math.isfinite(slope) and slope <= RSS_GOAL_MB_PER_H),
        "conclusive": bool(hi <= RSS_GOAL_MB_PER_H or lo > RSS_GOAL_MB_PER_H),
    }

    # lateness: one telemetry p99 per 1000 ticks (non-overlapping timer windows)
    lat_t, lat_v, last_tick = [], [], -(10**9)
    for s in S:
        if s.ticks - last_tick >= TIMER_WINDOW_TICKS and math.isfinite(s.lateness_p99_ms):
            lat_t.append((s.t_s - run.t0_s) / 3600.0)
            lat_v.append(s.lateness_p99_ms)
            last_tick = s.ticks
    hours = duration_s / 3600.0
    lateness = trend(lat_t, lat_v, hours, LATENESS_RISE_FLOOR_MS)
    full = [w for w in windows if not w["partial"]] or windows
    missed_trend = trend(
        [(w["start_min"] + 0.5 * w["minutes"]) / 60.0 for w in full],
        [w["missed"] / max(1, w["ticks"]) * 1e3 for w in full],  # per 1000 ticks
        hours,
        1.0,
    )
    s0, s1 = S[0], S[-1]
    growth = (s1.log_bytes - s0.log_bytes) / MIB / ((s1.t_s - s0.t_s) / 60.0)
    scored = [w for w in full if w["estimator_err_rms_cm"] is not None]
    drift = trend(
        [(w["start_min"] + 0.5 * w["minutes"]) / 60.0 for w in scored],
        [w["estimator_err_rms_cm"] for w in scored],
        hours,
        1.0,
    )
    summary: dict[str, Any] = {
        "minutes": duration_s / 60.0,
        "window_min": window_min,
        "cycles": run.mission.cycles,
        "commands": run.mission.steps,
        "commands_rejected": run.mission.rejected,
        "paths_stuck": run.mission.stuck,
        "interruptions": run.interruptions,
        "rss": rss_check,
        "cpu_percent": 100.0 * (s1.cpu_s - s0.cpu_s) / (s1.t_s - s0.t_s),
        "lateness_p99_ms": {**lateness, "ok": not lateness["upward"]},
        "missed_per_1000_ticks": {
            **missed_trend,
            "total": s1.missed - s0.missed,
            "ticks": s1.ticks - s0.ticks,
            "ok": not missed_trend["upward"],
        },
        "log": {
            "mb_per_min": growth,
            "mb_per_hour": 60.0 * growth,
            "written_mb": s1.log_bytes / MIB,
            "max_file_mb": max_file_mb,
            "max_total_mb": max_total_mb,
            **files,
            "stops": _log_stops(run.log_events),
        },
        "estimator_err_rms_cm": {
            **drift,
            "overall": float(100.0 * np.sqrt(np.mean(err_norm**2))) if err_norm.size else None,
            "max_cm": float(100.0 * err_norm.max()) if err_norm.size else None,
            "ok": not drift["upward"],
        },
    }
    summary["ok"] = bool(
        rss_check["ok"]
        and summary["lateness_p99_ms"]["ok"]
        and summary["missed_per_1000_ticks"]["ok"]
        and files["ok"]
        and not run.mission.rejected
        and not run.mission.stuck
        and not run.interruptions
    )
    return {"benchmark": "soak", "windows": windows, "summary": summary}


def soak(
    minutes: float,
    *,
    window_min: float = 5.0,
    warmup_min: float | None = None,
    out: Path | None = None,
    log_overrides: dict[str, Any] | None = None,
    land: bool = True,
    fly_again: bool = True,
    say: Callable[[str], None] = lambda _m: None,
) -> dict[str, Any]:
    """Fly and analyse one soak (module docstring); the result dict."""
    if not minutes > 0 or not window_min > 0:
        raise ValueError(f"minutes ({minutes}) and window_min ({window_min}) must be > 0")
    work = out if out is not None else Path(tempfile.mkdtemp(prefix="soak-"))
    work.mkdir(parents=True, exist_ok=True)
    shipped = load_service_config(COMPANION_SIM).log
    log = dict(log_overrides or {})
    max_file_mb = float(log.get("max_file_mb", shipped.max_file_mb))
    max_total_mb = float(log.get("max_total_mb", shipped.max_total_mb))
    try:
        run = fly(work, minutes, log=log, land=land, fly_again=fly_again, say=say)
        t_analysis = time.monotonic()
        result = analyse(
            run,
            window_min,
            window_min if warmup_min is None else warmup_min,
            max_file_mb,
            max_total_mb,
        )
        result["summary"]["setup_s"] = run.setup_s
        result["summary"]["analysis_s"] = time.monotonic() - t_analysis
        result["summary"]["work_dir"] = str(work) if out is not None else None
        if out is not None:
            (out / "soak.json").write_text(json.dumps(_clean(result), indent=1, default=_json))
        return result
    finally:
        if out is None:
            shutil.rmtree(work, ignore_errors=True)


def _json(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, Path):
        return str(v)
    raise TypeError(type(v))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.soak", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--minutes", type=float, default=60.0, help="flight time after take-off")
    ap.add_argument("--window-min", type=float, default=5.0, help="report window (minutes)")
    ap.add_argument("--warmup-min", type=float, default=None, help="default: one window")
    ap.add_argument("--out", type=Path, default=None, help="keep logs, truth, soak.json here")
    ap.add_argument("--max-file-mb", type=float, default=None, help="[log] max_file_mb")
    ap.add_argument("--max-total-mb", type=float, default=None, help="[log] max_total_mb")
    ap.add_argument("--when-full", choices=("delete_oldest", "stop"), default=None)
    ap.add_argument("--no-land", action="store_true", help="end in the air (faster)")
    args = ap.parse_args(argv)
    overrides = {
        k: v
        for k, v in (
            ("max_file_mb", args.max_file_mb),
            ("max_total_mb", args.max_total_mb),
            ("when_full", args.when_full),
        )
        if v is not None
    }
    result = soak(
        args.minutes,
        window_min=args.window_min,
        warmup_min=args.warmup_min,
        out=args.out,
        log_overrides=overrides,
        land=not args.no_land,
        say=lambda m: print(m, file=sys.stderr, flush=True),
    )
    print(json.dumps(_clean(result), default=_json, allow_nan=False))
    return 0 if result["summary"]["ok"] else 1


def _clean(obj: Any) -> Any:
    """NaN and infinities as null (plain JSON)."""
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    return obj


if __name__ == "__main__":
    raise SystemExit(main())


def _log_stops(events: list[tuple[float, str, str]]) -> list[tuple[float, str, str]]:
    """The log's states other than writing, but for the ``starting`` it shows before its
    writer process's first report (telemetry queued at start-up can carry it): a log that
    has not begun is not a log that stopped."""
    first_writing = next((i for i, e in enumerate(events) if e[1] == "writing"), len(events))
    return [
        e for i, e in enumerate(events)
        if e[1] != "writing" and not (e[1] == "starting" and i < first_writing)
    ]  # fmt: skip
