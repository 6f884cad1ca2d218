"""End-to-end latency and CPU of the service, flown with the full stack.

    .venv/bin/python -m benchmarks.latency [--seconds 20] [--trigger clock|mocap] [--json-out FILE]

Starts ``python -m sim run`` and ``companion run`` (the shipped config, as ``make demo``
does), takes off, hovers, and measures for ``--seconds``:

* per control cycle, **mocap sample published -> the setpoint computed from it arriving
  at the shim**: the publisher logs when it put each sample on Zenoh, the service's flight
  log says which samples it fused and when each control tick ran, the shim logs when each
  SET_ATTITUDE_TARGET arrived; all three share CLOCK_MONOTONIC. The newest sample fused
  before a tick is the one its setpoint is computed from; the tick's setpoint is the first
  to arrive after the tick. The chain is split into Zenoh (publish -> service), the wait
  for the next tick (the 100 Hz loop runs on its own deadlines, the mocap at 120 Hz), and
  the tick -> shim part (estimate, planner sample, controller, MAVSDK, UDP);
* the service's CPU use (its process and its ``mavsdk_server`` child, percent of one core);
* the control loop's period jitter (lateness of the wake-up against its deadline).

Prints as its last line ``{"benchmark": "latency", "p50_ms", "p99_ms", "samples",
"cpu_percent", "loop_jitter_p99_ms", ...}``. Goals (issue 5): p50 <= 2 ms, CPU <= 30 %.
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil

from companion.flightlog import read_flight_log
from companion.io.commands import get_status, send_command, takeoff_when_ready
from sim.demo import wait_until
from sim.harness import shipped_stack, write_service_config


def _cpu_s(proc: psutil.Process) -> tuple[float, float]:
    """(service process CPU s, CPU s of its children: mavsdk_server)."""
    t = proc.cpu_times()
    own = t.user + t.system
    kids = 0.0
    for c in proc.children(recursive=True):
        with contextlib.suppress(psutil.Error):
            ct = c.cpu_times()
            kids += ct.user + ct.system
    return own, kids


def chain(
    publish_log: list[list[float]],
    mocap_log: list[dict[str, Any]],
    tick_times: list[float],
    arrivals: list[float],
) -> dict[str, np.ndarray]:
    """Per control tick: publish -> arrival at the shim, and its three parts (s).

    ``publish_log``: [measurement, publish] times of the published samples; ``mocap_log``:
    the service's /mocap records (``t_s`` = measurement time, ``t_arrival_s``, ``used``);
    ``tick_times``: the control ticks' wake-up times; ``arrivals``: setpoint arrival times
    at the shim. All on CLOCK_MONOTONIC.
    """
    pub_meas = np.array([p[0] for p in publish_log])
    pub_t = np.array([p[1] for p in publish_log])
    order = np.argsort(pub_meas)
    pub_meas, pub_t = pub_meas[order], pub_t[order]
    used = sorted((m["t_arrival_s"], m["t_s"]) for m in mocap_log if m.get("used"))
    used_arrival = [u[0] for u in used]
    arr = sorted(arrivals)
    out: dict[str, list[float]] = {"total": [], "zenoh": [], "wait": [], "tick_to_shim": []}
    ticks = sorted(tick_times)
    for k, t_tick in enumerate(ticks):
        i = bisect.bisect_right(used_arrival, t_tick) - 1
        if i < 0:
            continue
        t_arr, t_meas = used[i]
        j = int(np.searchsorted(pub_meas, t_meas))
        cands = [x for x in (j - 1, j) if 0 <= x < len(pub_meas)]
        if not cands:
            continue
        jj = min(cands, key=lambda x: abs(pub_meas[x] - t_meas))
        if abs(pub_meas[jj] - t_meas) > 1e-3:  # not this publisher's sample
            continue
        t_next = ticks[k + 1] if k + 1 < len(ticks) else np.inf
        a = bisect.bisect_left(arr, t_tick)
        if a >= len(arr) or arr[a] >= t_next:
            continue  # the tick sent nothing (or it was lost)
        t_pub = float(pub_t[jj])
        out["total"].append(arr[a] - t_pub)
        out["zenoh"].append(t_arr - t_pub)
        out["wait"].append(t_tick - t_arr)
        out["tick_to_shim"].append(arr[a] - t_tick)
    return {k: np.array(v) for k, v in out.items()}


def _pct(x: np.ndarray, q: float) -> float:
    return round(float(np.percentile(x, q)) * 1e3, 3) if x.size else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="hover measured this long")
    ap.add_argument(
        "--trigger",
        choices=("clock", "mocap"),
        default="clock",
        help="[control] trigger: clock (the default config) or mocap",
    )
    ap.add_argument("--json-out", type=Path)
    args = ap.parse_args(argv)

    work = Path(tempfile.mkdtemp(prefix="companion-latency-"))
    # the shipped simulator config, with the trigger asked for
    cfg = write_service_config(work / "companion.toml", {"control": {"trigger": args.trigger}})
    result: dict[str, Any] = {}

    def say(msg: str) -> None:
        print(f"latency: {msg}", file=sys.stderr)

    with shipped_stack(work, cfg, say) as stack:
        session, state, svc, ns = stack.session, stack.state, stack.service, stack.namespace

        wait_until(lambda: state() == "ready", 90.0, "the service to be ready")
        reply = takeoff_when_ready(session, ns, 1.0, 20.0)
        if not reply or not reply.get("accepted"):
            raise RuntimeError(f"takeoff was not accepted: {reply}")
        wait_until(lambda: state() == "flying", 30.0, "take-off")
        time.sleep(2.0)
        proc = psutil.Process(svc.pid)
        print(f"latency: hovering, measuring {args.seconds:g} s ...", file=sys.stderr)
        t0 = time.monotonic()
        c0 = _cpu_s(proc)
        time.sleep(args.seconds)
        c1 = _cpu_s(proc)
        t1 = time.monotonic()
        status = get_status(session, ns, 2.0) or {}
        publish_log = stack.control.call("mocap_publish_log", since_s=t0 - 1.0, until_s=t1)
        setpoints = stack.control.call("setpoint_log", since_s=t0 - 1.0, until_s=t1)
        send_command(session, ns, "land", 5.0)
        with contextlib.suppress(TimeoutError):
            wait_until(lambda: state() in ("ready", "waiting"), 40.0, "landing")
        wall = t1 - t0
        result["cpu_percent"] = round(100.0 * (c1[0] - c0[0]) / wall, 1)
        result["cpu_percent_with_mavsdk_server"] = round(
            100.0 * ((c1[0] + c1[1]) - (c0[0] + c0[1])) / wall, 1
        )
        timing = status.get("timing", {}).get("control", {})
        result["loop_jitter_p99_ms"] = round(float(timing.get("lateness_ms_p99", np.nan)), 3)
        result["loop_compute_p50_ms"] = round(float(timing.get("compute_ms_p50", np.nan)), 3)
    # every process has ended: the flight log is complete
    logs = sorted((work / "logs").glob("*.mcap"))
    if not logs:
        print("latency: no flight log", file=sys.stderr)
        return 1
    data = read_flight_log(logs[-1])
    ticks = [m["t_s"] for m in data.topic("/estimate") if t0 <= m["t_s"] <= t1]
    mocap = [m for m in data.topic("/mocap") if t0 - 0.1 <= m["t_arrival_s"] <= t1]
    arrivals = [s[0] for s in setpoints if s[1] == "SET_ATTITUDE_TARGET"]
    parts = chain(publish_log, mocap, ticks, arrivals)
    total = parts["total"]
    summary = {
        "benchmark": "latency",
        "p50_ms": _pct(total, 50),
        "p99_ms": _pct(total, 99),
        "samples": int(total.size),
        "cpu_percent": result["cpu_percent"],
        "loop_jitter_p99_ms": result["loop_jitter_p99_ms"],
        "cpu_percent_with_mavsdk_server": result["cpu_percent_with_mavsdk_server"],
        "parts_p50_ms": {k: _pct(v, 50) for k, v in parts.items() if k != "total"},
        "parts_p99_ms": {k: _pct(v, 99) for k, v in parts.items() if k != "total"},
        "control_ticks": len(ticks),
        "loop_compute_p50_ms": result["loop_compute_p50_ms"],
        "seconds": args.seconds,
        "trigger": args.trigger,
    }
    text = json.dumps(summary)
    if args.json_out:
        args.json_out.write_text(text + "\n")
    print(text)
    shutil.rmtree(work, ignore_errors=True)
    return 0 if total.size else 1


if __name__ == "__main__":
    raise SystemExit(main())
