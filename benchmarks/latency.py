"""End-to-end latency and CPU of the service, flown with the full stack.

    .venv/bin/python -m benchmarks.latency [--seconds 20] [--trigger mocap|clock]
                                          [--service-fifo 40] [--json-out FILE]
                                          [--px4-link mavlink|zenoh|both]

Starts ``python -m sim run`` and ``companion run --config config/companion-sim.toml`` (the
README's manual path) with the service on SCHED_FIFO 40 as the shipped systemd unit runs
it (``--service-fifo 0``: normal scheduling), takes off, hovers, and measures for
``--seconds``:

* per control tick, **mocap sample published -> the setpoint computed from it arriving at
  the shim**. The publisher logs when it put each sample on Zenoh; the service's flight
  log says which samples it fused and when, and what each control tick sent (``/command``);
  the shim logs each SET_ATTITUDE_TARGET it received with its values. All share
  CLOCK_MONOTONIC. A tick's setpoint is found at the shim **by its values** (body rates and
  thrust), the first arrival after the tick: one that arrives after the next tick is
  counted with its latency, never dropped; one that never arrives is counted as lost. The
  newest sample fused before the tick is the one the setpoint was computed from. The chain
  is split into Zenoh (publish -> the service's loop), the wait for the tick, and tick ->
  shim (estimate, planner sample, controller, MAVSDK, UDP);
* the service's CPU use, percent of one core: the control process (``cpu_percent``: its
  Python, MAVSDK's C++ core and Zenoh's threads), all its processes together
  (``cpu_percent_all_processes``: the flight-log writer's too), and per thread
  (``cpu_percent_per_thread``, by the names :mod:`companion.osthreads` gives them:
  ``main`` is the asyncio loop, ``mavsdk-N`` MAVSDK's core, ``zenoh-callback`` and
  ``rx-N``/``net-N`` Zenoh's; ``process:...`` a child process);
* the control loop's lateness against its trigger or deadline.

``--px4-link zenoh``: the same through the simulated PX4 1.18's Zenoh bridge (``[px4] link =
"zenoh"``; the simulator's bridge logs each ``vehicle_rates_setpoint`` it received, matched
as SET_ATTITUDE_TARGET is); ``both``: one run per link, one after the other on the same
machine, both summaries printed and, last, ``{"benchmark": "latency_links", "mavlink": ...,
"zenoh": ...}``.

Prints as its last line ``{"benchmark": "latency", "p50_ms", "p99_ms", "samples", "lost",
"cpu_percent", "cpu_percent_all_processes", "cpu_percent_per_thread", ...}``. Goals:
p50 <= 2 ms and p99 <= 5 ms on the default trigger (issue 10); the control process at most
12 % of one core and all the service's processes at most 20 % (issue 23).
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

from companion.io.commands import get_status, send_command, takeoff_when_ready
from companion.log.reader import read_flight_log
from sim.demo import wait_until
from sim.harness import UNIT_FIFO_PRIORITY, shipped_stack, write_service_config


def _cpu_s(proc: psutil.Process) -> tuple[float, float]:
    """(service process CPU s, CPU s of its child processes: the flight-log writer)."""
    t = proc.cpu_times()
    own = t.user + t.system
    kids = 0.0
    for c in proc.children(recursive=True):
        with contextlib.suppress(psutil.Error):
            ct = c.cpu_times()
            kids += ct.user + ct.system
    return own, kids


def _threads_s(proc: psutil.Process) -> dict[str, float]:
    """CPU s per thread name (the service names its threads: companion.osthreads), threads
    of one name summed; child processes as ``process:<name>``."""
    out: dict[str, float] = {}
    with contextlib.suppress(psutil.Error):
        for t in proc.threads():
            try:
                name = Path(f"/proc/{proc.pid}/task/{t.id}/comm").read_text().strip()
            except OSError:
                continue  # ended between the two reads
            if t.id == proc.pid:
                name = "main"
            out[name] = out.get(name, 0.0) + t.user_time + t.system_time
    for c in proc.children(recursive=True):
        with contextlib.suppress(psutil.Error):
            ct = c.cpu_times()
            key = f"process:{' '.join(c.cmdline()[1:3])}"
            out[key] = out.get(key, 0.0) + ct.user + ct.system
    return out


def parse_setting(item: str) -> tuple[str, str, Any]:
    """``TABLE.KEY=VALUE`` (``--set``): the value as TOML reads it (``0``, ``false``,
    ``"clock"``); a bare word that is not TOML is taken as a string."""
    import tomllib

    name, sep, text = item.partition("=")
    table, dot, key = name.strip().partition(".")
    if not sep or not dot or not table or not key:
        raise SystemExit(f"latency: --set {item!r}: expected TABLE.KEY=VALUE")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    return table, key, value


def per_thread_percent(
    before: dict[str, float], after: dict[str, float], wall_s: float
) -> dict[str, float]:
    """Percent of one core per thread name over ``wall_s``, largest first."""
    pct = {k: 100.0 * (v - before.get(k, 0.0)) / wall_s for k, v in after.items()}
    return {k: round(v, 1) for k, v in sorted(pct.items(), key=lambda kv: -kv[1])}


#: a setpoint at the shim matches a tick's when its values agree this well (MAVLink floats)
MATCH_TOLERANCE = 1e-4
#: a tick whose setpoint has not arrived this long after it is counted as lost
LOST_AFTER_S = 0.5


def chain(
    publish_log: list[list[float]],
    mocap_log: list[dict[str, Any]],
    commands: list[dict[str, Any]],
    setpoints: list[list[Any]],
) -> tuple[dict[str, np.ndarray], int]:
    """Per control tick: publish -> arrival at the shim, and its three parts (s); and the
    number of ticks whose setpoint never arrived.

    ``publish_log``: [measurement, publish] times of the published samples; ``mocap_log``:
    the service's /mocap records (``t_s`` = measurement time, ``t_arrival_s``, ``used``);
    ``commands``: its /command records (``t_s`` = the tick, the values sent, ``sent``);
    ``setpoints``: the shim's [arrival, type, values] log. All on CLOCK_MONOTONIC.
    """
    pub_meas = np.array([p[0] for p in publish_log])
    pub_t = np.array([p[1] for p in publish_log])
    order = np.argsort(pub_meas)
    pub_meas, pub_t = pub_meas[order], pub_t[order]
    used = sorted((m["t_arrival_s"], m["t_s"]) for m in mocap_log if m.get("used"))
    used_arrival = [u[0] for u in used]
    rates = sorted(  # by arrival alone: two setpoints may arrive in one clock reading
        (
            (float(t), values)
            for t, kind, v in setpoints
            if (values := _rates_thrust(kind, v)) is not None
        ),
        key=lambda r: r[0],
    )
    arrival_t = [r[0] for r in rates]
    out: dict[str, list[float]] = {"total": [], "zenoh": [], "wait": [], "tick_to_shim": []}
    lost = 0
    for c in commands:
        if not c.get("sent"):
            continue
        t_tick = float(c["t_s"])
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
        want = np.array([*c["omega_sp_frd_rad_s"], c["thrust_norm"]], dtype=float)
        k = bisect.bisect_left(arrival_t, t_tick)
        hit = None
        while k < len(rates) and rates[k][0] - t_tick < LOST_AFTER_S:
            if np.max(np.abs(rates[k][1] - want)) < MATCH_TOLERANCE:
                hit = rates[k][0]
                break
            k += 1
        if hit is None:
            lost += 1
            continue
        t_pub = float(pub_t[jj])
        out["total"].append(hit - t_pub)
        out["zenoh"].append(t_arr - t_pub)
        out["wait"].append(t_tick - t_arr)
        out["tick_to_shim"].append(hit - t_tick)
    return {k: np.array(v) for k, v in out.items()}, lost


def _rates_thrust(kind: str, v: list[float]) -> np.ndarray | None:
    """Body rates (FRD) and normalised thrust of a setpoint the simulator logged: MAVLink's
    SET_ATTITUDE_TARGET (rates, thrust), or the Zenoh bridge's ``vehicle_rates_setpoint``
    (roll, pitch, yaw, ``thrust_body`` x y z: thrust is ``-z``); ``None`` for the others."""
    if kind == "SET_ATTITUDE_TARGET" and len(v) >= 4:
        return np.array(v[:4], dtype=float)
    if kind == "vehicle_rates_setpoint" and len(v) >= 6:
        return np.array([v[0], v[1], v[2], -v[5]], dtype=float)
    return None


def _pct(x: np.ndarray, q: float) -> float:
    return round(float(np.percentile(x, q)) * 1e3, 3) if x.size else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="hover measured this long")
    ap.add_argument(
        "--trigger",
        choices=("mocap", "clock"),
        default="mocap",
        help="[control] trigger: mocap (the shipped config's) or clock",
    )
    ap.add_argument(
        "--service-fifo",
        type=int,
        default=UNIT_FIFO_PRIORITY,
        help=f"the service's SCHED_FIFO priority (the systemd unit's: {UNIT_FIFO_PRIORITY}; "
        "0: normal scheduling)",
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="TABLE.KEY=VALUE",
        help="a service-config key for this run (repeatable; a TOML value, e.g. "
        "--set mavlink.mocap_forward_max_hz=0 or --set telemetry.rate_hz=5): what a setting costs",
    )
    ap.add_argument(
        "--px4-link",
        choices=("mavlink", "zenoh", "both"),
        default="mavlink",
        help="the service's PX4 link: MAVSDK, PX4's Zenoh bridge (the simulator as PX4 1.18 "
        "with its bridge; MAVLink only for parameters), or both, one run each",
    )
    ap.add_argument("--json-out", type=Path)
    args = ap.parse_args(argv)
    if args.px4_link != "both":
        return _run(args, args.px4_link)
    runs: dict[str, Any] = {}
    for link in ("mavlink", "zenoh"):
        code, summary = _measure(args, link)
        if code != 0:
            return code
        runs[link] = summary
    text = json.dumps({"benchmark": "latency_links", **runs})
    if args.json_out:
        args.json_out.write_text(text + "\n")
    print(text)
    return 0


def _run(args: argparse.Namespace, link: str) -> int:
    code, summary = _measure(args, link)
    if summary:
        text = json.dumps(summary)
        if args.json_out:
            args.json_out.write_text(text + "\n")
        print(text)
    return code


def _measure(args: argparse.Namespace, link: str) -> tuple[int, dict[str, Any]]:
    """One flight on ``link``: (exit code, the summary)."""
    work = Path(tempfile.mkdtemp(prefix="companion-latency-"))
    # the shipped simulator config, with the trigger asked for
    tables: dict[str, dict[str, Any]] = {"control": {"trigger": args.trigger}}
    sim_args: list[str] = []
    if link == "zenoh":
        tables["px4"] = {"link": "zenoh"}
        sim_args = ["--px4-version", "1.18", "--px4-link", "zenoh"]
    for item in args.set:
        table, key, value = parse_setting(item)
        tables.setdefault(table, {})[key] = value
    cfg = write_service_config(work / "companion.toml", tables)
    result: dict[str, Any] = {}

    def say(msg: str) -> None:
        print(f"latency: {msg}", file=sys.stderr)

    fifo = args.service_fifo or None
    with shipped_stack(work, cfg, say, service_fifo_priority=fifo, sim_args=sim_args) as stack:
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
        c0, th0 = _cpu_s(proc), _threads_s(proc)
        time.sleep(args.seconds)
        c1, th1 = _cpu_s(proc), _threads_s(proc)
        t1 = time.monotonic()
        status = get_status(session, ns, 2.0) or {}
        publish_log = stack.control.call("mocap_publish_log", since_s=t0 - 1.0, until_s=t1)
        setpoints = stack.control.call("setpoint_log", since_s=t0 - 1.0, until_s=t1)
        send_command(session, ns, "land", 5.0)
        with contextlib.suppress(TimeoutError):
            wait_until(lambda: state() in ("ready", "waiting"), 40.0, "landing")
        wall = t1 - t0
        result["cpu_percent"] = round(100.0 * (c1[0] - c0[0]) / wall, 1)
        result["cpu_percent_all_processes"] = round(
            100.0 * ((c1[0] + c1[1]) - (c0[0] + c0[1])) / wall, 1
        )
        result["cpu_percent_per_thread"] = per_thread_percent(th0, th1, wall)
        # the service's own reading (telemetry timing.cpu, the last second), beside psutil's
        result["cpu_percent_service_says"] = status.get("timing", {}).get("cpu", {}).get("percent")
        timing = status.get("timing", {}).get("control", {})
        result["loop_jitter_p99_ms"] = round(float(timing.get("lateness_ms_p99", np.nan)), 3)
        result["loop_compute_p50_ms"] = round(float(timing.get("compute_ms_p50", np.nan)), 3)
    # every process has ended: the flight log is complete
    logs = sorted((work / "logs").glob("*.mcap"))
    if not logs:
        print("latency: no flight log", file=sys.stderr)
        return 1, {}
    data = read_flight_log(logs[-1])
    commands = [m for m in data.topic("/command") if t0 <= m["t_s"] <= t1 - LOST_AFTER_S]
    mocap = [m for m in data.topic("/mocap") if t0 - 0.1 <= m["t_arrival_s"] <= t1]
    parts, lost = chain(publish_log, mocap, commands, setpoints)
    total = parts["total"]
    summary = {
        "benchmark": "latency",
        "p50_ms": _pct(total, 50),
        "p99_ms": _pct(total, 99),
        "samples": int(total.size),
        "lost": lost,
        "cpu_percent": result["cpu_percent"],
        "loop_jitter_p99_ms": result["loop_jitter_p99_ms"],
        "cpu_percent_all_processes": result["cpu_percent_all_processes"],
        "cpu_percent_per_thread": result["cpu_percent_per_thread"],
        "cpu_percent_service_says": result["cpu_percent_service_says"],
        "parts_p50_ms": {k: _pct(v, 50) for k, v in parts.items() if k != "total"},
        "parts_p99_ms": {k: _pct(v, 99) for k, v in parts.items() if k != "total"},
        "control_ticks": len(commands),
        "loop_compute_p50_ms": result["loop_compute_p50_ms"],
        "seconds": args.seconds,
        "trigger": args.trigger,
        "service_fifo_priority": args.service_fifo,
        "settings": args.set,
        "px4_link": link,
    }
    shutil.rmtree(work, ignore_errors=True)
    return (0 if total.size else 1), summary


if __name__ == "__main__":
    raise SystemExit(main())
