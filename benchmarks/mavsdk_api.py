"""Which MAVSDK-Python 4.1 API should the service use for 100 Hz setpoints? Measured.

    .venv/bin/python -m benchmarks.mavsdk_api [--seconds 10] [--rate 100]

A minimal pymavlink vehicle runs in a *separate process* (HEARTBEAT at 1 Hz as PX4, and it
timestamps every SET_ATTITUDE_TARGET it receives on CLOCK_MONOTONIC, which both processes
share). The client process runs an asyncio loop that, on absolute 100 Hz deadlines, hands a
rate setpoint to MAVSDK in one of three ways:

``sync-direct``
    ``mavsdk.Offboard.set_attitude_rate`` (the ctypes "blocking" API) called on the loop.
    It encodes and sends one datagram and returns: it never waits for the vehicle.
``sync-thread``
    the same call made by one dedicated sender thread that the loop wakes per setpoint.
``asyncio``
    ``await mavsdk.asyncio OffboardAsync.set_attitude_rate`` (each call goes through
    ``loop.run_in_executor``).

Each setpoint carries its sequence number in the thrust field, so the receiver's arrival
time is matched to the deadline that produced it. Printed per variant: client CPU (% of one
core, process time over wall time, MAVSDK's own threads included), latency deadline ->
arrival (p50/p99/max, ms), loop lateness p99 and the duration of the call on the loop.
The last line is JSON. Results on this machine are in :mod:`companion.io.px4link`.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import threading
import time
from typing import Any

import numpy as np

os.environ["MAVLINK20"] = "1"


def _receiver(port_to_client: int, out_path: str, seconds: float) -> None:
    """The fake vehicle (subprocess): heartbeats, and arrival times of attitude targets."""
    from pymavlink.dialects.v20 import common as mavlink

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    print(sock.getsockname()[1], flush=True)
    arrivals: dict[int, float] = {}
    t_end = time.monotonic() + seconds
    next_hb = 0.0
    while time.monotonic() < t_end:
        now = time.monotonic()
        if now >= next_hb:
            hb = mav.heartbeat_encode(2, 12, 1 | 128, 6 << 16, 4)
            sock.sendto(hb.pack(mav), ("127.0.0.1", port_to_client))
            next_hb = now + 1.0
        try:
            data, _ = sock.recvfrom(4096)
        except TimeoutError:
            continue
        t_rx = time.monotonic()
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "SET_ATTITUDE_TARGET":
                seq = round(float(msg.thrust) * 10000.0)
                arrivals.setdefault(seq, t_rx)  # the first copy (MAVSDK re-sends at 20 Hz)
    with open(out_path, "w") as fh:
        json.dump(arrivals, fh)


async def _client(variant: str, port: int, seconds: float, rate_hz: float) -> dict[str, Any]:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.offboard import AttitudeRate, Offboard

    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    sdk = Mavsdk(cfg)
    sdk.add_any_connection(f"udpin://0.0.0.0:{port}")
    loop = asyncio.get_running_loop()
    system = await loop.run_in_executor(None, sdk.first_autopilot, 10.0)
    if system is None:
        raise RuntimeError("no autopilot")
    offboard_sync = Offboard(system)
    offboard_async: Any = None
    if variant == "asyncio":
        from mavsdk.asyncio.plugins.offboard import OffboardAsync

        class _Sys:  # OffboardAsync wants the asyncio System wrapper's ._system
            _system = system

        offboard_async = OffboardAsync(_Sys())
    slot: list[AttitudeRate] = []
    wake = threading.Event()
    stop = threading.Event()

    def sender() -> None:
        while not stop.is_set():
            if not wake.wait(0.1):
                continue
            wake.clear()
            while slot:
                offboard_sync.set_attitude_rate(slot.pop())

    th = threading.Thread(target=sender, daemon=True)
    if variant == "sync-thread":
        th.start()

    period = 1.0 / rate_hz
    n = int(seconds * rate_hz)
    deadlines: dict[int, float] = {}
    lateness: list[float] = []
    call_s: list[float] = []
    await asyncio.sleep(0.5)
    c0, w0 = time.process_time(), time.monotonic()
    nxt = time.monotonic() + period
    for k in range(1, n + 1):
        await asyncio.sleep(max(0.0, nxt - time.monotonic()))
        now = time.monotonic()
        lateness.append(now - nxt)
        deadlines[k] = now
        sp = AttitudeRate(0.0, 0.0, 0.0, k / 10000.0)
        t0 = time.perf_counter()
        if variant == "sync-direct":
            offboard_sync.set_attitude_rate(sp)
        elif variant == "sync-thread":
            slot.append(sp)
            wake.set()
        else:
            await offboard_async.set_attitude_rate(sp)
        call_s.append(time.perf_counter() - t0)
        nxt += period
    cpu = (time.process_time() - c0) / (time.monotonic() - w0)
    stop.set()
    if th.is_alive():
        th.join(1.0)
    sdk.destroy()
    return {"deadlines": deadlines, "lateness": lateness, "call_s": call_s, "cpu": cpu}


def run_variant(variant: str, seconds: float, rate_hz: float) -> dict[str, Any]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = int(s.getsockname()[1])
    s.close()
    out = f"/tmp/mavsdk_api_{os.getpid()}_{variant}.json"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "benchmarks.mavsdk_api",
            "--receiver",
            str(port),
            out,
            str(seconds + 4.0),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        proc.stdout.readline()
        res = asyncio.run(_client(variant, port, seconds, rate_hz))
        proc.wait(timeout=seconds + 10.0)
        with open(out) as fh:
            arrivals = {int(k): v for k, v in json.load(fh).items()}
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if os.path.exists(out):
            os.unlink(out)
    lat = np.array([arrivals[k] - t for k, t in res["deadlines"].items() if k in arrivals])
    late = np.asarray(res["lateness"])
    call = np.asarray(res["call_s"])
    return {
        "variant": variant,
        "cpu_percent": round(100.0 * res["cpu"], 1),
        "latency_p50_ms": round(1e3 * float(np.percentile(lat, 50)), 3),
        "latency_p99_ms": round(1e3 * float(np.percentile(lat, 99)), 3),
        "latency_max_ms": round(1e3 * float(np.max(lat)), 3),
        "received_fraction": round(len(lat) / len(res["deadlines"]), 4),
        "loop_lateness_p99_ms": round(1e3 * float(np.percentile(late, 99)), 3),
        "call_on_loop_p50_us": round(1e6 * float(np.percentile(call, 50)), 1),
        "call_on_loop_max_us": round(1e6 * float(np.max(call)), 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--variants", default="sync-direct,sync-thread,asyncio")
    ap.add_argument("--receiver", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.receiver:
        _receiver(int(args.receiver[0]), args.receiver[1], float(args.receiver[2]))
        return 0
    rows = []
    for variant in args.variants.split(","):
        row = run_variant(variant, args.seconds, args.rate)
        sys.stderr.write(json.dumps(row) + "\n")
        rows.append(row)
    print(json.dumps({"benchmark": "mavsdk_api", "rate_hz": args.rate, "rows": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
