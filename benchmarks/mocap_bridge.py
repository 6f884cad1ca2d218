"""Latency and CPU of ``companion mocap``: OptiTrack NatNet in, PoseStamped on Zenoh out.

    .venv/bin/python -m benchmarks.mocap_bridge [--seconds 20] [--rate 120] [--bodies 4]
                                                [--json-out FILE]

This process hosts the simulator's NatNet 4.0 server (:class:`sim.natnet.NatNetServer`,
Motive's protocol) on 127.0.0.1 and sends a frame of ``--bodies`` rigid bodies at
``--rate`` Hz from a thread of its own. ``companion mocap --system optitrack --frame enu``
runs as a subprocess: libmotioncapture's ``connect`` blocks holding the GIL, so the bridge
cannot share a process with the server it connects to. The bridge listens for Zenoh on a
loopback port; a peer session of this process connects to it and subscribes to every
body's ``mocap/<ns>/pose`` and to ``mocap/*/source``. All traffic stays on 127.0.0.1.

* **Which frame a pose came from.** Frame ``k`` (1, 2, ...) is written into every body's
  position: ``x = k mod 1000``, ``z = k div 1000`` (integers, exact in NatNet's float32 and
  within the bridge's 1000 m range check), ``y`` = the body's index; the orientation is the
  identity. The ``enu`` frame makes the bridge's conversion the identity, so a received
  pose names its frame exactly and its body twice (key and ``y``).
* **Added latency** = arrival at this process's subscriber callback (``time.monotonic()``,
  its first statement) - the ``time.monotonic()`` read just before ``send_frame`` (which
  still packs the packet: a few microseconds). Both ends are on this host's
  CLOCK_MONOTONIC. ``time.time()`` is read next to each and the same difference on
  CLOCK_REALTIME is reported as a cross-check (``cross_check_realtime_p50_ms``).
* **Its two parts.** The bridge stamps each pose with its CLOCK_REALTIME at receipt
  (``--latency-ms`` 0), so ``stamp - send time`` (``time.time()``) is NatNet send -> the
  bridge's ``waitForNextFrame`` returning (UDP, libmotioncapture's parse, the reader
  thread waking), and ``arrival - stamp`` is the rest (frame conversion, CDR, Zenoh put,
  TCP, this process's Zenoh callback). The bridge's own receipt -> put median
  (``bridge_latency_p50_ms`` of its status record, over its last 1000 frames) is reported
  as it gives it, from the last record received in the measured window.
* **Counts.** Frames sent in the window (send time in it) against the distinct frames
  received per body (``skipped`` = the difference, never hidden). The bridge drains its
  socket to the newest frame, so a frame that arrives while it is busy is skipped for
  every body: ``frames_reaching_no_body`` (a frame whose every pose Zenoh dropped counts
  there too). A frame that reached some body but not this one was forwarded and lost between
  the bridge's put and this subscriber, in Zenoh: ``lost_after_bridge`` (0.5 % of the third
  and fourth body's poses while the bridge's publishers used congestion control DROP; none
  since they BLOCK). Duplicates and poses that do not decode to a sent frame
  (``undecodable``) are counted too.
* **CPU and memory.** ``psutil`` ``cpu_times()`` (user + system, every thread) of the bridge
  process over the window, as a percentage of one core, and per frame it forwarded; its
  RSS at the window's end.

The window starts ``WARMUP_S`` (3 s) after every body's first pose arrived and lasts
``--seconds``; poses of the window's frames that arrive up to ``TAIL_S`` after it count.
The benchmark ends the bridge (SIGTERM, then SIGKILL), the server and its session on every
exit path. It prints a summary, then as its last line ``{"benchmark": "mocap_bridge",
"latency_ms": {"p50", "p90", "p99", "max", "n"}, "sent_frames", "bodies", "cpu_percent",
"rss_mb", "bridge_latency_p50_ms", ...}``: one run on a shared machine, not a bound.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
import psutil
import zenoh

from companion.io.cdr import CdrError, decode_pose_stamped
from companion.io.zenoh_session import LOOPBACK, free_tcp_port, peer_config, tcp_endpoint
from sim.natnet import NatNetServer, RigidBodyPose, natnet_bridge_options

#: measuring starts this long after every body's first pose arrived
WARMUP_S = 3.0
#: poses of the window's frames that arrive this long after the window still count
TAIL_S = 0.5
#: the bridge must be forwarding, and every body's first pose here, within this long
START_TIMEOUT_S = 30.0
#: frame k is sent as x = k % K_SPLIT, z = k // K_SPLIT (the bridge rejects |p| > 1000 m)
K_SPLIT = 1000
REPO = Path(__file__).resolve().parents[1]


def frame_poses(k: int, n_bodies: int) -> list[RigidBodyPose]:
    """Frame ``k``'s bodies: the frame number in x and z, the body's index in y."""
    x, z = float(k % K_SPLIT), float(k // K_SPLIT)
    return [RigidBodyPose(i + 1, (x, float(i), z), (1.0, 0.0, 0.0, 0.0)) for i in range(n_bodies)]


def frame_of_position(p: Sequence[float]) -> tuple[int, int] | None:
    """(frame k, body index) a received position encodes; ``None`` when it encodes none."""
    x, y, z = (float(v) for v in p)
    if not all(math.isfinite(v) and v == round(v) and v >= 0 for v in (x, y, z)):
        return None
    if x >= K_SPLIT:
        return None
    return int(z) * K_SPLIT + int(x), int(y)


class Sender:
    """Sends frame 1, 2, ... at ``rate_hz`` from a thread; ``mono[k - 1]`` and
    ``real[k - 1]`` are frame k's send times (monotonic, realtime)."""

    def __init__(self, server: NatNetServer, n_bodies: int, rate_hz: float) -> None:
        self.server = server
        self.n_bodies = n_bodies
        self.period_s = 1.0 / rate_hz
        self.mono: list[float] = []
        self.real: list[float] = []
        self.behind = 0  # times the sender fell a whole period behind (it skips, no burst)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="natnet-sender", daemon=True)

    def start(self) -> Sender:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        k = 0
        t_next = time.monotonic()
        while not self._stop.is_set():
            k += 1
            poses = frame_poses(k, self.n_bodies)
            t_real = time.time()
            t_mono = time.monotonic()
            self.server.send_frame(poses, t_mono)
            self.real.append(t_real)
            self.mono.append(t_mono)
            t_next += self.period_s
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -self.period_s:
                self.behind += 1
                t_next = time.monotonic()


class Receiver:
    """The subscriber callbacks: each pose as (arrival monotonic, arrival realtime, key,
    payload), decoded later; the newest source record per namespace with its arrival."""

    def __init__(self) -> None:
        self.poses: list[tuple[float, float, str, bytes]] = []
        self.keys: set[str] = set()
        self.sources: dict[str, tuple[float, dict[str, Any]]] = {}
        self.source_errors = 0

    def on_pose(self, sample: zenoh.Sample) -> None:
        t_mono = time.monotonic()
        t_real = time.time()
        key = str(sample.key_expr)
        self.poses.append((t_mono, t_real, key, sample.payload.to_bytes()))
        self.keys.add(key)

    def on_source(self, sample: zenoh.Sample) -> None:
        t = time.monotonic()
        try:
            rec = json.loads(sample.payload.to_bytes())
        except ValueError:
            self.source_errors += 1
            return
        ns = str(sample.key_expr).split("/")[1]
        self.sources[ns] = (t, rec)


class BridgeProcess:
    """``companion mocap`` as a subprocess: its stdout lines collected by a thread, its
    stderr in a file (shown when it fails)."""

    def __init__(self, argv: list[str], log_path: Path) -> None:
        self.log_path = log_path
        self._log: IO[str] = log_path.open("w")
        self.lines: list[str] = []
        self.forwarding = threading.Event()
        self.proc = subprocess.Popen(
            argv,
            cwd=REPO,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=self._log,
            text=True,
        )
        self._reader = threading.Thread(target=self._read, name="bridge-stdout", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            if "forwarding" in line:
                self.forwarding.set()

    def stderr_tail(self, n: int = 20) -> str:
        if not self._log.closed:
            self._log.flush()
        with contextlib.suppress(OSError):
            return "\n".join(self.log_path.read_text().splitlines()[-n:])
        return ""

    def final_record(self) -> dict[str, Any] | None:
        """The JSON line the bridge prints when it stops."""
        for line in reversed(self.lines):
            with contextlib.suppress(ValueError):
                rec = json.loads(line)
                if isinstance(rec, dict) and rec.get("stopped"):
                    return rec
        return None

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGTERM (the bridge stops and prints its record), then SIGKILL; its exit code."""
        p = self.proc
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(5.0)
        self._reader.join(timeout=2.0)
        self._log.close()
        return p.returncode


def _wait(cond: Any, timeout_s: float, what: str, bridge: BridgeProcess) -> None:
    t_end = time.monotonic() + timeout_s
    while not cond():
        if bridge.proc.poll() is not None:
            raise RuntimeError(
                f"companion mocap exited ({bridge.proc.returncode}) while waiting for {what}:\n"
                f"{bridge.stderr_tail()}"
            )
        if time.monotonic() > t_end:
            raise TimeoutError(f"no {what} within {timeout_s:g} s:\n{bridge.stderr_tail()}")
        time.sleep(0.02)


def _pcts_ms(x: Sequence[float] | np.ndarray) -> dict[str, float | int]:
    a = np.asarray(x, dtype=float) * 1e3
    if not a.size:
        nan = float("nan")
        return {"p50": nan, "p90": nan, "p99": nan, "max": nan, "n": 0}
    p50, p90, p99 = np.percentile(a, [50, 90, 99])
    return {
        "p50": round(float(p50), 3),
        "p90": round(float(p90), 3),
        "p99": round(float(p99), 3),
        "max": round(float(np.max(a)), 3),
        "n": int(a.size),
    }


def analyse(
    poses: Sequence[tuple[float, float, str, bytes]],
    sent_mono: Sequence[float],
    sent_real: Sequence[float],
    t0: float,
    t1: float,
    namespaces: Sequence[str],
) -> dict[str, Any]:
    """The window's latencies and per-body counts (module docstring)."""
    mono = np.asarray(sent_mono, dtype=float)
    real = np.asarray(sent_real, dtype=float)
    in_window = (mono >= t0) & (mono < t1)
    sent = int(np.sum(in_window))
    index = {f"mocap/{ns}/pose": i for i, ns in enumerate(namespaces)}
    seen: list[set[int]] = [set() for _ in namespaces]
    duplicates = [0] * len(namespaces)
    undecodable = 0
    total: list[float] = []
    total_real: list[float] = []
    to_receipt: list[float] = []
    receipt_to_sub: list[float] = []
    for t_mono, t_real, key, data in poses:
        i = index.get(key)
        try:
            msg = decode_pose_stamped(data)
        except CdrError:
            undecodable += 1
            continue
        got = frame_of_position(msg.position_m)
        if i is None or got is None or got[1] != i or got[0] < 1:
            undecodable += 1
            continue
        k = got[0]
        if k > mono.size or not in_window[k - 1]:  # sent after the window (or this snapshot)
            continue
        if k in seen[i]:
            duplicates[i] += 1
            continue
        seen[i].add(k)
        total.append(t_mono - mono[k - 1])
        total_real.append(t_real - real[k - 1])
        to_receipt.append(msg.stamp_s - real[k - 1])
        receipt_to_sub.append(t_real - msg.stamp_s)
    window_frames = set(int(k) for k in np.flatnonzero(in_window) + 1)
    reached_any: set[int] = set().union(*seen) if seen else set()
    bodies = {
        ns: {
            "sent": sent,
            "received": len(seen[i]),
            "skipped": sent - len(seen[i]),
            "lost_after_bridge": len(reached_any - seen[i]),
            "duplicates": duplicates[i],
        }
        for i, ns in enumerate(namespaces)
    }
    return {
        "sent_frames": sent,
        "frames_reaching_no_body": len(window_frames - reached_any),
        "bodies": bodies,
        "undecodable": undecodable,
        "latency_ms": _pcts_ms(total),
        "cross_check_realtime_p50_ms": _pcts_ms(total_real)["p50"],
        "natnet_send_to_bridge_receipt_ms": _pcts_ms(to_receipt),
        "bridge_receipt_to_subscriber_ms": _pcts_ms(receipt_to_sub),
    }


def _cpu_s(proc: psutil.Process) -> float:
    t = proc.cpu_times()
    return float(t.user + t.system)


def run(seconds: float, rate_hz: float, n_bodies: int, say: Any) -> dict[str, Any]:
    """One measurement (module docstring); every process and socket it opens is closed."""
    names = [f"b{i + 1}" for i in range(n_bodies)]
    namespaces = [f"v{i + 1}" for i in range(n_bodies)]
    zport = free_tcp_port()
    server = NatNetServer(
        [(i + 1, n) for i, n in enumerate(names)],
        host=LOOPBACK,
        command_port=0,
        data_port=0,
    )
    work = Path(tempfile.mkdtemp(prefix="companion-mocap-bench-"))
    sender: Sender | None = None
    bridge: BridgeProcess | None = None
    session: Any = None
    receiver = Receiver()
    out: dict[str, Any] = {}
    try:
        server.start()
        sender = Sender(server, n_bodies, rate_hz).start()
        budget_s = START_TIMEOUT_S + WARMUP_S + seconds + TAIL_S + 30.0  # a backstop only
        bodies = [f"{b}={ns}" for b, ns in zip(names, namespaces, strict=True)]
        options = natnet_bridge_options(
            server.command_port, bodies, tcp_endpoint(zport),
            "--frame", "enu", "--duration", f"{budget_s:g}",
        )  # fmt: skip
        argv = [sys.executable, "-m", "companion", "mocap", *options]
        say(f"starting: {' '.join(argv[1:])}")
        bridge = BridgeProcess(argv, work / "bridge.log")
        _wait(bridge.forwarding.is_set, START_TIMEOUT_S, "'forwarding' from the bridge", bridge)
        session = zenoh.open(peer_config(connect=[tcp_endpoint(zport)]))
        keys = [f"mocap/{ns}/pose" for ns in namespaces]
        subs = [session.declare_subscriber(k, receiver.on_pose) for k in keys]
        subs.append(session.declare_subscriber("mocap/*/source", receiver.on_source))
        _wait(lambda: receiver.keys >= set(keys), 15.0, "pose of every body", bridge)
        say(f"every body's poses arrive; warming up {WARMUP_S:g} s, then measuring {seconds:g} s")
        time.sleep(WARMUP_S)
        proc = psutil.Process(bridge.proc.pid)
        t0 = time.monotonic()
        c0 = _cpu_s(proc)
        time.sleep(seconds)
        c1 = _cpu_s(proc)
        t1 = time.monotonic()
        mem = proc.memory_info()
        threads = proc.num_threads()
        in_window_sources = {
            ns: rec for ns, (t, rec) in dict(receiver.sources).items() if t0 <= t <= t1
        }  # the newest record of each vehicle, as long as it came in the window
        time.sleep(TAIL_S)
        n_poses = len(receiver.poses)
        if bridge.proc.poll() is not None:
            raise RuntimeError(f"companion mocap exited during the run:\n{bridge.stderr_tail()}")
        exit_code = bridge.stop()
        final = bridge.final_record()
        res = analyse(
            receiver.poses[:n_poses],
            list(sender.mono),
            list(sender.real),
            t0,
            t1,
            namespaces,
        )
        wall = t1 - t0
        received_frames = max((b["received"] for b in res["bodies"].values()), default=0)
        lat_given = [
            float(v)
            for rec in in_window_sources.values()
            if (v := rec.get("bridge_latency_p50_ms")) is not None
        ]
        out = {
            **res,
            "send_rate_hz": round(res["sent_frames"] / wall, 2),
            "sender_fell_behind": sender.behind,
            "natnet_send_errors": server.send_errors,
            "cpu_percent": round(100.0 * (c1 - c0) / wall, 2),
            "cpu_us_per_frame": (
                round(1e6 * (c1 - c0) / received_frames, 1) if received_frames else float("nan")
            ),
            "rss_mb": round(mem.rss / 2**20, 1),
            "bridge_threads": threads,
            "bridge_latency_p50_ms": lat_given[-1] if lat_given else float("nan"),
            "bridge_fps": next(
                (float(r["fps"]) for r in in_window_sources.values() if "fps" in r), float("nan")
            ),
            "source_records_in_window": len(in_window_sources),
            "bridge_exit_code": exit_code,
            "bridge_final": _final_counts(final),
            "window_s": round(wall, 3),
        }
    finally:
        if bridge is not None:
            bridge.stop()  # no-op when it already ended
        if sender is not None:
            sender.stop()
        if session is not None:
            with contextlib.suppress(Exception):
                session.close()
        server.stop()
        for f in work.iterdir():
            f.unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            work.rmdir()
    return out


def _final_counts(final: dict[str, Any] | None) -> dict[str, Any] | None:
    """Per body, the bridge's own counts over its whole run (its stop record)."""
    if final is None:
        return None
    out: dict[str, Any] = {}
    for rec in (final.get("sources") or {}).values():
        for name, b in (rec.get("bodies") or {}).items():
            out[name] = {k: b.get(k) for k in ("published", "missing", "rejected")}
    return out


def _exit_on_signal(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def summary_text(s: dict[str, Any]) -> str:
    lat = s["latency_ms"]
    a, b = s["natnet_send_to_bridge_receipt_ms"], s["bridge_receipt_to_subscriber_ms"]
    lines = [
        f"companion mocap, optitrack NatNet -> Zenoh: {s['n_bodies']} bodies at "
        f"{s['rate_hz']:g} Hz, {s['seconds']:g} s window ({s['sent_frames']} frames sent, "
        f"{s['send_rate_hz']:g} Hz achieved)",
        f"  NatNet send -> Zenoh subscriber: p50 {lat['p50']} ms, p90 {lat['p90']} ms, "
        f"p99 {lat['p99']} ms, max {lat['max']} ms ({lat['n']} poses; realtime cross-check "
        f"p50 {s['cross_check_realtime_p50_ms']} ms)",
        f"    send -> bridge receipt (stamp): p50 {a['p50']} ms, p99 {a['p99']} ms; "
        f"receipt -> subscriber: p50 {b['p50']} ms, p99 {b['p99']} ms",
        f"    bridge's own receipt -> put (its status record): p50 {s['bridge_latency_p50_ms']} ms",
        "  per body (sent / received / skipped / of them lost after the bridge / duplicates): "
        + ", ".join(
            f"{ns} {c['sent']}/{c['received']}/{c['skipped']}/{c['lost_after_bridge']}/"
            f"{c['duplicates']}"
            for ns, c in s["bodies"].items()
        )
        + f"; frames reaching no body {s['frames_reaching_no_body']}",
        f"  bridge CPU {s['cpu_percent']} % of one core ({s['cpu_us_per_frame']} us per frame), "
        f"RSS {s['rss_mb']} MB, {s['bridge_threads']} threads",
        f"  {s['note']}",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="measured window, s")
    ap.add_argument("--rate", type=float, default=120.0, help="NatNet frames per second")
    ap.add_argument("--bodies", type=int, default=4, help="rigid bodies per frame")
    ap.add_argument("--json-out", type=Path, help="also write the JSON record here")
    args = ap.parse_args(argv)
    if not (math.isfinite(args.seconds) and 0.5 <= args.seconds <= 3600.0):
        ap.error("--seconds: 0.5..3600")
    if not (math.isfinite(args.rate) and 1.0 <= args.rate <= 1000.0):
        ap.error("--rate: 1..1000 Hz")
    if not 1 <= args.bodies <= 64:
        ap.error("--bodies: 1..64")

    def say(msg: str) -> None:
        print(f"mocap_bridge: {msg}", file=sys.stderr, flush=True)

    # SIGTERM to the benchmark (as Ctrl-C's KeyboardInterrupt): run's finally ends the bridge
    old_term = None
    if threading.current_thread() is threading.main_thread():
        old_term = signal.signal(signal.SIGTERM, _exit_on_signal)
    try:
        res = run(args.seconds, args.rate, args.bodies, say)
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    cpus = os.cpu_count()
    summary = {
        "benchmark": "mocap_bridge",
        **res,
        "seconds": args.seconds,
        "rate_hz": args.rate,
        "n_bodies": args.bodies,
        "warmup_s": WARMUP_S,
        "cpu_count": cpus,
        "python": sys.version.split()[0],
        "note": (
            f"one run on a shared machine ({cpus} CPUs): the NatNet server, the bridge and "
            "the subscriber all run on it, beside whatever else does; figures vary from run "
            "to run"
        ),
    }
    print(summary_text(summary))
    text = json.dumps(summary)
    if args.json_out:
        args.json_out.write_text(text + "\n")
    print(text, flush=True)
    ok = bool(res["bodies"]) and all(b["received"] > 0 for b in res["bodies"].values())
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
