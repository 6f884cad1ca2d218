"""The demo mission flown with the service starved of CPU: does it notice, shed, hand over?

    sudo .venv/bin/python -m benchmarks.cpu_quota [--quota-percent 15] [--period-ms 20]
        [--apply-at hover|start] [--cpu N] [--speed 1.2] [--duration 24] [--json-out FILE]

Labs fly the service on ARM boards whose cores are 2.5-4x slower than the bench's. This
benchmark flies ``make demo``'s mission (:mod:`sim.demo`: take-off, hover, the figure-eight
"eight-1.2" for 24 s, land) on the shipped simulator config, on ports of its own
(:class:`sim.harness.FlightStack`, as the fault matrix: it can run beside another stack;
the simulator with ``--truth-log``), with the service's process confined to
``--quota-percent`` of one core over a ``--period-ms`` period, from the hover before the
eight (``--apply-at hover``, the default: the onset of the overload is known, so is the
detection time) or from its start (``--apply-at start``: the service then refuses to take
off while it is overloaded). ``--quota-percent 0``: no quota (the unthrottled reference,
same pinning). Needs root (cgroups, SCHED_FIFO); one run takes 1.5-2 minutes.

**The quota.** The service runs on SCHED_FIFO 40, as the systemd unit runs it
(``--service-fifo 0``: normal scheduling). A CFS quota does not limit real-time tasks, so:

* cgroup v1 (``/sys/fs/cgroup/cpu/cpu.cfs_quota_us`` exists): a child group
  ``companion-cpu-quota-<pid>`` gets ``cpu.cfs_period_us`` / ``cpu.cfs_quota_us`` (its
  SCHED_OTHER threads) **and** ``cpu.rt_period_us`` / ``cpu.rt_runtime_us`` (its FIFO
  threads: RT group scheduling). Order matters: a new group has ``rt_runtime_us = 0``, and
  the kernel refuses to move a real-time task into a group without RT runtime (``EINVAL``),
  so the RT period and runtime are set *before* the service is moved in (and the period
  before the runtime: the runtime may not exceed the period). RT runtime is granted **per
  CPU** (a group with 15 % may run 15 % on each core: two busy FIFO processes measured 28 %
  of one core in such a group here), so the service's threads are also pinned to one CPU
  (``--cpu``, default the last; ``sched_setaffinity`` on each thread): "15 % of one core"
  is then what it says;
* cgroup v2 (``/sys/fs/cgroup/cgroup.controllers`` lists ``cpu``): ``cpu.max`` limits
  SCHED_OTHER tasks only, and with RT group scheduling the kernel does not admit RT tasks
  under a v2 cpu controller at all, so the service's threads are moved to SCHED_OTHER
  first (reported as ``"rt_confined": false``) and then into the group.

The whole process moves (``cgroup.procs``); each thread (``/proc/PID/task``) is then
checked and moved on its own through ``tasks`` (v1) when it is not there, and a sweeper
repeats that every 0.2 s, so a thread started later (it inherits its creator's group and
affinity anyway) cannot escape. On exit, also on failure or Ctrl-C, the service's threads
go back to the parent group, the group is removed, and every process ends
(:func:`sim.harness.managed_process`); an empty group a killed run left behind is removed
by the next run.

**What it reports** (stderr as it flies; JSON on the last line): the truth RMSE of the
eight (``companion report --truth``: the simulator's true body point against the eight's
reference, as ``make demo`` prints it; empty when no eight was flown long enough), the
control loop's ticks, deadline misses and late ticks (the service's status:
``timing.control``, ``timing.overload``), the group's ``cpu.stat`` (``nr_periods``,
``nr_throttled``: CFS periods throttled; RT throttling is not counted there, and on FIFO
every thread of the service is RT: ``--service-fifo 0`` shows it), the
service's CPU while confined (percent of one core), its reactions (the flight log's
overload changes and safety events, with their times after the quota began:
``detected_after_s`` is the first ``shed``), PX4's modes, the final state (landed,
disarmed), PX4's EKF source (vision, or dead reckoning when the forwarded mocap stopped
for 0.4 s), the maximum true tilt, the closest approach to the fence's sides and ceiling
(``fence_clearance_m``, negative outside; the floor is below the ground), whether the
vehicle was ever outside it, and how far it went horizontally from where it was when
the quota began (``max_horizontal_travel_m``: the figure-eight's own extent when it
flies it).

**Measured** (this 2-core VM, cgroup v1, FIFO 40, CPU 1, 20 ms period; the service uses
30-33 % of a core unthrottled, shedding saves a few points: the per-tick flight log ~6,
the MPC's half ~3): unthrottled, eight-1.2 truth RMSE 1.42-1.78 cm, no reaction; 40 %:
1.45 cm, no reaction; 25 %: shed 2.0 s after the quota (the eight's start), handed over
at 3.6 s; 15 %: shed at 0.35 s, handed over at 0.86 s, landed, 5 deg tilt at most; 7 %
(three runs): shed at 0.33-0.48 s, handed over at 0.86-1.12 s, PX4 Hold then Land,
landed and disarmed, tilt 4-17 deg, 1.8 m from the fence, no abort but the overload's.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import psutil

from companion.io.commands import send_command
from companion.log.reader import read_flight_log
from companion.service.config import load_service_config
from sim.control import ControlClient
from sim.harness import PY, ROOT, UNIT_FIFO_PRIORITY, Flight, FlightStack, wait_for

CGROUP_ROOT = Path("/sys/fs/cgroup")
V1_CPU = CGROUP_ROOT / "cpu"
SWEEP_EVERY_S = 0.2
GROUP_PREFIX = "companion-cpu-quota-"
#: the mocap body point of the shipped vehicle rests 0.146 m up: below this it is down
ON_GROUND_M = 0.25
#: states of the service after it handed the vehicle to PX4 (or PX4 took it)
HANDED_OVER = ("px4_hold", "px4_land", "vehicle_failsafe")


class QuotaError(RuntimeError):
    """No cgroup CPU controller to use (or not root)."""


def cgroup_version() -> int | None:
    """1 or 2 (which hierarchy has a usable CPU controller), None without one."""
    if (V1_CPU / "cpu.cfs_quota_us").exists():
        return 1
    ctl = CGROUP_ROOT / "cgroup.controllers"
    if ctl.exists() and "cpu" in ctl.read_text().split():
        return 2
    return None


def quota_unavailable() -> str:
    """Why :class:`CpuQuota` cannot work here ("" when it can)."""
    if os.geteuid() != 0:
        return "needs root (cgroups, SCHED_FIFO)"
    if cgroup_version() is None:
        return "no cgroup CPU controller (v1 /sys/fs/cgroup/cpu or v2 cpu)"
    return ""


def _remove_stale_groups(root: Path) -> None:
    """Groups an earlier run left behind (it was SIGKILLed): removed when empty and their
    run's process is gone."""
    for g in root.glob(f"{GROUP_PREFIX}*"):
        pid = g.name.removeprefix(GROUP_PREFIX)
        if pid.isdigit() and not Path(f"/proc/{pid}").exists():
            with contextlib.suppress(OSError):
                g.rmdir()


def _tids(pid: int) -> list[int]:
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except FileNotFoundError:
        return []


class CpuQuota:
    """A cgroup confining processes to ``percent`` of one core over ``period_s`` (see the
    module docstring). A context manager: on exit the tasks go back and the group is
    removed. ``percent`` 0: no group, only the pinning (the unthrottled reference)."""

    def __init__(self, percent: float, period_s: float = 0.02, cpu: int | None = None) -> None:
        if not 0.0 <= percent <= 100.0:
            raise ValueError(f"percent {percent} must be in [0, 100]")
        self.percent = percent
        self.period_us = round(period_s * 1e6)
        self.quota_us = max(1000, round(self.period_us * percent / 100.0))
        self.cpu = cpu
        self.version = cgroup_version() if percent > 0.0 else None
        self.path: Path | None = None
        self.rt_confined = True
        self.pids: list[int] = []
        self.moved_late = 0  # threads the sweeper found outside the group
        self._stop = threading.Event()
        self._sweeper: threading.Thread | None = None
        self._lock = threading.Lock()

    def __enter__(self) -> CpuQuota:
        if self.percent <= 0.0:
            return self
        why = quota_unavailable()
        if why:
            raise QuotaError(why)
        name = f"{GROUP_PREFIX}{os.getpid()}"
        _remove_stale_groups(V1_CPU if self.version == 1 else CGROUP_ROOT)
        if self.version == 1:
            self.path = V1_CPU / name
            self.path.mkdir()
            # RT first: a FIFO task is refused by a group without RT runtime (EINVAL)
            self._write("cpu.rt_period_us", self.period_us)
            self._write("cpu.rt_runtime_us", self.quota_us)
            self._write("cpu.cfs_period_us", self.period_us)
            self._write("cpu.cfs_quota_us", self.quota_us)
        else:
            with contextlib.suppress(OSError):  # may be enabled already
                (CGROUP_ROOT / "cgroup.subtree_control").write_text("+cpu")
            self.path = CGROUP_ROOT / name
            self.path.mkdir()
            self._write("cpu.max", f"{self.quota_us} {self.period_us}")
        return self

    def _write(self, name: str, value: object) -> None:
        assert self.path is not None
        (self.path / name).write_text(f"{value}\n")

    def add(self, pid: int) -> None:
        """Confine ``pid`` with all its threads (and pin them to :attr:`cpu`); a sweeper
        keeps catching threads started later."""
        self.pids.append(pid)
        if self.path is not None:
            if self.version == 2:
                self.rt_confined = False
                for tid in _tids(pid):
                    with contextlib.suppress(OSError):
                        os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            self._write("cgroup.procs", pid)
        self.sweep()
        if self._sweeper is None:
            self._sweeper = threading.Thread(target=self._sweep_loop, daemon=True)
            self._sweeper.start()

    def _in_group(self, pid: int, tid: int) -> bool:
        assert self.path is not None
        rel = "/" + self.path.relative_to(V1_CPU if self.version == 1 else CGROUP_ROOT).as_posix()
        try:
            lines = Path(f"/proc/{pid}/task/{tid}/cgroup").read_text().splitlines()
        except OSError:
            return True  # gone
        for ln in lines:
            _, ctrls, where = ln.split(":", 2)
            if (self.version == 1 and "cpu" in ctrls.split(",")) or (
                self.version == 2 and ctrls == ""
            ):
                return where == rel
        return False

    def sweep(self) -> int:
        """Move (and pin) every thread of the confined processes not yet there; how many."""
        moved = 0
        with self._lock:
            for pid in self.pids:
                for tid in _tids(pid):
                    if self.cpu is not None:
                        with contextlib.suppress(OSError):
                            if os.sched_getaffinity(tid) != {self.cpu}:
                                os.sched_setaffinity(tid, {self.cpu})
                    if self.path is None or self._in_group(pid, tid):
                        continue
                    with contextlib.suppress(OSError):
                        if self.version == 1:
                            self._write("tasks", tid)
                        else:
                            self._write("cgroup.threads", tid)
                        moved += 1
        return moved

    def _sweep_loop(self) -> None:
        while not self._stop.wait(SWEEP_EVERY_S):
            self.moved_late += self.sweep()

    def stat(self) -> dict[str, int]:
        """The group's ``cpu.stat`` (``nr_periods``, ``nr_throttled``, ``throttled_time``
        in v1; ``nr_periods``, ``nr_throttled``, ``throttled_usec``, ... in v2)."""
        if self.path is None:
            return {}
        out: dict[str, int] = {}
        for ln in (self.path / "cpu.stat").read_text().splitlines():
            k, _, v = ln.partition(" ")
            with contextlib.suppress(ValueError):
                out[k] = int(v)
        return out

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        if self._sweeper is not None:
            self._sweeper.join(2.0)
        if self.path is None:
            return
        parent = self.path.parent
        for _ in range(50):  # the tasks back to the parent group, then the group away
            left = [ln for ln in (self.path / "cgroup.procs").read_text().split() if ln]
            for pid in left:
                with contextlib.suppress(OSError):
                    (parent / "cgroup.procs").write_text(f"{pid}\n")
            try:
                self.path.rmdir()
                break
            except OSError:
                time.sleep(0.1)
        self.path = None


@dataclass
class TruthWatch:
    """Polls the simulator's control channel (its own connection) at ``rate_hz``: the
    maximum true tilt, the closest approach to the fence box, the horizontal travel, PX4's
    modes and EKF source, armed, landed."""

    port: int
    fence_min: np.ndarray
    fence_max: np.ndarray
    rate_hz: float = 20.0
    max_tilt_deg: float = 0.0
    max_tilt_at_s: float = math.nan
    outside_fence: bool = False
    start_p: np.ndarray | None = None  # where the vehicle was at since_s
    drift_m: float = 0.0  # the farthest (horizontally) from there
    clearance_m: float = math.inf
    modes: list[tuple[float, str]] = field(default_factory=list)
    estimate_sources: list[tuple[float, str]] = field(default_factory=list)
    last: dict[str, Any] = field(default_factory=dict)
    since_s: float = math.inf  # tilt and fence counted from here
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def start(self) -> TruthWatch:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        with ControlClient(self.port) as c:
            while not self._stop.wait(1.0 / self.rate_hz):
                with contextlib.suppress(Exception):
                    self.update(c.call("status"), time.monotonic())

    def update(self, st: dict[str, Any], now: float) -> None:
        self.last = st
        mode = str(st.get("mode"))
        if not self.modes or self.modes[-1][1] != mode:
            self.modes.append((now, mode))
        src = str(st.get("estimate_source"))  # PX4's EKF: vision, dead_reckoning, ...
        if not self.estimate_sources or self.estimate_sources[-1][1] != src:
            self.estimate_sources.append((now, src))
        if now < self.since_s or st.get("landed"):
            return
        r = np.asarray(st["R_enu_flu"], dtype=float)
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(r[2, 2])))))
        if tilt > self.max_tilt_deg:
            self.max_tilt_deg, self.max_tilt_at_s = tilt, now
        p = np.asarray(st["p_enu_m"], dtype=float)
        # the sides and the ceiling: the floor is below the ground, every landing nears it
        inside = np.minimum(p - self.fence_min, self.fence_max - p)
        inside[2] = self.fence_max[2] - p[2]
        self.clearance_m = min(self.clearance_m, float(np.min(inside)))
        self.outside_fence |= not bool(np.all((p >= self.fence_min) & (p <= self.fence_max)))
        if self.start_p is None:
            self.start_p = p
        self.drift_m = max(self.drift_m, float(np.linalg.norm((p - self.start_p)[:2])))

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)


def overload_reactions(log: Path, t0: float) -> dict[str, Any]:
    """The flight log's overload changes and safety / overload events, times after ``t0``."""
    data = read_flight_log(log)
    changes, events = [], []
    for m in data.topic("/mode"):
        dt = round(float(m["t_s"]) - t0, 3)
        if m["kind"] == "overload":
            changes.append({"after_s": dt, "old": m["old"], "new": m["new"], "why": m["reason"]})
        elif m["kind"] == "event" and m["old"] in ("overload", "safety", "watchdog"):
            events.append({"after_s": dt, "kind": m["old"], "text": m["new"]})
        elif m["kind"] == "state":
            events.append({"after_s": dt, "kind": "state", "text": f"{m['old']} -> {m['new']}"})

    def first(level: str) -> float | None:
        return next(
            (c["after_s"] for c in changes if c["new"] == level and c["after_s"] >= 0), None
        )

    return {
        "changes": changes,
        "events": events,
        "detected_after_s": first("shed"),
        "handover_after_s": first("handover"),
    }


def _eight_rmse(log: Path, truth: Path, out: Path) -> dict[str, Any]:
    """``companion report LOG --truth TRUTH``'s eight row (RMSE against the truth)."""
    rep = subprocess.run(
        [PY, "-m", "companion", "report", str(log), "--out", str(out), "--truth", str(truth)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    if rep.returncode != 0:
        return {"error": rep.stderr[-300:]}
    rows = json.loads(rep.stdout.strip().splitlines()[-1]).get("results", [])
    eight = [r for r in rows if str(r.get("scenario", "")).startswith("eight")]
    return eight[0] if eight else {}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quota-percent", type=float, default=15.0, help="0: no quota")
    ap.add_argument("--period-ms", type=float, default=20.0)
    ap.add_argument("--apply-at", choices=("hover", "start"), default="hover")
    ap.add_argument("--cpu", type=int, default=(os.cpu_count() or 1) - 1, help="-1: no pinning")
    ap.add_argument("--speed", type=float, default=1.2, help="figure-eight speed, m/s")
    ap.add_argument("--duration", type=float, default=24.0, help="figure-eight duration, s")
    ap.add_argument("--service-fifo", type=int, default=UNIT_FIFO_PRIORITY, help="0: normal")
    ap.add_argument("--json-out", type=Path)
    ap.add_argument("--keep", action="store_true", help="keep the work folder (logs)")
    args = ap.parse_args(argv)

    def say(msg: str) -> None:
        print(f"cpu_quota: {msg}", file=sys.stderr, flush=True)

    why = quota_unavailable() if args.quota_percent > 0 else ""
    if why:
        say(f"cannot run: {why}")
        return 2

    def on_term(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt  # as Ctrl-C: the contexts end the processes, remove the group

    signal.signal(signal.SIGTERM, on_term)
    work = Path(tempfile.mkdtemp(prefix="companion-cpu-quota-"))
    result: dict[str, Any] = {
        "benchmark": "cpu_quota",
        "quota_percent": args.quota_percent,
        "period_ms": args.period_ms,
        "apply_at": args.apply_at,
        "service_fifo_priority": args.service_fifo,
        "cpu": args.cpu,
    }
    run = QuotaRun(work, args.quota_percent, args.period_ms / 1e3, args.cpu, args.service_fifo)
    try:
        with run:
            if args.apply_at == "start":
                run.apply(say)
            result["outcome"] = fly_demo(run, args.speed, args.duration, say, args.apply_at)
            result.update(run.measure())
    except KeyboardInterrupt:
        result["outcome"] = "interrupted"
    result.update(run.results())
    text = json.dumps(result)
    if args.json_out:
        args.json_out.write_text(text + "\n")
    if args.keep:
        say(f"work folder kept: {work}")
    else:
        shutil.rmtree(work, ignore_errors=True)
    print(text)
    final = result.get("final", {})
    ok = final.get("armed") is False and bool(final.get("on_ground"))
    ok = ok and result["outcome"] in ("landed", "handed_over")
    return 0 if ok else 1


class QuotaRun:
    """One stack (:class:`sim.harness.FlightStack`: its own ports, the shipped simulator
    config, the service on ``fifo`` as the systemd unit runs it, namespace quad1, the
    simulator's truth log), a :class:`CpuQuota` for the service and a :class:`TruthWatch`;
    a context manager that ends all of them. Also the fault matrix's row 29."""

    def __init__(
        self, work: Path, percent: float, period_s: float, cpu: int, fifo: int | None
    ) -> None:
        self.work = work
        self.truth = work / "truth.csv"
        self.quota = CpuQuota(percent, period_s, None if cpu < 0 else cpu)
        self.percent, self.period_s, self.cpu, self.fifo = percent, period_s, cpu, fifo
        self._stack = contextlib.ExitStack()
        self.f: Flight | None = None
        self.watch: TruthWatch | None = None
        self.t_apply = math.nan
        self._cpu0 = 0.0
        self.status: dict[str, Any] = {}

    def __enter__(self) -> QuotaRun:
        try:
            stacks = FlightStack(self.work)
            self._stack.callback(stacks.close)
            self.f = stacks.make(
                namespace="quad1",
                debug=False,
                service_fifo_priority=self.fifo or None,
                sim_args=["--truth-log", str(self.truth)],
            )
            # last in, first out: the group goes (its tasks back) before the processes end
            self._stack.enter_context(self.quota)
            s = load_service_config(self.f.config).safety
            self.watch = TruthWatch(self.f.ports.control, s.fence_min_enu_m, s.fence_max_enu_m)
            self._stack.callback(self.watch.stop)
            self.watch.start()
        except BaseException:
            self._stack.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()

    @property
    def flight(self) -> Flight:
        assert self.f is not None, "not started"
        return self.f

    def apply(self, say: Any) -> float:
        """Confine the service now; the time it began (monotonic s)."""
        f, w = self.flight, self.watch
        self.quota.add(f.svc.pid)
        self.t_apply = time.monotonic()
        t = psutil.Process(f.svc.pid).cpu_times()
        self._cpu0 = t.user + t.system
        if w is not None:
            w.since_s = self.t_apply
        where = "" if self.quota.cpu is None else f" of CPU {self.quota.cpu}"
        say(
            f"service (pid {f.svc.pid}) confined to {self.percent:g} %{where} per "
            f"{self.period_s * 1e3:g} ms (cgroup v{self.quota.version})"
        )
        return self.t_apply

    def measure(self) -> dict[str, Any]:
        """While the processes live: the service's status, CPU, the group's figures."""
        f = self.flight
        out: dict[str, Any] = {"cgroup": self.quota.version}
        if math.isfinite(self.t_apply):
            t = psutil.Process(f.svc.pid).cpu_times()
            busy = t.user + t.system - self._cpu0
            out["service_cpu_percent"] = round(100.0 * busy / (time.monotonic() - self.t_apply), 1)
        self.status = f.client.status(5.0) or {}
        out["cpu_stat"] = self.quota.stat()
        out["threads_moved_late"] = self.quota.moved_late
        out["rt_confined"] = self.quota.rt_confined
        return out

    def results(self) -> dict[str, Any]:
        """After the processes ended (the flight log complete): everything else."""
        out: dict[str, Any] = {}
        timing = self.status.get("timing", {})
        ctl = timing.get("control", {})
        keys = ("ticks", "missed", "lateness_ms_p99", "lateness_ms_max", "compute_ms_p99")
        out["control"] = {k: ctl.get(k) for k in keys}
        out["overload"] = timing.get("overload")
        w = self.watch
        last = {} if w is None else w.last
        out["final"] = {
            "service_state": self.status.get("state"),
            "px4_mode": last.get("mode"),
            "armed": last.get("armed"),
            "landed": last.get("landed"),
            "landed_state": last.get("landed_state"),
            "height_m": round(float(last["p_enu_m"][2]), 3) if "p_enu_m" in last else None,
        }
        h = out["final"]["height_m"]
        out["final"]["on_ground"] = h is not None and h < ON_GROUND_M
        t0 = self.t_apply if math.isfinite(self.t_apply) else 0.0
        if w is not None:
            out["px4_modes"] = [[round(t - t0, 2), m] for t, m in w.modes]
            out["px4_estimate_sources"] = [[round(t - t0, 2), m] for t, m in w.estimate_sources]
            out["max_tilt_deg"] = round(w.max_tilt_deg, 1)
            out["max_tilt_after_s"] = round(w.max_tilt_at_s - t0, 2)
            clear = w.clearance_m
            out["fence_clearance_m"] = round(clear, 3) if math.isfinite(clear) else None
            out["outside_fence"] = w.outside_fence
            out["max_horizontal_travel_m"] = round(w.drift_m, 2)
        logs = sorted((self.work / "logs").glob("*.mcap"))
        if logs:
            out["reactions"] = overload_reactions(logs[-1], t0)
            if self.truth.exists():
                eight = _eight_rmse(logs[-1], self.truth, self.work / "report")
                keep = ("scenario", "truth_rmse_cm", "truth_max_cm", "rmse_cm", "max_cm")
                out["eight"] = {k: eight[k] for k in keep if k in eight}
        events = [e["text"] for e in out.get("reactions", {}).get("events", [])]
        out["aborts"] = [t for t in events if t.startswith("abort:")]
        return out


def fly_demo(run: QuotaRun, speed: float, duration: float, say: Any, apply_at: str) -> str:
    """``make demo``'s mission; "landed" (flown to the end), "handed_over" (the service
    gave the vehicle to PX4, or PX4 took it, and it disarmed) or "failed: ..."."""
    f = run.flight
    c = f.client

    def state() -> str:
        return str(c.state())

    if c.wait_state("ready", 90.0) != "ready":
        return f"failed: not ready ({state()})"
    reply = c.takeoff(1.0, 20.0)
    if not reply or not reply.get("accepted"):
        return f"failed: takeoff refused: {reply}"
    if c.wait_state("flying", 30.0) != "flying":
        return f"failed: no take-off ({state()})"
    say("hovering")
    time.sleep(3.0)
    if apply_at == "hover":
        run.apply(say)
        time.sleep(2.0)
    if state() == "flying":
        line = f"path name=figure8 speed={speed:g} duration={duration:g}"
        reply = send_command(c.session, c.ns, line, 5.0)
        say(f"figure-eight: {'accepted' if reply and reply.get('accepted') else reply}")
        c.wait_state(HANDED_OVER, duration + 4.0)
    st = state()
    if st == "flying":
        say(f"landing: {send_command(c.session, c.ns, 'land', 5.0)}")
        st = str(c.wait_state(("ready", "waiting", *HANDED_OVER), 60.0))
        if st in ("ready", "waiting"):
            return "landed"
    say(f"service in {st}: waiting for PX4 to land and disarm")
    done = wait_for(lambda: not f.sim.status()["armed"], 60.0, 0.2)
    return "handed_over" if done else f"failed: still armed ({state()})"


if __name__ == "__main__":
    raise SystemExit(main())
