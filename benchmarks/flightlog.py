"""What the flight log costs the control process, per record: the in-process writer thread
(:class:`companion.log.writer.FlightLogWriter`) against the log in a process of its own
(:class:`companion.log.process.FlightLogProcess`).

    .venv/bin/python -m benchmarks.flightlog [--records N] [--runs K] [--rate R]

The records are the service's per-tick ones (``/mocap``, ``/estimate``, ``/reference``,
``/command``, ``/timing``: five a tick, built beforehand from a flown figure-eight, so only
``write`` is timed), written in ticks at ``--rate`` records/s (10x the service's ~500, so a
run takes seconds). The figures, each the median of ``--runs`` runs:

* ``cpu_us_per_record``: the CPU time the log costs the writing process, per record: its
  calling thread's inside ``start``, ``write`` and ``close`` (``time.thread_time``) plus
  every other thread's of the process (the writer thread, a sender thread), less the same
  for a log that does nothing (the cost of measuring);
* ``call_us``: the wall time of one ``write`` call (median and 99th percentile);
* ``lateness_p99_us``: how late the writing thread wakes for its ticks (GIL contention
  with a writer thread shows here), at the service's 1 ms switch interval; ``--fifo 10``
  runs it SCHED_FIFO as the service runs (the writer thread too, as in the service);
* ``startup``: ``start()``'s own time (the spawn) and until the child reports ``writing``;
* the variants ``process-queue`` (``write`` appends to a deque, a sender thread of the
  service's process writes the pipe: the alternative to the non-blocking write in the
  caller) and ``process-eager`` (the child waits in ``read`` and is woken by every record,
  not reading every ``READ_INTERVAL_S``).

The last stdout line is JSON.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from companion.log.process import FlightLogProcess
from companion.log.writer import FlightLogWriter
from companion.planning.references import FigureEight
from companion.records import (
    CommandRecord,
    EstimateRecord,
    MocapRecord,
    ReferenceRecord,
    TimingRecord,
)

TICK_RECORDS = 5
#: the service's switch interval (companion.service.runtime.SWITCH_INTERVAL_S)
SWITCH_INTERVAL_S = 0.001


class Log(Protocol):
    def start(self) -> None: ...
    def write(self, topic: str, t_s: float, payload: dict[str, Any]) -> None: ...
    def close(self) -> None: ...


class _Null:
    """No log: what the loop itself costs."""

    def start(self) -> None:
        pass

    def write(self, topic: str, t_s: float, payload: dict[str, Any]) -> None:
        pass

    def close(self) -> None:
        pass


class _Queued(FlightLogProcess):
    """The alternative: write() appends to a deque; a sender thread writes the pipe."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self._q: collections.deque[tuple[str, float, dict[str, Any]]] = collections.deque(
            maxlen=200_000
        )
        self._wake = threading.Event()
        self._run = True
        self._sender = threading.Thread(target=self._send_loop, daemon=True)

    def start(self) -> None:
        super().start()
        self._sender.start()

    def write(self, topic: str, t_s: float, payload: dict[str, Any]) -> None:
        self._q.append((topic, t_s, payload))

    def _send_loop(self) -> None:
        q, send = self._q, super().write
        while self._run or q:
            time.sleep(0.01)
            while q:
                send(*q.popleft())

    def close(self) -> None:
        self._run = False
        self._sender.join()
        super().close()


def _ticks(n_ticks: int) -> list[list[tuple[str, float, dict[str, Any]]]]:
    eight = FigureEight(1.2, (0.0, 0.0, 1.0), start_time_s=0.0)
    rng = np.random.default_rng(1)
    out = []
    for k in range(n_ticks):
        t = k / 120.0
        ref = eight.sample(t)
        p = ref.p_enu_m + rng.normal(0.0, 0.002, 3)
        v = ref.v_enu_m_s
        q = np.array([1.0, 0.0, 0.0, 0.0])
        recs = [
            MocapRecord(t_s=t, t_arrival_s=t + 0.004, p_enu_m=p, q_enu_flu=q, used=True),
            EstimateRecord(
                t_s=t,
                p_enu_m=p,
                v_enu_m_s=v,
                q_enu_flu=q,
                omega_flu_rad_s=rng.normal(0.0, 0.1, 3),
                a_enu_m_s2=rng.normal(0.0, 0.5, 3),
            ),
            ReferenceRecord(
                t_s=t,
                p_enu_m=ref.p_enu_m,
                v_enu_m_s=v,
                a_enu_m_s2=ref.a_enu_m_s2,
                j_enu_m_s3=ref.j_enu_m_s3,
                yaw_enu_rad=ref.yaw_enu_rad,
            ),
            CommandRecord(
                t_s=t,
                path="rates",
                sent=True,
                omega_sp_frd_rad_s=rng.normal(0.0, 0.2, 3),
                thrust_norm=0.5,
                torque_norm_frd=np.zeros(3),
            ),
            TimingRecord(t_s=t, lateness_s=1e-4, missed=0, compute_s=3e-4),
        ]
        out.append([(r.TOPIC, r.t_s, r.as_dict()) for r in recs])
    return out


Tick = list[tuple[str, float, dict[str, Any]]]


def _run(log: Log, ticks: list[Tick], rate: float) -> dict[str, Any]:
    """One run: the CPU the log costs this process (the calling thread's inside start,
    write and close, plus every other thread's; the pacing loop's own is left out)."""
    period = TICK_RECORDS / rate
    calls: list[float] = []
    late: list[float] = []
    clock, cpu = time.perf_counter, time.thread_time
    p0, m0 = time.process_time(), cpu()
    log.start()
    inside = cpu() - m0
    nxt = clock()
    for tick in ticks:
        nxt += period
        delay = nxt - clock()
        if delay > 0:
            time.sleep(delay)
        late.append(clock() - nxt)
        c0 = cpu()
        for topic, t, payload in tick:
            w0 = clock()
            log.write(topic, t, payload)
            calls.append(clock() - w0)
        inside += cpu() - c0
    c0 = cpu()
    log.close()
    inside += cpu() - c0
    others = (time.process_time() - p0) - (cpu() - m0)  # the writer thread, a sender ...
    calls.sort()
    late.sort()
    return {
        "cpu_s": inside + others,
        "others_cpu_s": others,
        "call_us_p50": 1e6 * calls[len(calls) // 2],
        "call_us_p99": 1e6 * calls[int(0.99 * len(calls))],
        "lateness_p99_us": 1e6 * late[int(0.99 * len(late))],
    }


def _startup(tmp: Path, runs: int) -> dict[str, float]:
    """The child's start: ``start()`` in the service (the spawn) and until the child says
    ``writing`` (its interpreter and modules loaded, the file open), medians."""
    spawn, ready = [], []
    for k in range(runs):
        log = FlightLogProcess(tmp / f"startup-{k}.mcap")
        t0 = time.perf_counter()
        log.start()
        spawn.append(time.perf_counter() - t0)
        while log.status().state == "starting" and time.perf_counter() - t0 < 60.0:
            time.sleep(0.002)
        ready.append(time.perf_counter() - t0)
        log.close()
    return {
        "spawn_ms": round(1e3 * statistics.median(spawn), 2),
        "writing_after_ms": round(1e3 * statistics.median(ready), 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--records", type=int, default=100_000)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--rate", type=float, default=5000.0, help="records per second")
    ap.add_argument(
        "--variants", default="thread,process,process-eager,process-queue", help="comma list"
    )
    ap.add_argument(
        "--fifo", type=int, default=0, help="run SCHED_FIFO at this priority (as the service)"
    )
    args = ap.parse_args(argv)
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    if args.fifo:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.fifo))
    with tempfile.TemporaryDirectory(prefix="flightlog-bench-") as tmp_dir:
        return _bench(args, Path(tmp_dir))


def _bench(args: argparse.Namespace, tmp: Path) -> int:
    ticks = _ticks(args.records // TICK_RECORDS)
    n = len(ticks) * TICK_RECORDS

    def make(variant: str, k: int) -> Log:
        path = tmp / f"{variant}-{k}.mcap"
        if variant == "none":
            return _Null()
        if variant == "thread":
            return FlightLogWriter(path)
        if variant == "process":
            return FlightLogProcess(path)
        if variant == "process-eager":
            return FlightLogProcess(path, read_interval_s=0.0)
        if variant == "process-queue":
            return _Queued(path)
        raise SystemExit(f"unknown variant {variant!r}")

    variants = ["none", *args.variants.split(",")]
    runs: dict[str, list[dict[str, Any]]] = {v: [] for v in variants}
    for k in range(args.runs):  # interleaved: a load change on the machine hits them all
        for v in variants:
            log = make(v, k)
            r = _run(log, ticks, args.rate)
            st = getattr(log, "status", None)
            if st is not None:
                s = st()
                r["dropped"], r["written"] = s.dropped, s.written
            runs[v].append(r)
            print(v, k, {key: round(x, 3) for key, x in r.items()}, flush=True)
    base = statistics.median(r["cpu_s"] for r in runs["none"])
    out: dict[str, Any] = {"records": n, "rate": args.rate, "runs": args.runs}
    for v in variants:
        rs = runs[v]
        med = {key: statistics.median(r[key] for r in rs) for key in rs[0]}
        med["cpu_us_per_record"] = 1e6 * (med["cpu_s"] - base) / n
        out[v] = {key: round(x, 3) for key, x in med.items()}
    out["startup"] = _startup(tmp, max(3, args.runs))
    for v in variants:
        print(f"{v:16s} {out[v]}")
    print("startup", out["startup"])
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
